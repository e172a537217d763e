"""Path planning, transfer and its safety flags, evaluation, and the cohort benchmark."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial import cKDTree

from ribpath.errors import RibpathError
from ribpath.pipeline import run_source
from ribpath.registry import Registry
from ribpath.scene import LinearTransform, Path, label_names, labelled_points
from ribpath_path.params import TransferParams
from ribpath_path.transfer import UNSAFE
from tests.conftest import phantom_truth

SEED = 7


@pytest.fixture(scope="module")
def registry() -> Registry:
    return Registry(only={"ribpath_phantom", "ribpath_path"})


@pytest.fixture(scope="module")
def subject(registry):
    """One subject as template (body frame) and as patient (robot frame): the same anatomy,
    so the true template -> patient map is the patient's pose."""
    template = phantom_truth(SEED)
    patient = run_source(registry, "phantom.patient", {"seed": SEED, "frames": 0})
    return template, patient, LinearTransform(np.array(patient.get("gt_anatomy").data["pose"]))


def _run(registry, method_id, inputs, **values):
    method = registry.method(method_id)
    out, _ = registry.run_method(method, inputs, registry.make_params(method, values, "t"), "t")
    return out


def outside_notches(surface):
    """Which points of the true surface lie outside the sternal notches, where the sternum's
    edge hides each cartilage's end."""
    from ribpath_phantom.method import make_anatomy
    from ribpath_phantom.truth import visible_start

    anatomy = make_anatomy(SEED)
    labels = np.asarray(surface.point_data["label"])
    keep = np.ones(len(labels), bool)
    for value, name in label_names(surface).items():
        if name != "sternum":
            start = visible_start(anatomy, anatomy.tubes[f"cartilage_{name}"])
            keep &= ~((labels == value) & (surface.point_data["fraction"] < start))
    return keep


def front_face(surface):
    """What P_ct holds of the true surface: the front face, outside the sternal notches."""
    from ribpath_ct.extract import facing_part

    labels = np.asarray(surface.point_data["label"])
    keep = facing_part(surface, np.array([0.0, -1.0, 0.0]), 60.0) & outside_notches(surface)
    return labelled_points(np.asarray(surface.points)[keep], labels[keep], label_names(surface))


def _plan(registry, template):
    return _run(
        registry,
        "path.intercostal",
        {
            "cartilage_points": front_face(template.get("gt_cartilage_surface").data),
            "gt_waypoints": template.get("gt_waypoints").data,
        },
    )


def test_planning_follows_the_protocol_the_truth_is_defined_by(registry, subject):
    template, _, _ = subject
    out = _plan(registry, template)
    path, truth = out["waypoints"], template.get("gt_waypoints").data.by_id()
    assert sorted(w.id for w in path.waypoints) == sorted(truth)
    for w in path.waypoints:
        t = truth[w.id]
        assert (w.side, w.space) == (t.side, t.space)
        assert np.linalg.norm(w.position - t.position) < 3.0, w.id
        assert w.direction @ t.direction > 0.9, w.id  # the beam goes into the body
        assert abs(w.direction @ np.array(w.attrs["aperture"])) < 1e-6
        assert np.array(w.attrs["aperture"]) @ np.array(t.attrs["aperture"]) > 0.85, w.id
    assert out["metrics"]["planning_error_mean_mm"] < 1.5


def test_a_partial_template_is_planned_on_the_spaces_in_view(registry, subject):
    """Only the right cartilages 3-5 in view (renamed 8-10, as a CT of the costal margin
    names them): the spaces between consecutive cartilages in view are planned, each in the
    gap between its two cartilages; a template with no such pair is refused in one line."""
    template, _, _ = subject
    cloud = front_face(template.get("gt_cartilage_surface").data)
    names, labels = label_names(cloud), np.asarray(cloud.point_data["label"])
    rename = {"R3": "R8", "R4": "R9", "R5": "R10"}
    keep = np.isin(labels, [v for v, n in names.items() if n in rename])
    partial = labelled_points(
        cloud.points[keep], labels[keep], {v: rename[n] for v, n in names.items() if n in rename}
    )
    path = _run(registry, "path.intercostal", {"cartilage_points": partial}, waypoints=2)
    truth = template.get("gt_waypoints").data.by_id()
    got = {w.id: w for w in path["waypoints"].waypoints}
    assert sorted(got) == ["R89-1", "R89-2", "R910-1", "R910-2"]
    for space, true_space in (("8-9", "3-4"), ("9-10", "4-5")):
        mine = np.array([w.position for w in got.values() if w.space == space])
        true = np.array(
            [t.position for t in truth.values() if t.space == true_space and t.side == "R"]
        )
        assert np.abs(mine[:, 2].mean() - true[:, 2].mean()) < 6.0  # between the same two bones
    lone = labelled_points(
        cloud.points[keep][:500], labels[keep][:500], {int(labels[keep][0]): "R8"}
    )
    with pytest.raises(RibpathError, match="no intercostal space in view") as err:
        _run(registry, "path.intercostal", {"cartilage_points": lone})
    assert "\n" not in str(err.value)


