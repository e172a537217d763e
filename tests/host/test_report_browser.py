"""The HTML report in a real browser (headless Chromium): it loads without console errors,
every figure decodes, and the screenshot shows the sections top to bottom."""

from __future__ import annotations

import re
import shutil
import subprocess

import numpy as np
import pytest
from PIL import Image

from ribpath.registry import Registry
from ribpath.render.report import write_report
from tests.conftest import make_scene

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
PROBE = (
    "<script>addEventListener('load', () => {"
    "const bad = [...document.images].filter(i => !i.complete || i.naturalWidth === 0);"
    "document.body.dataset.images = document.images.length;"
    "document.body.dataset.broken = bad.length;"
    "document.body.dataset.sections = document.querySelectorAll('h2').length;});</script>"
)


def _chromium(*args: str) -> subprocess.CompletedProcess:
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars"]
    return subprocess.run(
        [CHROMIUM, *flags, "--enable-logging=stderr", "--virtual-time-budget=5000", *args],
        capture_output=True,
        text=True,
        timeout=120,
    )


@pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed (make system)")
def test_the_report_loads_in_chromium_and_its_screenshot_shows_every_section(tmp_path):
    report = write_report(make_scene(0), Registry(), tmp_path / "report.html")
    html = report.read_text(encoding="utf-8")
    titles = re.findall(r"<h2>(.*?)</h2>", html)
    assert len(titles) >= 5
    probed = tmp_path / "probed.html"
    probed.write_text(html.replace("</body>", PROBE + "</body>"), encoding="utf-8")

    dom = _chromium("--dump-dom", probed.as_uri())
    assert dom.returncode == 0, dom.stderr[-800:]
    errors = [line for line in dom.stderr.splitlines() if "CONSOLE" in line or "Uncaught" in line]
    assert not errors, errors
    body = re.search(r"<body([^>]*)>", dom.stdout).group(1)
    found = dict(re.findall(r'data-(\w+)="(\d+)"', body))
    assert found["broken"] == "0" and int(found["images"]) == html.count("<img ")
    assert int(found["sections"]) == len(titles)

    shot = tmp_path / "report.png"
    out = _chromium(f"--screenshot={shot}", "--window-size=1200,9000", report.as_uri())
    assert out.returncode == 0 and shot.is_file(), out.stderr[-800:]
    rgb = np.asarray(Image.open(shot).convert("L"), float)
    inked = np.flatnonzero((rgb < 200).mean(axis=1) > 0.002)  # rows with text or figures
    assert inked.size and inked[-1] - inked[0] > 200 * len(titles), "sections missing on screen"
