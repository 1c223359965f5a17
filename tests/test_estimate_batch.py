"""The dynamic readout's estimates as columns (``EstimateBatch``, issue 24): no record is
made on the node's path, the rows read as the records do, the device fields without a
pilot against the closed form of (E12), the warning bits against their thresholds and the
jump-risk verdict against an independent fold index at the estimate's operating point.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from gyro_ident.estimator.batch import EstimateBatch
from gyro_ident.estimator.device.assumed import assumed_row
from gyro_ident.estimator.pipeline import Chunk, EstimatorConfig, initial_state, step
from gyro_ident.estimator.warning_codes import BIT, base_mask
from gyro_ident.estimator.warnings import fold_index
from gyro_ident.params import GyroParams, preset
from gyro_ident.protocol.rates import rate_batch, rates_of
from gyro_ident.sim.simulation import GyroSimulation, make_config


def _batches(prm: GyroParams, cfg: EstimatorConfig, n_chunks: int, chunk: int = 1000,
             noise: float = 1e-7) -> list[EstimateBatch]:
    dens = noise * math.sqrt(2 * math.pi / 20)
    sim = GyroSimulation(make_config(params=prm, engine="full", dtype="float64",
                                     samples_per_period=20,
                                     noise=dict(drive_noise_density=dens,
                                                sense_noise_density=dens)), "g")
    st, out = initial_state("g"), []
    for _ in range(n_chunks):
        c = sim.next_chunk(chunk)
        st, ests = step(st, Chunk(gyro_id="g", seq=c.seq, t0=c.t0, dt=c.dt,
                                  time_unit=c.time_unit, drive=c.drive, sense=c.sense), cfg)
        if ests:
            assert isinstance(ests, EstimateBatch)
            out.append(ests)
    return out


def test_the_node_path_publishes_a_chunk_without_making_its_records() -> None:
    """The default readout's rate batch comes from the columns: no ``Estimate`` record
    is made, and the published rows are those of the records made afterwards."""
    prm = preset("SET5").replace(omega1_rad_s=2e5)
    batches = _batches(prm, EstimatorConfig(params=prm), 30)
    assert batches and sum(map(len, batches)) >= 100
    for b in batches:
        conv = rate_batch("g", b)
        assert not any(b._records), "a record was made on the publishing path"
        (payload,) = conv.payloads
        msgs = rates_of("gyro/g/rates", payload)
        assert len(msgs) == len(b)
        for msg, row, rec in zip(msgs, conv.rows, b, strict=True):
            assert json.loads(row) == rec.rate_fields()  # floats round-trip exactly
            assert [w.code for w in msg.warnings] == [w.code for w in rec.warnings]
            assert msg.omega_z_rad_s == rec.omega_z * 2e5


def test_rows_read_as_their_records_with_and_without_time_in_seconds() -> None:
    for prm in (preset("SET5"), preset("SET5").replace(omega1_rad_s=1e5)):
        for b in _batches(prm, EstimatorConfig(params=prm, output_decimation=1), 12, 777):
            assert b.rate_fields_rows() == [e.rate_fields() for e in b]
            assert b[-1] is b[len(b) - 1] and b[0:2] == [b[0], b[1]]
            assert all(e.sense_model == "assumed" and e.n_samples == b.n_samples for e in b)
            assert (b[0].omega_z_rad_s is None) == (prm.omega1_rad_s is None)


def _steady_ratio(sigma2: float, c2: float, kq: float, wz: float, p: float, g: float,
                  alpha2: float, a1: float) -> complex:
    """R = Θ/Φ of (E12) at steady state, by fixed-point iteration (|Θ| = |R| a1)."""
    r = 0j
    for _ in range(400):
        d = complex((1 + sigma2) ** 2 - 0.75 * alpha2 * abs(r * a1) ** 2 - p * p, c2 * p)
        r = -(kq + 1j * g * wz) / d
    return r


@pytest.mark.parametrize("seed", range(6))
def test_assumed_row_reads_the_quadrature_of_a_steady_device(seed: int) -> None:
    """At the device's own σ2 and c2 the quadrature is kq/g (E8), and the ambiguity bias
    is 2(1+σ2)|Im(kq/D)|/|g| per unit σ2 error (E12)."""
    rng = np.random.default_rng(seed)
    sigma2, c2 = rng.uniform(-3e-4, 3e-4), rng.uniform(2e-4, 2e-3)
    kq, wz = rng.uniform(1e-5, 1e-3) * rng.choice([-1, 1]), rng.uniform(1e-6, 1e-4)
    p, alpha2, a1 = 1.0 + rng.uniform(-1e-4, 1e-4), rng.uniform(0, 1), rng.uniform(1e-3, 1e-2)
    g = p  # j4 = 0
    r = _steady_ratio(sigma2, c2, kq, wz, p, g, alpha2, a1)
    a2, dpsi = abs(r) * a1, math.atan2(r.imag, r.real)  # R = (a2/a1) e^{i(Ψ1 − Ψ2)}
    psi2 = rng.uniform(-1, 1)
    quad, quad_std, std, bias = assumed_row(a1, psi2 + dpsi, a2, psi2, 0.0, sigma2, 1e-7, True,
                                            p, g, alpha2, c2, 1e-5, kq, 0.0, 0.0)
    assert quad == pytest.approx(kq / g, rel=1e-8)
    d = complex((1 + sigma2) ** 2 - 0.75 * alpha2 * a2**2 - p * p, c2 * p)
    assert bias == pytest.approx(2 * (1 + sigma2) * abs((abs(kq) / d).imag / g) * 1e-5,
                                 rel=1e-9)
    assert quad_std == pytest.approx(abs(2 * (1 + sigma2) * r.real) * 1e-5 / abs(g), rel=1e-9)
    assert std == 1e-7  # c2 and kq held exact: nothing added


def test_warning_bits_follow_their_thresholds() -> None:
    args = dict(min_a1=1e-7, saturation=0.5, sigma2_tol=1e-4, bias_tol=0.01)

    def bits(a1: float, s2: float, wz: float, w88: float, peak: float, multi: bool) -> set[str]:
        mask, _ = base_mask(a1, s2, wz, w88, peak, multi, *args.values())
        return {c for c, b in BIT.items() if mask & b}

    assert bits(1e-3, 0.0, 1e-5, 1e-5, 0.1, False) == set()
    assert bits(1e-8, 1.0, 1e-5, 2e-5, 0.9, True) == {"drive_collapsed"}
    assert bits(1e-3, 0.0, 1e-5, 1e-5, 0.5, False) == {"saturated"}
    assert bits(1e-3, -2e-4, 1e-5, 1e-5, 0.1, False) == {"sigma2_large"}
    assert bits(1e-3, 0.0, 1e-5, 1.02e-5, 0.1, False) == {"sigma2_bias"}
    assert bits(1e-3, 0.0, 0.0, 1e-5, 0.1, True) == {"sigma2_bias", "multivalued"}
    assert base_mask(1e-3, 0.0, -2e-5, -1e-5, 0.0, False, *args.values())[1] == 0.5


def test_the_jump_risk_verdict_is_the_fold_index_at_the_estimate() -> None:
    """With the index test at a tolerance every device exceeds, the first judged estimate
    carries the fold index of its own (ωz, σ2), computed independently; later ones the
    cached verdict (recomputed only when the operating point moves)."""
    prm = preset("SET5")
    cfg = EstimatorConfig.model_validate({"params": prm, "output_decimation": 1, "warnings": {
        "fold_check": "index", "fold_index_tol": 1e-300}})
    ests = [e for b in _batches(prm, cfg, 20) for e in b]
    judged = [e for e in ests if math.isfinite(e.omega_z) and e.omega_z != 0.0]
    first = judged[0]
    value = next(w.value for w in first.warnings if w.code == "multivalued")
    assert value == pytest.approx(fold_index(prm, first.omega_z, first.sigma2_est), rel=1e-12)
    assert all(any(w.code == "multivalued" for w in e.warnings) for e in judged)
