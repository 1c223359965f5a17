"""Rate estimation during transients: the dynamic estimator against the quasi-static one.

    python bench/dynamics.py --quick      # < 60 s; last line: JSON

Signals are the full equations (10)-(11) from the simulator's compiled ``full`` engine
(gyro_ident/testing/full_signals.py): SET5 with inertia ratios outside Case 3 (j1 = 0.05, j2 = 0.1,
j3 = 0.9, j4 = 0.3), a sense detuning σ2 = 3e−4 that the estimator is not told (it is
given σ2 = 0), white pick-off noise 2e−5 per sample on φ and ϑ, 16 samples per drive
period. Both methods run the same pipeline defaults (5-period blocks, one estimate per
10 drive periods): ``dynamic`` (the default) and ``corrected`` (the quasi-static
(61)+(63) through the Kalman filter of kalman.py, today's published value).

Keys (times in units of the sense time constant 2/c2, frequencies of the mechanical
bandwidth c2/2, both in τ):

* ``bandwidth_3db_over_mech`` / ``..._quasistatic``: ωz = ω0 + A sin(Ωτ), A = ω0/4,
  Ω from 0.1 to 100 × c2/2; gain = fitted amplitude of the estimate at Ω over A (least
  squares on sin, cos, constant, after a settling time); the −3 dB point is where the gain
  first falls below 1/√2 (log interpolation). The Bode plot goes to ``--plot``.
* ``settle_1pct_over_sense_tc``: steps of ωz by ×1.5 and ×1/1.5 ("±50 %") after 3 (2/c2)
  at constant rate from the settled state; the time until the estimate stays within 1 %
  of the new rate, the WORST of the two steps (and seeds). ``..._by_step``: the same for
  every factor of ``STEPS`` (+50 %, −33 %, +100 %, −50 %, +10 %, −9 %);
  ``..._no_change_detector``: the ±50 % key with the change detector (D10) off
  (``change_mu`` = 0), in the same run.
* ``z3_frac``: mixed scenario (start-up, step, ramp, sine at 10 × c2/2, σ2 drifting by
  3e−4): the fraction of all estimates with |error| > 3 published std.
* ``noise_over_quasistatic``: std of the estimate over the constant segment 8-12 (2/c2)
  after the start-up, dynamic over quasi-static (same samples, same output rate).
* ``noise_over_crlb``: the same std over the Cramér–Rao bound of an estimate made from
  one output interval's samples alone (M samples, var ≥ ωz²(2σ²/M)(1/a1² + 1/a2²), as in
  bench/accuracy.py); the filter remembers more than one interval, so it may go below 1.
* ``z3_frac_by_noise``: ``z3`` of the mixed scenario at the pick-off noise and at 0.1 and
  0.01 of it (seed 7), over all estimates and in the sine segment (``z3_sine``), and the
  same without the adaptive q of (D7) and the tracking error of (D13) (``_plain``), same
  signals.
* ``z3_frac_by_segment``: the same fraction per segment of the mixed scenario (seed 7):
  start-up, constant, step, ramp, constant after the ramp, sine.
* ``gain_peak_db``: the largest gain of the frequency response, dB (the rate estimate of
  a third-order loop peaks: +1 dB at a quarter of a model's bandwidth).
* ``us_per_estimate``: process CPU time of ``pipeline.step`` per published estimate
  (dynamic, mixed scenario, 4000-sample chunks), everything included;
  ``..._no_change_detector``: the same run with (D10) off, side by side.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gyro_ident.estimator.pipeline import Chunk, EstimatorConfig, initial_state, step
from gyro_ident.testing.full_signals import Signals, device, full_signals

ROOT = Path(__file__).resolve().parents[1]

NOISE = 2e-5
SPP = 16
W0 = 8e-4
PRM = device(sigma2=3e-4)
TOLD = PRM.replace(sigma2=0.0)
MECH = 0.5 * PRM.c2  # rad per unit τ
TC = 2.0 / PRM.c2
#: DynamicConfig overrides (``--dynamic JSON``), e.g. for tuning studies.
DYNAMIC: dict[str, object] = {}


def run(sig: Signals, method: str, chunk: int = 4000, dynamic: dict[str, object] | None = None,
        ) -> tuple[np.ndarray, ...]:
    """(τ, ωz, std) of every estimate and the CPU seconds spent in ``step``; ``dynamic``
    overrides :data:`DYNAMIC`."""
    cfg = EstimatorConfig(params=TOLD, method=method,
                          dynamic=DYNAMIC if dynamic is None else {**DYNAMIC, **dynamic})
    st = initial_state("bench")
    tau, w, sd = [], [], []
    cpu = 0.0
    for seq, a in enumerate(range(0, sig.tau.size, chunk)):
        c = Chunk(gyro_id="bench", seq=seq, t0=float(sig.tau[a]), dt=sig.dtau,
                  time_unit="tau", drive=sig.phi[a:a + chunk], sense=sig.theta[a:a + chunk])
        t0 = time.process_time()
        st, ests = step(st, c, cfg)
        cpu += time.process_time() - t0
        for e in ests:
            tau.append(e.tau)
            w.append(e.omega_z)
            sd.append(e.omega_z_std)
    return np.array(tau), np.array(w), np.array(sd), np.array(cpu)


def frequency_response(ratios: list[float], seed: int) -> dict[str, list[float]]:
    """Gain and phase of estimate/truth for sinusoidal ωz at Ω = ratio · c2/2."""
    out: dict[str, list[float]] = {"ratio": [], "gain_dyn": [], "phase_dyn": [],
                                   "gain_qs": [], "phase_qs": []}
    amp = 0.25 * W0
    for k, ratio in enumerate(ratios):
        om = ratio * MECH
        settle = 3.0 * TC
        span = max(2.0 * 2 * math.pi / om, 2.0 * TC)
        sig = full_signals(PRM, settle + span, lambda t, om=om, s=settle: W0 + amp * np.sin(
            om * np.maximum(t - s, 0.0)), noise=NOISE, seed=seed + k, samples_per_period=SPP,
            settled=True)
        out["ratio"].append(ratio)
        for key, method in (("dyn", "dynamic"), ("qs", "corrected")):
            tau, w, _, _ = run(sig, method)
            m = tau > settle + min(0.5 * TC, 0.5 * span)
            x = om * (tau[m] - settle)
            a = np.column_stack([np.sin(x), np.cos(x), np.ones(x.size)])
            coef, *_ = np.linalg.lstsq(a, w[m], rcond=None)
            out[f"gain_{key}"].append(float(math.hypot(coef[0], coef[1]) / amp))
            out[f"phase_{key}"].append(float(math.degrees(math.atan2(coef[1], coef[0]))))
    return out


def bandwidth_3db(ratios: list[float], gains: list[float]) -> float:
    """First crossing of 1/√2, interpolated in log-log; the last ratio if never crossed."""
    lim = 1.0 / math.sqrt(2.0)
    for i in range(1, len(ratios)):
        if gains[i] < lim <= gains[i - 1]:
            lr = np.log([ratios[i - 1], ratios[i]])
            lg = np.log([gains[i - 1], gains[i]])
            return float(np.exp(lr[0] + (math.log(lim) - lg[0]) * (lr[1] - lr[0])
                                / (lg[1] - lg[0])))
    return float(ratios[-1]) if gains[-1] >= lim else float(ratios[0])


#: Step factors of the settling test: the first two are the ±50 % steps of the key.
STEPS = (1.5, 1.0 / 1.5, 2.0, 0.5, 1.1, 1.0 / 1.1)

#: The change detector (D10) switched off: the filter as it was without it.
NO_CHANGE_DETECTOR: dict[str, object] = {"change_mu": 0.0}

#: The adaptive q of (D7) and the tracking error of (D13) switched off.
PLAIN: dict[str, object] = {"adaptive_q": False, "tracking_error": False}


def settle_times(seeds: list[int], factors: tuple[float, ...],
                 dynamic: dict[str, object] | None = None) -> dict[float, float]:
    """Time (in 2/c2) after each step until the estimate stays within 1 %, worst of the
    seeds, per step factor."""
    t_step = 3.0 * TC
    out: dict[float, float] = {}
    for factor in factors:
        for seed in seeds:
            sig = full_signals(PRM, t_step + 2.5 * TC, lambda t, f=factor: np.where(
                t < t_step, W0, f * W0), noise=NOISE, seed=seed, samples_per_period=SPP,
                settled=True)
            tau, w, _, _ = run(sig, "dynamic", dynamic=dynamic)
            tr = sig.truth_at(tau)
            m = tau > t_step
            bad = np.abs(w[m] / tr[m] - 1.0) > 0.01
            last = tau[m][np.where(bad)[0][-1]] if bad.any() else t_step
            out[factor] = max(out.get(factor, 0.0), float((last - t_step) / TC))
    return out


def step_label(factor: float) -> str:
    """``+50%`` for 1.5, ``-33%`` for 1/1.5."""
    return f"{100 * (factor - 1):+.0f}%"


#: Segment boundaries of the mixed scenario, in 2/c2: start-up, constant, step, ramp,
#: constant, sine at 10 × c2/2 from the last on, end.
MIXED_TC = (12.0, 14.0, 16.0, 18.0, 21.0)


def mixed_signals(seed: int, noise: float = NOISE) -> Signals:
    """The mixed scenario (start-up, step, ramp, sine, σ2 drifting by 3e−4) at ``noise``."""
    t1, t2, t3, t4, end = (k * TC for k in MIXED_TC)
    om = 10.0 * MECH

    def wz(t: np.ndarray) -> np.ndarray:
        w = np.where(t < t1, W0, 1.5 * W0)
        w = np.where((t >= t2) & (t < t3), 1.5 * W0 - 0.5 * W0 * (t - t2) / (t3 - t2), w)
        w = np.where(t >= t3, W0, w)
        return np.where(t >= t4, W0 + 0.25 * W0 * np.sin(om * (t - t4)), w)

    return full_signals(PRM, end, wz, sigma2=lambda t: 3e-4 + 3e-4 * t / end, noise=noise,
                        seed=seed, samples_per_period=SPP)


def z3_segments(sig: Signals, dynamic: dict[str, object] | None = None) -> dict[str, float]:
    """Fraction of the estimates beyond 3 std in each segment of the mixed scenario."""
    tau, w, sd, _ = run(sig, "dynamic", dynamic=dynamic)
    beyond = np.abs(w - sig.truth_at(tau)) > 3.0 * sd
    edges = [0.0, 8.0, *MIXED_TC]  # start-up until 8 (2/c2), then the segments
    names = ("startup", "constant", "step", "ramp", "constant_after", "sine")
    out = {"all": float(np.mean(beyond))}
    for name, a, b in zip(names, edges[:-1], edges[1:], strict=True):
        m = (tau >= a * TC) & (tau < b * TC)
        out[name] = float(np.mean(beyond[m])) if m.any() else math.nan
    return out


def mixed(seed: int) -> tuple[float, float, float, float, float, float]:
    """z3 fraction on the mixed scenario; constant-segment noise of both methods, the CRLB
    and the CPU cost per estimate (dynamic, and without the change detector (D10))."""
    t1 = MIXED_TC[0] * TC
    sig = mixed_signals(seed)
    tau, w, sd, cpu = run(sig, "dynamic")
    cpu_before = float(run(sig, "dynamic", dynamic=NO_CHANGE_DETECTOR)[3])  # side by side
    tr = sig.truth_at(tau)
    z3 = float(np.mean(np.abs(w - tr) > 3.0 * sd))
    const = (tau > 8 * TC) & (tau < t1)  # the start-up (a10 = 0.005) has decayed
    noise_dyn = float(np.std(w[const]))
    tq, wq, _, _ = run(sig, "corrected")
    cq = (tq > 8 * TC) & (tq < t1)
    noise_qs = float(np.std(wq[cq]))
    # CRLB of one output interval (2 blocks of M samples) on the settled amplitudes
    from gyro_ident.estimator.demodulation.demod import block_length, demod_init, demod_step

    m_blk = block_length(PRM.p, sig.dtau, 5.0)
    sel = (sig.tau > 8 * TC) & (sig.tau < t1)
    _, b = demod_step(demod_init(PRM.p, sig.dtau, 0.0, 5.0), sig.phi[sel], sig.theta[sel])
    a1, a2 = float(np.mean(b.a1)), float(np.mean(b.a2))
    crlb = W0 * math.sqrt(2 * NOISE**2 / (2 * m_blk) * (1 / a1**2 + 1 / a2**2))
    return (z3, noise_dyn / noise_qs, noise_dyn / crlb, float(cpu) / tau.size * 1e6, crlb,
            cpu_before / tau.size * 1e6)


def bode_plot(fr: dict[str, list[float]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for key, label in (("dyn", "dynamic (default)"), ("qs", "quasi-static kalman(corrected)")):
        ax1.loglog(fr["ratio"], fr[f"gain_{key}"], "o-", label=label)
        ax2.semilogx(fr["ratio"], fr[f"phase_{key}"], "o-", label=label)
    ax1.axhline(1 / math.sqrt(2), color="grey", ls=":", lw=1)
    ax1.set_ylabel("gain |estimate/truth|")
    ax1.legend()
    ax2.set_ylabel("phase [deg]")
    ax2.set_xlabel("rate frequency / mechanical bandwidth c2/2")
    fig.suptitle("Rate frequency response on (10)-(11), SET5 non-Case-3, noise 2e-5, 16 S/period",
                 fontsize=9)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer frequencies and seeds (< 60 s)")
    ap.add_argument("--plot", type=Path, default=ROOT / "docs" / "img" / "dynamics_bode.png")
    ap.add_argument("--dynamic", type=json.loads, default={},
                    help="DynamicConfig overrides as JSON (default: none)")
    args = ap.parse_args(argv)
    DYNAMIC.update(args.dynamic)
    t_start = time.time()
    ratios = ([0.1, 1.0, 3.0, 10.0, 20.0, 40.0, 100.0] if args.quick
              else [0.1, 0.3, 1.0, 2.0, 5.0, 10.0, 20.0, 30.0, 50.0, 70.0, 100.0])
    fr = frequency_response(ratios, seed=100)
    for i, r in enumerate(fr["ratio"]):
        print(f"Ω = {r:6.1f} c2/2: gain dyn {fr['gain_dyn'][i]:.3f} ({fr['phase_dyn'][i]:6.1f}°)"
              f"  quasi-static {fr['gain_qs'][i]:.3f} ({fr['phase_qs'][i]:6.1f}°)")
    bode_plot(fr, args.plot)
    seeds = [1] if args.quick else [1, 2, 3]
    settles = settle_times(seeds, STEPS)
    before = settle_times(seeds, STEPS[:2], NO_CHANGE_DETECTOR)
    for f, v in settles.items():
        was = f" (without the change detector (D10): {before[f]:.3f})" if f in before else ""
        print(f"settle to 1 % after a {step_label(f)} step [2/c2]: {v:.3f}{was}")
    z3s, nq, nc, us, us0 = [], [], [], [], []
    for seed in ([7] if args.quick else [7, 8, 9]):
        z3, a, b, c, crlb, c0 = mixed(seed)
        us0.append(c0)
        z3s.append(z3)
        nq.append(a)
        nc.append(b)
        us.append(c)
        print(f"mixed seed {seed}: z3 {z3:.4f}, noise/quasi-static {a:.3f}, noise/CRLB {b:.3f}"
              f" (CRLB {crlb:.3g}), {c:.1f} µs/estimate ({c0:.1f} without (D10))")
    result = {
        "bandwidth_3db_over_mech": bandwidth_3db(fr["ratio"], fr["gain_dyn"]),
        "bandwidth_3db_over_mech_quasistatic": bandwidth_3db(fr["ratio"], fr["gain_qs"]),
        "settle_1pct_over_sense_tc": max(settles[f] for f in STEPS[:2]),
        "settle_1pct_over_sense_tc_by_step": {step_label(f): v for f, v in settles.items()},
        "settle_1pct_over_sense_tc_no_change_detector": max(before.values()),
        "z3_frac": max(z3s),
        "noise_over_quasistatic": max(nq),
        "noise_over_crlb": max(nc),
        "us_per_estimate": float(np.median(us)),
        "us_per_estimate_no_change_detector": float(np.median(us0)),
        "gain_peak_db": float(20.0 * np.log10(max(fr["gain_dyn"]))),
    }
    # consistency at lower pick-off noise, and without (D7)'s adaptive q and (D13), same signals
    by_noise: dict[str, dict[str, float]] = {}
    for scale in (1.0, 0.1, 0.01):
        sig = mixed_signals(7, NOISE * scale)
        row = {}
        for tag, over in (("", None), ("_plain", PLAIN)):
            segments = z3_segments(sig, over)
            row[f"z3{tag}"], row[f"z3_sine{tag}"] = segments["all"], segments["sine"]
            if scale == 1.0 and not tag:  # seed 7 at the bench's noise, the default filter
                result["z3_frac_by_segment"] = segments
        by_noise[f"{NOISE * scale:g}"] = row
        print(f"mixed at noise {NOISE * scale:g}: z3 {row['z3']:.4f} (sine {row['z3_sine']:.3f});"
              f" plain {row['z3_plain']:.4f} (sine {row['z3_sine_plain']:.3f})")
    result["z3_frac_by_noise"] = by_noise
    print(f"wall {time.time() - t_start:.1f} s; Bode plot: {args.plot}")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
