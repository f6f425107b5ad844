"""The package's import structure: no circles, no import from a higher floor.

The folders are the steps of the method in the order data flows (README, "How it is built"):
a module may import from its own floor or from a lower one, never from a higher one. Imports under
``if TYPE_CHECKING:`` are not run and do not count. The package face (``__init__.py`` of the
top level) imports everything and is not a floor.
"""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1] / "dolfinx_meshfree"

# floor of each top-level module or folder, lowest first
FLOORS = {
    "geometry": 0,
    "quadrature": 1,
    "rk": 2,
    "fracture": 2,
    "enrichments": 3,
    "space": 4,
    "assembly": 5,
    "boundary": 6,
    "arrays": 0,
    "collective": 0,
    "heap": 0,
    "dispatch_cache": 0,
    "jit": 0,
    "function": 7,
    "solve_checks": 7,
    "problem": 8,
    "growth": 9,
}

MAX_MODULE_LINES = 500
MAX_CLASS_LINES = 300


def _modules() -> dict[str, pathlib.Path]:
    mods = {}
    for p in sorted(ROOT.rglob("*.py")):
        parts = p.relative_to(ROOT.parent).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        mods[".".join(parts)] = p
    return mods


def _typing_only(tree: ast.AST) -> set[int]:
    ids = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            ids |= {id(n) for b in node.body for n in ast.walk(b)}
    return ids


def _imports(mods: dict[str, pathlib.Path]) -> dict[str, set[str]]:
    """Run-time imports of package modules, per module (a package import counts as its face)."""
    edges: dict[str, set[str]] = {m: set() for m in mods}
    for m, p in mods.items():
        tree = ast.parse(p.read_text())
        skip = _typing_only(tree)
        pkg = m if p.name == "__init__.py" else m.rsplit(".", 1)[0]
        for node in ast.walk(tree):
            if id(node) in skip or not isinstance(node, ast.Import | ast.ImportFrom):
                continue
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                cands = [f"{target}.{a.name}" for a in node.names] + [target]
            else:
                cands = [a.name for a in node.names]
            for c in cands:
                if c in mods and c != m:
                    edges[m].add(c)
                    break
    return edges


def _floor(m: str) -> int | None:
    parts = m.split(".")
    if len(parts) < 2:
        return None  # the face
    if parts[1] not in FLOORS:
        raise AssertionError(f"{m}: top-level module or folder without a floor in FLOORS")
    return FLOORS[parts[1]]


def test_every_module_has_a_floor():
    for m in _modules():
        _floor(m)


def test_no_upward_imports():
    edges = _imports(_modules())
    bad = []
    for m, targets in edges.items():
        fm = _floor(m)
        if fm is None:
            continue
        for t in targets:
            ft = _floor(t)
            if ft is None:
                bad.append(f"{m} imports the package face")
            elif ft > fm:
                bad.append(f"{m} (floor {fm}) imports {t} (floor {ft})")
    assert not bad, "imports from a higher floor:\n" + "\n".join(sorted(bad))


def test_no_import_circles():
    edges = _imports(_modules())
    color: dict[str, int] = {}
    stack: list[str] = []

    def visit(v: str) -> None:
        color[v] = 1
        stack.append(v)
        for w in sorted(edges[v]):
            if w == "dolfinx_meshfree":
                continue
            if color.get(w) == 1:
                cycle = [*stack[stack.index(w):], w]
                pytest.fail("import circle: " + " -> ".join(cycle))
            if w not in color:
                visit(w)
        stack.pop()
        color[v] = 2

    for v in sorted(edges):
        if v != "dolfinx_meshfree" and v not in color:
            visit(v)


def test_module_and_class_sizes():
    """No module over ~500 lines and no class over ~300 (split by responsibility)."""
    big = []
    for m, p in _modules().items():
        text = p.read_text()
        n = len(text.splitlines())
        if n > MAX_MODULE_LINES:
            big.append(f"module {m}: {n} lines")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.ClassDef):
                size = node.end_lineno - node.lineno + 1
                if size > MAX_CLASS_LINES:
                    big.append(f"class {m}.{node.name}: {size} lines")
    assert not big, "\n".join(big)


def test_modules_open_with_a_docstring():
    missing = [m for m, p in _modules().items()
               if ast.get_docstring(ast.parse(p.read_text())) is None]
    assert not missing, f"modules without a docstring: {missing}"