def swept_face(patient, keep=None):
    """What a sweep sees of the patient's true surface: the face towards the probe (the
    template's front, posed), optionally only the points ``keep``."""
    from ribpath_ct.extract import facing_part

    surface = patient.get("gt_cartilage_surface").data
    pose = np.array(patient.get("gt_anatomy").data["pose"])
    mask = facing_part(surface, pose[:3, :3] @ [0.0, -1.0, 0.0], 60.0)
    if keep is not None:
        mask &= keep
    labels = np.asarray(surface.point_data["label"])
    return labelled_points(np.asarray(surface.points)[mask], labels[mask], label_names(surface))


def _sternal_half(patient):
    """What a sweep of the sternal half of each cartilage sees (and the sternum)."""
    surface = patient.get("gt_cartilage_surface").data
    names = {n: v for v, n in label_names(surface).items()}
    half = np.asarray(surface.point_data["fraction"]) < 0.5
    half |= np.asarray(surface.point_data["label"]) == names["sternum"]
    return swept_face(patient, half)


def _transfer(registry, template, patient, transform, fixed=None, **values):
    return _run(
        registry,
        "transfer.local-rigid",
        {
            "waypoints": _plan(registry, template)["waypoints"],
            "moving": front_face(template.get("gt_cartilage_surface").data),
            "transform": transform,
            "fixed": swept_face(patient) if fixed is None else fixed,
        },
        **values,
    )


def _evaluate(registry, patient, path):
    return _run(
        registry,
        "evaluation.ground-truth",
        {
            "waypoints": path,
            "gt_waypoints": patient.get("gt_waypoints").data,
            "gt_surface": patient.get("gt_cartilage_surface").data,
        },
    )["table"]


def test_the_true_map_transfers_every_waypoint_safe_and_in_the_window(registry, subject):
    template, patient, truth_map = subject
    out = _transfer(registry, template, patient, truth_map)
    assert all(w.safe for w in out["waypoints"].waypoints), out["diagnostics"]
    assert out["metrics"]["fit_rms_mean_mm"] < 1e-6
    residual = out["diagnostics"]["residual_mm"]  # the template explains the sweep's cloud
    assert residual["all"] < 1.0 and residual["L2"] < 1.0 and residual["sternum"] < 1.0
    table = _evaluate(registry, patient, out["waypoints"])
    assert table["path_error_mm"]["mean"] < 1.5  # the planning error alone
    assert table["in_window_rate"] == 1.0
    assert table["truth_in_window_rate"] == 1.0


def test_the_evaluation_reports_how_many_true_waypoints_are_themselves_in_the_window(
    registry, subject
):
    """The ceiling a perfect registration reaches: a true waypoint the planning rule put over
    bone counts against the truth's own share, the path that is the truth reaches it, and a
    path that puts one more waypoint on bone misses one of the waypoints whose truth is in."""
    _, patient, _ = subject
    truth = patient.get("gt_waypoints").data.waypoints
    surface = patient.get("gt_cartilage_surface").data
    bone = np.asarray(surface.points)

    def on_bone(w):
        return replace(w, position=bone[np.argmin(np.linalg.norm(bone - w.position, axis=1))])

    planned = Path([on_bone(truth[0]), *truth[1:]])  # a true waypoint the rule put on bone
    worse = Path([planned.waypoints[0], on_bone(truth[1]), *truth[2:]])
    n = len(truth)
    for path, inside, where_truth_is in ((planned, n - 1, 1.0), (worse, n - 2, (n - 2) / (n - 1))):
        table = _run(
            registry,
            "evaluation.ground-truth",
            {"waypoints": path, "gt_waypoints": planned, "gt_surface": surface},
        )["table"]
        assert table["truth_in_window_rate"] == pytest.approx((n - 1) / n)
        assert table["in_window_rate"] == pytest.approx(inside / n)
        assert table["in_window_where_truth_is_rate"] == pytest.approx(where_truth_is)


def test_a_bad_transform_gets_every_waypoint_off_the_window_flagged(registry, subject):
    template, patient, truth_map = subject
    shift = np.eye(4)
    shift[2, 3] = 7.0  # 7 mm head-wards in the body frame: onto the cartilage above
    bad = LinearTransform(truth_map.matrix @ shift)
    out = _transfer(registry, template, patient, bad)
    table = _evaluate(registry, patient, out["waypoints"])
    assert table["outside_window"] >= 6
    assert table["outside_flagged"] == table["outside_window"]
    unsafe = [w for w in out["waypoints"].waypoints if w.safe is False]
    assert all(UNSAFE & set(w.attrs["flags"]) for w in unsafe)  # each says why


