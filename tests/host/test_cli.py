"""The command line: contract commands work, bad input gives one line and a non-zero exit."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from ribpath.cli import main
from ribpath.scene import Scene


def ribpath(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "ribpath.cli", *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )


@pytest.mark.parametrize("args", [["--version"], ["--help"], ["plugins", "--json"]])
def test_listing_commands_load_no_heavy_toolkit(args):
    """Plugins declare their methods; their code (torch, open3d, dask, VTK) loads on use."""
    probe = (
        "import sys\nfrom ribpath.cli import main\ntry:\n    main(sys.argv[1:])\n"
        "except SystemExit:\n    pass\n"
        "heavy = ('torch', 'open3d', 'dask', 'vtk', 'SimpleITK', 'sklearn')\n"
        "print('LOADED', [m for m in heavy if m in sys.modules], file=sys.stderr)"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe, *args], capture_output=True, text=True, timeout=120
    )
    assert "LOADED []" in out.stderr, out.stderr[-500:]


def test_plugins_json_lists_builtin_methods():
    out = ribpath("plugins", "--json")
    assert out.returncode == 0, out.stderr
    methods = {m["id"]: m for m in json.loads(out.stdout)["methods"]}
    icp = methods["registration.icp"]
    assert icp["stage"] == "registration" and icp["plugin"] == "ribpath_reg_icp" and icp["version"]
    bounds = {p["name"]: p for p in icp["params"]}["max_iterations"]["bounds"]
    assert bounds == {"ge": 1, "le": 10000}


def test_register_any_two_point_files(tmp_path):
    rng = np.random.default_rng(0)
    fixed = rng.normal(size=(500, 3)) * [40, 20, 60]
    angle = np.radians(4)
    r = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
    moving = (fixed - [2, 1, 0]) @ r
    np.save(tmp_path / "moving.npy", moving)
    np.savetxt(tmp_path / "fixed.txt", fixed)
    code = main(
        [
            "register",
            str(tmp_path / "moving.npy"),
            str(tmp_path / "fixed.txt"),
            "--method",
            "registration.icp",
            "-o",
            str(tmp_path / "out"),
            "--json",
            str(tmp_path / "r.json"),
        ]
    )
    assert code == 0
    summary = json.loads((tmp_path / "r.json").read_text())
    assert summary["points_moving"] == summary["points_fixed"] == 500
    assert {"seconds", "iterations"} <= set(summary)
    scene = Scene.load(tmp_path / "out")
    moved = scene.get("registered_points").data.points
    assert np.abs(moved - fixed).max() < 1e-3  # exact correspondences: ICP recovers the pose


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (
            ["register", "nope.txt", "nope.txt", "--method", "registration.icp", "-o", "x"],
            "nope.txt: no such file",
        ),
        (
            ["register", "a.txt", "b.txt", "--method", "registration.nope", "-o", "x"],
            "no method 'registration.nope'",
        ),
        (["validate", "not-here"], "not a scene folder"),
        (["run", "--template", "not-here", "-o", "x"], "not-here: no such file or folder"),
        (["run", "--template", "ct.nrrd", "-o", "x", "--until", "nowhere"], "--until 'nowhere'"),
        (["run", "--template", "ct.nrrd", "-o", "x", "--set", "bad"], "expected STEP.PARAM=VALUE"),
        (["report", "not-here", "-o", "r.html"], "not a scene folder"),
        (["register", "a.txt"], "the following arguments are required"),
    ],
)
def test_bad_input_gives_one_line_and_nonzero_exit(tmp_path, args, message):
    import SimpleITK as sitk

    ct = np.full((4, 4, 4), -1000, np.int16)  # a CT in HU: air and a bright voxel
    ct[2, 2, 2] = 900
    sitk.WriteImage(sitk.GetImageFromArray(ct), str(tmp_path / "ct.nrrd"))
    out = subprocess.run(
        [sys.executable, "-m", "ribpath.cli", *args],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=120,
    )
    assert out.returncode != 0
    lines = [ln for ln in out.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, out.stderr
    assert message in lines[0]


def test_run_refuses_a_method_of_the_wrong_stage(tmp_path):
    import SimpleITK as sitk

    arr = np.full((20, 20, 20), -800, np.int16)
    arr[5:15, 8:12, 6:14] = 900
    sitk.WriteImage(sitk.GetImageFromArray(arr), str(tmp_path / "ct.nrrd"))
    (tmp_path / "p.toml").write_text(
        '[[steps]]\nstage = "ct_extraction"\nmethod = "registration.icp"\n'
    )
    out = ribpath(
        "run",
        "--template",
        str(tmp_path / "ct.nrrd"),
        "-o",
        str(tmp_path / "o"),
        "--pipeline",
        str(tmp_path / "p.toml"),
    )
    assert out.returncode == 1
    assert "implements stage 'registration', not 'ct_extraction'" in out.stderr


def test_validate_a_good_scene(tmp_path):
    from tests.conftest import make_scene

    make_scene().save(tmp_path / "s")
    out = ribpath("validate", str(tmp_path / "s"))
    assert out.returncode == 0 and "valid scene, 10 nodes" in out.stdout


def test_commands_without_their_plugin_say_so():
    out = ribpath("--plugins=-ribpath_phantom", "benchmark", "--templates", "1")
    assert out.returncode == 1 and "no method 'phantom.template' is installed" in out.stderr
    out = ribpath("benchmark", "--methods", "registration.nope")
    assert out.returncode == 1 and "registration.nope" in out.stderr


def test_run_on_template_and_patient_scenes_with_a_swapped_method(tmp_path):
    from ribpath.scene import Node, Scene, labelled_points

    rng = np.random.default_rng(5)
    pts = rng.normal(size=(400, 3)) * [50, 10, 70]
    cloud = labelled_points(pts, np.zeros(400), {0: "sternum"})
    Scene(
        [
            Node("cartilage_points", "points", cloud, "template"),
            Node("gt_waypoints", "path", _path(pts[:3]), "template"),
        ]
    ).save(tmp_path / "t")
    Scene(
        [
            Node("us_points", "points", cloud.copy(), "patient"),
            Node("gt_waypoints", "path", _path(pts[:3] + 1), "patient"),
        ]
    ).save(tmp_path / "p")
    (tmp_path / "p.toml").write_text('[[steps]]\nstage = "registration"\nmethod = "x.y"\n')
    out = ribpath(
        "run",
        "--template",
        str(tmp_path / "t"),
        "--patient",
        str(tmp_path / "p"),
        "-o",
        str(tmp_path / "o"),
        "--pipeline",
        str(tmp_path / "p.toml"),
        "--registration",
        "registration.icp",
        "--set",
        "registration.max_iterations=5",
        "--json",
        str(tmp_path / "s.json"),
    )
    assert out.returncode == 0, out.stderr
    scene = Scene.load(tmp_path / "o" / "scene")
    assert {"template_gt_waypoints", "gt_waypoints", "transform"} <= set(scene.ids)
    assert scene.get("transform").provenance.params["max_iterations"] == 5
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["stages"]["registration"]["method"] == "registration.icp"
    assert summary["path_error_mm"] is None  # no evaluation step in this pipeline


def test_plugins_flag_leaves_a_plugin_out():
    out = ribpath("--plugins=-ribpath_reg_icp", "plugins", "--json")
    assert out.returncode == 0, out.stderr
    plugins = {m["plugin"] for m in json.loads(out.stdout)["methods"]}
    assert plugins and "ribpath_reg_icp" not in plugins


def _path(points):
    from ribpath.scene import Path as WPath
    from ribpath.scene import Waypoint

    return WPath([Waypoint(f"W{i}", p) for i, p in enumerate(points)])
