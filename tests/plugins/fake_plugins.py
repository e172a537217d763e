"""Tiny in-process plugins for the host's tests (no entry points needed)."""

from __future__ import annotations

import sys
from types import SimpleNamespace

import numpy as np
import pyvista as pv
import SimpleITK as sitk
from pydantic import Field

from ribpath import Method, Params, hookimpl
from ribpath.scene import LinearTransform, Node, Path, Waypoint


class ThresholdParams(Params):
    threshold_hu: float = Field(300.0, ge=-1000, le=3000, description="bone threshold (HU)")


def threshold(inputs, p: ThresholdParams):
    ct = inputs["ct"]
    arr = sitk.GetArrayFromImage(ct)
    idx = np.argwhere(arr > p.threshold_hu)[:, ::-1].astype(float)
    pts = np.array([ct.TransformContinuousIndexToPhysicalPoint(i.tolist()) for i in idx])
    return {"cartilage_points": pv.PolyData(pts), "metrics": {"voxels": float(len(pts))}}


def centroid_path(inputs, p: Params):
    c = np.asarray(inputs["cartilage_points"].points).mean(axis=0)
    return {"waypoints": Path([Waypoint("W1", c, "L", "2-3")])}


def shift_source(inputs, p: Params):
    rng = np.random.default_rng(p.seed)
    pts = rng.normal(size=(300, 3)) * [30, 8, 40]
    return {
        "nodes": [Node("us_points", "points", pv.PolyData(pts + np.array([5.0, 0, 0])), "patient")]
    }


def raising(inputs, p):
    raise RuntimeError("boom")


def exiting(inputs, p):
    sys.exit(3)


def wrong_type(inputs, p):
    return [1, 2, 3]


def nan_points(inputs, p):
    moved = pv.PolyData(np.full((5, 3), np.nan))
    return {"transform": LinearTransform.identity(), "moved": moved}


def plugin(*methods: Method) -> SimpleNamespace:
    """A plugin object contributing ``methods``."""

    @hookimpl
    def ribpath_methods():
        return list(methods)

    return SimpleNamespace(ribpath_methods=ribpath_methods)


BASIC = plugin(
    Method("ct.test-threshold", "ct_extraction", ThresholdParams, threshold, "test threshold"),
    Method("path.test-centroid", "path_planning", Params, centroid_path),
    Method("source.test-patient", "source", Params, shift_source),
)
BROKEN = plugin(
    Method("registration.raises", "registration", Params, raising),
    Method("registration.exits", "registration", Params, exiting),
    Method("registration.wrong-type", "registration", Params, wrong_type),
    Method("registration.nan", "registration", Params, nan_points),
)
