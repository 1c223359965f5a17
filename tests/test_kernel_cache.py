"""A first run says it compiles, and the warm-ups fill numba's cache.

In a fresh interpreter with an empty ``NUMBA_CACHE_DIR``: the estimator's and the
simulator's warm-up kernels are reported uncached (the one line a command prints before it
compiles), each warm-up then compiles and caches every one of them (no notice afterwards).
The cache index files are read by numba's own locator, so the test fails when the listed
kernels are not the ones the warm-ups build, or when a warm-up stops caching them.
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
    import json
    from gyro_ident.estimator.pipeline import EstimatorConfig
    from gyro_ident.estimator.warmup import warm_up, warm_up_kernels
    from gyro_ident.kernel_cache import compile_notice, uncached_kernels
    from gyro_ident.params import preset
    from sim_node.simulation import make_config, warm_up as sim_warm_up
    from sim_node.simulation import warm_up_kernels as sim_kernels

    out = {}
    cfg = EstimatorConfig(params=preset("SET5"))
    out["est_before"] = uncached_kernels(warm_up_kernels())
    out["est_notice"] = compile_notice(warm_up_kernels())
    warm_up(cfg)
    out["est_after"] = uncached_kernels(warm_up_kernels())
    sims = [make_config(params=preset("SET5"))]
    out["sim_before"] = uncached_kernels(sim_kernels(["full"]))
    sim_warm_up(sims)
    out["sim_after"] = uncached_kernels(sim_kernels(["full"]))
    out["sim_notice_after"] = compile_notice(sim_kernels(["full"]))
    print(json.dumps(out))
''')


def test_warm_ups_fill_an_empty_numba_cache(tmp_path: Path) -> None:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"))
    done = subprocess.run([sys.executable, "-c", _SCRIPT], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert len(out["est_before"]) >= 5, out
    assert out["est_notice"] and "compiling numerical kernels" in out["est_notice"]
    assert out["est_after"] == [], out
    assert len(out["sim_before"]) >= 1, out
    assert out["sim_after"] == [] and out["sim_notice_after"] is None, out
    assert any((tmp_path / "numba").rglob("*.nbi"))
