"""``ct.labelmap``: P_ct from a label map of the CT (TotalSegmentator, 3D Slicer, the phantom).

The label map names the cartilage (all cartilages may be one label, as TotalSegmentator's
``costal_cartilages``), each rib by side and number, and the sternum. The cartilage is split
into branches by the rib each part joins: voxels touching a rib seed that rib's branch, and a
watershed of the distance to the cartilage's surface shares out the rest, so touching
cartilages part at the neck between them. Branch names are exact: they come from the ribs'
labels. The output nodes are those of ``ct.threshold``.
"""

from __future__ import annotations

import re
import time
from typing import Any

import numpy as np
import pyvista as pv
import SimpleITK as sitk
from scipy import ndimage

from ribpath.scene import labelmap_names

from .extract import LABEL_OF, NAMES, OTHER_CARTILAGE, _scores, _watershed, resample_lps
from .points import BONE, STERNUM, bone_mesh, facing_part, level_half, point_cloud

RIB = re.compile(r"^rib_?(left|right|l|r)_?(\d{1,2})$", re.IGNORECASE)
BONE_NAMES = re.compile(r"^(rib|vertebra|sternum|clavic|scapul|humerus|bone)", re.IGNORECASE)


def classes(names: dict[int, str]) -> tuple[list[int], dict[int, str], list[int], list[int]]:
    """Label values of the cartilage, of each rib (``{value: 'L7'}``), of the sternum and of
    all bone, read from the names (TotalSegmentator's ``rib_left_7``, ``costal_cartilages``;
    the phantom's ``rib_L7``, ``cartilage_L7``)."""
    cartilage, ribs, sternum, bone = [], {}, [], []
    for value, name in names.items():
        key = name.strip().lower().replace(" ", "_")
        rib = RIB.match(key)
        if rib:
            ribs[value] = f"{rib.group(1)[0].upper()}{int(rib.group(2))}"
        if "cartilage" in key:
            cartilage.append(value)
        elif key == "sternum":
            sternum.append(value)
        if BONE_NAMES.match(key) and "cartilage" not in key:
            bone.append(value)
    return cartilage, ribs, sternum, bone


def split_by_rib(
    cartilage: np.ndarray, rib_of: np.ndarray, h: float, contact_mm: float, reach_mm: float
) -> np.ndarray:
    """Each cartilage voxel's rib (a ``rib_of`` value; 0 none): contacts within ``contact_mm``
    of a rib seed that rib, a watershed of the distance to the cartilage's surface floods the
    rest from them; pieces touching no rib go to the nearest rib within ``reach_mm``."""
    ribs = rib_of > 0
    dist, (iz, iy, ix) = ndimage.distance_transform_edt(~ribs, sampling=h, return_indices=True)
    nearest = rib_of[iz, iy, ix]
    markers = np.where(cartilage & (dist <= contact_mm), nearest, 0).astype(np.uint16)
    out = _watershed(cartilage, markers) if markers.any() else np.zeros(cartilage.shape, int)
    comps, _ = ndimage.label(cartilage)
    seeded = np.zeros(comps.max() + 1, bool)
    seeded[np.unique(comps[markers > 0])] = True
    seeded[0] = False
    out[~seeded[comps]] = 0  # the flood crosses the background: keep it inside each piece
    pieces, _ = ndimage.label(cartilage & (out == 0))
    for i, box in enumerate(ndimage.find_objects(pieces), start=1):
        piece = pieces[box] == i
        d = dist[box][piece]
        if d.min() <= reach_mm:
            out[box][piece] = nearest[box][piece][np.argmin(d)]
    return out


def extract_labelmap(
    ct: sitk.Image,
    seg: sitk.Image,
    p: Any,
    gt_labels: sitk.Image | None,
    gt_surface: pv.PolyData | None,
) -> dict[str, Any]:
    """P_ct, bone mesh and labels from the label map ``seg`` of the CT ``ct``."""
    t = time.perf_counter()
    names = labelmap_names(seg)
    cart_values, ribs, sternum_values, bone_values = classes(names)
    if not cart_values:
        raise ValueError(
            "the label map names no cartilage (TotalSegmentator: costal_cartilages); labels: "
            + ", ".join(sorted(set(names.values()))[:12])
        )
    if not ribs:
        raise ValueError("the label map names no rib by side and number (e.g. rib_left_7)")
    h = p.working_mm
    grid = resample_lps(ct, h)
    lab = sitk.GetArrayFromImage(
        sitk.Resample(
            sitk.Cast(seg, sitk.sitkUInt16), grid, sitk.Transform(), sitk.sitkNearestNeighbor, 0
        )
    )
    cartilage = np.isin(lab, cart_values)
    if not cartilage.any():
        raise ValueError("the label map's cartilage does not overlap the CT")
    rib_names = sorted(set(ribs.values()), key=lambda n: (n[0], int(n[1:])))
    code = {name: i for i, name in enumerate(rib_names, start=1)}
    rib_of = np.zeros(lab.shape, np.uint16)
    for value, name in ribs.items():
        rib_of[lab == value] = code[name]
    pad = int(np.ceil(p.reach_mm / h)) + 2
    zz, yy, xx = np.nonzero(cartilage)
    box = tuple(slice(max(0, int(a.min()) - pad), int(a.max()) + pad + 1) for a in (zz, yy, xx))
    owner = np.zeros(lab.shape, np.int64)
    owner[box] = split_by_rib(cartilage[box], rib_of[box], h, p.contact_mm, p.reach_mm)

    labels = np.zeros(lab.shape, np.uint8)
    labels[np.isin(lab, bone_values)] = BONE
    labels[np.isin(lab, sternum_values)] = STERNUM
    labels[cartilage] = OTHER_CARTILAGE
    found: dict[str, int] = {}
    min_voxels = p.min_branch_mm3 / h**3
    for name, i in code.items():
        part = cartilage & (owner == i)
        if part.sum() >= min_voxels and name in LABEL_OF:
            labels[part] = LABEL_OF[name]
            found[name] = LABEL_OF[name]
    label_img = sitk.GetImageFromArray(labels)
    label_img.CopyInformation(grid)
    seconds = {"split_s": time.perf_counter() - t}

    t = time.perf_counter()
    targets = [(n, found[n]) for n in sorted(found, key=lambda n: (n[0], int(n[1:])))]
    if (labels == STERNUM).any():
        targets.append(("sternum", STERNUM))
    cloud = point_cloud(None, labels, targets, p, grid, level_half)
    seconds["points_s"] = time.perf_counter() - t
    mesh = bone_mesh(np.isin(labels, [BONE, STERNUM]), grid)

    seen = None
    if gt_surface is not None and p.facing_deg < 180:
        seen = facing_part(gt_surface, np.asarray(p.anterior), max(1.0, p.facing_deg - 10))
    metrics = _scores(labels, label_img, cloud, found, gt_labels, gt_surface, seen)
    return {
        "cartilage_points": cloud,
        "bone_mesh": mesh,
        "ct_labels": label_img,
        "meta": {"ct_labels": {"labels": {str(k): v for k, v in NAMES.items()}}},
        "metrics": metrics,
        "diagnostics": {
            **{k: round(v, 3) for k, v in seconds.items()},
            "found": ",".join(n for n, _ in targets if n != "sternum") or "none",
            "sternum": "found" if STERNUM in labels else "not in view",
            "ribs_in_view": ",".join(rib_names),
            "numbering": "rib labels of the label map",
        },
    }
