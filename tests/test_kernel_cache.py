"""A first run says it compiles, and the warm-ups fill numba's cache.

Each check runs in a fresh interpreter. With an empty ``NUMBA_CACHE_DIR`` every kernel
the estimator's and the simulator's warm-ups list is reported uncached (the one line a
command prints before it compiles). In the suite's own cache, after both warm-ups, none
is missing (a warm-up that stopped building a listed kernel, or a list naming one it does
not build, fails). The index files are found by numba's own cache locator. The cache
directory is keyed by the numerical core's sources: an edit of a callee's module alone
recompiles its caller.
"""

from __future__ import annotations

import json
import os
import shutil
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


_CALLEE = "import numba\n\n\n@numba.njit(cache=True)\ndef f():\n    return {}\n"
_CALLER = ("import numba\n\nfrom gyro_ident._probe_callee import f\n\n\n"
           "@numba.njit(cache=True)\ndef g():\n    return f() + 1.0\n")


def _copy_package(dest: Path) -> Path:
    """The gyro_ident package's sources (no caches) under ``dest``; its directory."""
    pkg = dest / "gyro_ident"
    shutil.copytree(ROOT / "gyro_ident", pkg,
                    ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    return pkg


def test_an_edit_of_a_callee_alone_recompiles_its_caller(tmp_path: Path) -> None:
    """A cached kernel calling an njit function of another module: after an edit of that
    module only, the caller runs the new code (numba alone, which checks the caller's own
    file, would load the stale caller: 2.0 again), from a second cache directory."""
    pkg = _copy_package(tmp_path / "src")
    (pkg / "_probe_caller.py").write_text(_CALLER, encoding="utf-8")
    env = dict(os.environ, PYTHONPATH=str(tmp_path / "src"),
               NUMBA_CACHE_DIR=str(tmp_path / "numba"))
    script = "from gyro_ident._probe_caller import g; print(g())"
    values = []
    for ret in ("1.0", "5.0"):
        (pkg / "_probe_callee.py").write_text(_CALLEE.format(ret), encoding="utf-8")
        done = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, env=env,
                              capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stderr[-3000:]
        values.append(float(done.stdout.strip().splitlines()[-1]))
    assert values == [2.0, 6.0]
    dirs = sorted(p.name for p in (tmp_path / "numba").iterdir())
    assert len(dirs) == 2 and all(d.startswith("gyro-ident-") for d in dirs), dirs


def test_the_cache_directory_follows_the_core_sources_only(tmp_path: Path) -> None:
    """The digest changes with a byte of a core module, not with a shell's; the directory
    lies in NUMBA_CACHE_DIR, replaces a source-keyed name given there (a child keeps its
    parent's), and defaults to the package's __pycache__."""
    from gyro_ident.kernel_cache import core_sources_digest, kernel_cache_dir

    pkg = _copy_package(tmp_path)
    before = core_sources_digest(pkg)
    (pkg / "cli" / "sub.py").write_text("# a shell edit\n", encoding="utf-8")
    assert core_sources_digest(pkg) == before
    envelope = pkg / "estimator" / "filtering" / "envelope.py"
    envelope.write_bytes(envelope.read_bytes() + b"\n")
    after = core_sources_digest(pkg)
    assert after != before and len(after) == 16

    tag = f"gyro-ident-{after}"
    base = tmp_path / "cache"
    assert kernel_cache_dir(pkg, {"NUMBA_CACHE_DIR": str(base)}) == str(base / tag)
    stale = base / f"gyro-ident-{before}"
    assert kernel_cache_dir(pkg, {"NUMBA_CACHE_DIR": str(stale)}) == str(base / tag)
    assert kernel_cache_dir(pkg, {}) == str(pkg / "__pycache__" / tag)


def test_importing_the_package_points_numba_at_the_keyed_directory(tmp_path: Path) -> None:
    """In a fresh interpreter: NUMBA_CACHE_DIR and numba's own setting name the keyed
    directory, and a kernel's cache index lies in it."""
    script = textwrap.dedent('''
        import json, os
        import numba
        import gyro_ident
        from gyro_ident.estimator.warmup import warm_up_kernels
        from gyro_ident.kernel_cache import _index_path, core_sources_digest
        print(json.dumps({"env": os.environ["NUMBA_CACHE_DIR"],
                          "numba": numba.config.CACHE_DIR,
                          "digest": core_sources_digest(os.path.dirname(gyro_ident.__file__)),
                          "index": _index_path(warm_up_kernels()[0])}))
    ''')
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"))
    done = subprocess.run([sys.executable, "-c", script], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    want = str(tmp_path / "numba" / f"gyro-ident-{out['digest']}")
    assert out["env"] == out["numba"] == want
    assert out["index"].startswith(want + os.sep)


def test_only_the_kernels_of_earlier_sources_are_removed(tmp_path: Path) -> None:
    """Beside the current directory: the two most recently modified source-keyed ones
    stay, older ones go with their files (sizes summed), and anything not named as a
    kernel directory is never touched (another name, a symlink, a file)."""
    from gyro_ident.kernel_cache import remove_stale_kernel_dirs, stale_kernel_dirs

    base = tmp_path / "cache"
    current = base / ("gyro-ident-" + "a" * 16)
    current.mkdir(parents=True)
    (current / "k.nbi").write_bytes(b"x" * 10)
    old = []
    for i in range(5):
        d = base / f"gyro-ident-{i:016x}"
        d.mkdir()
        (d / "sub").mkdir()
        (d / "sub" / "k.nbc").write_bytes(b"y" * 100)
        os.utime(d, (1_000_000 + i, 1_000_000 + i))  # 4 is the newest
        old.append(d)
    keep = [base / "gyro-ident-notakernel", base / "other", base / ("gyro-ident-" + "b" * 15)]
    for d in keep:
        d.mkdir()
    link = base / ("gyro-ident-" + "c" * 16)
    link.symlink_to(old[0], target_is_directory=True)
    a_file = base / ("gyro-ident-" + "e" * 16)
    a_file.write_bytes(b"z")
    (base / ("gyro-ident-" + "d" * 16)).mkdir()
    os.utime(base / ("gyro-ident-" + "d" * 16), (999_000, 999_000))  # the oldest
    assert sorted(stale_kernel_dirs(current)) == sorted(
        [old[0], old[1], old[2], base / ("gyro-ident-" + "d" * 16)])
    assert remove_stale_kernel_dirs(current) == (4, 300)
    assert current.exists() and old[3].exists() and old[4].exists()
    assert all(d.exists() for d in keep) and link.is_symlink() and a_file.is_file()
    assert not old[0].exists() and stale_kernel_dirs(current) == []


def test_a_run_without_a_pilot_is_not_told_of_the_lock_in() -> None:
    """``estimate`` without a pilot tone never compiles the pilot's lock-in, so its
    compile notice must not count it (it came back on every run)."""
    from gyro_ident.estimator.device import pilot
    from gyro_ident.estimator.warmup import warm_up_kernels

    assert pilot._accumulate in warm_up_kernels()
    without = warm_up_kernels(with_pilot=False)
    assert pilot._accumulate not in without and len(without) == len(warm_up_kernels()) - 1


def test_with_nowhere_writable_the_cache_is_a_private_temporary_one(tmp_path: Path) -> None:
    """A read-only install run without a home (numba refused every cached kernel: "no
    locator available"): the kernels go to $TMPDIR/gyro-ident-<uid>, this user's alone,
    mode 0700. (The suite runs as root, for whom os.access grants every existing
    directory: the package's __pycache__ and the home here are regular files.)"""
    import stat
    import tempfile

    from gyro_ident.kernel_cache import core_sources_digest, kernel_cache_dir

    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__pycache__").write_text("not a directory")
    home = tmp_path / "home"
    home.write_text("not a directory")
    got = Path(kernel_cache_dir(pkg, {"HOME": str(home)}))
    base = Path(tempfile.gettempdir()) / f"gyro-ident-{os.getuid()}"
    assert got == base / f"gyro-ident-{core_sources_digest(pkg)}"
    st = base.stat()
    assert st.st_uid == os.getuid() and stat.S_IMODE(st.st_mode) & 0o077 == 0
