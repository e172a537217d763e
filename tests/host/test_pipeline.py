"""Pipeline runner: steps in order, overrides, provenance, and failures that keep earlier work."""

from __future__ import annotations

import numpy as np
import pytest
import SimpleITK as sitk

from ribpath.errors import MethodError, ParamsError, PipelineError
from ribpath.pipeline import Runner, apply_overrides, load_pipeline
from ribpath.registry import Registry
from ribpath.scene import Node, Scene
from tests.plugins.fake_plugins import BASIC, BROKEN

PIPELINE = """
name = "test"
[[steps]]
stage = "ct_extraction"
method = "ct.test-threshold"
params = { threshold_hu = 500 }
[[steps]]
stage = "path_planning"
method = "path.test-centroid"
[[steps]]
stage = "registration"
method = "registration.icp"
"""


@pytest.fixture
def registry():
    return Registry(
        only={"ribpath_reg_icp"}, exclude=set(), plugins={"basic": BASIC, "broken": BROKEN}
    )


def _ct() -> sitk.Image:
    arr = np.full((20, 20, 20), -800, np.int16)
    arr[5:15, 8:12, 6:14] = 900
    img = sitk.GetImageFromArray(arr)
    img.SetSpacing((2.0, 2.0, 2.0))
    return img


def _scene() -> Scene:
    from tests.conftest import make_scene

    patient = make_scene().get("cartilage_points").data.copy()
    return Scene(
        [Node("ct", "image", _ct(), "template"), Node("us_points", "points", patient, "patient")]
    )


def _config(tmp_path, text=PIPELINE):
    p = tmp_path / "p.toml"
    p.write_text(text)
    return load_pipeline(p)


def test_steps_run_in_order_with_provenance_and_saved_scene(registry, tmp_path):
    scene = _scene()
    # the two clouds are far apart: ICP needs a wide enough gate to find correspondences
    sets = ["ct_extraction.threshold_hu=800", "registration.max_correspondence_mm=500"]
    config = apply_overrides(_config(tmp_path), sets)
    records = Runner(registry, config).run(scene, tmp_path / "out")
    assert [r.step for r in records] == ["ct_extraction", "path_planning", "registration"]
    node = scene.get("cartilage_points")
    assert node.provenance.method == "ct.test-threshold"
    assert node.provenance.params["threshold_hu"] == 800
    assert node.provenance.inputs == ["ct"]
    assert records[0].metrics["voxels"] == 10 * 4 * 8
    saved = Scene.load(tmp_path / "out")
    assert {"cartilage_points", "template_waypoints", "transform", "registered_points"} <= set(
        saved.ids
    )
    assert saved.get("transform").meta == {"from": "template", "to": "patient"}


def test_until_stops_after_the_stage(registry, tmp_path):
    records = Runner(registry, _config(tmp_path), until="path_planning").run(_scene())
    assert [r.stage for r in records] == ["ct_extraction", "path_planning"]


def test_a_failing_step_keeps_earlier_results_and_names_the_step(registry, tmp_path):
    config = apply_overrides(_config(tmp_path), methods={"registration": "registration.raises"})
    scene = _scene()
    with pytest.raises(MethodError, match="step 'registration'.*'broken'.*boom"):
        Runner(registry, config).run(scene, tmp_path / "out")
    saved = Scene.load(tmp_path / "out")
    assert "template_waypoints" in saved and "transform" not in saved


def test_everything_is_checked_before_anything_runs(registry, tmp_path):
    with pytest.raises(PipelineError, match="step 'registration': no method 'registration.nope'"):
        Runner(
            registry,
            apply_overrides(_config(tmp_path), methods={"registration": "registration.nope"}),
        )
    with pytest.raises(ParamsError, match="ct_extraction.threshold_hu"):
        Runner(registry, apply_overrides(_config(tmp_path), ["ct_extraction.threshold_hu=-5000"]))
    with pytest.raises(ParamsError, match="no step 'ct'"):
        apply_overrides(_config(tmp_path), ["ct.threshold_hu=1"])
    with pytest.raises(PipelineError, match="--until 'nowhere'"):
        Runner(registry, _config(tmp_path), until="nowhere")


def test_missing_input_names_the_node_and_its_maker_before_any_step_runs(registry, tmp_path):
    scene = Scene([Node("ct", "image", _ct(), "template")])
    with pytest.raises(
        PipelineError, match="needs node 'us_points' \\(made by stage 'compounding'\\)"
    ):
        Runner(registry, _config(tmp_path)).run(scene, tmp_path / "out")
    assert scene.ids == ["ct"]  # the CT step did not run first
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("steps = [", "malformed TOML"),
        ("[[steps]]\nstage = 'registration'", "steps.0.method"),
        ("[[steps]]\nstage = 'warp'\nmethod = 'a.b'", "unknown stage 'warp'"),
    ],
)
def test_bad_pipeline_files_are_refused(tmp_path, text, message):
    with pytest.raises(PipelineError, match=message):
        _config(tmp_path, text)


def test_default_pipeline_covers_the_chain():
    from ribpath.stages import CHAIN

    assert [s.stage for s in load_pipeline().steps] == CHAIN


def test_the_benchmarks_no_transition_ends_pipeline_is_the_default_but_that_setting():
    from pathlib import Path

    path = Path(__file__).parents[2] / "benchmarks" / "pipelines" / "no-transition-ends.toml"
    want = apply_overrides(load_pipeline(), ["compounding.transition_ends=false"])
    assert load_pipeline(path).steps == want.steps