def _with_points(face, extra):
    """The cloud ``face`` with the points ``extra`` added, labelled as its first point."""
    return labelled_points(
        np.concatenate([face.points, extra]),
        np.concatenate(
            [face.point_data["label"], np.full(len(extra), face.point_data["label"][0])]
        ),
        label_names(face),
    )


def test_observed_bone_in_the_beam_beside_its_centre_line_flags_the_waypoint(registry, subject):
    """A piece of cartilage edge the sweep shows in the beam a few millimetres beside the
    probe's centre line: too little of the aperture to count as a shadow, but the bone's unseen
    depth lies there, so the waypoint is unsafe; the same piece outside the beam changes
    nothing."""
    from ribpath_path.window import probe_frame

    template, patient, truth_map = subject
    face = swept_face(patient)
    first = _transfer(registry, template, patient, truth_map)["waypoints"].waypoints[0]
    frame = probe_frame(first.direction, np.asarray(first.attrs["aperture"]))
    spacing = np.median(cKDTree(face.points).query(face.points, k=2)[0][:, 1])
    u, w = np.meshgrid(np.arange(5.0, 8.0, spacing), np.arange(4.0, 28.0, spacing))
    for offset, flagged in ((0.5, True), (12.0, False)):  # in the beam slab / well beside it
        edge = first.position + np.outer(u.ravel(), frame[0]) + offset * frame[1]
        edge = edge + np.outer(w.ravel(), frame[2])
        cloud = _with_points(face, edge)
        w0 = _transfer(registry, template, patient, truth_map, cloud)["waypoints"].waypoints[0]
        assert w0.attrs["shadow"] <= 0.3 and w0.attrs["centre_clear"]  # no shadow check fires
        assert ("central_bone" in w0.attrs["flags"]) is flagged, w0.attrs
        assert w0.safe is not flagged


def test_a_waypoint_the_sweep_shows_shadowed_moves_along_its_space_into_the_window(
    registry, subject
):
    """Bone the sweep shows under the medial end of a waypoint's aperture, beyond its central
    half: too much of the aperture shadowed. The transfer moves the waypoint out along its
    space, by the least that clears the shadow and within ``search_mm``, and it is safe there;
    without the search it stays flagged, and where the sweep shows it in its window it never
    moves. A cartilage edge in the beam beside the centre line (``central_bone``) is no shadow:
    a move along the space would only step past the edge the sweep saw, whose unseen depth the
    beam still grazes, so that waypoint stays where it is, flagged."""
    from ribpath_path.window import probe_frame

    template, patient, truth_map = subject
    face = swept_face(patient)
    plain = _transfer(registry, template, patient, truth_map)["waypoints"].waypoints
    assert not any("search_mm" in w.attrs for w in plain)
    i = next(k for k, w in enumerate(plain) if w.id == "L45-2")
    at = plain[i]
    frame = probe_frame(at.direction, np.asarray(at.attrs["aperture"]))
    spacing = np.median(cKDTree(face.points).query(face.points, k=2)[0][:, 1])
    sternum = {n: v for v, n in label_names(face).items()}["sternum"]

    def with_bone(u0: float, u1: float, v0: float, v1: float):
        """The face plus a block of bone in the probe's frame: along the aperture u0..u1,
        across it v0..v1, 8-20 mm along the beam."""
        u, v, d = np.meshgrid(
            np.arange(u0, u1, spacing), np.arange(v0, v1, spacing / 2), np.arange(8, 20, spacing)
        )
        bone = at.position + np.stack([u.ravel(), v.ravel(), d.ravel()], 1) @ frame
        return labelled_points(
            np.concatenate([face.points, bone]),
            np.concatenate([face.point_data["label"], np.full(len(bone), sternum)]),
            label_names(face),
        )

    def carried(cloud, reach: float):
        out = _transfer(
            registry, template, patient, truth_map, cloud, max_shadow=0.2, search_mm=reach
        )
        return out["waypoints"].waypoints[i]

    shadowing = with_bone(-30.0, -10.5, -2.0, 2.01)
    kept, moved = (carried(shadowing, reach) for reach in (0.0, 3.0))
    assert "shadowed" in kept.attrs["flags"] and not kept.safe
    step = (moved.position - kept.position) @ frame.T
    assert 0 < step[0] <= 3.0 and np.allclose(step[1:], 0, atol=1e-4)  # out along the space
    assert moved.attrs["search_mm"] == pytest.approx(step[0], abs=1e-3)
    assert moved.safe and moved.attrs["shadow"] <= 0.2
    short = carried(shadowing, step[0] - 0.5)
    assert not short.safe and "search_mm" not in short.attrs  # the least move that clears it
    edge = carried(with_bone(8.5, 9.5, 2.6, 3.4), 3.0)  # 1.5 mm along would step past it
    assert edge.attrs["flags"] == ["central_bone"] and "search_mm" not in edge.attrs


