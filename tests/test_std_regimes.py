"""The published ωz std in regimes where the dynamic filter's own variance missed the
error (found by a sweep over devices; bench/honesty.py), the estimator told the exact
device, no pilot. Truth: the simulator's constant rate (the engine is checked against
solve_ivp in tests/test_simulation.py).

* Far from mode matching the envelope fixes ωz/σ2 only: SET4 (σ2 = −0.0394, some 350
  sense bandwidths from the drive). The filter's σ2 leaves its prior during the
  start-up and takes ωz along (to half the truth); the std holds that displacement
  (E19).
* A quadrature 10× the rate (SET5, kq = 0.008): the rate error is the filter's σ2 error
  through the quadrature, 2 ωq δσ2/c2; its σ2 std is right, its ωz std held a third of
  the error; the std adds the σ2 std through the quadrature (E20).
* A cold start (SET6 from rest): the first block's sense is still at rest and reads a
  fraction of the rate; a prior std of 100 % of that held the filter there, 13–81 std
  from the truth. The prior is at least ``omega_std0``.
* SET4 with pick-off noise 1e-5: the filter's σ2 stays within its prior but 30 of its
  own std off (−0.0381), its ωz 3.3 % off at a 0.33 % std. No steady-state block can
  pin σ2 there; the std is at least the steady state's Cramér–Rao bound with the σ2
  prior (E21), which is checked against numpy's least-squares information of the
  closed form (E12).
* A rate moving at 0.1 of the sense bandwidth (SET5, a sine of half the rate): at the
  sine's peaks the quiet model regains its probability and the models' spread, which
  held its error, collapses; the std keeps the spread's running mean (D15).
* Rates 130–160 sense bandwidths large (SET6 at 10 W, SET5 at 100 W): the start-up
  beats in the two coupled modes, turning the drive envelope between two blocks (D18);
  at 100 W the Coriolis back-action then holds the drive near the noise, and a rate
  fitted to a noisy drive is attenuated (D16).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np
import pytest

from gyro_ident.estimator.device.assumed import steady_rate_floor
from gyro_ident.estimator.pipeline import Chunk, Estimate, EstimatorConfig, initial_state, step
from gyro_ident.params import GyroParams, preset
from gyro_ident.sim.simulation import Chunk as SimChunk
from gyro_ident.sim.simulation import GyroSimulation, make_config


def _estimate_chunks(prm: GyroParams, omega_z: str, noise: float,
                     dynamic: dict[str, Any] | None = None, seed: int = 0,
                     ) -> Iterator[tuple[SimChunk, Sequence[Estimate]]]:
    """Each 1000-sample chunk of the device at the rate profile ``omega_z`` with pick-off
    noise ``noise`` (seed ``seed``), and the estimates it completed, the estimator told
    the device; ``dynamic``: its dynamic filter's settings that differ from the
    defaults."""
    sim = GyroSimulation(make_config(params=prm, engine="full", dtype="float64",
                                     samples_per_period=20, seed=seed, omega_z=omega_z,
                                     noise=dict(drive_noise_density=noise,
                                                sense_noise_density=noise)), "g")
    cfg = EstimatorConfig(params=prm)
    if dynamic:
        cfg = cfg.model_copy(update={"dynamic": cfg.dynamic.model_copy(update=dynamic)})
    st = initial_state("g")
    while True:
        c = sim.next_chunk(1000)
        st, ests = step(st, Chunk(gyro_id="g", seq=c.seq, t0=c.t0, dt=c.dt,
                                  time_unit=c.time_unit, drive=c.drive, sense=c.sense), cfg)
        yield c, ests


def _prior_floor(omega_std0: float | None) -> dict[str, Any] | None:
    """The dynamic settings of a ωz prior floor ``omega_std0`` (None: the default)."""
    return None if omega_std0 is None else {"omega_std0": omega_std0}


def _run(prm: GyroParams, wz: float, noise: float, after_tau: float,
         omega_std0: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """|error|/std and |σ2 − told| of the estimates after ``after_tau`` (400 chunks);
    ``omega_std0``: the filter's ωz prior floor (None: the default)."""
    z, moved = [], []
    for _, ests in itertools.islice(_estimate_chunks(prm, f"const:{wz}", noise,
                                                     _prior_floor(omega_std0)), 400):
        for e in ests:
            if e.tau > after_tau:
                z.append(abs(e.omega_z - wz) / e.omega_z_std)
                moved.append(abs(e.sigma2_est - prm.sigma2))
    return np.asarray(z), np.asarray(moved)


