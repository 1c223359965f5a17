"""Only the Zenoh shells import Zenoh; the pure packages never import a shell; the
packages import in one direction; the code stays in small functions and classes.

The rule is on package paths: :data:`SHELLS` (``gyro_ident.nodes``, ``gyro_ident.cli`` and
``sim_node``, the simulator's node and command) may import the nodes, and of them only
:data:`ZENOH_IMPORTERS` import zenoh itself; every other module of :data:`PACKAGES` may
import neither zenoh nor a shell module (which would pull Zenoh in indirectly), and
gyro_ident never imports sim_node. Checked twice: statically (every import statement of
every module, by the ``ast``), and dynamically (the pure modules imported in a fresh
interpreter leave ``zenoh`` out of ``sys.modules``).
"""

from __future__ import annotations

import ast
import json
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("gyro_ident", "sim_node")
#: The Zenoh shells: packages that may import the nodes (and, through them, Zenoh).
SHELLS = ("gyro_ident.nodes", "gyro_ident.cli", "sim_node")
#: The shells that may import zenoh itself; the commands go through gyro_ident.nodes.
ZENOH_IMPORTERS = ("gyro_ident.nodes", "sim_node.node")
#: Packages that must exist and be pure, whatever their module names.
PURE_PACKAGES = ("gyro_ident.model", "gyro_ident.estimator", "gyro_ident.protocol",
                 "gyro_ident.offline", "gyro_ident.paper", "gyro_ident.sim",
                 "gyro_ident.testing")


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def all_modules() -> dict[str, Path]:
    return {module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


def in_package(name: str, package: str) -> bool:
    return name == package or name.startswith(package + ".")


def is_shell(name: str) -> bool:
    """Whether ``name`` lies in one of the :data:`SHELLS` (by dotted path, not by words)."""
    return any(in_package(name, shell) for shell in SHELLS)


def pure_modules() -> list[str]:
    return sorted(n for n in all_modules() if not is_shell(n))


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


def test_shell_rule_is_by_package_path() -> None:
    assert is_shell("sim_node.node") and is_shell("gyro_ident.cli.sub")
    assert is_shell("gyro_ident.nodes.session") and is_shell("gyro_ident.nodes")
    # names that merely contain a shell word are pure
    assert not is_shell("gyro_ident.offline.allan") and not is_shell("gyro_ident.sim.noise")
    assert not is_shell("gyro_ident.nodesx")
    assert not is_shell("gyro_ident.estimator.demodulation.demod")


def test_pure_packages_exist_and_are_pure() -> None:
    names = set(all_modules())
    pure = set(pure_modules())
    for pkg in PURE_PACKAGES:
        members = {n for n in names if in_package(n, pkg)}
        assert len(members) >= 2, f"{pkg} missing"
        assert members <= pure, f"{pkg} holds shell modules: {sorted(members - pure)}"


def test_pure_modules_import_no_shell() -> None:
    offenders = {}
    mods = all_modules()
    for name in pure_modules():
        bad = {m for m in imports_of(mods[name]) if m.startswith(PACKAGES) and is_shell(m)}
        if bad:
            offenders[name] = sorted(bad)
    assert offenders == {}, f"pure modules importing a Zenoh shell: {offenders}"


def test_static_no_zenoh_import_in_pure_modules() -> None:
    offenders = {}
    mods = all_modules()
    for name in pure_modules():
        zen = {m for m in imports_of(mods[name]) if m == "zenoh" or m.startswith("zenoh.")}
        if zen:
            offenders[name] = sorted(zen)
    assert offenders == {}, f"pure modules importing zenoh: {offenders}"


def test_gyro_ident_never_imports_the_simulator_node() -> None:
    """One direction between the packages: sim_node (the gyro-sim shell) imports
    gyro_ident, gyro_ident (its offline tools included) never imports sim_node."""
    mods = all_modules()
    offenders = {name: sorted(bad) for name in mods if in_package(name, "gyro_ident")
                 and (bad := {m for m in imports_of(mods[name]) if in_package(m, "sim_node")})}
    assert offenders == {}, f"gyro_ident modules importing sim_node: {offenders}"


def test_only_the_nodes_import_zenoh_itself() -> None:
    """The commands (gyro_ident.cli, sim_node.cli) reach Zenoh only through the nodes."""
    mods = all_modules()
    offenders = {name: sorted(zen) for name in mods
                 if not any(in_package(name, z) for z in ZENOH_IMPORTERS)
                 and (zen := {m for m in imports_of(mods[name])
                              if m == "zenoh" or m.startswith("zenoh.")})}
    assert offenders == {}, f"modules outside {ZENOH_IMPORTERS} importing zenoh: {offenders}"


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
    code = ("import sys, gyro_ident.nodes.session\n"
            "print('zenoh' in sys.modules)\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, cwd=ROOT)
    assert res.stdout.strip() == "True", res.stderr


#: Phrases that narrate history instead of describing the code (history is git log's).
HISTORY = re.compile(r"this round|last round|the round before|the state before|"
                     r"until this round|in an earlier round", re.IGNORECASE)


def test_docs_and_code_describe_the_code_not_its_history() -> None:
    files = [ROOT / "README.md", *(ROOT / "docs").rglob("*.md"), *(ROOT / "deploy").rglob("*"),
             *(ROOT / "gyro_ident").rglob("*.py"), *(ROOT / "sim_node").rglob("*.py"),
             *(ROOT / "bench").rglob("*.py")]
    found = []
    for path in files:
        if not path.is_file() or path.suffix not in (".md", ".py", ".json5", ".service", ".sh"):
            continue
        for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if HISTORY.search(line):
                found.append(f"{path.relative_to(ROOT)}:{n}: {line.strip()[:80]}")
    assert not found, "\n".join(found)


KEY_OWNER = ROOT / "gyro_ident" / "protocol" / "keys.py"
KEY_LITERAL = re.compile(r"^gyro/[^\s<]*$")


def key_literals(source: str) -> list[tuple[int, str]]:
    """(line, text) of the string constants of ``source`` that are Zenoh keys of ours:
    a whole string ``gyro/…`` without spaces or ``<placeholders>``, or the literal start
    of an f-string building one. Docstrings and prose (help texts, messages naming
    ``gyro/<id>/rate``) are not keys."""
    tree = ast.parse(source)
    docs = {id(body[0].value) for node in ast.walk(tree)
            if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef
                          | ast.AsyncFunctionDef)
            and (body := node.body) and isinstance(body[0], ast.Expr)
            and isinstance(body[0].value, ast.Constant)}
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.JoinedStr):
            first = node.values[0] if node.values else None
            if (isinstance(first, ast.Constant) and isinstance(first.value, str)
                    and KEY_LITERAL.match(first.value)):
                found.append((node.lineno, first.value))
                docs.add(id(first))
        elif (isinstance(node, ast.Constant) and isinstance(node.value, str)
              and id(node) not in docs and KEY_LITERAL.match(node.value)):
            found.append((node.lineno, node.value))
    return found


