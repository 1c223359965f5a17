"""A first run says it compiles, and the warm-ups fill numba's cache.

Each check runs in a fresh interpreter. With an empty ``NUMBA_CACHE_DIR`` every kernel
the estimator's and the simulator's warm-ups list is reported uncached (the one line a
command prints before it compiles). In the suite's own cache, after both warm-ups, none
is missing (a warm-up that stopped building a listed kernel, or a list naming one it does
not build, fails). The index files are found by numba's own cache locator.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

_SCRIPT = textwrap.dedent('''
    import json, sys
    from gyro_ident.estimator.pipeline import EstimatorConfig
    from gyro_ident.estimator.warmup import warm_up, warm_up_kernels
    from gyro_ident.kernel_cache import compile_notice, uncached_kernels
    from gyro_ident.params import preset
    from gyro_ident.sim.simulation import make_config, warm_up as sim_warm_up
    from gyro_ident.sim.simulation import warm_up_kernels as sim_kernels

    out = {"est_before": uncached_kernels(warm_up_kernels()),
           "est_notice": compile_notice(warm_up_kernels()),
           "sim_before": uncached_kernels(sim_kernels(["full", "msm"]))}
    if sys.argv[1] == "warm":
        warm_up(EstimatorConfig(params=preset("SET5")))
        sim_warm_up([make_config(params=preset("SET5")),
                     make_config(params=preset("SET5"), engine="msm")])
    out["est_after"] = uncached_kernels(warm_up_kernels())
    out["sim_after"] = uncached_kernels(sim_kernels(["full", "msm"]))
    out["notice_after"] = compile_notice([*warm_up_kernels(), *sim_kernels(["full", "msm"])])
    print(json.dumps(out))
''')


def _run(mode: str, env: dict[str, str]) -> dict[str, object]:
    done = subprocess.run([sys.executable, "-c", _SCRIPT, mode], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    out: dict[str, object] = json.loads(done.stdout.strip().splitlines()[-1])
    return out


def test_an_empty_numba_cache_is_reported(tmp_path: Path) -> None:
    """Nothing compiled under an empty NUMBA_CACHE_DIR: every warm-up kernel is missing
    and the notice names their count."""
    out = _run("check", dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba")))
    assert len(out["est_before"]) == 5 and len(out["sim_before"]) == 2, out  # type: ignore
    notice = out["est_notice"]
    assert isinstance(notice, str) and "compiling numerical kernels (5 not in" in notice
    assert out["notice_after"] is not None


def test_the_warm_ups_cache_every_kernel_they_list() -> None:
    """In the suite's own cache (compiled by earlier runs or now): after both warm-ups in a
    fresh interpreter no listed kernel lacks its cache index, and no notice is printed."""
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    out = _run("warm", env)
    assert out["est_after"] == [] and out["sim_after"] == [], out
    assert out["notice_after"] is None


def test_warm_up_command_leaves_nothing_to_compile() -> None:
    """``gyro-ident warmup`` ran before the first test (conftest): run again in the
    suite's cache, it finds every kernel it lists cached and says so in one line."""
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    done = subprocess.run([sys.executable, "-m", "gyro_ident.cli.main", "warmup"], cwd=ROOT,
                          env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "every kernel was cached; ready in" in lines[0], done.stderr
