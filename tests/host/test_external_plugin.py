"""A third-party plugin: pip install it, the host lists and runs it, uninstall and it is gone."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import SimpleITK as sitk

EXTERNAL = Path(__file__).resolve().parents[1] / "plugins" / "external"


def _pip(*args: str) -> None:
    subprocess.run(
        [sys.executable, "-m", "pip", "-q", *args], check=True, timeout=300, capture_output=True
    )


def _ribpath(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "ribpath.cli", *args], capture_output=True, text=True, timeout=300
    )


def _method_ids() -> set[str]:
    out = _ribpath("plugins", "--json")
    assert out.returncode == 0, out.stderr
    return {m["id"] for m in json.loads(out.stdout)["methods"]}


def test_install_list_run_uninstall(tmp_path):
    assert "example.bone-threshold" not in _method_ids()
    _pip("install", "--no-deps", "--no-build-isolation", str(EXTERNAL))
    try:
        assert "example.bone-threshold" in _method_ids()
        arr = np.full((16, 16, 16), -900, np.int16)
        arr[4:12, 6:10, 4:12] = 800
        sitk.WriteImage(sitk.GetImageFromArray(arr), str(tmp_path / "ct.nii.gz"))
        (tmp_path / "p.toml").write_text(
            '[[steps]]\nstage = "ct_extraction"\nmethod = "example.bone-threshold"\n'
        )
        out = _ribpath(
            "run",
            "--template",
            str(tmp_path / "ct.nii.gz"),
            "-o",
            str(tmp_path / "o"),
            "--pipeline",
            str(tmp_path / "p.toml"),
            "--json",
            str(tmp_path / "s.json"),
        )
        assert out.returncode == 0, out.stderr
        summary = json.loads((tmp_path / "s.json").read_text())
        stage = summary["stages"]["ct_extraction"]
        assert stage["method"] == "example.bone-threshold"
        assert stage["metrics"]["points"] == 8 * 4 * 8
        assert (tmp_path / "o" / "report.html").stat().st_size > 10_000
    finally:
        _pip("uninstall", "-y", "ribpath-example-plugin")
    assert "example.bone-threshold" not in _method_ids()
