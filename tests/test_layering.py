"""Import directions, checked on the source (imports inside functions and under TYPE_CHECKING count
too): vista_cli -> flows -> tasks -> vista_core; robots -> vista_core; vista_core imports none of
them, nor Prefect or Ray; no module imports itself through others (no circle), and inside
vista_core a layer imports only layers before it in the data flow (:data:`CORE_LAYERS`)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("vista_core", "vista_cli", "flows", "tasks", "robots")
FORBIDDEN = {"prefect", "prefect_ray", "ray", "flows", "tasks", "robots", "vista_cli"}
#: vista_core's layers in the order data flows through them: a module may import its own layer and
#: the layers before it, never one after it
CORE_LAYERS = (
    {"settings", "atomic", "clock", "stats", "progress", "rotations", "episode", "objectstore", "video", "render",
     "collision_fit", "embodiment"},
    {"formats", "scoring", "precheck"},
    {"replay"},
    {"synth"},
    {"catalog"},
    {"ingest"},
    {"report", "view"},
    {"vqa"},
    {"learn"},
    {"deploy"},
    {"experiment"},
)
#: the top-level packages' order (the same rule between them)
PACKAGE_LAYERS = ({"vista_core"}, {"robots"}, {"tasks"}, {"flows"}, {"vista_cli"})


def imported_roots(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module.split(".")[0])
    return out


def module_graph(root: Path, packages: tuple[str, ...]) -> dict[str, set[str]]:
    """Module name -> the project's modules it imports (``import a.b``, ``from a import b``,
    relative imports), resolved to the longest existing module name."""
    files = {}
    for top in packages:
        for p in (root / top).rglob("*.py"):
            parts = list(p.relative_to(root).with_suffix("").parts)
            files[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = p

    def resolve(name: str) -> str | None:
        while name and name not in files:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {}
    for mod, path in files.items():
        out = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                out |= {resolve(a.name) for a in node.names}
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    pkg = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
                    for _ in range(node.level - 1):
                        pkg = pkg.rpartition(".")[0]
                    base = f"{pkg}.{base}" if base else pkg
                out |= {resolve(f"{base}.{a.name}") if f"{base}.{a.name}" in files else resolve(base) for a in node.names}
        graph[mod] = {m for m in out if m and m != mod}
    return graph


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def upward(graph: dict[str, set[str]], layers: tuple[set[str], ...], depth: int) -> list[str]:
    """``a -> b`` for every import of a module ``a`` whose layer (its name's part at ``depth``: 0 =
    the top-level package, 1 = vista_core's sub-module) comes before ``b``'s; a name in no layer is
    refused too (a new module must be placed)."""

    def layer(mod: str) -> int | None:
        parts = mod.split(".")
        if len(parts) <= depth:
            return -1  # the package itself (vista_core/__init__.py)
        return next((i for i, names in enumerate(layers) if parts[depth] in names), None)

    out = []
    for a, targets in sorted(graph.items()):
        la = layer(a)
        for b in sorted(targets):
            lb = layer(b)
            if la is None or lb is None:
                out.append(f"{a if la is None else b} is in no layer")
            elif lb > la >= 0:
                out.append(f"{a} -> {b}")
    return sorted(set(out))


def problems(root: Path) -> list[str]:
    graph = module_graph(root, PACKAGES)
    core = {a: {b for b in bs if b.startswith("vista_core.")} for a, bs in graph.items() if a.startswith("vista_core.")}
    between = {a: {b for b in bs if b.split(".")[0] != a.split(".")[0]} for a, bs in graph.items()}
    return ([f"circle: {' <-> '.join(c)}" for c in circles(graph)]
            + [f"upward: {u}" for u in upward(core, CORE_LAYERS, 1)]
            + [f"upward: {u}" for u in upward(between, PACKAGE_LAYERS, 0)])


def test_no_import_circles_and_no_upward_imports():
    assert problems(ROOT) == []


def _write(root: Path, files: dict[str, str]) -> None:
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)


@pytest.mark.parametrize("added, expected", [
    # a circle through a lazy import, as replay/ik.py <-> replay/native once was
    ({"vista_core/replay/native.py": "def f():\n    from vista_core.replay import ik\n"},
     "circle: vista_core.replay.ik <-> vista_core.replay.native"),
    # an upward import, as catalog/query.py -> ingest.py once was
    ({"vista_core/catalog/query.py": "def known():\n    from vista_core.ingest import Known\n"},
     "upward: vista_core.catalog.query -> vista_core.ingest"),
    # the library reaching into a flow
    ({"vista_core/episode.py": "import flows.ingest\n"}, "upward: vista_core.episode -> flows.ingest"),
    # a new sub-module of vista_core that no layer names
    ({"vista_core/newthing.py": "from vista_core import episode\n"}, "vista_core.newthing is in no layer"),
])
def test_the_layering_check_fails_on_a_deliberate_circle_or_upward_import(tmp_path, added, expected):
    base = {"vista_core/__init__.py": "", "vista_core/episode.py": "", "vista_core/ingest.py": "from vista_core import episode\n",
            "vista_core/catalog/__init__.py": "", "vista_core/catalog/query.py": "",
            "vista_core/replay/__init__.py": "", "vista_core/replay/ik.py": "from vista_core.replay import native\n",
            "vista_core/replay/native.py": "", "flows/__init__.py": "", "flows/ingest.py": "from vista_core import ingest\n"}
    _write(tmp_path, base)
    assert problems(tmp_path) == []  # the fixture itself is clean
    _write(tmp_path, added)
    found = problems(tmp_path)
    assert any(expected in p for p in found), found


def test_vista_core_imports_no_orchestration_or_assets():
    offenders = {str(p.relative_to(ROOT)): sorted(imported_roots(p) & FORBIDDEN) for p in (ROOT / "vista_core").rglob("*.py")}
    assert {k: v for k, v in offenders.items() if v} == {}


def test_tasks_do_not_import_flows():
    offenders = {str(p.relative_to(ROOT)): sorted(imported_roots(p) & {"flows", "vista_cli"}) for p in (ROOT / "tasks").rglob("*.py")}
    assert {k: v for k, v in offenders.items() if v} == {}


def test_scoring_path_loads_no_unused_heavy_libraries():
    """`vista score` pays for every import at each start: its path (the CLI, listing, reading,
    replay, scoring) must not load the catalog's libraries (pyarrow, DuckDB, pandas), torch or the
    orchestrators, which it never uses. Checked in a fresh interpreter; mink is imported as the
    library it is."""
    import json
    import subprocess
    import sys

    code = ("import sys, json, vista_cli.main, vista_core.ingest, vista_core.replay.engine; "
            "print(json.dumps(sorted({k.split('.')[0] for k in sys.modules})))")
    loaded = set(json.loads(subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True).stdout))
    assert {"mujoco", "numpy", "daqp", "mink"} <= loaded  # the replay's own
    assert loaded & {"pyarrow", "duckdb", "pandas", "torch", "prefect", "ray"} == set()
