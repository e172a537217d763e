"""alignment.sternum-pca lands the template's cartilages on the patient's at any pose."""

from __future__ import annotations

import functools

import numpy as np
import pytest
import pyvista as pv

from ribpath.errors import MethodError
from ribpath.pipeline import run_source
from ribpath.registry import Registry
from ribpath.scene import Scene, label_names, labelled_points
from tests.conftest import phantom_truth


@pytest.fixture(scope="module")
def registry() -> Registry:
    return Registry(only={"ribpath_phantom", "ribpath_align"})


def _align(registry, moving, fixed):
    m = registry.method("alignment.sternum-pca")
    out, _ = registry.run_method(
        m, {"moving": moving, "fixed": fixed}, registry.make_params(m, {}, "t"), "t"
    )
    return out


@functools.cache
def _patients() -> list[Scene]:
    """Six phantom patients at any yaw (their true surfaces and waypoints; made once)."""
    registry = Registry(only={"ribpath_phantom"})
    values = {"frames": 0, "yaw_deg": 180.0}
    return [run_source(registry, "phantom.patient", {"seed": s, **values}) for s in range(41, 47)]


def _errors(registry, observed) -> list[float]:
    """Mean waypoint error after alignment of one template onto six patients at any yaw, each
    seen as ``observed(true cartilage surface)``."""
    template = phantom_truth(40)
    moving = template.get("gt_cartilage_surface").data
    wp_t = template.get("gt_waypoints").data.positions
    errors = []
    for patient in _patients():
        out = _align(registry, moving, observed(patient.get("gt_cartilage_surface").data))
        wp_p = patient.get("gt_waypoints").data.positions
        errors.append(np.linalg.norm(out["transform"].apply(wp_t) - wp_p, axis=1).mean())
    return errors


@pytest.mark.parametrize("labelled", [True, False])
def test_any_yaw_and_tilt_is_found(registry, labelled):
    errors = _errors(registry, lambda s: s if labelled else pv.PolyData(np.asarray(s.points)))
    assert max(errors) < 20.0, errors


def _sternal_part(surface: pv.PolyData) -> pv.PolyData:
    """The sternal 60 % of each cartilage, labelled by side as a compounded cloud is."""
    keep = np.asarray(surface.point_data["fraction"]) < 0.6
    names = label_names(surface)
    sides = [{"L": 1, "R": 2}.get(names[v][0], 3) for v in surface.point_data["label"][keep]]
    return labelled_points(
        np.asarray(surface.points)[keep], np.array(sides), {1: "left", 2: "right", 3: "sternum"}
    )


def test_a_sweep_that_saw_the_sternal_part_of_each_cartilage_is_aligned(registry):
    """A partial cloud can be wider than tall where the template is taller than wide (its
    first two principal axes swap), and ICP can settle a cartilage level off: neither may
    leave the template a level or a quarter turn away."""
    errors = _errors(registry, _sternal_part)
    assert max(errors) < 10.0, errors


def test_tiny_or_broken_clouds_are_refused(registry):
    good = pv.PolyData(np.random.default_rng(0).normal(size=(100, 3)) * 30)
    with pytest.raises(MethodError, match="at least 10"):
        _align(registry, pv.PolyData(np.zeros((3, 3))), good)
    with pytest.raises(MethodError, match="NaN"):
        _align(registry, good, pv.PolyData(np.full((50, 3), np.nan)))


def test_a_template_of_the_costal_margin_alone_is_aligned_on_the_branches_it_has(registry):
    """A CT of the lower chest names only cartilages 6-12 (no sternum, none of 2-5): the
    alignment uses the branches the template has instead of failing on an empty cloud."""
    from tests.conftest import rotation

    rng = np.random.default_rng(2)
    pts = rng.normal(size=(600, 3)) * [45, 12, 25]
    labels = (pts[:, 0] > 0).astype(int) + 1  # LPS: +x is the patient's left
    moving = labelled_points(pts, labels, {1: "R7", 2: "L7"})
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = rotation(0, 0, 8), [12.0, -6.0, 9.0]
    moved = pts @ pose[:3, :3].T + pose[:3, 3]
    fixed = labelled_points(moved, labels, {1: "right", 2: "left"})
    t = _align(registry, moving, fixed)["transform"]
    assert np.abs(t.apply(pts) - moved).max() < 0.5


def test_a_sweep_whose_coverage_shifts_its_centroids_is_not_aligned_a_level_off(registry):
    """A sweep's lines beside the sternum also cross the ends of cartilages 1 and 6, and its
    lateral lines see cartilage 5 far longer than 2, so its left, right and sternum centroids
    sit up to a cartilage level from the template's. Nothing may pull the template that way.

    The clouds are a phantom pair's (cohort 30: template 3002's CT cloud, every third point;
    patient 3052's P_us from the true masks, every second point); ``truth.json`` is the rigid
    fit of the two true cartilage surfaces. A fit a level off lies about 25 mm from it."""
    import json
    from pathlib import Path

    data = Path(__file__).parent / "data" / "level-slide"
    moving = pv.read(data / "template_points.vtp")
    fixed = pv.read(data / "patient_points.vtp")
    truth = np.array(json.loads((data / "truth.json").read_text())["template_to_patient"])
    t = _align(registry, moving, fixed)["transform"]
    pts = np.asarray(moving.points)
    off = np.linalg.norm(t.apply(pts) - (pts @ truth[:3, :3].T + truth[:3, 3]), axis=1)
    assert off.mean() < 8.0, off.mean()


