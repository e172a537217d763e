"""In-memory data types of node kinds that no library already provides (sweeps, paths)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np
import pyvista as pv
import SimpleITK as sitk


@dataclass(eq=False)
class Sweep:
    """A tracked 2-D ultrasound sweep (or a sweep of masks with the same poses).

    ``image_to_reference[i]`` is the rigid pose of frame ``i``: it maps a point of the image plane,
    in millimetres from the centre of the first pixel (x along columns, y down the rows, z = 0),
    into the reference frame (the robot base, LPS, mm). Pixel spacing is separate, in ``spacing``.
    ``frame_fields`` holds a recording's own per-frame text fields (PLUS's
    ``Seq_FrameNNNN_<Name>``), one string per frame, empty where a frame has none.
    """

    frames: np.ndarray
    image_to_reference: np.ndarray
    timestamps: np.ndarray
    spacing: tuple[float, float]
    meta: dict[str, str] = field(default_factory=dict)
    frame_fields: dict[str, tuple[str, ...]] = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return int(self.frames.shape[0])

    def pixel_to_reference(self, index: int, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """World positions (mm) of pixels (``rows``, ``cols``) of frame ``index``."""
        local = np.stack(
            [cols * self.spacing[0], rows * self.spacing[1], np.zeros_like(cols, float)], axis=-1
        )
        pose = self.image_to_reference[index]
        return local @ pose[:3, :3].T + pose[:3, 3]


@dataclass(eq=False)
class Waypoint:
    """One waypoint of a scanning path: where the probe goes and which way its aperture points."""

    id: str
    position: np.ndarray
    side: str = ""
    space: str = ""
    direction: np.ndarray | None = None
    safe: bool | None = None
    attrs: dict[str, object] = field(default_factory=dict)


@dataclass(eq=False)
class Path:
    """An ordered list of waypoints; the order is the order the robot visits them."""

    waypoints: list[Waypoint]

    @property
    def positions(self) -> np.ndarray:
        return np.array([w.position for w in self.waypoints], dtype=float).reshape(-1, 3)

    def by_id(self) -> dict[str, Waypoint]:
        return {w.id: w for w in self.waypoints}


def labelled_points(points: np.ndarray, labels: np.ndarray, names: dict[int, str]) -> pv.PolyData:
    """A point cloud with an integer point array ``label`` and its names stored in the file.

    Names travel as field array ``label_names`` ("value:name" strings) so ParaView and Slicer
    users see them too.
    """
    poly = pv.PolyData(np.asarray(points, dtype=float))
    poly.point_data["label"] = np.asarray(labels, dtype=np.int32)
    poly.field_data["label_names"] = np.array([f"{k}:{v}" for k, v in sorted(names.items())])
    return poly


def label_names(poly: pv.PolyData) -> dict[int, str]:
    """The ``{value: name}`` map of a labelled cloud made by ``labelled_points``."""
    pairs = (str(s).split(":", 1) for s in poly.field_data["label_names"])
    return {int(k): v for k, v in pairs}


def point_labels(poly: pv.PolyData) -> tuple[np.ndarray | None, dict[int, str]]:
    """A cloud's per-point labels and their names, or ``(None, {})`` for an unlabelled cloud:
    the one check of the ``label`` array and ``label_names`` field every reader needs."""
    if "label" in poly.point_data and "label_names" in poly.field_data:
        return np.asarray(poly.point_data["label"]), label_names(poly)
    return None, {}


LABELS_KEY = "ribpath_labels"


def attach_label_names(img: sitk.Image, names: dict) -> sitk.Image:
    """Give a labelmap image its ``{value: name}`` map in memory (image metadata), so a method
    that receives only the image still knows what each value means."""
    img.SetMetaData(LABELS_KEY, json.dumps({str(k): str(v) for k, v in names.items()}))
    return img


def labelmap_names(img: sitk.Image) -> dict[int, str]:
    """The ``{value: name}`` map the host attached to a labelmap (empty when none)."""
    if not img.HasMetaDataKey(LABELS_KEY):
        return {}
    return {int(k): v for k, v in json.loads(img.GetMetaData(LABELS_KEY)).items()}
