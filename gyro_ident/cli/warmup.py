"""``gyro-ident warmup``: compile the nodes' numerical kernels into numba's cache.

``gyro-estimator`` and ``gyro-sim`` compile their kernels on their first run on a machine
(about half a minute on two cores, numba's on-disk cache afterwards). This command does
that work once, ahead of time: run it after installing, in an image build, or before
starting several nodes at once on a fresh machine (each would otherwise compile the same
kernels side by side). It steps the warm-ups the nodes themselves run for the demo's
devices: :func:`gyro_ident.estimator.warmup.warm_up` of SET5 with the default readout,
in this process, and ``gyro-sim --warm-up`` of the demo's scenario and its two
device-error gyros (quadrature, pilot tone, PLL/AGC drive, Brownian θ1), in one child
process (:mod:`sim_node.warmup`: gyro_ident does not import the simulator node). It
prints one line saying whether anything compiled, how long it took and where the
kernels are cached (:mod:`gyro_ident.kernel_cache`), and removes the kernel caches that
earlier versions of the numerical core's sources left beside it (all but the two most
recent: :func:`gyro_ident.kernel_cache.remove_stale_kernel_dirs`).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

__all__ = ["add_parser", "run"]


def add_parser(subparsers: Any) -> None:
    """Register the ``warmup`` command."""
    p = subparsers.add_parser(
        "warmup", help="compile the nodes' numerical kernels into numba's cache",
        description=__doc__,
    )
    p.set_defaults(func=run)


def _sim_argvs(tmp: Path) -> list[list[str]]:
    """``gyro-sim`` options of the demo's simulators (scenario and device-error gyros)."""
    from gyro_ident.offline.device_demo import DeviceErrorDemo
    from gyro_ident.offline.scenario import DemoScenario

    sc = DemoScenario.model_validate({})
    dev = DeviceErrorDemo.model_validate({})
    prm_file = dev.write_params(sc, tmp / "device-errors-params.json")
    return [sc.sim_args(), dev.sim_args(sc, "g2", prm_file, True, 2),
            dev.sim_args(sc, "g3", prm_file, False, 3)]


def _sim_warm_up(argvs: list[list[str]]) -> int:
    """``gyro-sim --warm-up`` of every argument list, in one child process
    (``python -m sim_node.warmup``); the number of kernels it compiled.

    Raises
    ------
    GyroIdentError
        If the child fails.
    """
    import json
    import subprocess

    from gyro_ident.errors import GyroIdentError

    res = subprocess.run([sys.executable, "-m", "sim_node.warmup"], input=json.dumps(argvs),
                         stdout=subprocess.PIPE, text=True, timeout=1800)
    lines = res.stdout.strip().splitlines()
    if res.returncode != 0 or not lines:
        raise GyroIdentError(f"gyro-sim warm-up failed (exit {res.returncode})")
    return int(json.loads(lines[-1])["compiled"])


def run(args: argparse.Namespace) -> int:
    """Warm the estimator's and the simulator's kernels; one line on stderr."""
    from gyro_ident.estimator.pipeline import EstimatorConfig
    from gyro_ident.estimator.warmup import warm_up, warm_up_kernels
    from gyro_ident.kernel_cache import remove_stale_kernel_dirs, uncached_kernels
    from gyro_ident.nodes.runtime import announce_compiling
    from gyro_ident.params import preset

    t0 = time.perf_counter()
    kernels = warm_up_kernels()
    missing = len(uncached_kernels(kernels))
    announce_compiling("gyro-ident warmup", kernels)
    warm_up(EstimatorConfig.model_validate({"params": preset("SET5")}))
    with tempfile.TemporaryDirectory(prefix="gyro-warm-up-") as tmp:
        missing += _sim_warm_up(_sim_argvs(Path(tmp)))
    took = time.perf_counter() - t0
    what = f"compiled {missing} kernels" if missing else "every kernel was cached"
    cache = os.environ.get("NUMBA_CACHE_DIR")
    where = cache or "numba's default"
    stale = ""
    if cache:
        n_dirs, n_bytes = remove_stale_kernel_dirs(cache)
        if n_dirs:
            stale = (f"; removed {n_dirs} kernel cache(s) of earlier sources, "
                     f"{n_bytes / 1e6:.0f} MB")
    print(f"gyro-ident warmup: {what}; ready in {took:.1f} s (cache: {where}){stale}",
          file=sys.stderr, flush=True)
    return 0
