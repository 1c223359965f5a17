#!/usr/bin/env python3
"""Set up and run gyro-ident from a fresh clone with nothing but Python installed.

    python3 dev.py demo     # create/refresh .venv from the lock, run the main job
    python3 dev.py test     # create/refresh .venv from the lock, then
                            # ruff check ., mypy, pytest (each must pass before the next)
    python3 dev.py lock     # re-resolve requirements.lock (kept pins where they still fit;
                            # ``--upgrade`` takes the newest releases pyproject allows)

Any further arguments are passed on (to ``gyro-ident demo`` or to ``pytest``).

The environment is installed from ``requirements.lock`` only: every package, runtime and
dev tools and the build back-end, at its exact version with its hashes, so a fresh machine
gets what CI tested. ``pyproject.toml`` keeps the compatible ranges for people who install
gyro-ident as a library; the lock is resolved from them.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import tempfile
import tomllib
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
BIN = VENV / ("Scripts" if os.name == "nt" else "bin")
PY = BIN / ("python.exe" if os.name == "nt" else "python")
LOCK = ROOT / "requirements.lock"
#: The resolver used by ``dev.py lock``, in a virtual environment of its own.
UV = "uv==0.13.15"
LOCK_VENV = ROOT / ".venv-lock"
#: The lowest Python the lock is resolved for (pyproject's requires-python).
LOCK_PYTHON = "3.11"


def _stamp() -> str:
    digest = hashlib.sha256()
    for name in ("pyproject.toml", "requirements.lock"):
        digest.update((ROOT / name).read_bytes())
    return digest.hexdigest()[:16]


def _pip(*args: str) -> None:
    subprocess.run([str(PY), "-m", "pip", *args], check=True, cwd=ROOT)


def ensure_env() -> None:
    """Create ``.venv`` and install the lock, then the project, when either file changes.

    ``--require-hashes`` makes pip refuse anything not pinned with a matching hash in the
    lock, dependencies of dependencies included; the project itself is installed editable
    without build isolation, from the locked setuptools.
    """
    if not PY.exists():
        print(f"dev.py: creating virtual environment in {VENV}", flush=True)
        venv.EnvBuilder(with_pip=True).create(VENV)
    marker = VENV / ".gyro-ident-installed"
    want = _stamp()
    if marker.exists() and marker.read_text().strip() == want:
        return
    print(f"dev.py: installing the locked dependencies ({LOCK.name}) and gyro-ident",
          flush=True)
    _pip("install", "--quiet", "--require-hashes", "-r", str(LOCK))
    _pip("install", "--quiet", "--no-deps", "--no-build-isolation", "-e", ".")
    marker.write_text(want)


def lock(upgrade: bool) -> int:
    """Resolve ``requirements.lock`` from pyproject (the dev extra and the build back-end).

    The lock is universal (markers for other platforms and Pythons) and carries every
    distribution's hash. Without ``upgrade`` the pins already in the lock are kept where
    pyproject still allows them.
    """
    uv = LOCK_VENV / ("Scripts" if os.name == "nt" else "bin") / "uv"
    if not uv.exists():
        print(f"dev.py: installing {UV} in {LOCK_VENV}", flush=True)
        venv.EnvBuilder(with_pip=True).create(LOCK_VENV)
        subprocess.run([str(uv.parent / "python"), "-m", "pip", "install", "--quiet", UV],
                       check=True)
    build = tomllib.loads((ROOT / "pyproject.toml").read_text())["build-system"]["requires"]
    with tempfile.TemporaryDirectory() as tmp:
        build_in = Path(tmp) / "build-system.in"
        build_in.write_text("\n".join(build) + "\n")
        cmd = [str(uv), "pip", "compile", "pyproject.toml", str(build_in), "--extra", "dev",
               "--generate-hashes", "--universal", "--python-version", LOCK_PYTHON,
               "--no-header", "--quiet", "-o", str(LOCK)]
        if upgrade:
            cmd.append("--upgrade")
        code = subprocess.run(cmd, cwd=ROOT).returncode
    if code == 0:
        text = LOCK.read_text().replace(str(build_in), "pyproject.toml (build-system)")
        header = ("# Resolved by `python3 dev.py lock` from pyproject.toml (the dev extra and\n"
                  "# [build-system].requires); installed by `python3 dev.py demo|test`.\n")
        LOCK.write_text(header + text)
        print(f"dev.py: wrote {LOCK.name}", flush=True)
    return code


def run_checks(env: dict[str, str], pytest_args: list[str]) -> int:
    """``ruff check .``, ``mypy`` (files and strictness from pyproject.toml), then pytest.

    Stops at the first failing step with a one-line message naming it; its exit code.
    """
    steps = [
        ("ruff check .", [str(PY), "-m", "ruff", "check", "."]),
        ("mypy", [str(PY), "-m", "mypy"]),
        ("pytest", [str(PY), "-m", "pytest", *pytest_args]),
    ]
    for i, (name, cmd) in enumerate(steps):
        print(f"dev.py: {name}", flush=True)
        code = subprocess.run(cmd, cwd=ROOT, env=env).returncode
        if code != 0:
            skipped = ", ".join(n for n, _ in steps[i + 1:]) or "nothing"
            print(f"dev.py: {name} failed (exit {code}); not run: {skipped}",
                  file=sys.stderr, flush=True)
            return code
    return 0


def main(argv: list[str]) -> int:
    if not argv or argv[0] not in {"demo", "test", "lock"}:
        print(__doc__)
        return 2
    cmd, rest = argv[0], argv[1:]
    if cmd == "lock":
        if rest not in ([], ["--upgrade"]):
            print(f"dev.py lock: unknown arguments {' '.join(rest)} (only --upgrade)",
                  file=sys.stderr)
            return 2
        return lock(upgrade=bool(rest))
    env = dict(os.environ, PATH=f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}")
    env.setdefault("MPLBACKEND", "Agg")
    ensure_env()
    if cmd == "test":
        return run_checks(env, rest)
    exe = BIN / "gyro-ident"
    return subprocess.run([str(exe), "demo", *rest], cwd=ROOT, env=env).returncode


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