def test_a_detuned_sense_mode_is_published_inside_its_std() -> None:
    # the ωz prior of a first block (100 % of a cold start's nearly zero reading) lets
    # the filter's σ2 wander along the ridge: (E19) holds it
    z, moved = _run(preset("SET4"), 2e-4, 1e-7, 20_000.0, omega_std0=0.0)  # past one 2/c1
    assert z.size > 1000
    assert float(np.median(moved)) > 0.01  # the filter's σ2 has left its prior (std 1e-3)
    assert float(np.mean(z > 3.0)) <= 0.03


def test_a_quadrature_ten_times_the_rate_is_published_inside_its_std() -> None:
    prm = preset("SET5").replace(kq=0.008)
    z, _ = _run(prm, prm.omega_z, 1e-6, 8_000.0)
    assert z.size > 1000
    assert float(np.mean(z > 3.0)) <= 0.03
    assert float(np.median(z)) > 0.2  # and not blown up out of use


def test_a_detuned_sense_mode_under_noise_is_published_inside_its_std() -> None:
    z, _ = _run(preset("SET4"), 2e-4, 1e-5, 20_000.0)
    assert z.size > 1000
    assert float(np.mean(z > 3.0)) <= 0.03


def _bound_by_numpy(a1: float, wz: float, kq: float, s2: float, c2: float, p: float,
                    var_theta: float, n: float, var_s2: float) -> float:
    """ωz's Cramér–Rao bound from the closed form Θ = −(kq + i p ωz) a1/D, D = (1 + σ2)²
    − p² + i c2 p (E12), by a central-difference Jacobian and numpy's inverse."""
    def theta(x: np.ndarray) -> np.ndarray:
        d = (1.0 + x[1]) ** 2 - p * p + 1j * c2 * p
        t = -(kq + 1j * p * x[0]) * a1 / d
        return np.array([t.real, t.imag])

    x0 = np.array([wz, s2])
    h = np.array([1e-6 * max(abs(wz), 1e-9), 1e-7])
    jac = np.column_stack([(theta(x0 + e) - theta(x0 - e)) / (2.0 * e.sum())
                           for e in np.diag(h)])
    info = n * jac.T @ jac / var_theta
    if var_s2 > 0.0:
        info[1, 1] += 1.0 / var_s2
        return math.sqrt(np.linalg.inv(info)[0, 0])
    return 1.0 / math.sqrt(info[0, 0])


@pytest.mark.parametrize(("wz", "kq", "s2", "c2", "var_s2"), [
    (2e-4, 0.0, -0.0394, 1.14e-4, 1e-6),  # SET4: the σ2 prior decides
    (8e-4, 0.0, 0.0, 5e-4, 1e-6),  # SET5: mode matched, the envelope decides
    (1e-5, 1e-4, 1e-4, 5e-4, 1e-6),  # quadrature 10× the rate
    (2e-4, 0.0, -0.0394, 1.14e-4, 0.0),  # σ2 exact
])
def test_the_steady_state_bound_is_the_closed_forms_information(
        wz: float, kq: float, s2: float, c2: float, var_s2: float) -> None:
    a1, p, var_theta, n = 8e-3, 1.0, 4e-12, 3000.0
    d = complex((1.0 + s2) ** 2 - p * p, c2 * p)
    got = steady_rate_floor(a1, wz, kq, d, p, s2, var_theta, n, var_s2)
    want = _bound_by_numpy(a1, wz, kq, s2, c2, p, var_theta, n, var_s2)
    assert got == pytest.approx(want, rel=1e-5)


def _first_estimates(prm: GyroParams, wz: float, n: int, omega_std0: float | None
                     ) -> np.ndarray:
    """|error|/std of the first ``n`` estimates from a cold start, noise 1e-6."""
    z: list[float] = []
    for _, ests in _estimate_chunks(prm, f"const:{wz}", 1e-6, _prior_floor(omega_std0)):
        z.extend(abs(e.omega_z - wz) / e.omega_z_std for e in ests)
        if len(z) >= n:
            return np.asarray(z[:n])
    raise AssertionError("the simulation ended")  # pragma: no cover - it never does


def test_a_cold_start_is_published_inside_its_std_from_the_first_estimate() -> None:
    prm = preset("SET6")
    assert prm.a10 == 0.0 and prm.a20 == 0.0  # from rest
    z = _first_estimates(prm, prm.omega_z, 60, None)
    assert float(np.max(z)) <= 3.0, z
    # a prior of 100 % of the first block's reading alone (omega_std0 = 0) is not
    z_anchored = _first_estimates(prm, prm.omega_z, 60, 0.0)
    assert float(np.max(z_anchored)) > 10.0


