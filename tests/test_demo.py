"""The README's main job: `vista demo` on the embedded defaults (Prefect ephemeral API, local Ray)."""

import subprocess
import sys
from pathlib import Path

import pytest

from vista_core.catalog.store import Catalog

pytestmark = pytest.mark.slow


def test_demo_runs_the_ingest_flow(tmp_path):
    vista = str(Path(sys.executable).parent / "vista")
    proc = subprocess.run([vista, "demo", "--out", tmp_path], capture_output=True, text=True, timeout=1200)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = proc.stdout
    assert "pre-check: 30 episodes, 10 failed" in out and "replays this run: 60" in out
    cat = Catalog(tmp_path / "catalog")
    assert cat.read("episodes").num_rows == 30 and cat.read("scores").num_rows == 60
    report = out.split("report: ")[1].strip()
    assert Path(report).is_file()
