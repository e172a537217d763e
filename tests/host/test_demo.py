"""`ribpath demo` runs what is installed and says what is not."""

from __future__ import annotations

import subprocess
import sys


def test_demo_runs_and_writes_a_report(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "ribpath.cli", "demo", "-o", str(tmp_path / "d")],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr
    assert "demo:" in out.stderr
    assert "registration.icp" in (tmp_path / "d" / "report.html").read_text()
