#!/usr/bin/env python3
"""Set up and run gyro-ident from a fresh clone with nothing but Python installed.

    python3 dev.py demo     # create/refresh .venv, install, run the main job
    python3 dev.py test     # create/refresh .venv, install with dev extras, then
                            # ruff check ., mypy, pytest (each must pass before the next)

Any further arguments are passed on (to ``gyro-ident demo`` or to ``pytest``).
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
BIN = VENV / ("Scripts" if os.name == "nt" else "bin")
PY = BIN / ("python.exe" if os.name == "nt" else "python")


def _stamp(extras: str) -> str:
    digest = hashlib.sha256((ROOT / "pyproject.toml").read_bytes()).hexdigest()[:16]
    return f"{digest}-{extras}"


def ensure_env(extras: str) -> None:
    """Create the virtual environment and (re)install the project when pyproject changes."""
    if not PY.exists():
        print(f"dev.py: creating virtual environment in {VENV}", flush=True)
        venv.EnvBuilder(with_pip=True).create(VENV)
    marker = VENV / ".gyro-ident-installed"
    want = _stamp(extras)
    if marker.exists() and marker.read_text().strip() == want:
        return
    print("dev.py: installing gyro-ident and its dependencies", flush=True)
    subprocess.run([str(PY), "-m", "pip", "install", "--quiet", "--upgrade", "pip"], check=True)
    target = f".[{extras}]" if extras else "."
    subprocess.run([str(PY), "-m", "pip", "install", "--quiet", "-e", target], check=True,
                   cwd=ROOT)
    marker.write_text(want)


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
    if not argv or argv[0] not in {"demo", "test"}:
        print(__doc__)
        return 2
    cmd, rest = argv[0], argv[1:]
    env = dict(os.environ, PATH=f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}")
    env.setdefault("MPLBACKEND", "Agg")
    if cmd == "test":
        ensure_env("dev")
        return run_checks(env, rest)
    ensure_env("dev")
    exe = BIN / "gyro-ident"
    return subprocess.run([str(exe), "demo", *rest], cwd=ROOT, env=env).returncode


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
