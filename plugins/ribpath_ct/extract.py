"""The steps of ``ct.threshold``: check, resample, body and bone, sternum when in view,
cartilages by anatomy, numbering, points, scores."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pyvista as pv
import SimpleITK as sitk
from scipy import ndimage, sparse
from scipy.sparse import csgraph

from ribpath.geometry import nearest_distances
from ribpath.scene import label_names, labelmap_names

from .anatomy import (
    anterior_half,
    body_mask,
    depth_mm,
    hysteresis,
    length_mm,
    midline_x,
    rib_order,
    thick_zone,
)
from .points import BONE, STERNUM, bone_mesh, facing_part, level_between, lookup, point_cloud

OTHER_CARTILAGE = 3
ROI = [f"{s}{k}" for s in "LR" for k in (2, 3, 4, 5)]
LABEL_OF = {name: 10 + i for i, name in enumerate(ROI)}  # L2..L5 = 10..13, R2..R5 = 14..17
# the cartilages just above and below the ROI, which a sweep over 2-5 images as well
NEIGHBOURS = [f"{s}{k}" for s in "LR" for k in (1, 6)]
LABEL_OF.update({name: 18 + i for i, name in enumerate(NEIGHBOURS)})  # L1, L6, R1, R6
# the lower cartilages, which a partial field of view over the costal margin holds
LOWER = [f"{s}{k}" for s in "LR" for k in range(7, 13)]
LABEL_OF.update({name: 22 + i for i, name in enumerate(LOWER)})  # L7..L12 = 22..27, R7.. = 28..
NAMES = {BONE: "bone", STERNUM: "sternum", OTHER_CARTILAGE: "cartilage_other"}
NAMES.update({v: f"cartilage_{k}" for k, v in LABEL_OF.items()})
CONTACT_MM = 3.0
CHEST_BESIDE_STERNUM_MM = 60.0  # the chest reaches at least this far either side of it
SPINE_HALF_WIDTH_MM = 45.0  # vertebral body and transverse processes, where the ribs join
MIN_RIB_MM3 = 100.0  # the smallest rib piece counted (a rib's tip at the field of view's edge)
MIN_CARTILAGE_MM3 = 150.0
# costal cartilage lies in the chest wall, no deeper under the skin than the rib it leaves
# (give or take a rib's half thickness); an organ's edge against a rib lies inside the cage
WALL_MARGIN_MM = 5.0
# the shortest costal cartilage (the first) is 2-3 cm long: a shorter piece in view is no
# evidence of a cartilage's tube
MIN_CARTILAGE_LENGTH_MM = 20.0
SAME_RIB_MM = 10.0  # rib pieces whose heights at the common azimuth differ less: one rib


def check_ct(ct: sitk.Image, bone_hu: float) -> None:
    """Refuse what is not a 3-D CT in Hounsfield units with bone in it."""
    if not isinstance(ct, sitk.Image) or ct.GetDimension() != 3:
        dim = ct.GetDimension() if isinstance(ct, sitk.Image) else type(ct).__name__
        raise ValueError(f"ct must be a 3-D image, got {dim}-D")
    stats = sitk.MinimumMaximumImageFilter()
    stats.Execute(ct)
    lo, hi = stats.GetMinimum(), stats.GetMaximum()
    if lo > -500:
        raise ValueError(
            f"ct does not look like Hounsfield units: its minimum is {lo:.0f}, with no air "
            "(about -1000 HU); rescale it to HU first"
        )
    if hi < bone_hu:
        raise ValueError(f"ct holds no bone: its maximum {hi:.0f} HU is below bone_hu {bone_hu}")


def resample_lps(ct: sitk.Image, spacing: float) -> sitk.Image:
    """The CT on an axis-aligned LPS grid (identity direction) at isotropic ``spacing``."""
    size = np.array(ct.GetSize())
    corners = np.array(
        [[i, j, k] for i in (0, size[0] - 1) for j in (0, size[1] - 1) for k in (0, size[2] - 1)],
        float,
    )
    phys = np.array([ct.TransformContinuousIndexToPhysicalPoint(c.tolist()) for c in corners])
    lo, hi = phys.min(axis=0), phys.max(axis=0)
    n = np.maximum(1, np.round((hi - lo) / spacing).astype(int) + 1)
    ref = sitk.Image([int(v) for v in n], sitk.sitkFloat32)
    ref.SetOrigin(tuple(lo))
    ref.SetSpacing((spacing,) * 3)
    return sitk.Resample(
        sitk.Cast(ct, sitk.sitkFloat32), ref, sitk.Transform(), sitk.sitkLinear, -1000.0
    )


def _ball(radius_vox: int) -> np.ndarray:
    r = np.arange(-radius_vox, radius_vox + 1)
    return (r[:, None, None] ** 2 + r[None, :, None] ** 2 + r[None, None, :] ** 2) <= radius_vox**2


def _dilate(mask: np.ndarray, radius_vox: int) -> np.ndarray:
    """``mask`` dilated by ``_ball(radius_vox)``, voxel for voxel what
    ``ndimage.binary_dilation(mask, _ball(radius_vox))`` gives: the voxels whose squared
    distance to the mask (ITK's Maurer transform, exact integers) is at most the radius's. Its
    cost does not grow with the ball, where binary_dilation's grows with the ball's voxels (a
    whole volume's zones took seconds each). Not ``anatomy.distance_mm`` of the complement:
    that one measures to the boundary voxels and adds a voxel, off the ball on diagonals."""
    if not mask.any():
        return np.zeros(mask.shape, bool)
    image = sitk.GetImageFromArray(mask.astype(np.uint8))
    squared = sitk.SignedMaurerDistanceMap(
        image, insideIsPositive=False, squaredDistance=True, useImageSpacing=False
    )
    return sitk.GetArrayViewFromImage(squared) <= radius_vox**2


def _largest_components(mask: np.ndarray, min_voxels: int) -> tuple[np.ndarray, list[int]]:
    lab, n = ndimage.label(mask)
    sizes = np.bincount(lab.ravel())
    keep = [i for i in range(1, n + 1) if sizes[i] >= min_voxels]
    return lab, keep


def find_sternum(lab: np.ndarray, keep: list[int], body: np.ndarray, h: float) -> int:
    """The bone component on the anterior midline: long in z, near the body's centre in x,
    with the chest on both sides of it (a field of view cut at the midline shows no sternum),
    the most anterior such component; 0 when none is in view."""
    _, _, xs = np.nonzero(body[body.shape[0] // 2 : body.shape[0] // 2 + 1])
    cx = xs.mean() if len(xs) else body.shape[2] / 2
    columns = np.flatnonzero(body.any(axis=(0, 1)))
    if not len(columns):
        return 0
    best, best_y = 0, np.inf
    objects = ndimage.find_objects(lab)
    for i in keep:
        sl = objects[i - 1]
        z_extent = (sl[0].stop - sl[0].start) * h
        _, yy, xx = np.nonzero(lab[sl] == i)
        x_mid = xx.mean() + sl[2].start
        if z_extent < 40 or abs(x_mid - cx) * h > 25 or (sl[2].stop - sl[2].start) * h > 80:
            continue
        if min(x_mid - columns[0], columns[-1] - x_mid) * h < CHEST_BESIDE_STERNUM_MM:
            continue
        y_mid = yy.mean() + sl[1].start
        if y_mid < best_y:
            best, best_y = i, y_mid
    return best


def sternal_angle(sternum: np.ndarray, h: float) -> int:
    """Slice index (z) of the sternal angle, the manubrium's joint with the body: the waist,
    the narrowest slice between the manubrium's widest and the body's widest. Without a waist
    (the width falls all the way to the body's widest), where the width first falls to a
    quarter of the way from the body's width to the manubrium's."""
    zs = np.flatnonzero(sternum.any(axis=(1, 2)))[::-1]  # superior first (z grows upwards)
    widths = np.array([np.ptp(np.nonzero(sternum[z])[1]) for z in zs], float)
    widths = ndimage.uniform_filter1d(widths, max(1, int(4 / h)))
    n = len(zs)
    upper = slice(0, max(2, int(0.45 * n)))
    top = int(np.argmax(widths[upper]))
    middle = widths[int(0.4 * n) : int(0.75 * n)]
    if len(middle):
        peak = max(int(0.4 * n) + int(np.argmax(middle)), top)
        waist = top + int(np.argmin(widths[top : peak + 1]))
        if top < waist < peak:
            return int(zs[waist])
    body = float(np.median(middle)) if len(middle) else float(widths[-1])
    level = body + 0.25 * (widths[top] - body)
    below = np.flatnonzero(widths[top:] <= level)
    return int(zs[top + below[0]]) if len(below) else int(zs[n // 3])


def extract(
    ct: sitk.Image, p: Any, gt_labels: sitk.Image | None, gt_surface: pv.PolyData | None
) -> dict[str, Any]:
    times: dict[str, float] = {}
    t = time.perf_counter()
    check_ct(ct, p.bone_hu)
    work = resample_lps(ct, p.working_mm)
    h = p.working_mm
    smooth_img = sitk.SmoothingRecursiveGaussian(work, p.smoothing_mm) if p.smoothing_mm else work
    smooth = sitk.GetArrayFromImage(smooth_img)
    times["resample_smooth_s"] = time.perf_counter() - t

    t = time.perf_counter()
    body = body_mask(smooth)
    depth = depth_mm(body, h)
    low = p.bone_low_hu
    if low is None:  # partial volume grows with the voxel: 0 HU at 1 mm, 50 HU at 3 mm
        low = p.bone_hu - 25.0 * float(np.clip(max(ct.GetSpacing()) - 1.0, 0.0, 2.0))
    bone_mask = hysteresis(smooth, p.bone_hu, low) & body
    lab, keep = _largest_components(bone_mask, int(p.min_bone_ml * 1000 / h**3))
    if not keep:
        raise ValueError("no bone found: no bone component above min_bone_ml")
    st = find_sternum(lab, keep, body, h)
    sternum = lab == st if st else np.zeros(lab.shape, bool)
    cage = np.isin(lab, [i for i in keep if i != st])
    small_bone = (smooth > p.bone_hu) & body & ~sternum & ~cage  # calcified foci and noise
    times["bone_s"] = time.perf_counter() - t

    t = time.perf_counter()
    window = (smooth >= p.cartilage_low_hu) & (smooth <= p.cartilage_high_hu) & body
    rim = max(1.5, 0.8 * max(ct.GetSpacing()))  # partial-volume rim around bone (mm)
    organs = thick_zone(window, p.max_radius_mm, h)  # liver, heart, spleen: never cartilage
    allowed = (
        (depth <= p.max_depth_mm) & anterior_half(body) & ~_dilate(organs, max(1, round(rim / h)))
    )
    if st:
        crop = _anterior_box(sternum, smooth.shape, h)
        found, part, diag = _cartilages(
            smooth[crop], sternum[crop], cage[crop], small_bone[crop], allowed[crop], p, h, rim
        )
        diag["numbering"] = "sternal angle: the cartilage meeting the sternum nearest it is the 2nd"
        labels = np.zeros(smooth.shape, np.uint8)
        labels[crop] = part
    else:
        found, labels, diag = _cartilages_by_rib(
            smooth, cage, small_bone, allowed, body, depth, p, h, rim
        )
    diag["sternum"] = "found" if st else "not in view"
    times["cartilage_s"] = time.perf_counter() - t

    labels[cage] = BONE
    labels[sternum] = STERNUM
    label_img = sitk.GetImageFromArray(labels)
    label_img.CopyInformation(work)

    t = time.perf_counter()
    wanted = ROI + (NEIGHBOURS if p.neighbours else []) if st else sorted(found)
    targets = [(n, LABEL_OF[n]) for n in wanted if n in found]
    if st:
        targets.append(("sternum", STERNUM))
    cloud = point_cloud(smooth, labels, targets, p, work, level_between)
    times["points_s"] = time.perf_counter() - t
    t = time.perf_counter()
    mesh = bone_mesh(cage | sternum, work)
    times["mesh_s"] = time.perf_counter() - t

    seen = None
    if gt_surface is not None and p.facing_deg < 180:  # a little inside the cone P_ct keeps
        seen = facing_part(gt_surface, np.asarray(p.anterior), max(1.0, p.facing_deg - 10))
    metrics = _scores(labels, label_img, cloud, found, gt_labels, gt_surface, seen)
    names = {str(k): v for k, v in NAMES.items()}
    return {
        "cartilage_points": cloud,
        "bone_mesh": mesh,
        "ct_labels": label_img,
        "meta": {"ct_labels": {"labels": names}},
        "metrics": metrics,
        "diagnostics": {
            **{k: round(v, 3) for k, v in times.items()},
            "found": ",".join(sorted(found)) or "none",
            "missing": ",".join(n for n in ROI if n not in found) or "none",
            **diag,
        },
    }


def _candidates(smooth, bone, small_bone, allowed, p, h, rim):
    """Connected components that may be cartilage: window voxels clear of bone's partial-volume
    rim, and calcified foci, where the anatomy allows them; and the window itself."""
    near_bone = _dilate(bone, max(1, round(rim / h)))
    window = (smooth >= p.cartilage_low_hu) & (smooth <= p.cartilage_high_hu)
    cand = ((window & ~near_bone) | small_bone) & allowed
    comp, _ = ndimage.label(ndimage.binary_opening(cand, _ball(1)))
    return comp, window


def _cartilages_by_rib(smooth, cage, small_bone, allowed, body, depth, p, h, rim):
    """With no sternum in view: cartilages are the thin, superficial components in the
    cartilage window that touch a rib, named by side and by the rib they leave. Ribs are
    counted on each side from the lowest one in view, taken as rib ``lowest_rib``."""
    mid = midline_x(body)
    yy = np.nonzero(body[body.shape[0] // 2])[0]
    cy = float(np.mean(yy)) if len(yy) else body.shape[1] / 2
    # ribs apart from the spine (they join it at the transverse processes): cut a midline block
    spine = np.zeros(cage.shape, bool)
    x0, x1 = int(max(0, mid - SPINE_HALF_WIDTH_MM / h)), int(mid + SPINE_HALF_WIDTH_MM / h) + 1
    spine[:, int(cy) :, x0:x1] = True
    rib_lab, n = ndimage.label(cage & ~spine)
    sizes = np.bincount(rib_lab.ravel())
    ribs = [i for i in range(1, n + 1) if sizes[i] * h**3 >= MIN_RIB_MM3]
    xs = ndimage.mean(np.indices(cage.shape)[2], rib_lab, ribs) if ribs else []
    side_of = {i: ("L" if x > mid else "R") for i, x in zip(ribs, xs, strict=True)}
    number: dict[int, int] = {}
    counted = {}
    for side in "LR":
        mine = [i for i in ribs if side_of[i] == side]
        height = rib_order(rib_lab, mine, (cy, mid), h)
        rank, last = -1, -np.inf
        for i in sorted(mine, key=height.get):  # pieces of one rib read at about one height
            if height[i] - last > SAME_RIB_MM:
                rank += 1
            last = height[i]
            number[i] = p.lowest_rib - rank
        counted[side] = rank + 1
    comp, window = _candidates(smooth, cage, small_bone, allowed, p, h, rim)
    zone = _dilate(rib_lab > 0, max(1, round((CONTACT_MM + rim) / h)))
    comp = _split_at_ribs(comp, zone, h)
    sizes = np.bincount(comp.ravel())
    labels = np.zeros(smooth.shape, np.uint8)
    found: dict[str, int] = {}
    grow = (window | small_bone) & allowed
    pad = max(1, round(rim / h)) + 1
    objects = ndimage.find_objects(comp)
    for c in range(1, len(sizes)):
        if sizes[c] * h**3 < MIN_CARTILAGE_MM3 or objects[c - 1] is None:
            continue
        box = objects[c - 1]
        touch = (comp[box] == c) & zone[box]
        contact = _nearest_rib(rib_lab, box, h)[touch]  # the rib each contact lies by
        keep = np.isin(contact, list(number))
        if not keep.any():
            continue
        # a costal cartilage leaves its own rib and runs medially, level or rising: it may
        # reach the end of the rib above (the lower ones join the cartilage above), never the
        # rib below; so it belongs to the lowest rib it touches
        rib = int(max(np.unique(contact[keep]), key=number.get))
        mine = comp[box] == c
        if length_mm(mine, h) < MIN_CARTILAGE_LENGTH_MM:
            continue  # too short to tell a cartilage's tube from a speck
        wall = np.percentile(depth[rib_lab == rib], 90) + WALL_MARGIN_MM
        if np.median(depth[box][mine]) > wall:
            continue  # deeper than its rib: an organ's edge inside the cage, not cartilage
        name = f"{side_of[rib]}{number[rib]}"
        value = LABEL_OF.get(name, OTHER_CARTILAGE)
        box = tuple(slice(max(0, q.start - pad), q.stop + pad) for q in box)
        region = ndimage.binary_dilation(
            comp[box] == c, _ball(pad - 1), mask=grow[box] & ~cage[box]
        )
        target = labels[box]
        target[region & (target == 0)] = value
        if value != OTHER_CARTILAGE:
            found[name] = value
    diag = {
        "cartilage_components": len(found),
        "ribs_in_view": ",".join(f"{s}:{counted[s]}" for s in "LR"),
        "numbering": f"no sternum: ribs counted on each side from the lowest in view, "
        f"taken as rib {p.lowest_rib}",
    }
    return found, labels, diag


def _anterior_box(sternum: np.ndarray, shape: tuple[int, ...], h: float) -> tuple[slice, ...]:
    """Where costal cartilages can be: around the sternum, out to the sides, and 12 cm down,
    so the lower cartilages' rib junctions are in the box (a fused lower cartilage is split
    only at the ribs in view)."""
    zz, yy, xx = np.nonzero(sternum)
    lo = [zz.min() - 120 / h, yy.min() - 10 / h, xx.mean() - 150 / h]
    hi = [zz.max() + 30 / h, yy.max() + 70 / h, xx.mean() + 150 / h]
    return tuple(
        slice(int(max(0, a)), int(min(n, b + 1))) for a, b, n in zip(lo, hi, shape, strict=True)
    )


def _cartilages(smooth, sternum, cage, small_bone, allowed, p, h, rim):
    """Cartilage components that bridge a rib and the sternum, numbered from the sternal angle."""
    comp, window = _candidates(smooth, cage | sternum, small_bone, allowed, p, h, rim)
    reach = max(1, round((CONTACT_MM + rim) / h))
    st_zone, cage_zone = _dilate(sternum, reach), _dilate(cage, reach)
    comp = _split_at_ribs(comp, cage_zone, h, st_zone)
    touch_st = np.unique(comp[st_zone & (comp > 0)])
    touch_cage = set(np.unique(comp[cage_zone & (comp > 0)]).tolist())
    st_x = np.nonzero(sternum)[2].mean()
    angle = sternal_angle(sternum, h)
    sizes = np.bincount(comp.ravel())
    sides: dict[str, list[tuple[float, int]]] = {"L": [], "R": []}
    for c in touch_st:
        if c == 0 or c not in touch_cage or sizes[c] * h**3 < 150:
            continue
        zz, _, xx = np.nonzero((comp == c) & st_zone)
        side = "L" if xx.mean() > st_x else "R"  # LPS: +x is the patient's left
        sides[side].append((float(zz.mean()), int(c)))
    labels = np.zeros(smooth.shape, np.uint8)
    found: dict[str, int] = {}
    diag: dict[str, Any] = {}
    grow = (window | small_bone) & allowed
    for side, items in sides.items():
        items.sort(reverse=True)  # superior first
        if not items:
            continue
        second = int(np.argmin([abs(z - angle) for z, _ in items]))
        objects = ndimage.find_objects(comp)
        pad = max(1, round(rim / h)) + 1
        for order, (_, c) in enumerate(items):
            k = order - second + 2
            box = tuple(slice(max(0, q.start - pad), q.stop + pad) for q in objects[c - 1])
            region = ndimage.binary_dilation(
                comp[box] == c, _ball(pad - 1), mask=grow[box] & ~(cage[box] | sternum[box])
            )
            name = f"{side}{k}"
            value = LABEL_OF.get(name, OTHER_CARTILAGE)
            target = labels[box]
            target[region & (target == 0)] = value
            if name in LABEL_OF:
                found[name] = value
    diag["cartilage_components"] = int(sum(len(v) for v in sides.values()))
    return found, labels, diag


def _nearest_rib(rib_lab: np.ndarray, box: tuple[slice, ...], h: float) -> np.ndarray:
    """The label of the nearest rib piece at every voxel of ``box`` (looked for a little
    beyond it, so a rib just outside the box still counts)."""
    pad = int(np.ceil((CONTACT_MM + 3.0) / h)) + 1
    big = tuple(slice(max(0, q.start - pad), q.stop + pad) for q in box)
    sub = rib_lab[big]
    if not sub.any():
        return np.zeros(tuple(q.stop - q.start for q in box), rib_lab.dtype)
    _, idx = ndimage.distance_transform_edt(sub == 0, return_indices=True)
    nearest = sub[tuple(idx)]
    inner = tuple(slice(q.start - b.start, q.stop - b.start) for q, b in zip(box, big, strict=True))
    return nearest[inner]


def _split_at_ribs(
    comp: np.ndarray, cage_zone: np.ndarray, h: float, end_zone: np.ndarray | None = None
) -> np.ndarray:
    """Split components that join several ribs: cartilages fused by partial volume, or the
    lower cartilages (5-7), which touch where they crowd into the sternum's lower end.
    With ``end_zone`` (the sternum's reach), each rib's marker runs on along its cartilage's
    centre to the sternum, so a fused sternal end goes to the tube that leads into it."""
    out = comp.copy()
    next_id = int(comp.max()) + 1
    for c, box in enumerate(ndimage.find_objects(comp), start=1):
        if box is None:
            continue
        mine = comp[box] == c
        contacts, m = ndimage.label(mine & cage_zone[box])
        if m < 2:
            continue
        centres = ndimage.center_of_mass(contacts > 0, contacts, range(1, m + 1))
        sizes = ndimage.sum_labels(contacts > 0, contacts, range(1, m + 1))
        seeds: list[list[int]] = []
        for i in np.argsort(sizes)[::-1]:
            if sizes[i] * h**3 < 20:
                continue
            for group in seeds:
                if np.linalg.norm((np.array(centres[group[0]]) - centres[i]) * h) < 12:
                    group.append(int(i))
                    break
            else:
                seeds.append([int(i)])
        if len(seeds) < 2:
            continue
        markers = np.zeros(mine.shape, np.uint16)
        for k, group in enumerate(seeds, start=1):
            markers[np.isin(contacts, [g + 1 for g in group])] = k
        if end_zone is not None and (mine & end_zone[box]).any():
            markers = _centre_markers(mine, markers, mine & end_zone[box])
        basins = _watershed(mine, markers)
        target = out[box]
        for k in range(2, len(seeds) + 1):
            target[mine & (basins == k)] = next_id
            next_id += 1
    return out


def _centre_markers(mine: np.ndarray, markers: np.ndarray, end: np.ndarray) -> np.ndarray:
    """Each marker extended along the cheapest path from it to ``end`` through ``mine``, a
    step costing its length over the squared depth under the component's surface, so the
    path keeps to the middle of its own tube. A voxel on several paths goes to the one that
    reaches it cheapest: a lower cartilage that joins the one above runs on to the sternum
    inside that one's tube, which stays that one's."""
    depth = ndimage.distance_transform_edt(mine)
    vox = np.argwhere(mine)
    index = np.full(mine.shape, -1, np.int64)
    index[mine] = np.arange(len(vox))
    cost = 1.0 / np.maximum(depth[mine], 0.5) ** 2
    rows, cols, weights = [], [], []
    for step in np.ndindex(3, 3, 3):
        o = np.array(step) - 1
        if tuple(o) <= (0, 0, 0):  # each neighbour pair once
            continue
        q = vox + o
        ok = np.all((q >= 0) & (q < mine.shape), axis=1)
        j = np.full(len(vox), -1, np.int64)
        j[ok] = index[tuple(q[ok].T)]
        i = np.flatnonzero(j >= 0)
        rows.append(i)
        cols.append(j[i])
        weights.append(np.linalg.norm(o) * (cost[i] + cost[j[i]]) / 2)
    graph = sparse.csr_matrix(
        (np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))),
        shape=(len(vox), len(vox)),
    )
    ends = index[end]
    cheapest = np.full(mine.shape, np.inf)
    out = markers.copy()
    for k in range(1, int(markers.max()) + 1):
        dist, pred, _ = csgraph.dijkstra(
            graph,
            directed=False,
            indices=index[markers == k],
            min_only=True,
            return_predecessors=True,
        )
        node = int(ends[np.argmin(dist[ends])])
        if not np.isfinite(dist[node]):
            continue
        path = [node]
        while pred[path[-1]] >= 0:
            path.append(int(pred[path[-1]]))
        at = tuple(vox[path].T)
        nearer = (dist[path] < cheapest[at]) & (markers[at] == 0)
        sub = tuple(a[nearer] for a in at)
        out[sub], cheapest[sub] = k, dist[path][nearer]
    return out


def _watershed(mine: np.ndarray, markers: np.ndarray) -> np.ndarray:
    """Each voxel of ``mine`` to one marker: a watershed of the distance to the component's
    surface (SimpleITK), so touching tubes part at the neck between them, not where two
    fronts spreading from their ribs happen to meet (which hands a long cartilage's sternal
    end to the short one above it)."""
    depth = ndimage.distance_transform_edt(mine).astype(np.float32)
    basins = sitk.GetArrayFromImage(
        sitk.MorphologicalWatershedFromMarkers(
            sitk.GetImageFromArray(-depth),
            sitk.GetImageFromArray(markers),
            markWatershedLine=False,
            fullyConnected=True,
        )
    )
    return np.where(mine, basins, 0)


def _scores(labels, label_img, cloud, found, gt_labels, gt_surface, seen) -> dict[str, float]:
    """Dice of cartilages 2-5 and branch-label accuracy against the phantom's labels; Chamfer
    distance of P_ct to the true surfaces: P_ct to the whole surface, and the part of the
    surface P_ct should hold (``seen``, a mask; all of it when None) to P_ct."""
    roi = {k: v for k, v in found.items() if k in ROI}
    out: dict[str, float] = {"cartilages_found": float(len(roi))}
    if gt_labels is not None:
        gt = sitk.GetArrayFromImage(
            sitk.Resample(gt_labels, label_img, sitk.Transform(), sitk.sitkNearestNeighbor, 0)
        )
        gt_names = {v: k for k, v in labelmap_names(gt_labels).items()}
        want = {
            v: k.split("_")[1]
            for k, v in gt_names.items()
            if k.startswith("cartilage_") and k.split("_")[1] in ROI
        }
        truth = np.isin(gt, list(want))
        ours = np.isin(labels, [LABEL_OF[n] for n in ROI])
        out["dice_cartilage"] = float(2 * (truth & ours).sum() / max(1, truth.sum() + ours.sum()))
        right = 0
        for name, value in roi.items():
            votes = gt[labels == value]
            votes = votes[np.isin(votes, list(want))]
            if len(votes) and want[int(np.bincount(votes).argmax())] == name:
                right += 1
        out["branch_labels_correct"] = right / max(1, len(roi))
    if gt_surface is not None:
        names = label_names(gt_surface)
        ours_names = label_names(cloud)
        in_bone = np.isin(labels, [BONE, STERNUM])
        gt_points = np.asarray(gt_surface.points)
        gt_labels_ = np.asarray(gt_surface.point_data["label"])
        seen = np.ones(len(gt_points), bool) if seen is None else seen
        dists = []
        for value, name in ours_names.items():
            if name == "sternum":
                continue
            gv = [k for k, v in names.items() if v == name]
            if not gv:
                continue
            a = cloud.points[cloud.point_data["label"] == value]
            b = gt_points[gt_labels_ == gv[0]]
            b_seen = gt_points[(gt_labels_ == gv[0]) & seen]
            b_seen = b_seen[~lookup(in_bone, b_seen, label_img)]  # inside rib/sternum: unseen
            dists.append((nearest_distances(a, b).mean() + nearest_distances(b_seen, a).mean()) / 2)
        if dists:
            out["chamfer_mm"] = float(np.mean(dists))
    return out