def test_a_speck_of_false_cartilage_in_the_beam_is_no_bone(registry, subject):
    """Five points over 2 mm in the beam slab, apart from any cartilage: a speck a few frames'
    false cartilage leaves in P_us. The window check does not count it (it would flag a
    waypoint truly in the window) when told to count pieces of 20 points or more only."""
    from ribpath_path.window import probe_frame

    template, patient, truth_map = subject
    face = swept_face(patient)
    first = _transfer(registry, template, patient, truth_map)["waypoints"].waypoints[0]
    frame = probe_frame(first.direction, np.asarray(first.attrs["aperture"]))
    speck = first.position + np.outer(np.linspace(-1.0, 1.0, 5), frame[0]) + 6.0 * frame[2]
    cloud = _with_points(face, speck)
    assert TransferParams().min_piece_points == 1  # every point counts unless told
    for least, flagged in ((1, True), (20, False)):
        out = _transfer(registry, template, patient, truth_map, cloud, min_piece_points=least)
        w0 = out["waypoints"].waypoints[0]
        assert (not w0.attrs["centre_clear"]) is flagged, w0.attrs
        assert w0.safe is not flagged, w0.attrs


def test_specks_go_from_the_window_check_at_any_sampling_of_the_cloud():
    """Pieces are linked at two of the cloud's own spacings: a cloud sampled 3 mm apart is one
    piece, not specks; beside a 1 mm sheet, five points 6 mm off go and the sheet stays."""
    from ribpath_path.transfer import on_pieces

    def sheet(step: float) -> np.ndarray:
        u, v = np.meshgrid(np.arange(0.0, 30.0, step), np.arange(0.0, 30.0, step))
        return np.stack([u.ravel(), v.ravel(), np.zeros(u.size)], 1)

    assert on_pieces(sheet(3.0), 20).all()
    speck = np.array([[15.0, 15.0, 6.0]]) + np.outer(np.linspace(0, 1, 5), [1.0, 0, 0])
    kept = on_pieces(np.concatenate([sheet(1.0), speck]), 20)
    assert kept[:-5].all() and not kept[-5:].any()
    assert on_pieces(np.concatenate([sheet(1.0), speck]), 1).all()


def test_the_transfer_puts_each_waypoint_where_the_sweep_shows_its_space(registry, subject):
    """A registration 2.5 mm head-wards of the truth: the sweep shows both bounding cartilages
    near each waypoint, so the transfer moves it back across the space (and in depth), but
    never along it, which the sweep's fronts of elongated cartilages cannot tell; without the
    patient's points near a cartilage it stays where the registration put it."""
    from ribpath_path.window import probe_frame

    template, patient, truth_map = subject
    shift = np.eye(4)
    shift[2, 3] = 2.5
    off = LinearTransform(truth_map.matrix @ shift)
    true = patient.get("gt_waypoints").data.by_id()

    def errors(path):
        out = []
        for w in path.waypoints:
            frame = probe_frame(w.direction, np.asarray(w.attrs["aperture"]))
            out.append(frame @ (w.position - true[w.id].position))
        return np.array(out)

    inputs = {
        "waypoints": _plan(registry, template)["waypoints"],
        "moving": front_face(template.get("gt_cartilage_surface").data),
        "transform": off,
        "fixed": swept_face(patient),
    }
    fixed = {"slide_mm": 0.0, "search_mm": 0.0}  # the refinement's move alone
    kept = _run(registry, "transfer.local-rigid", inputs, refine_mm=0.0, **fixed)["waypoints"]
    moved = _run(registry, "transfer.local-rigid", inputs, **fixed)["waypoints"]
    before, after = errors(kept), errors(moved)
    assert all("shift_mm" in w.attrs for w in moved.waypoints)
    assert np.allclose(after[:, 0], before[:, 0], atol=1e-6)  # nothing along the space
    assert np.abs(after[:, 1]).mean() < 0.5 * np.abs(before[:, 1]).mean()  # across it
    assert np.linalg.norm(after, axis=1).mean() < np.linalg.norm(before, axis=1).mean() - 0.5
    for w, k in zip(moved.waypoints, kept.waypoints, strict=True):  # moved off P_us bone
        assert ("refined_off_bone" in w.attrs["flags"]) == ("over_bone" in k.attrs["flags"])
    # a graze or shadow the registration left, cleared by the refinement, is no false alarm
    assert any(w.safe and not k.safe for w, k in zip(moved.waypoints, kept.waypoints, strict=True))
    surface = patient.get("gt_cartilage_surface").data
    keep = (
        np.asarray(surface.point_data["label"])
        != {n: v for v, n in label_names(surface).items()}["L3"]
    )
    unseen = _run(
        registry,
        "transfer.local-rigid",
        {**inputs, "fixed": swept_face(patient, keep)},
        **fixed,
    )["waypoints"]
    for w, k in zip(unseen.waypoints, kept.waypoints, strict=True):
        if w.side == "L" and "3" in w.space:  # one bounding cartilage unseen: left as it was
            assert "shift_mm" not in w.attrs and np.allclose(w.position, k.position)