def test_every_key_is_built_by_protocol_keys() -> None:
    """One owner of the key layout: outside ``gyro_ident/protocol/keys.py`` no module
    spells a key or key expression of ours (``"gyro/*/rate"``, ``f"gyro/{gid}/…"``)."""
    offenders = [f"{path.relative_to(ROOT)}:{line}: {text!r}"
                 for path in sorted(all_modules().values()) if path != KEY_OWNER
                 for line, text in key_literals(path.read_text())]
    assert offenders == []
    assert key_literals(KEY_OWNER.read_text())  # the owner does spell them


def test_key_literal_check_detects_keys_not_prose() -> None:
    src = ('"""Doc naming gyro/*/rate."""\n'
           'A = "gyro/*/rate"\nB = f"gyro/{g}/signals"\nC = "no gyro/<id>/rate here"\n'
           'D = "see gyro/<id>/status"\nE = f"{x}: gyro/<id>/params"\n')
    assert key_literals(src) == [(2, "gyro/*/rate"), (3, "gyro/")]


#: Longest function (``def`` to its last line) outside numba kernels and their factories.
MAX_FUNCTION_LINES = 80
#: Most methods of a class of the Zenoh shells (gyro_ident.nodes).
MAX_NODE_METHODS = 15
#: Where the function-length rule applies: the packages, the benches, the tests.
SOURCE_DIRS = ("gyro_ident", "sim_node", "bench", "tests")


