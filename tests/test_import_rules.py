"""docs/DESIGN.md section 3, read from the source: each package imports only what its row allows,
and no module imports itself back through others.

Every `import` and `from ... import` of every module is read with ast, relative imports resolved
to the module they name. The rooms' rule reads them all (inside functions and under TYPE_CHECKING
too); the cycle check reads those that run when the module is imported (at module level, under an
`if` or `try` there, in a class body), TYPE_CHECKING's included.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("controllers", "aircraft", "bridge", "sitl")

# DESIGN section 3's "may import" column: the project's packages and the third-party ones; a room
# that may import a package may import what that package may. The standard library is open to all
# (tomli is Python 3.10's tomllib, the standard library's since).
DESIGN_TABLE = {
    "controllers": {"numpy", "scipy", "pymap3d", "tomli"},
    "aircraft": {"controllers", "jsbsim"},
    # pyserial: pymavlink's serial ports; fastcrc: the optional CRC of the mesh's dialect, as
    # pymavlink's own generator writes it (bridge/swarm_mesh.py)
    "bridge": {"controllers", "pymavlink", "serial", "fastcrc"},
    "sitl": None,  # everything
}
MAY_IMPORT = {
    pkg: None
    if allowed is None
    else allowed.union(*(DESIGN_TABLE[a] for a in allowed if a in DESIGN_TABLE))
    for pkg, allowed in DESIGN_TABLE.items()
}
STDLIB = set(sys.stdlib_module_names) | {"__future__"}


def _modules() -> dict[str, Path]:
    """Every module of the four packages, by dotted name (a package's __init__ by its own)."""
    found = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            found[name] = path
    return found


MODULES = _modules()


def _at_import_time(tree: ast.Module):
    """The nodes that run when the module is imported: not those inside a function."""
    todo = list(tree.body)
    while todo:
        node = todo.pop()
        yield node
        if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            todo.extend(ast.iter_child_nodes(node))


def _imports(name: str, path: Path, at_import_time: bool = False) -> list[tuple[str, int]]:
    """(the module imported, line) for each import of `name`, relative ones made absolute; for
    `from P import x` the module P.x when it is one, else P."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    tree = ast.parse(path.read_text(), str(path))
    out = []
    for node in _at_import_time(tree) if at_import_time else ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")
                up = up[: len(up) - (node.level - 1)]
                base = ".".join(up + ([base] if base else []))
            subs = [f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in MODULES]
            out += [(m, node.lineno) for m in subs] or [(base, node.lineno)]
    return out


def _shown(path: Path) -> str:
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else path.name


def _scanned_modules_of(pkg: str) -> list[str]:
    return [m for m in MODULES if m.split(".")[0] == pkg]


def test_every_package_has_modules_to_scan():
    for pkg in PACKAGES:
        assert len(_scanned_modules_of(pkg)) > 2, pkg
    assert "controllers.airframes" in MODULES and "bridge.config" in MODULES


@pytest.mark.parametrize("pkg", [p for p in PACKAGES if MAY_IMPORT[p] is not None])
def test_each_package_imports_only_what_design_section_3_allows(pkg):
    allowed = MAY_IMPORT[pkg] | {pkg}
    wrong = [
        f"{_shown(MODULES[m])}:{line} imports {imported}"
        for m in _scanned_modules_of(pkg)
        for imported, line in _imports(m, MODULES[m])
        if imported.split(".")[0] not in STDLIB and imported.split(".")[0] not in allowed
    ]
    assert wrong == [], "\n".join(wrong)


def test_no_import_cycle_between_modules():
    graph = {
        m: {i for i, _ in _imports(m, p, at_import_time=True) if i in MODULES and i != m}
        for m, p in MODULES.items()
    }
    state: dict[str, int] = {}
    cycles = []

    def visit(m: str, stack: list[str]) -> None:
        state[m] = 1
        stack.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                cycles.append(" -> ".join(stack[stack.index(n) :] + [n]))
            elif n not in state:
                visit(n, stack)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [])
    assert cycles == [], "\n".join(cycles)


def test_the_scan_sees_a_forbidden_import_and_a_cycle(tmp_path, monkeypatch):
    """The scan itself: a bridge module importing aircraft, and two modules importing each
    other, are both found."""
    (tmp_path / "a.py").write_text("from aircraft.fdm import Aircraft\nfrom . import b\n")
    (tmp_path / "b.py").write_text("import typing\nif typing.TYPE_CHECKING:\n    import bridge.a\n")
    monkeypatch.setitem(MODULES, "bridge.a", tmp_path / "a.py")
    monkeypatch.setitem(MODULES, "bridge.b", tmp_path / "b.py")
    with pytest.raises(AssertionError, match=r"a\.py:1 imports aircraft\.fdm"):
        test_each_package_imports_only_what_design_section_3_allows("bridge")
    with pytest.raises(AssertionError, match=r"bridge\.a -> bridge\.b -> bridge\.a"):
        test_no_import_cycle_between_modules()


def test_importing_the_bridge_imports_no_jsbsim():
    """The bridge flies a real autopilot without JSBSim: the catalogue it reads is data."""
    code = (
        "import sys, bridge.cli, bridge.session, bridge.config, controllers.airframes, "
        "controllers.guidance; sys.exit('jsbsim' in sys.modules or 'aircraft' in sys.modules)"
    )
    assert subprocess.run([sys.executable, "-c", code], check=False, cwd=ROOT).returncode == 0