def _along_errors(path, patient):
    """Each waypoint's error along its space (mm, + away from the sternum)."""
    true = patient.get("gt_waypoints").data.by_id()
    return np.array(
        [
            np.asarray(w.attrs["aperture"]) @ (w.position - true[w.id].position)
            for w in path.waypoints
        ]
    )


def _sternum_middle(template) -> np.ndarray:
    """The mean of the template's true sternum points (mm, body frame)."""
    surface = template.get("gt_cartilage_surface").data
    names = {n: v for v, n in label_names(surface).items()}
    labels = np.asarray(surface.point_data["label"])
    return np.asarray(surface.points)[labels == names["sternum"]].mean(axis=0)


def test_waypoints_move_out_along_cartilages_the_sweep_shows_longer(registry, subject):
    """A registration that leaves every cartilage 12 % short (the template shrunk left-right
    about its midline) puts the waypoints medial of the truth. The sweep shows the cartilages
    reaching farther, so each waypoint moves out by its share of what the registration left
    off, and the error along the spaces falls by half; a sweep that saw only the sternal half
    of each cartilage shows nothing longer, and nothing moves."""
    template, patient, truth_map = subject
    middle = _sternum_middle(template)
    shrink = np.diag([0.88, 1.0, 1.0, 1.0])
    shrink[0, 3] = 0.12 * middle[0]
    short = LinearTransform(truth_map.matrix @ shrink)
    kept = _transfer(registry, template, patient, short, slide_mm=0.0)["waypoints"]
    out = _transfer(registry, template, patient, short)
    before, after = _along_errors(kept, patient), _along_errors(out["waypoints"], patient)
    assert before.mean() < -2.0  # medial of the truth
    assert np.abs(after).mean() < 0.5 * np.abs(before).mean()
    assert out["metrics"]["slid"] >= len(before) - 2
    partial = _transfer(registry, template, patient, short, _sternal_half(patient))
    assert partial["metrics"]["slid"] == 0


class _PulledIn:
    """The true map after every template point moved ``mm`` towards the midline (LPS x):
    a registration that keeps each cartilage's length but carries it towards the sternum."""

    def __init__(self, truth_map: LinearTransform, midline_x: float, mm: float) -> None:
        self.truth_map, self.midline_x, self.mm = truth_map, midline_x, mm

    def apply(self, points: np.ndarray) -> np.ndarray:
        p = np.array(points, float)
        p[:, 0] -= self.mm * np.sign(p[:, 0] - self.midline_x)
        return self.truth_map.apply(p)


def test_waypoints_move_out_where_the_sweep_shows_cartilages_beginning_farther_out(
    registry, subject
):
    """A registration that carries every cartilage 4 mm towards the sternum, lengths kept,
    leaves the waypoints medial of the truth all along each space. The sweep (the face
    outside the sternal notches, as P_ct holds the template's) shows each cartilage
    beginning, as well as ending, farther out than the registered one, so the waypoints near
    the sternum move out by what the sternal end lacks as those near the far end move by what
    that end lacks: the error along the spaces falls to under a quarter, the first waypoint
    of each space's (beside the sternum, where the window is narrowest) included, which a
    move by the far end alone leaves most of the way medial (0.52 and 0.82 of before)."""
    template, patient, truth_map = subject
    pulled = _PulledIn(truth_map, float(_sternum_middle(template)[0]), 4.0)
    seen = swept_face(patient, outside_notches(patient.get("gt_cartilage_surface").data))
    kept = _transfer(registry, template, patient, pulled, seen, slide_mm=0.0)["waypoints"]
    out = _transfer(registry, template, patient, pulled, seen)["waypoints"]
    before, after = _along_errors(kept, patient), _along_errors(out, patient)
    first = np.array([w.id.endswith("-1") for w in out.waypoints])
    assert before.mean() < -3.0  # medial of the truth
    assert np.abs(after).mean() < 0.25 * np.abs(before).mean(), (before, after)
    assert np.abs(after[first]).mean() < 0.3 * np.abs(before[first]).mean(), (before, after)


def _front_seen(template, truth_map):
    """The sweep as the template's front face where the truth puts it, levels named."""
    face = front_face(template.get("gt_cartilage_surface").data)
    return labelled_points(
        truth_map.apply(np.asarray(face.points)),
        np.asarray(face.point_data["label"]),
        label_names(face),
    )


