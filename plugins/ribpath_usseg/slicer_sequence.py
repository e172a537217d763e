"""3D Slicer sequences: volume sequences (``.seq.nrrd``) of 2-D frames read as a stack and
masks written back as a labelmap volume sequence Slicer loads beside its frames; segmentation
sequences (``.seq.mrb`` bundles) read as masks on a volume sequence's frames.

Slicer stores a sequence of volumes that share their geometry as one NRRD file with a list
axis first (``kinds: list domain domain domain``, ``sizes: N I J K``), its index in the
custom fields ``axis 0 index type`` / ``axis 0 index values``, and the class of its items in
``DataNodeClassName`` (``vtkMRMLLabelMapVolumeNode`` for labelmaps). ITK reads the list axis as
pixel components (``NRRD_kinds[pixel] == "list"``).
"""

from __future__ import annotations

import gzip
from pathlib import Path
from typing import Any

import numpy as np

from ribpath import DataError

LIST_KIND = "NRRD_kinds[pixel]"
LABELMAP = "vtkMRMLLabelMapVolumeNode"


def is_sequence(img: Any) -> bool:
    """Whether an image SimpleITK read is a Slicer volume sequence (a list axis)."""
    return img.HasMetaDataKey(LIST_KIND) and img.GetMetaData(LIST_KIND) == "list"


def frames(img: Any, path: Path) -> np.ndarray:
    """The (N, H, W) frames of a volume sequence whose items are single slices."""
    import SimpleITK as sitk

    a = sitk.GetArrayFromImage(img)  # (K, J, I, N): the list axis varies fastest
    if a.ndim != 4 or a.shape[0] != 1:
        raise DataError(f"{path}: a sequence of 3-D volumes {a.shape[2::-1]}, not of 2-D frames")
    return np.ascontiguousarray(np.moveaxis(a[0], -1, 0))


def _index(img: Any, n: int) -> tuple[str, str, str]:
    """The sequence's index name, type and values (Slicer's defaults when the file has none)."""
    keys = set(img.GetMetaDataKeys())
    values = next((img.GetMetaData(k) for k in keys if k.endswith("index values")), "")
    kind = next((img.GetMetaData(k) for k in keys if k.endswith("index type")), "numeric")
    if len(values.split()) != n:
        values = " ".join(str(k) for k in range(n))
    name = img.GetMetaData("NRRD_labels[pixel]") if "NRRD_labels[pixel]" in keys else "frame"
    return name or "frame", kind, values


def write_labelmap(masks: np.ndarray, like: Any, path: Path) -> None:
    """``masks`` (N, H, W) uint8 as a labelmap volume sequence with the geometry and index of
    the sequence ``like`` (an image SimpleITK read), gzip-encoded, as Slicer writes one."""
    n, h, w = masks.shape
    spacing, origin = like.GetSpacing(), like.GetOrigin()
    d = np.asarray(like.GetDirection(), float).reshape(3, 3)
    axes = " ".join(
        "(" + ",".join(f"{v:.17g}" for v in d[:, i] * spacing[i]) + ")" for i in range(3)
    )
    name, kind, values = _index(like, n)
    header = "\n".join(
        [
            "NRRD0004",
            "type: unsigned char",
            "dimension: 4",
            "space: left-posterior-superior",
            f"sizes: {n} {w} {h} 1",
            f"space directions: none {axes}",
            "kinds: list domain domain domain",
            f'labels: "{name}" "" "" ""',
            "endian: little",
            "encoding: gzip",
            "space origin: (" + ",".join(f"{v:.17g}" for v in origin) + ")",
            f"axis 0 index type:={kind}",
            f"axis 0 index values:={values}",
            f"DataNodeClassName:={LABELMAP}",
        ]
    )
    data = np.ascontiguousarray(np.moveaxis(masks.astype(np.uint8), 0, -1)).tobytes()
    path.write_bytes(header.encode("latin-1") + b"\n\n" + gzip.compress(data, mtime=0))


# A sequence of nodes that are not volumes (segmentations, typically: the masks a user paints
# over a volume sequence in Segment Editor) Slicer saves as a sequence bundle, ``.seq.mrb``: a
# zip of a small MRML scene (``<name>/<name>.mrml``) holding each item's node and storage node
# (``fileName`` relative to the scene, URL-encoded), their files under ``Data/``, and one
# ``Sequence`` node tagged ``singletonTag="SequenceIndex"`` whose ``indexValues`` lists
# ``nodeID:value;...`` (vtkMRMLSequenceStorageNode, vtkMRMLSequenceNode::WriteXML).
BUNDLE = ".seq.mrb"


def is_bundle(path: Path) -> bool:
    return path.name.lower().endswith(BUNDLE)


