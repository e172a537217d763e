"""Scene model: nodes, their kinds and files, transforms, and the scene folder."""

from ribpath.scene.data import (
    Path,
    Sweep,
    Waypoint,
    attach_label_names,
    label_names,
    labelled_points,
    labelmap_names,
    point_labels,
)
from ribpath.scene.node import FRAMES, KINDS, Node, Provenance
from ribpath.scene.scene import Scene
from ribpath.scene.storage import read_sequence_metafile, same_data
from ribpath.scene.transforms import (
    DisplacementFieldTransform,
    LinearTransform,
    Transform,
    nearest_rigid,
)

__all__ = [
    "FRAMES",
    "KINDS",
    "DisplacementFieldTransform",
    "LinearTransform",
    "Node",
    "Path",
    "Provenance",
    "Scene",
    "Sweep",
    "Transform",
    "Waypoint",
    "attach_label_names",
    "label_names",
    "labelled_points",
    "labelmap_names",
    "nearest_rigid",
    "point_labels",
    "read_sequence_metafile",
    "same_data",
]