def _shifted_x(truth_map, dx: float) -> LinearTransform:
    """The true map followed by a shift of ``dx`` mm along LPS x."""
    shift = np.eye(4)
    shift[0, 3] = dx
    return LinearTransform(truth_map.matrix @ shift)


def test_a_waypoint_carried_nearer_the_sternum_than_the_sweep_shows_a_gap_is_unsafe(
    registry, subject
):
    """A registration 12 mm to the right (LPS -x) carries the left waypoints towards the
    sternum: with nothing moving them along their spaces (``slide_mm=0``), the first of each
    left space then lies nearer it than where the sweep (the front face outside the sternal
    notches) shows its two cartilages begin, where they converge and the sweep shows no gap,
    and is flagged ``medial_of_sweep``, unsafe; the right side, carried outwards, and the true
    map have none. With the slide, the same sweep starts move those waypoints back out, to
    within 2 mm of the truth along their spaces, and the flag has nothing left to flag."""
    template, patient, truth_map = subject
    seen = _front_seen(template, truth_map)
    right = _shifted_x(truth_map, -12.0)
    out = _transfer(registry, template, patient, right, seen, slide_mm=0.0)["waypoints"]
    flagged = {w.id for w in out.waypoints if "medial_of_sweep" in w.attrs["flags"]}
    assert {"L23-1", "L34-1", "L45-1"} <= flagged
    assert all(i.startswith("L") for i in flagged)
    assert all(w.safe is False for w in out.waypoints if w.id in flagged)
    true = _transfer(registry, template, patient, truth_map, seen)["waypoints"].waypoints
    assert not any("medial_of_sweep" in w.attrs["flags"] for w in true)
    slid = _transfer(registry, template, patient, right, seen)["waypoints"]
    along = dict(zip((w.id for w in slid.waypoints), _along_errors(slid, patient), strict=True))
    assert all(abs(along[i]) < 2.0 for i in flagged), along
    assert not any("medial_of_sweep" in w.attrs["flags"] for w in slid.waypoints if w.id in flagged)


def test_the_sweep_start_margin_is_the_half_width_of_the_probes_centre_line(registry, subject):
    """Unset, the margin beyond where the sweep shows both cartilages begin is half the
    probe's elevation: a 10 mm probe's centre line, 5 mm each side, reaches the start (and the
    sternum the cartilages join there) from every waypoint less than 5 mm beyond it, and only
    those are flagged; the default 4 mm probe's from none of the true map's, and a margin set
    to 0 flags none either."""
    template, patient, truth_map = subject
    seen = _front_seen(template, truth_map)

    def flagged(**values):
        out = _transfer(registry, template, patient, truth_map, seen, **values)["waypoints"]
        beyond = {w.id: w.attrs["beyond_start_mm"] for w in out.waypoints}
        return {w.id for w in out.waypoints if "medial_of_sweep" in w.attrs["flags"]}, beyond

    wide, beyond = flagged(elevation_mm=10.0)
    assert wide == {i for i, b in beyond.items() if b < 5.0}
    assert wide  # the true map puts some first waypoints within 5 mm of the start
    default, beyond = flagged()
    assert not default and min(beyond.values()) > TransferParams().elevation_mm / 2
    assert not flagged(elevation_mm=10.0, start_margin_mm=0.0)[0]


def test_a_waypoint_carried_beyond_where_the_sweep_shows_its_space_is_unsafe(registry, subject):
    """A registration 12 mm to the left (LPS +x) carries the left waypoints outwards: the last
    of each left space then lies more than ``end_reach_mm`` beyond where the sweep shows the
    first of its two cartilages end, where the sweep shows neither the gap nor the bone the
    beam would meet, and is flagged ``lateral_of_sweep``, unsafe; the right side, carried
    towards the sternum, and the true map have none."""
    template, patient, truth_map = subject
    seen = _front_seen(template, truth_map)
    out = _transfer(registry, template, patient, _shifted_x(truth_map, 12.0), seen)
    waypoints = out["waypoints"].waypoints
    flagged = {w.id for w in waypoints if "lateral_of_sweep" in w.attrs["flags"]}
    last = {}
    for w in waypoints:
        space, _, k = w.id.rpartition("-")
        last[space] = max(last.get(space, 0), int(k))
    assert {f"{s}-{k}" for s, k in last.items() if s.startswith("L")} <= flagged
    assert all(i.startswith("L") for i in flagged)
    assert all(w.safe is False for w in waypoints if w.id in flagged)
    true = _transfer(registry, template, patient, truth_map, seen)["waypoints"].waypoints
    assert not any("lateral_of_sweep" in w.attrs["flags"] for w in true)
    assert max(w.attrs["beyond_sweep_mm"] for w in true) < TransferParams().end_reach_mm