def bundle_masks(path: Path, like: Any) -> tuple[np.ndarray, np.ndarray]:
    """The masks (N, H, W) uint8 of a segmentation sequence bundle on the frames of the volume
    sequence ``like`` (an image SimpleITK read), matched by index value, and which frames have
    one (a user may segment only some): nonzero wherever any segment is, each item resampled
    from its own geometry (Slicer crops a segmentation to its extent) onto the frames'."""
    import tempfile
    import xml.etree.ElementTree as ET
    import zipfile
    from urllib.parse import unquote

    import SimpleITK as sitk

    if like is None or not is_sequence(like):
        raise DataError(f"{path}: a segmentation sequence needs its image to be a volume sequence")
    try:
        with zipfile.ZipFile(path) as zf, tempfile.TemporaryDirectory() as tmp:
            scenes = sorted((n for n in zf.namelist() if n.endswith(".mrml")), key=_depth)
            if not scenes:
                raise DataError(f"{path}: no MRML scene in the bundle")
            zf.extractall(tmp)
            scene = Path(tmp) / scenes[0]
            nodes = {e.get("id"): e for e in ET.parse(scene).getroot() if e.get("id")}
            items = _bundle_items(nodes, path)
            n = like.GetNumberOfComponentsPerPixel()
            where = _frame_of_value(_index(like, n)[1:], n)
            out = np.zeros((n, like.GetSize()[1], like.GetSize()[0]), np.uint8)
            seen = np.zeros(n, bool)
            ref = sitk.Image(like.GetSize(), sitk.sitkUInt8)
            ref.SetOrigin(like.GetOrigin())
            ref.SetSpacing(like.GetSpacing())
            ref.SetDirection(like.GetDirection())
            for node_id, value in items:
                k = where(value)
                if k is None:
                    raise DataError(f"{path}: item {value!r} matches no frame of its image")
                file = scene.parent / unquote(_storage_file(nodes, node_id, path))
                seg = sitk.ReadImage(str(file))
                if seg.GetNumberOfComponentsPerPixel() > 1:  # one layer per component
                    seg = sitk.VectorMagnitude(sitk.Cast(seg, sitk.sitkVectorFloat32))
                on = sitk.Resample(seg != 0, ref, sitk.Transform(), sitk.sitkNearestNeighbor, 0)
                out[k], seen[k] = sitk.GetArrayFromImage(on)[0], True
    except (zipfile.BadZipFile, OSError, ET.ParseError, RuntimeError) as e:
        first = str(e).strip().splitlines()[-1] if str(e).strip() else type(e).__name__
        raise DataError(f"{path}: not a readable Slicer sequence bundle ({first})") from None
    return out, seen


def _depth(name: str) -> int:
    return name.count("/")


def _bundle_items(nodes: dict, path: Path) -> list[tuple[str, str]]:
    """(data node id, index value) of every item of the bundle's sequence index."""
    index = [e for e in nodes.values() if e.get("singletonTag") == "SequenceIndex"]
    if not index:
        raise DataError(f"{path}: no sequence index (a Sequence node tagged SequenceIndex)")
    items = []
    for entry in (index[0].get("indexValues") or "").split(";"):
        node_id, sep, value = entry.partition(":")
        if sep and node_id:
            items.append((node_id, value.strip()))
    if not items:
        raise DataError(f"{path}: its sequence index lists no items")
    return items


def _storage_file(nodes: dict, node_id: str, path: Path) -> str:
    """The file of a data node, through its storage reference (``references="storage:ID;"``,
    or the older ``storageNodeRef``)."""
    node = nodes.get(node_id)
    if node is None:
        raise DataError(f"{path}: item node {node_id} is not in the bundle's scene")
    refs = dict(
        part.split(":", 1) for part in (node.get("references") or "").split(";") if ":" in part
    )
    storage = nodes.get(refs.get("storage") or node.get("storageNodeRef") or "")
    if storage is None or not storage.get("fileName"):
        raise DataError(f"{path}: item node {node_id} has no stored file")
    return storage.get("fileName")


def _frame_of_value(index: tuple[str, str], n: int):
    """A function from an index value to the frame holding it (None for no frame): numeric
    indices match within Slicer's default tolerance (0.001), text ones exactly."""
    kind, values = index
    given = values.split()
    try:
        at = np.array([float(v) for v in given]) if kind == "numeric" else None
    except ValueError:
        at = None
    if at is not None:

        def numeric(value: str) -> int | None:
            try:
                k = int(np.argmin(np.abs(at - float(value))))
            except ValueError:
                return None
            return k if abs(at[k] - float(value)) <= 1e-3 else None

        return numeric
    return lambda value: given.index(value) if value in given else None
