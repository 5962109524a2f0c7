"""Import directions: flows -> tasks -> vista_core; robots -> vista_core; vista_core imports none of
them, nor Prefect or Ray (checked on the source, so lazy imports inside functions count too)."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = {"prefect", "prefect_ray", "ray", "flows", "tasks", "robots", "vista_cli"}


def imported_roots(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module.split(".")[0])
    return out


def test_vista_core_imports_no_orchestration_or_assets():
    offenders = {str(p.relative_to(ROOT)): sorted(imported_roots(p) & FORBIDDEN) for p in (ROOT / "vista_core").rglob("*.py")}
    assert {k: v for k, v in offenders.items() if v} == {}


def test_tasks_do_not_import_flows():
    offenders = {str(p.relative_to(ROOT)): sorted(imported_roots(p) & {"flows", "vista_cli"}) for p in (ROOT / "tasks").rglob("*.py")}
    assert {k: v for k, v in offenders.items() if v} == {}


def test_scoring_path_loads_no_unused_heavy_libraries():
    """`vista score` pays for every import at each start: its path (the CLI, listing, reading,
    replay, scoring) must not load scipy (through mink's solve_ik -> qpsolvers), pyarrow (the
    catalog's), pydantic (the flows' parameter forms: ~0.13 s with its model builds; the settings
    are vista_core.settings records) or the orchestrators, which it never uses. Checked in a fresh
    interpreter."""
    import json
    import subprocess
    import sys

    code = ("import sys, json, vista_cli.main, vista_core.ingest, vista_core.replay.engine; "
            "print(json.dumps(sorted({k.split('.')[0] for k in sys.modules})))")
    loaded = set(json.loads(subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True).stdout))
    assert {"mujoco", "numpy", "daqp"} <= loaded  # the replay's own
    assert loaded & {"scipy", "qpsolvers", "pyarrow", "duckdb", "pandas", "torch", "prefect", "ray", "pydantic"} == set()
    # and the replay still uses mink's compiled SE(3) operations
    from vista_core.replay import ik

    assert ik._lie.__name__ == "mink.lie._lie_ops_c"
