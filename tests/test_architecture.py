"""The numerical core imports no Zenoh.

Only modules whose dotted name contains one of :data:`TRANSPORT_WORDS` may import
zenoh (COMMON brief). Checked twice: statically (every import statement of every module,
by the ``ast``), and dynamically (the pure modules imported in a fresh interpreter leave
``zenoh`` out of ``sys.modules``, so no indirect import pulls it in either).
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("gyro_ident", "sim_node")
TRANSPORT_WORDS = ("node", "zenoh_io", "session", "transport", "cli", "router", "record",
                   "replay", "fleet", "demo")
#: Modules the brief names explicitly as pure: they must exist and be checked.
REQUIRED_PURE = ("gyro_ident.wire", "gyro_ident.messages", "gyro_ident.params",
                 "gyro_ident.model.equations", "gyro_ident.model.slow_flow",
                 "sim_node.simulation", "sim_node.engines", "sim_node.noise",
                 "sim_node.profiles")


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def all_modules() -> dict[str, Path]:
    return {module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


def is_transport(name: str) -> bool:
    """Judged word by word below the top package.

    ``sim_node`` itself contains "node" and ``demod`` contains "demo": the words of the
    rule are matched against the ``.``/``_``-separated parts of the name below the top
    package (``estimator_node`` -> estimator, node), ``zenoh_io`` as a whole.
    """
    inner = name.partition(".")[2]
    parts = set(inner.replace(".", "_").split("_"))
    return "zenoh_io" in inner or any(word in parts for word in TRANSPORT_WORDS)


def pure_modules() -> list[str]:
    return sorted(n for n in all_modules() if not is_transport(n))


def imports_of(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
              and node.func.attr == "import_module" and node.args
              and isinstance(node.args[0], ast.Constant)):
            found.add(str(node.args[0].value))
    return found


def test_required_pure_modules_exist_and_are_pure() -> None:
    pure = set(pure_modules())
    assert is_transport("sim_node.node") and is_transport("gyro_ident.cli.sub")
    assert is_transport("gyro_ident.zenoh_session") and not is_transport("sim_node.noise")
    assert is_transport("gyro_ident.estimator_node") and not is_transport("gyro_ident.x.demod")
    for name in REQUIRED_PURE:
        assert name in pure, f"{name} missing or named like a transport module"
    for name in all_modules():
        if name.startswith(("gyro_ident.model", "gyro_ident.estimator.")):
            assert name in pure, name


def test_static_no_zenoh_import_in_pure_modules() -> None:
    offenders = {}
    mods = all_modules()
    for name in pure_modules():
        zen = {m for m in imports_of(mods[name]) if m == "zenoh" or m.startswith("zenoh.")}
        if zen:
            offenders[name] = sorted(zen)
    assert offenders == {}, f"pure modules importing zenoh: {offenders}"


def test_static_check_detects_a_zenoh_import(tmp_path: Path) -> None:
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from zenoh import Config\n    import importlib\n"
                 "    importlib.import_module('zenoh')\n")
    assert {"zenoh", "importlib"} <= imports_of(f)


def test_fresh_interpreter_importing_pure_modules_loads_no_zenoh() -> None:
    names = pure_modules()
    code = (
        "import importlib, json, sys\n"
        f"for n in {names!r}:\n"
        "    importlib.import_module(n)\n"
        "print(json.dumps(sorted(m for m in sys.modules if m == 'zenoh' "
        "or m.startswith('zenoh.'))))\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout.strip().splitlines()[-1]) == []


def test_transport_modules_do_load_zenoh() -> None:
    """The dynamic check can fail: importing a transport module does load zenoh."""
    code = ("import sys, gyro_ident.zenoh_session\n"
            "print('zenoh' in sys.modules)\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, cwd=ROOT)
    assert res.stdout.strip() == "True", res.stderr
