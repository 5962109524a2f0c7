"""The validation report as a user opens it: headless Chromium (Debian's package, installed by
scripts/setup-env) renders the one HTML file; the screenshot is not blank and every image loaded.

The catalog is real: synthetic episodes replayed on two robots with diagnostics kept (so the worst
episodes carry their replay plots), and one episode that fails the pre-check."""

from __future__ import annotations

import json
import re
import shutil
import subprocess

import numpy as np
import pytest

from conftest import score_into_catalog
from vista_core.report.html import write_report
from vista_core.synth.generate import SynthConfig, inject, synth_episode, write_episodes

pytestmark = pytest.mark.slow
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
CHECK = """<script>
window.addEventListener("load", () => {
  const imgs = [...document.images];
  const out = document.createElement("pre"); out.id = "vista-check";
  out.textContent = JSON.stringify({images: imgs.length, loaded: imgs.filter(i => i.complete && i.naturalWidth > 0).length,
                                    height: document.body.scrollHeight});
  document.body.appendChild(out);
});
</script>"""


def chromium(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                           "--hide-scrollbars", "--virtual-time-budget=10000", *args],
                          capture_output=True, text=True, timeout=180)


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    raw = root / "raw"
    cfg = SynthConfig(image_size=16, n_waypoints=1)
    for k in range(3):
        write_episodes([synth_episode(600 + k, cfg)], "fastumi_hdf5", raw, f"episode_{k}", fps=30.0)
    write_episodes([inject(synth_episode(699, cfg), "time_gap", "fastumi_hdf5")], "fastumi_hdf5", raw, "episode_gap", fps=30.0)
    cat, _ = score_into_catalog(raw, root / "catalog", ("rm75", "acone"), diagnostics_dir=root / "catalog" / "diagnostics")
    return write_report(cat, root / "report.html", run={"source": str(raw)}, worst=2)


@pytest.mark.skipif(CHROMIUM is None, reason="Chromium is not installed (scripts/setup-env installs it)")
def test_report_renders_in_headless_chromium(report, tmp_path):
    import cv2

    text = report.read_text()
    assert re.search(r'<img[^>]*src="(?!data:)', text) is None  # self-contained: nothing to fetch
    assert "episode_gap.hdf5" in text and "pose_gap" in text  # the failed episode by name, with its reason
    assert text.count('alt="replay of ') == 4  # the 2 worst per robot, each with its replay plot

    checked = tmp_path / "checked.html"
    checked.write_text(text.replace("</body>", CHECK + "</body>"))
    dom = chromium("--dump-dom", checked.as_uri())
    assert dom.returncode == 0, dom.stderr[-2000:]
    got = json.loads(re.search(r'<pre id="vista-check">(.*?)</pre>', dom.stdout).group(1).replace("&quot;", '"'))
    assert got["images"] == 2 + 4 and got["loaded"] == got["images"], got  # histograms, S_cross, 4 replay plots

    shot = tmp_path / "report.png"
    proc = chromium(f"--screenshot={shot}", "--window-size=1300,1800", report.as_uri())
    assert proc.returncode == 0 and shot.is_file(), proc.stderr[-2000:]
    img = cv2.imread(str(shot))
    assert img.shape[:2] == (1800, 1300)
    ink = (img.min(axis=2) < 200).mean()  # share of pixels that are not (near-)white
    assert ink > 0.03 and img.std() > 20, (ink, img.std())
    # the first screen is the summary, not a parameter dump
    assert text.index("<h2>Summary</h2>") < text.index("<h2>Score distributions</h2>") < text.index("Run parameters")
    assert np.isfinite(img).all()
