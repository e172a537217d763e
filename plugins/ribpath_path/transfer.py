"""Waypoint transfer by local rigid fits (paper section IV-C), with the checks a robot needs.

For a waypoint, the template points within a sphere around it and their registered positions
give a rigid fit (Kabsch) that carries the waypoint and its probe directions. Only the points of
the space's two bounding cartilages count when the cloud is labelled, so a sphere that reaches a
third cartilage or the sternum does not pull the fit. The sphere grows when it holds too few
points. The waypoint is then moved across its space and in depth to where the patient's cloud
shows its two bounding cartilages (a translation fit of each, never along the space, which a
sweep's fronts of the cartilages cannot tell). Along the space it moves out only where the
sweep shows a bounding cartilage reaching farther than the registration put its end, by the
waypoint's share of the registered length. Where the patient's cloud shows too much of the
probe's aperture on bone there, the waypoint moves along its space, by little, to the nearest
place that cloud shows it in its window. Each waypoint is checked against the patient's
cloud: both bounding cartilages must be observed near it (support), by the patient's points of
the same level where the sweep names levels (a side registered a whole level off lands on
observed cartilage, but on the wrong one), the waypoint must lie no nearer the sternum than
where the sweep shows both bounding cartilages begin (nearer, the sweep shows no gap, and the
cartilages converge on the sternum), and the probe must look through the window, with no
observed bone in the (widened) beam under the central half of its aperture: the sweep sees a
cartilage's front, and its unseen depth lies beside the bone it shows. That check can be told
to count P_us bone only on pieces of some size, so that a speck of false cartilage in a space
is no bone.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ribpath.geometry import kabsch
from ribpath.scene import Path, Waypoint

from .params import TransferParams
from .window import Probe, Window, check

# the flags that make a waypoint unsafe ('non_rigid' only warns: the fit is still the best one)
UNSAFE = {
    "few_points",
    "unsupported",
    "other_level",
    "folded",
    "over_bone",
    "shadowed",
    "unbracketed",
    "central_bone",
    "refined_off_bone",
    "unconfirmed",
    "medial_of_sweep",
    "lateral_of_sweep",
    "no_direction",
}
MIN_PAIRS = 10  # patient points per bounding cartilage that the local refinement needs
EXTENT_POINTS = 20  # points of a cartilage, registered or seen, that its extent along a space needs
PIECE_MM = 2.0  # P_us points this close (two of its 1 mm spacings) are one piece


def _members(
    w: Waypoint, n: int, labels: np.ndarray | None, names: dict[int, str]
) -> list[tuple[str | None, np.ndarray]]:
    """Name and mask over the ``n`` template points of each bounding cartilage of ``w``'s space
    (one unnamed all-true mask when the cloud is unlabelled or lacks those labels)."""
    value_of = {name: v for v, name in names.items()}
    wanted = [f"{w.side}{k}" for k in w.space.split("-")] if w.space and w.side else []
    if labels is None or not wanted or not all(name in value_of for name in wanted):
        return [(None, np.ones(n, bool))]
    return [(name, labels == value_of[name]) for name in wanted]


def _level_side(name: str) -> str:
    """``R`` for a cartilage level name such as ``R3``, ``L`` for ``L4``; "" for any other."""
    return name[:1] if name[:1] in ("L", "R") and name[1:].isdigit() else ""


def _observed(
    points: np.ndarray,
    tree: cKDTree | None,
    within_mm: float,
    names: np.ndarray | None = None,
    sides: np.ndarray | None = None,
    cartilage: str | None = None,
) -> tuple[float, float]:
    """Share of ``points`` with a patient cartilage point within ``within_mm`` (0 for none),
    and the share whose nearest such point may be ``cartilage``: named it, or named no level
    of its side (``names``: each patient point's name, ``sides``: its ``_level_side``). Where
    the patient names no level of that side the second share is the first: no evidence."""
    if tree is None or len(points) == 0:
        return 0.0, 0.0
    dist, near = tree.query(points, distance_upper_bound=within_mm)
    found = np.isfinite(dist)
    share = float(found.mean())
    side = _level_side(cartilage or "")
    if names is None or sides is None or not side or not (sides == side).any():
        return share, share
    hit = near[found]
    agrees = (names[hit] == cartilage) | (sides[hit] != side)
    return share, float(agrees.sum() / len(points))


def local_shift(
    groups: list[np.ndarray],
    observed: list[np.ndarray],
    gate_mm: float,
    min_pairs: int,
    iterations: int = 10,
) -> np.ndarray | None:
    """The translation that puts a waypoint where the patient's cloud shows its space: each
    bounding cartilage's registered points (``groups``) are fitted by translation onto the
    patient points that may be that cartilage (``observed``, matched to their nearest
    registered point within ``gate_mm``), and the waypoint, their midpoint, moves by the mean
    of the two. The patient points are the sweep's fronts of the cartilages, matched onto the
    template's whole surface, so sliding along a cartilage (which they cannot see) is left as
    the registration put it. None when a cartilage has fewer than ``min_pairs`` pairs."""
    shifts = []
    for points, seen in zip(groups, observed, strict=True):
        if len(points) < 3 or len(seen) < min_pairs:
            return None
        tree, t = cKDTree(points), np.zeros(3)
        for _ in range(iterations):
            dist, near = tree.query(seen - t, distance_upper_bound=gate_mm)
            found = np.isfinite(dist)
            if found.sum() < min_pairs:
                return None
            step = (seen[found] - t - points[near[found]]).mean(axis=0)
            t = t + step
            if np.linalg.norm(t) > gate_mm:
                return None
            if np.linalg.norm(step) < 0.01:
                break
        shifts.append(t)
    return np.mean(shifts, axis=0)


def slide(
    at: np.ndarray,
    along: np.ndarray,
    registered: list[np.ndarray],
    observed: list[np.ndarray],
    min_points: int,
) -> float | None:
    """How far to move a waypoint at ``at`` out along its space (mm along ``along``, which
    points away from the sternum) where the sweep shows a bounding cartilage beginning or
    reaching farther out than its registered points: the registration left that end of the
    cartilage short, and a waypoint at a share of the registered length moves out by what
    each end lacks, weighted by its nearness to that end. A sweep that stops short of the
    registered end moves nothing, since a sweep need not reach a cartilage's end; nor does
    one that begins nearer the sternum, where the cartilage merges into the sternum's edge.
    The mean over the two cartilages (``observed``: the sweep's points named each one); None
    when one has fewer than ``min_points`` points on either side."""
    moves = []
    for points, seen in zip(registered, observed, strict=True):
        if len(points) < min_points or len(seen) < min_points:
            return None
        start, end = np.percentile(points @ along, [1, 99])
        begin, reach = np.percentile(seen @ along, [1, 99])
        if end - start <= 0:
            return None
        share = np.clip((at @ along - start) / (end - start), 0.0, 1.0)
        moves.append((1 - share) * max(begin - start, 0.0) + share * max(reach - end, 0.0))
    return float(np.mean(moves))


def _candidates(
    at: np.ndarray,
    reach: float,
    tree: cKDTree,
    cartilage: str | None,
    names: np.ndarray | None,
    sides: np.ndarray | None,
) -> np.ndarray:
    """The patient cartilage points within ``reach`` of ``at`` that may be ``cartilage``:
    named it, or named no level of its side (all of them where the sweep names no levels)."""
    near = np.asarray(tree.query_ball_point(at, reach), int)
    side = _level_side(cartilage or "")
    if names is not None and sides is not None and side and (sides == side).any():
        near = near[(names[near] == cartilage) | (sides[near] != side)]
    return tree.data[near]


def on_pieces(points: np.ndarray, min_points: int) -> np.ndarray:
    """Which points lie on a piece of at least ``min_points`` points, a piece being the points
    linked within ``PIECE_MM`` (or two of the cloud's median spacings, if sparser): a speck a
    few frames' false cartilage leaves in a space is no bone."""
    if min_points <= 1 or len(points) < 2:
        return np.ones(len(points), bool)
    tree = cKDTree(points)
    spacing = float(np.median(tree.query(points, k=2)[0][:, 1]))
    pairs = tree.query_pairs(max(PIECE_MM, 2.0 * spacing), output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), (len(points),) * 2)
    piece = connected_components(graph, directed=False)[1]
    return np.bincount(piece)[piece] >= min_points


def _window_flags(win: Window) -> list[str]:
    """The window check's flag, if any: the centre line or too much of the aperture on P_us
    bone, no bone on one side to make it a window, or bone under the aperture's central half
    (P_us holds a cartilage's front, not its depth)."""
    if not win.in_window:
        return ["over_bone" if not win.centre_clear else "shadowed"]
    if not win.bracketed:
        return ["unbracketed"]
    return ["central_bone"] if win.clearance_mm < 0 else []


def seek_window(
    tree: cKDTree,
    at: np.ndarray,
    beam: np.ndarray,
    aperture: np.ndarray,
    probe: Probe,
    reach_mm: float,
    step_mm: float = 0.5,
) -> tuple[np.ndarray, float, Window] | None:
    """The place, signed move along the aperture (mm, in ``step_mm`` steps up to ``reach_mm``)
    and window of the nearest place where the patient's cloud shows a probe, whose aperture it
    shows too much on bone at ``at``, in its window with no window flag; None where none is
    within reach. The planning rule puts the template's waypoint at a share of each cartilage,
    and the patient's window need not be there: where the space curves or narrows, a
    millimetre along it decides how much of the aperture's ends lies on bone."""
    along = aperture / np.linalg.norm(aperture)
    for d in np.arange(step_mm, reach_mm + 1e-9, step_mm):
        for s in (d, -d):
            win = check(tree, at + s * along, beam, aperture, probe)
            if not _window_flags(win):
                return at + s * along, float(s), win
    return None


def jacobian_det(warp: Callable[[np.ndarray], np.ndarray], at: np.ndarray, step: float) -> float:
    """Determinant of the map's Jacobian at ``at`` by central differences ``step`` mm wide:
    below zero the field folds over there (it turns space inside out)."""
    probes = at + np.concatenate([np.eye(3), -np.eye(3)]) * step
    out = np.asarray(warp(probes), float)
    return float(np.linalg.det((out[:3] - out[3:]).T / (2 * step)))


def transfer(
    path: Path,
    template: np.ndarray,
    moved: np.ndarray,
    labels: np.ndarray | None,
    names: dict[int, str],
    patient: np.ndarray | None,
    cartilage: np.ndarray | None,
    local: TransferParams,
    warp: Callable[[np.ndarray], np.ndarray] | None = None,
    cartilage_names: np.ndarray | None = None,
) -> Path:
    """Carry every waypoint of ``path``; ``moved[i]`` is where ``template[i]`` registered to.

    ``patient`` is the patient's bone cloud (the window check); ``cartilage`` its cartilage
    part (the support check: a sternum plane beside a missing cartilage is no evidence of it).
    ``warp`` is the registration's map, when known (the fold-over check).
    ``cartilage_names`` names each ``cartilage`` point's part (``R3``; ``right`` where the
    sweep named no level): the level check.
    """
    probe = local.probe(local.margin_mm)
    start_margin = (
        local.elevation_mm / 2 if local.start_margin_mm is None else local.start_margin_mm
    )
    tree = cKDTree(template)
    bone = None if patient is None else patient[on_pieces(patient, local.min_piece_points)]
    patient_tree = cKDTree(bone) if bone is not None and len(bone) else None
    support_tree = cKDTree(cartilage) if cartilage is not None and len(cartilage) else None
    sides = None if cartilage_names is None else np.array([_level_side(n) for n in cartilage_names])
    out = []
    for w in path.waypoints:
        groups = _members(w, len(template), labels, names)
        bounding = np.logical_or.reduce([g for _, g in groups])
        radius, idx = local.radius_mm, np.array([], int)
        while True:
            idx = np.array(tree.query_ball_point(w.position, radius), int)
            idx = idx[bounding[idx]] if local.bounding_only else idx
            if len(idx) >= local.min_points or radius >= local.max_radius_mm:
                break
            radius = min(radius + 5.0, local.max_radius_mm)
        flags = []
        if len(idx) < max(local.min_points, 3):
            flags.append("few_points")
        attrs = dict(w.attrs)
        attrs.pop("shift_mm", None)
        attrs.pop("slide_mm", None)
        attrs.pop("beyond_sweep_mm", None)
        attrs.pop("beyond_start_mm", None)
        attrs.pop("registered_past_mm", None)
        attrs.pop("search_mm", None)
        if len(idx) >= 3:
            m = kabsch(template[idx], moved[idx])
            fit = np.sqrt(
                np.mean(np.sum((template[idx] @ m[:3, :3].T + m[:3, 3] - moved[idx]) ** 2, 1))
            )
        else:  # nothing to fit: follow the mean displacement of what is there, flagged
            m = np.eye(4)
            if len(idx):
                m[:3, 3] = (moved[idx] - template[idx]).mean(axis=0)
            fit = float("nan")
        r = m[:3, :3]
        position = r @ w.position + m[:3, 3]
        beam = r @ w.direction if w.direction is not None else None
        aperture = r @ np.asarray(w.attrs["aperture"]) if "aperture" in w.attrs else None
        placed = position  # the registration's own place, before the refinement
        if local.refine_mm > 0 and support_tree is not None and len(idx) >= 3:
            shift = local_shift(
                [moved[idx[g[idx]]] for _, g in groups],
                [
                    _candidates(
                        position,
                        radius + local.refine_mm,
                        support_tree,
                        name,
                        cartilage_names,
                        sides,
                    )
                    for name, _ in groups
                ],
                local.refine_mm,
                MIN_PAIRS,
            )
            if shift is not None and aperture is not None:  # the sweep cannot see sliding
                along = aperture / np.linalg.norm(aperture)
                shift = shift - (shift @ along) * along
            if shift is not None:
                position = position + shift
                attrs["shift_mm"] = np.round(shift, 3).tolist()
            else:  # the sweep shows no fit of the space within reach: nothing confirms it
                flags.append("unconfirmed")
        named = [(name, g) for name, g in groups if name is not None]
        seen = [] if sides is None else [cartilage[cartilage_names == name] for name, _ in named]
        if aperture is not None and len(seen) == 2:
            along = aperture / np.linalg.norm(aperture)
            if local.slide_mm > 0:
                move = slide(position, along, [moved[g] for _, g in named], seen, EXTENT_POINTS)
                if move:
                    move = min(move, local.slide_mm)
                    position = position + move * along
                    attrs["slide_mm"] = round(move, 3)
        win = None  # the window P_us shows at the waypoint's final place
        if patient_tree is not None and beam is not None and aperture is not None:
            win = check(patient_tree, position, beam, aperture, probe)
            # a move along the space changes what lies under the aperture's ends, not the gap
            if local.search_mm > 0 and _window_flags(win) == ["shadowed"]:
                found = seek_window(patient_tree, position, beam, aperture, probe, local.search_mm)
                if found is not None:
                    position, move, win = found
                    attrs["search_mm"] = round(move, 3)
        if aperture is not None and len(seen) == 2:
            along = aperture / np.linalg.norm(aperture)
            if all(len(x) >= EXTENT_POINTS for x in seen):
                # how far from where the sweep shows the later of the two cartilages begin
                beyond_start = position @ along - max(np.percentile(x @ along, 1) for x in seen)
                attrs["beyond_start_mm"] = round(float(beyond_start), 3)
                if beyond_start < start_margin:  # the sweep shows no gap there yet, where the
                    flags.append("medial_of_sweep")  # cartilages converge on the sternum
                # how far beyond where the sweep shows the first of the two cartilages end,
                # and how far the registered cartilage reaches past that end
                ends = [float(np.percentile(x @ along, 99)) for x in seen]
                first = int(np.argmin(ends))
                beyond = position @ along - ends[first]
                registered = moved[named[first][1]] @ along
                attrs["beyond_sweep_mm"] = round(float(beyond), 3)
                reach = local.end_reach_mm
                if len(registered):
                    past = float(np.percentile(registered, 99)) - ends[first]
                    attrs["registered_past_mm"] = round(past, 3)
                    if past > reach:  # the sweep stopped short of the cartilage's end
                        reach = 0.0
                # past the reach the sweep shows neither the gap nor the bone the beam would
                # meet, and past a sweep that stopped short nothing beyond its last point
                if beyond > reach:
                    flags.append("lateral_of_sweep")
        if np.isfinite(fit) and fit > local.max_fit_mm:
            flags.append("non_rigid")
        if warp is not None:
            det = jacobian_det(warp, w.position, local.radius_mm / 4)
            attrs["jacobian_det"] = round(det, 4)
            if det <= 0:
                flags.append("folded")
        fit_rms = round(float(fit), 4) if np.isfinite(fit) else None  # None: nothing to fit
        attrs.update(points=len(idx), radius_mm=radius, fit_rms_mm=fit_rms)
        safe = None
        if patient_tree is not None:
            support, level_support = 1.0, 1.0
            for name, g in groups:
                seen, level = _observed(
                    moved[idx[g[idx]]], support_tree, local.support_mm, cartilage_names, sides, name
                )
                support, level_support = min(support, seen), min(level_support, level)
            attrs["support"] = round(support, 4)
            attrs["level_support"] = round(level_support, 4)
            if support < local.min_support:
                flags.append("unsupported")
            elif level_support < local.min_support:
                flags.append("other_level")
            if win is not None:
                attrs.update(  # clearance None: no bone under the aperture at all
                    clearance_mm=round(win.clearance_mm, 3)
                    if np.isfinite(win.clearance_mm)
                    else None,
                    shadow=round(win.shadow, 4),
                    centre_clear=win.centre_clear,
                    bracketed=win.bracketed,
                )
                flags += _window_flags(win)
                moved_by = ("shift_mm", "slide_mm", "search_mm")
                if (
                    any(k in attrs for k in moved_by)
                    and not check(patient_tree, placed, beam, aperture, probe).centre_clear
                ):  # the registration's centre line on P_us bone: or it slid
                    flags.append("refined_off_bone")
            else:
                flags.append("no_direction")
            safe = not (UNSAFE & set(flags))
        if aperture is not None:
            attrs["aperture"] = aperture.round(6).tolist()
        attrs["flags"] = flags
        out.append(Waypoint(w.id, position, w.side, w.space, beam, safe, attrs))
    return Path(out)