def _is_kernel(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> bool:
    """A numba kernel (decorated ``njit``/``jit``/``vectorize``), or a factory whose body
    defines one (``functools.cache`` around an ``@njit`` inner function)."""
    def jitted(f: ast.AST) -> bool:
        return isinstance(f, ast.FunctionDef) and any(
            re.search(r"\b(njit|jit|vectorize|guvectorize)\b", ast.unparse(d))
            for d in f.decorator_list)
    return jitted(fn) or any(jitted(inner) for inner in fn.body)


def long_functions(source: str) -> list[tuple[str, int]]:
    """(name, lines) of the functions of ``source`` over :data:`MAX_FUNCTION_LINES`."""
    return [(n.name, n.end_lineno - n.lineno + 1) for n in ast.walk(ast.parse(source))
            if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef) and n.end_lineno
            and n.end_lineno - n.lineno + 1 > MAX_FUNCTION_LINES and not _is_kernel(n)]


def test_no_function_is_over_80_lines_outside_numba_kernels() -> None:
    offenders = [f"{path.relative_to(ROOT)}: {name} ({lines} lines)"
                 for d in SOURCE_DIRS for path in sorted((ROOT / d).rglob("*.py"))
                 for name, lines in long_functions(path.read_text(encoding="utf-8"))]
    assert offenders == []


def test_function_length_check_detects_long_functions_not_kernels() -> None:
    body = "".join(f"    x{i} = {i}\n" for i in range(MAX_FUNCTION_LINES))
    src = (f"def long():\n{body}\n@numba.njit(cache=True)\ndef kernel():\n{body}\n"
           f"def factory():\n    @njit\n    def inner():\n{body.replace('    ', '        ')}"
           "    return inner\n")
    assert long_functions(src) == [("long", MAX_FUNCTION_LINES + 1)]


def test_no_node_class_has_over_15_methods() -> None:
    offenders = [f"{path.relative_to(ROOT)}: {n.name} ({count} methods)"
                 for path in sorted((ROOT / "gyro_ident" / "nodes").glob("*.py"))
                 for n in ast.walk(ast.parse(path.read_text(encoding="utf-8")))
                 if isinstance(n, ast.ClassDef)
                 and (count := sum(isinstance(b, ast.FunctionDef | ast.AsyncFunctionDef)
                                   for b in n.body)) > MAX_NODE_METHODS]
    assert offenders == []


#: The layers, top first: a package imports only packages of lower layers (and the base
#: modules ``errors``, ``validation``, ``arrays``, ``kernel_cache``). The package root
#: sits above the base modules: it imports ``kernel_cache`` (numba's cache directory is
#: set when the package is imported).
LAYERS: tuple[tuple[str, ...], ...] = (
    ("sim_node",),
    ("cli",),
    ("nodes",),
    ("offline", "paper", "testing"),
    ("estimator", "sim"),
    ("model", "protocol"),
    ("params",),
    ("gyro_ident",),
    ("errors", "validation", "arrays", "kernel_cache"),
)


def package_of(module: str) -> str | None:
    """The layer name of ``module`` (``sim_node``, or gyro_ident's first-level package or
    module); None outside our packages."""
    parts = module.split(".")
    if parts[0] == "sim_node":
        return "sim_node"
    if parts[0] != "gyro_ident":
        return None
    return parts[1] if len(parts) > 1 else "gyro_ident"


def layer_violations(imports: dict[str, set[str]]) -> list[str]:
    """``"a -> b"`` for each package import that does not go to a lower layer."""
    rank = {pkg: i for i, layer in enumerate(LAYERS) for pkg in layer}
    out = []
    for src, dsts in sorted(imports.items()):
        for dst in sorted(dsts):
            if dst != src and not rank[src] < rank[dst]:
                out.append(f"{src} -> {dst}")
    return out


def test_packages_import_only_lower_layers() -> None:
    """No cycle, and no package importing one above its own layer."""
    imports: dict[str, set[str]] = {}
    for name, path in all_modules().items():
        src = package_of(name)
        assert src is not None and any(src in layer for layer in LAYERS), name
        for m in imports_of(path):
            dst = package_of(m)
            if dst is not None:
                assert any(dst in layer for layer in LAYERS), (name, m)
                imports.setdefault(src, set()).add(dst)
    assert layer_violations(imports) == []
    assert layer_violations({"model": {"estimator"}, "nodes": {"nodes", "offline"}}) == [
        "model -> estimator"]