def test_a_partial_sweep_whose_lines_named_their_spaces_is_aligned_at_its_level(registry):
    """A sweep that saw only the sternal 45 % of each cartilage: the ladder of short pieces
    beside the sternum fits a level up or down about as well, and with sides alone the
    alignment settles a level off on these clouds. Where the sweep's
    lateral lines named the spaces they followed, P_us names each piece's cartilage (``L3``),
    and a fit a level off finds no partners.

    The clouds are a phantom pair's (development cohort 6: template 601's CT cloud, every third
    point; patient 651's P_us from the true masks, cut to the sternal 45 % of each cartilage,
    every second point); ``truth.json`` is the rigid fit of the two true cartilage surfaces."""
    import json
    from pathlib import Path

    data = Path(__file__).parent / "data" / "partial-levels"
    moving = pv.read(data / "template_points.vtp")
    fixed = pv.read(data / "patient_points.vtp")
    names = set(np.asarray(fixed.field_data["label_names"]).tolist())
    assert any(n.split(":")[1] in ("L2", "L3") for n in names)  # P_us names its levels
    truth = np.array(json.loads((data / "truth.json").read_text())["template_to_patient"])
    t = _align(registry, moving, fixed)["transform"]
    pts = np.asarray(moving.points)
    off = np.linalg.norm(t.apply(pts) - (pts @ truth[:3, :3].T + truth[:3, 3]), axis=1)
    assert off.mean() < 8.0, off.mean()


def _as_sweep_names(surface: pv.PolyData, points: np.ndarray) -> pv.PolyData:
    """``points`` (the surface's, moved) named by side as a compounded cloud names them."""
    names = label_names(surface)
    sides = [{"L": 1, "R": 2}.get(names[v][0], 3) for v in surface.point_data["label"]]
    return labelled_points(points, np.array(sides), {1: "left", 2: "right", 3: "sternum"})


@pytest.mark.parametrize("side", ["L", "R"])
def test_an_arch_that_sits_apart_from_the_other_is_fitted_on_its_own(registry, side):
    """A patient whose one costal arch is swung 10 degrees about the sternum against the
    template's (a wider costal angle on that side), at any pose: no rigid motion fits both
    arches, the alignment per arch does, the sternum between them included."""
    from tests.conftest import rotation

    template = phantom_truth(40)
    surface = template.get("gt_cartilage_surface").data
    pts = np.asarray(surface.points, float)
    names = label_names(surface)
    arch = np.array([names[v][0] == side for v in surface.point_data["label"]])
    sternum = np.array([names[v] == "sternum" for v in surface.point_data["label"]])
    hinge = pts[sternum].mean(axis=0)
    turn = rotation(0, 0, 10 if side == "L" else -10)
    bent = pts.copy()
    bent[arch] = (pts[arch] - hinge) @ turn.T + hinge
    pose = rotation(5, -8, 30)
    patient = bent @ pose.T + [20.0, -10.0, 15.0]
    fixed = _as_sweep_names(surface, patient)
    errors = {}
    for per_side in (True, False):
        m = registry.method("alignment.sternum-pca")
        params = registry.make_params(m, {"per_side": per_side}, "t")
        out, _ = registry.run_method(m, {"moving": surface, "fixed": fixed}, params, "t")
        errors[per_side] = np.linalg.norm(out["transform"].apply(pts) - patient, axis=1)
    assert errors[True].mean() < 0.6, errors[True].mean()
    assert errors[True][arch].mean() < 0.5, errors[True][arch].mean()
    assert errors[True][sternum].mean() < 0.6 * errors[False][sternum].mean()
    assert errors[False].mean() > 2 * errors[True].mean(), errors[False].mean()


def test_a_side_the_sweep_saw_no_cartilage_on_keeps_the_whole_chest_fit(registry):
    """A sweep whose left side holds only stray points (no cartilage there: a real sweep
    of a spine phantom has such a side) must not pull that side's own fit after a few chance
    pairs: the left side keeps the whole-chest fit, the right side is still refitted."""
    template = phantom_truth(40)
    surface = template.get("gt_cartilage_surface").data
    pts = np.asarray(surface.points, float)
    names = label_names(surface)
    left = np.array([names[v][0] == "L" for v in surface.point_data["label"]])
    rng = np.random.default_rng(3)
    patient = pts.copy()
    lo, hi = pts[left].min(axis=0), pts[left].max(axis=0)
    anterior = np.array([0.0, -40.0, 0.0])  # LPS: -y is anterior
    patient[left] = rng.uniform(lo, hi, (left.sum(), 3)) + anterior
    patient[~left] += rng.normal(0, 0.5, ((~left).sum(), 3))
    out = _align(registry, surface, _as_sweep_names(surface, patient))
    d = out["diagnostics"]
    assert d["side_support"]["left"] < 0.5 <= d["side_support"]["right"]
    assert d["side_shift_mm"]["left"] == 0.0 and d["side_shift_mm"]["right"] > 0.0