def test_a_sweep_that_stopped_short_grants_no_reach_past_its_last_point(registry, subject):
    """A sweep of the sternal half of each cartilage ends where the true map puts the
    registered cartilages on for far more than ``end_reach_mm``: it stopped short, and past
    its last point of a cartilage it saw neither the gap nor the bone there. Every waypoint
    beyond that point is flagged ``lateral_of_sweep``, those within the reach included, which
    a full sweep's end would grant; none before it is."""
    template, patient, truth_map = subject
    out = _transfer(registry, template, patient, truth_map, _sternal_half(patient))
    out = out["waypoints"].waypoints
    reach = TransferParams().end_reach_mm
    assert all(w.attrs["registered_past_mm"] > reach for w in out)
    beyond = {w.id: w.attrs["beyond_sweep_mm"] for w in out}
    flagged = {w.id for w in out if "lateral_of_sweep" in w.attrs["flags"]}
    assert flagged == {i for i, b in beyond.items() if b > 0}
    assert any(0 < b <= reach for b in beyond.values())  # within the reach, flagged anyway
    assert any(b <= 0 for b in beyond.values())


def test_a_waypoint_the_sweep_cannot_confirm_is_unsafe(registry, subject):
    """A registration 6 mm head-wards of the truth, with the sweep's points where the truth
    puts them: the refinement finds no fit within its reach (4 mm), so nothing the sweep shows
    confirms the waypoint's space, and every such waypoint is flagged ``unconfirmed``, unsafe;
    with the truth's map each one is confirmed (refined) and safe."""
    template, patient, truth_map = subject
    shift = np.eye(4)
    shift[2, 3] = 6.0
    off = _transfer(registry, template, patient, LinearTransform(truth_map.matrix @ shift))
    unrefined = [w for w in off["waypoints"].waypoints if "shift_mm" not in w.attrs]
    assert len(unrefined) >= 6
    assert all("unconfirmed" in w.attrs["flags"] and w.safe is False for w in unrefined)
    true = _transfer(registry, template, patient, truth_map)["waypoints"].waypoints
    assert all("shift_mm" in w.attrs and w.safe for w in true)


def test_a_field_that_folds_over_flags_every_waypoint_it_turns_inside_out(registry, subject):
    template, patient, truth_map = subject
    mirror = np.diag([-1.0, 1.0, 1.0, 1.0])  # left-right turned inside out: det J = -1
    out = _transfer(registry, template, patient, LinearTransform(truth_map.matrix @ mirror))
    for w in out["waypoints"].waypoints:
        assert w.attrs["jacobian_det"] == pytest.approx(-1.0)
        assert "folded" in w.attrs["flags"] and w.safe is False
    good = _transfer(registry, template, patient, truth_map)
    assert all(w.attrs["jacobian_det"] == pytest.approx(1.0) for w in good["waypoints"].waypoints)


def test_a_registration_far_off_the_patient_is_unknown_never_in_the_window(registry, subject):
    template, patient, truth_map = subject
    far = np.eye(4)
    far[:3, 3] = (630.0, 0.0, 0.0)  # nowhere near any bone of the patient
    out = _transfer(registry, template, patient, LinearTransform(truth_map.matrix @ far))
    table = _evaluate(registry, patient, out["waypoints"])
    n = len(out["waypoints"].waypoints)
    assert out["diagnostics"]["residual_mm"]["all"] > 500  # nothing of the patient explained
    assert table["in_window_rate"] == 0.0
    assert table["unknown_window"] == n and table["outside_window"] == 0
    assert table["unknown_flagged"] == n  # nothing to support them: every one unsafe


def test_waypoints_next_to_a_branch_the_sweep_missed_are_unsupported(registry, subject):
    template, patient, truth_map = subject
    surface = patient.get("gt_cartilage_surface").data
    names = label_names(surface)
    labels = np.asarray(surface.point_data["label"])
    keep = labels != {n: v for v, n in names.items()}["L3"]
    out = _transfer(registry, template, patient, truth_map, swept_face(patient, keep))
    for w in out["waypoints"].waypoints:
        depends = w.side == "L" and "3" in w.space
        assert ("unsupported" in w.attrs["flags"]) == depends, (w.id, w.attrs["support"])
        assert w.safe is not depends