def _sine_beyond_3std(spread_memory: bool) -> float:
    """Fraction of the estimates beyond 3 std on SET5 with the rate W + W/2 sin(0.1 c2/2 τ)
    (pick-off noise 1e-6, told the device), the truth the simulator's rate averaged over
    each estimate's block."""
    prm = preset("SET5")
    w = prm.omega_z
    freq = 0.1 * (prm.c2 / 2.0) / (2.0 * math.pi)
    truth: list[np.ndarray] = []
    rows: list[tuple[float, float, float, int]] = []
    for c, ests in itertools.islice(_estimate_chunks(
            prm, f"sine:{w!r},{0.5 * w!r},{freq!r}", 1e-6,
            {"spread_memory": spread_memory}, seed=1), 600):
        assert c.time_unit == "tau"  # SET5 has no ω1: c.dt is the step in τ
        truth.append(np.asarray(c.omega_z_true, dtype=np.float64))
        rows += [(e.tau, e.omega_z, e.omega_z_std, e.n_samples) for e in ests]
    dtau = c.dt
    samples = np.concatenate(truth)
    cs = np.concatenate([[0.0], np.cumsum(samples)])
    z = []
    for tau, wz, std, n in rows:
        lo = round(tau / dtau - (n - 1) / 2.0)
        if 0 <= lo and lo + n <= samples.size:
            z.append(abs(wz - (cs[lo + n] - cs[lo]) / n) / std)
    return float(np.mean(np.asarray(z) > 3.0))


def test_a_slow_sine_is_published_inside_its_std() -> None:
    """A rate moving at 0.1 of the sense bandwidth: where the quiet model regains its
    probability (the sine's peaks) the models' spread collapses while the quiet model's
    error is still there; the spread's running mean (D15) keeps the std over it
    (7 % of the estimates beyond 3 std without it)."""
    assert _sine_beyond_3std(True) <= 0.03
    assert _sine_beyond_3std(False) > 0.05


def _constant_rate_z(prm: GyroParams, wz: float, noise: float,
                     dynamic: dict[str, Any] | None, chunks: int
                     ) -> tuple[np.ndarray, np.ndarray]:
    """(τ, |error|/std) of every estimate over the first ``chunks`` chunks of the device at
    the constant rate ``wz`` (the truth), pick-off noise ``noise``, told the device."""
    rows = [(e.tau, abs(e.omega_z - wz) / e.omega_z_std)
            for _, ests in itertools.islice(
                _estimate_chunks(prm, f"const:{wz!r}", noise, dynamic), chunks)
            for e in ests]
    out = np.asarray(rows)
    return out[:, 0], out[:, 1]


def _large_rate_z(dynamic: dict[str, Any] | None) -> tuple[np.ndarray, np.ndarray]:
    """(τ, |error|/std) of SET5 at 100 × its rate (pick-off noise 1e-6): the run starts
    from a free oscillation that beats in the two modes the rate couples (to τ ≈ 35,000),
    after which the Coriolis back-action holds the drive at a1 ≈ 3.5e-7, a block SNR of
    about 5."""
    prm = preset("SET5")
    return _constant_rate_z(prm, 100.0 * prm.omega_z, 1e-6, dynamic, 250)


def test_a_large_rate_is_published_inside_its_std() -> None:
    """Two regimes of one run, each with its own term of the published variance. In the
    beating start-up the drive envelope turns by ~1.3 rad per block spacing, off the
    line (D5) draws between two blocks: the rate reads 15 % high, held by the
    interpolation error (D18). Once the drive sits at a block SNR of ~5, the rate fitted
    to it reads ~12 % low (errors in variables), held by the attenuation term (D16)."""
    tau, z = _large_rate_z(None)
    beat, held = tau < 30_000.0, tau > 45_000.0
    assert float(np.mean(z[beat] > 3.0)) <= 0.01  # measured 0.2 %
    assert float(np.mean(z[held] > 3.0)) <= 0.01  # measured 0
    tau, z = _large_rate_z({"interpolation_error": False})
    assert float(np.mean(z[tau < 30_000.0] > 3.0)) > 0.5  # measured 98 %
    tau, z = _large_rate_z({"drive_noise_bias": False})
    assert float(np.mean(z[tau > 45_000.0] > 3.0)) > 0.1  # measured 38 %


def test_a_slow_beat_is_published_inside_its_std() -> None:
    """SET6 at 10 × its rate, noise-free, from its free start: the two coupled modes beat
    slowly (the drive envelope turns ~0.13 rad per block spacing) and the rate reads
    0.12 % high at a 0.03 % std until the beat rings down. The block's residual variance
    holds the envelope's in-block variation, larger than |Δ²Φ|² itself, so only the
    coherent product of second differences three steps apart lets (D18) hold it."""
    prm = preset("SET6")

    def beyond(dynamic: dict[str, Any] | None) -> float:
        _, z = _constant_rate_z(prm, 10.0 * prm.omega_z, 0.0, dynamic, 130)
        return float(np.mean(z > 3.0))

    assert beyond(None) <= 0.01  # measured 0
    assert beyond({"interpolation_error": False}) > 0.3  # measured 85 %
