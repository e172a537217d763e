"""`ribpath demo` runs what is installed and says what is not."""

from __future__ import annotations

import subprocess
import sys


def test_demo_runs_and_writes_a_report(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "ribpath.cli", "demo", "-o", str(tmp_path / "d"), "--frames", "120"],
        capture_output=True,
        text=True,
        encoding="utf-8",
        timeout=600,
    )
    assert out.returncode == 0, out.stderr
    assert "demo: mean path error" in out.stderr
    report = (tmp_path / "d" / "report.html").read_text(encoding="utf-8")
    assert "registration.icp" in report  # the installed methods
    assert "Evaluation against ground truth" in report