def test_waypoints_on_cartilage_the_sweep_names_another_level_are_flagged(registry, subject):
    """The sweep names the right cartilages one level lower (R3 called R4, as when that side
    was registered a level off): every right waypoint rests on observed cartilage of another
    level and is flagged; the left ones agree and stay safe. A sweep that names sides only
    gives no such evidence and changes nothing."""
    template, patient, truth_map = subject
    face = swept_face(patient)
    names, labels = label_names(face), np.asarray(face.point_data["label"])
    lower = {v: f"R{int(n[1:]) + 1}" if n.startswith("R") else n for v, n in names.items()}
    out = _transfer(
        registry, template, patient, truth_map, labelled_points(face.points, labels, lower)
    )
    for w in out["waypoints"].waypoints:
        assert ("other_level" in w.attrs["flags"]) == (w.side == "R"), (w.id, w.attrs)
        assert w.safe is (w.side == "L")
    side = np.where(
        np.char.startswith(np.array([names[v] for v in labels]), "L"),
        1,
        np.where(np.char.startswith(np.array([names[v] for v in labels]), "R"), 2, 3),
    )
    sides_only = labelled_points(face.points, side, {1: "left", 2: "right", 3: "sternum"})
    out = _transfer(registry, template, patient, truth_map, sides_only)
    assert all(w.safe for w in out["waypoints"].waypoints), out["diagnostics"]


def test_planning_refuses_a_cloud_with_no_space_in_view_naming_the_plugin(registry, subject):
    template, _, _ = subject
    cloud = labelled_points(
        np.asarray(template.get("gt_cartilage_surface").data.points)[:500],
        np.ones(500, int),
        {1: "L2"},
    )
    with pytest.raises(RibpathError, match=r"ribpath_path.*no intercostal space in view.*L2"):
        _run(registry, "path.intercostal", {"cartilage_points": cloud})


def _strip_seconds(value):
    if isinstance(value, dict):
        return {k: _strip_seconds(v) for k, v in value.items() if not k.startswith("seconds")}
    if isinstance(value, list):
        return [_strip_seconds(v) for v in value]
    return value


def test_benchmark_gives_the_same_json_locally_and_on_a_dask_local_cluster(tmp_path):
    from importlib.resources import files

    from ribpath.cli import main

    # the executors are under test, not the CT: extract it on a 2 mm grid (a quarter of the time)
    default = (files("ribpath") / "pipelines" / "default.toml").read_text(encoding="utf-8")
    coarse = default.replace(
        'method = "ct.threshold"\n', 'method = "ct.threshold"\nparams = { working_mm = 2.0 }\n'
    )
    assert coarse != default
    (tmp_path / "coarse.toml").write_text(coarse, encoding="utf-8")
    common = [
        "benchmark",
        "--pipeline",
        str(tmp_path / "coarse.toml"),
        "--templates",
        "1",
        "--patients",
        "1",
        "--seed",
        "0",
        "--frames",
        "120",
        "--template-set",
        "spacing_mm=2",
        "--segmentation",
        "usseg.ground-truth,usseg.cusnet",
        "--methods",
        "registration.icp,registration.dense-graph",
    ]
    for executor in ("local", "dask"):
        out = tmp_path / executor
        args = [*common, "-o", str(out), "--json", str(tmp_path / f"{executor}.json")]
        assert main([*args, "--executor", executor, "--workers", "2"]) == 0
        assert (out / "report.html").stat().st_size > 10_000
        rows = (out / "pairs.csv").read_text().splitlines()
        assert len(rows) == 5 and rows[0].startswith("method,")
    local, dask = (json.loads((tmp_path / f"{e}.json").read_text()) for e in ("local", "dask"))
    # both segmentations share the one simulated sweep, on one worker or two
    assert _strip_seconds(local) == _strip_seconds(dask)
    methods = local["methods"]
    assert set(methods) == {
        f"{m} ({s})"
        for m in ("registration.icp", "registration.dense-graph")
        for s in ("usseg.ground-truth", "usseg.cusnet")
    }
    for m in methods.values():
        assert len(m["pairs"][0]["per_waypoint_mm"]) == 18


def test_a_cohort_simulates_each_patients_sweep_once_for_every_segmentation():
    """The task graph: one simulation per patient, which every segmentation of that patient
    takes as its input, and as many tasks as the progress bar counts."""
    from ribpath_cohort.benchmark import Cohort, _execute, simulate_patient, tasks

    c = Cohort.of(
        3,
        2,
        2,
        methods=("registration.icp", "registration.dense-graph"),
        segmentations=("usseg.ground-truth", "usseg.cusnet"),
    )
    submitted = []

    def submit(f, *args):
        submitted.append((f.__name__, args))
        return (f.__name__, args[1:])  # a stand-in for the task's future

    _execute(c, submit, list)
    sweeps = [args[1] for name, args in submitted if name == simulate_patient.__name__]
    assert sorted(sweeps) == sorted(c.patients)
    prepared = [args for name, args in submitted if name == "prepare_patient"]
    assert len(prepared) == len(c.patients) * len(c.segmentations)
    assert all(args[3] == ("simulate_patient", (args[1],)) for args in prepared)
    assert len(submitted) == tasks(c)
