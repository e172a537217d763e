"""The plugin guide, followed literally: its files make a plugin that installs and runs."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyvista as pv

from ribpath.scene import Node, Scene

GUIDE = Path(__file__).resolve().parents[2] / "docs" / "plugin-guide.md"
FILE_BLOCK = re.compile(r"<!-- file: (?P<name>\S+) -->\n```\w*\n(?P<body>.*?)```", re.DOTALL)


def _ribpath(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "ribpath.cli", *args], capture_output=True, text=True, timeout=300
    )


def _pip(*args: str) -> None:
    subprocess.run(
        [sys.executable, "-m", "pip", "-q", *args], check=True, timeout=300, capture_output=True
    )


def _cloud(points: np.ndarray, labels: bool) -> pv.PolyData:
    cloud = pv.PolyData(points)
    if labels:
        cloud.point_data["label"] = np.ones(len(points), np.int32)
        cloud.field_data["label_names"] = np.array(["1:L1"])
    return cloud


def test_the_guide_s_plugin_installs_lists_registers_and_runs(tmp_path):
    files = {m["name"]: m["body"] for m in FILE_BLOCK.finditer(GUIDE.read_text())}
    assert set(files) == {
        "ribpath-centroid/pyproject.toml",
        "ribpath-centroid/ribpath_centroid/__init__.py",
        "ribpath-centroid/ribpath_centroid/method.py",
    }
    for name, body in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(body)
    rng = np.random.default_rng(0)
    template = rng.normal(0, 20, (400, 3))
    shift = np.array([12.0, -7.0, 3.0])
    np.savetxt(tmp_path / "moving.txt", template)
    np.savetxt(tmp_path / "fixed.txt", template + shift)
    _pip("install", "--no-deps", "--no-build-isolation", str(tmp_path / "ribpath-centroid"))
    try:
        listed = json.loads(_ribpath("plugins", "--json").stdout)
        assert "registration.centroid" in {m["id"] for m in listed["methods"]}

        out = _ribpath(
            "register",
            str(tmp_path / "moving.txt"),
            str(tmp_path / "fixed.txt"),
            "--method",
            "registration.centroid",
            "-o",
            str(tmp_path / "reg"),
            "--json",
            str(tmp_path / "reg.json"),
        )
        assert out.returncode == 0, out.stderr
        moved = Scene.load(tmp_path / "reg").get("registered_points").data
        assert np.abs(np.asarray(moved.points) - (template + shift)).max() < 1e-6

        t, p = Scene(), Scene()
        t.add(Node("cartilage_points", "points", _cloud(template, True), "template"))
        p.add(Node("us_points", "points", _cloud(template + shift, True), "patient"))
        t.save(tmp_path / "t")
        p.save(tmp_path / "p")
        (tmp_path / "pipe.toml").write_text(
            '[[steps]]\nstage = "registration"\nmethod = "registration.icp"\n'
        )
        out = _ribpath(
            "run",
            "--template",
            str(tmp_path / "t"),
            "--patient",
            str(tmp_path / "p"),
            "--pipeline",
            str(tmp_path / "pipe.toml"),
            "--registration",
            "registration.centroid",
            "-o",
            str(tmp_path / "run"),
            "--json",
            str(tmp_path / "run.json"),
        )
        assert out.returncode == 0, out.stderr
        stage = json.loads((tmp_path / "run.json").read_text())["stages"]["registration"]
        assert stage["method"] == "registration.centroid"
        assert abs(stage["diagnostics"]["shift_mm"] - np.linalg.norm(shift)) < 1e-6
    finally:
        _pip("uninstall", "-y", "ribpath-centroid")
