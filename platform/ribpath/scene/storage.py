"""On-disk formats of the node kinds: one writer, reader and validator per kind.

Every format opens in a common tool: NIfTI (3D Slicer, ITK-SNAP, nibabel), VTK XML PolyData
(ParaView, Slicer), PLUS sequence metafiles (Slicer's Sequences module, PLUS), ITK transform
files, and Slicer markups JSON. Coordinates are LPS millimetres throughout.
"""

from __future__ import annotations

import gzip
import io
import json
import re
import struct
import zipfile
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path as FsPath
from typing import Any

import numpy as np
import pyvista as pv
import SimpleITK as sitk
import vtk

from ribpath import toolkit_log
from ribpath.errors import DataError, SceneError
from ribpath.scene.data import Path, Sweep, Waypoint, label_names, labelmap_names
from ribpath.scene.transforms import DisplacementFieldTransform, LinearTransform

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
MARKUPS_SCHEMA = (
    "https://raw.githubusercontent.com/slicer/slicer/master/Modules/Loadable/Markups/"
    "Resources/Schema/markups-schema-v1.0.3.json#"
)
_INTEGER_PIXELS = {
    sitk.sitkUInt8,
    sitk.sitkInt8,
    sitk.sitkUInt16,
    sitk.sitkInt16,
    sitk.sitkUInt32,
    sitk.sitkInt32,
    sitk.sitkUInt64,
    sitk.sitkInt64,
}


@dataclass(frozen=True)
class KindFormat:
    """How one node kind is checked, written and read."""

    suffix: str
    validate: Callable[[Any, dict[str, Any]], None]
    write: Callable[[Any, FsPath], dict[str, FsPath]]  # returns sidecar files by role
    read: Callable[[FsPath, dict[str, FsPath]], Any]


# ---------------------------------------------------------------- validation


def _check_rotation(r: np.ndarray, what: str) -> None:
    if not np.allclose(r.T @ r, np.eye(3), atol=1e-4) or np.linalg.det(r) <= 0:
        raise DataError(f"{what}: rotation part is not orthonormal (not a rigid pose)")


def _validate_image(img: Any, meta: dict[str, Any]) -> None:
    if not isinstance(img, sitk.Image):
        raise DataError(f"image data must be a SimpleITK.Image, got {type(img).__name__}")
    if img.GetDimension() not in (2, 3) or 0 in img.GetSize():
        raise DataError(f"image must be 2-D or 3-D and non-empty, got size {img.GetSize()}")
    if img.GetPixelID() not in _INTEGER_PIXELS:
        if not np.all(np.isfinite(sitk.GetArrayViewFromImage(img))):
            raise DataError("image holds NaN or infinite voxels")


def label_values(array: np.ndarray) -> np.ndarray:
    """The distinct values of an integer array, sorted, as ``np.unique`` gives them. An 8- or
    16-bit unsigned array (every labelmap ribpath writes or reads) is counted in chunks by
    ``np.bincount`` (one pass, no sort) in bounded memory."""
    flat = np.asarray(array).reshape(-1)
    if flat.dtype not in (np.uint8, np.uint16):
        return np.unique(flat)
    counts = np.zeros(np.iinfo(flat.dtype).max + 1, np.int64)
    for start in range(0, len(flat), 1 << 22):
        counts += np.bincount(flat[start : start + (1 << 22)], minlength=len(counts))
    return np.flatnonzero(counts).astype(flat.dtype)


def _validate_labelmap(img: Any, meta: dict[str, Any]) -> None:
    _validate_image(img, meta)
    if img.GetPixelID() not in _INTEGER_PIXELS:
        raise DataError("labelmap must have an integer pixel type")
    names = meta.get("labels")
    if not isinstance(names, dict) or not names:
        raise DataError("labelmap needs meta['labels'] = {value: name}")
    present = {int(v) for v in label_values(sitk.GetArrayViewFromImage(img))} - {0}
    unnamed = present - {int(k) for k in names}
    if unnamed:
        raise DataError(f"labelmap values without a name in meta['labels']: {sorted(unnamed)}")


def _validate_polydata(poly: Any, meta: dict[str, Any], *, mesh: bool) -> None:
    if not isinstance(poly, pv.PolyData):
        raise DataError(f"points/mesh data must be a pyvista.PolyData, got {type(poly).__name__}")
    if poly.n_points == 0:
        raise DataError("point set is empty")
    if not np.all(np.isfinite(poly.points)):
        raise DataError("point set holds NaN or infinite coordinates")
    if mesh and poly.n_faces == 0:
        raise DataError("mesh has no faces")
    if "label" in poly.point_data:
        try:
            names = label_names(poly)
        except (KeyError, ValueError):
            raise DataError(
                "point array 'label' needs field array 'label_names' of 'value:name' strings"
            ) from None
        unnamed = {int(v) for v in np.unique(poly.point_data["label"])} - set(names)
        if unnamed:
            raise DataError(f"point labels without a name in 'label_names': {sorted(unnamed)}")


def _validate_sweep(sweep: Any, meta: dict[str, Any]) -> None:
    if not isinstance(sweep, Sweep):
        raise DataError(f"sweep data must be a ribpath Sweep, got {type(sweep).__name__}")
    f, poses, ts = sweep.frames, sweep.image_to_reference, sweep.timestamps
    if not isinstance(f, np.ndarray) or f.dtype != np.uint8 or f.ndim != 3:
        raise DataError("sweep frames must be a uint8 array of shape (N, H, W)")
    n = f.shape[0]
    if n == 0 or 0 in f.shape:
        raise DataError("sweep has no frames")
    if np.shape(poses) != (n, 4, 4):
        raise DataError(f"sweep has {n} frames but image_to_reference has shape {np.shape(poses)}")
    if np.shape(ts) != (n,):
        raise DataError(f"sweep has {n} frames but {np.size(ts)} timestamps")
    if not (np.all(np.isfinite(poses)) and np.all(np.isfinite(ts))):
        raise DataError("sweep poses or timestamps hold NaN or infinite values")
    if np.any(np.diff(ts) <= 0):
        raise DataError("sweep timestamps are not strictly increasing (missing or repeated)")
    if not np.allclose(poses[:, 3], [0, 0, 0, 1]):
        raise DataError("sweep pose matrices must have last row 0 0 0 1")
    r = poses[:, :3, :3]
    gram = np.einsum("nji,njk->nik", r, r)
    bad = np.flatnonzero(
        ~np.all(np.isclose(gram, np.eye(3), atol=1e-4), axis=(1, 2)) | (np.linalg.det(r) <= 0)
    )
    if bad.size:
        raise DataError(f"sweep frame {bad[0]}: pose rotation is not orthonormal (not rigid)")
    sx, sy = sweep.spacing
    if not (sx > 0 and sy > 0 and np.isfinite(sx) and np.isfinite(sy)):
        raise DataError(f"sweep pixel spacing must be positive, got {sweep.spacing}")
    for name, values in sweep.frame_fields.items():
        if not FIELD_NAME.fullmatch(name) or name in FRAME_KEYS or name.endswith(TRANSFORM_KEYS):
            raise DataError(f"sweep frame field {name!r}: not a free PLUS per-frame field name")
        if len(values) != n:
            raise DataError(f"sweep frame field {name!r}: {len(values)} values for {n} frames")
        if any("\n" in str(v) for v in values):
            raise DataError(f"sweep frame field {name!r}: a value holds a line break")


def _validate_transform(t: Any, meta: dict[str, Any]) -> None:
    if not isinstance(t, LinearTransform | DisplacementFieldTransform):
        raise DataError(
            "transform data must be a LinearTransform or DisplacementFieldTransform, "
            f"got {type(t).__name__}"
        )
    if meta.get("rigid") and isinstance(t, LinearTransform):
        _check_rotation(t.matrix[:3, :3], "rigid transform")


def _validate_path(path: Any, meta: dict[str, Any]) -> None:
    if not isinstance(path, Path):
        raise DataError(f"path data must be a ribpath Path, got {type(path).__name__}")
    ids = [w.id for w in path.waypoints]
    if len(set(ids)) != len(ids):
        raise DataError("path has duplicate waypoint ids")
    for w in path.waypoints:
        if np.shape(w.position) != (3,) or not np.all(np.isfinite(w.position)):
            raise DataError(f"waypoint '{w.id}': position must be 3 finite numbers")
        if w.direction is not None and (
            np.shape(w.direction) != (3,) or not np.all(np.isfinite(w.direction))
        ):
            raise DataError(f"waypoint '{w.id}': direction must be 3 finite numbers")


def _validate_table(table: Any, meta: dict[str, Any]) -> None:
    if not isinstance(table, dict):
        raise DataError(f"table data must be a dict, got {type(table).__name__}")
    try:
        json.dumps(table, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise DataError(f"table is not plain JSON (numbers must be finite): {exc}") from None


def _validate_figure(png: Any, meta: dict[str, Any]) -> None:
    if not isinstance(png, bytes) or not png.startswith(PNG_SIGNATURE):
        raise DataError("figure data must be PNG bytes")


# ---------------------------------------------------------------- images


def _write_image(img: sitk.Image, path: FsPath) -> dict[str, FsPath]:
    sitk.WriteImage(img, str(path), useCompression=True)
    return {}


# 3D Slicer colour-table rows for label maps: value, name, R G B A (0-255)
_COLOURS = [
    (230, 25, 75), (60, 180, 75), (255, 225, 25), (0, 130, 200), (245, 130, 48),
    (145, 30, 180), (70, 240, 240), (240, 50, 230), (210, 245, 60), (250, 190, 212),
    (0, 128, 128), (220, 190, 255), (170, 110, 40), (255, 250, 200), (128, 0, 0),
    (170, 255, 195), (128, 128, 0), (255, 215, 180), (0, 0, 128), (128, 128, 128),
]  # fmt: skip


def _write_labelmap(img: sitk.Image, path: FsPath) -> dict[str, FsPath]:
    """The label map as NIfTI, and beside it a 3D Slicer colour table (``.ctbl``: value,
    name, colour), so a viewer shows each label by name."""
    _write_image(img, path)
    names = labelmap_names(img)
    table = path.with_name(path.name.replace(".nii.gz", "") + ".ctbl")
    rows = [
        "# Color table file " + table.name,
        f"# {len(names) + 1} values",
        "0 background 0 0 0 0",
    ]
    for value in sorted(names):
        r, g, b = _COLOURS[value % len(_COLOURS)]
        name = re.sub(r"\s+", "_", str(names[value])) or f"label_{value}"
        rows.append(f"{value} {name} {r} {g} {b} 255")
    table.write_text("\n".join(rows) + "\n")
    return {"colors": table}


def check_nifti_complete(path: FsPath) -> None:
    """Refuse a truncated NIfTI (ITK reads a short file silently, filling the rest with zeros)
    and one whose voxel spacing is zero, negative, NaN or absurd (ITK replaces it)."""
    opener = gzip.open if path.name.endswith(".gz") else open
    try:
        with opener(path, "rb") as fh:
            header = fh.read(348)
            if len(header) < 348:
                raise SceneError(f"{path.name}: truncated NIfTI header")
            order = "<" if struct.unpack("<i", header[:4])[0] == 348 else ">"
            if struct.unpack(order + "i", header[:4])[0] != 348:
                raise SceneError(f"{path.name}: not a NIfTI-1 file")
            dims = struct.unpack(order + "8h", header[40:56])
            pixdim = np.array(struct.unpack(order + "8f", header[76:108]))[1 : min(dims[0], 3) + 1]
            if not (np.all(np.isfinite(pixdim)) and np.all(pixdim > 0) and np.all(pixdim < 1e3)):
                raise SceneError(  # ITK would put 1 mm in their place without a word
                    f"{path.name}: voxel spacing {tuple(pixdim.tolist())} in the NIfTI header is "
                    "not finite and positive"
                )
            bitpix = struct.unpack(order + "h", header[72:74])[0]
            vox_offset = struct.unpack(order + "f", header[108:112])[0]
            count = int(np.prod([max(d, 1) for d in dims[1 : dims[0] + 1]], dtype=np.int64))
            need = int(vox_offset) + count * bitpix // 8 - 348
            got = 0
            while got < need and (chunk := fh.read(min(1 << 22, need - got))):
                got += len(chunk)
    except (OSError, EOFError, zlib.error, struct.error) as exc:
        raise SceneError(f"{path.name}: corrupt or truncated NIfTI ({exc})") from None
    if got < need:
        raise SceneError(f"{path.name}: truncated NIfTI ({got + 348} of {need + 348} bytes)")


def _read_image(path: FsPath, sidecars: dict[str, FsPath]) -> sitk.Image:
    check_nifti_complete(path)
    reader = sitk.ImageFileReader()
    reader.SetImageIO("NiftiImageIO")
    reader.SetFileName(str(path))
    img = reader.Execute()
    check_geometry(img, path.name)
    return img


def check_geometry(img: sitk.Image, path: FsPath) -> None:
    """Refuse spacing, origin or direction that ITK would silently replace or misuse."""
    spacing, origin = np.array(img.GetSpacing()), np.array(img.GetOrigin())
    d = img.GetDimension()
    direction = np.array(img.GetDirection()).reshape(d, d)
    if not (np.all(np.isfinite(spacing)) and np.all(spacing > 0) and np.all(spacing < 1e3)):
        raise SceneError(f"{path}: voxel spacing {tuple(spacing)} is not finite and positive")
    if not np.all(np.isfinite(origin)):
        raise SceneError(f"{path}: origin {tuple(origin)} is not finite")
    if not np.allclose(direction @ direction.T, np.eye(d), atol=1e-3):
        raise SceneError(f"{path}: direction matrix is not orthonormal")


# ---------------------------------------------------------------- points and meshes


SPACE = "SPACE"  # 3D Slicer's field array naming a model file's coordinate system


def _write_polydata(poly: pv.PolyData, path: FsPath) -> dict[str, FsPath]:
    """VTK XML PolyData with the field array ``SPACE`` = ``LPS``, which 3D Slicer reads to
    place the points (without it Slicer assumes its own RAS)."""
    out = vtk.vtkPolyData()
    out.ShallowCopy(poly)
    fields = vtk.vtkFieldData()
    fields.DeepCopy(poly.GetFieldData())
    fields.RemoveArray(SPACE)
    space = vtk.vtkStringArray()
    space.SetName(SPACE)
    space.InsertNextValue("LPS")
    fields.AddArray(space)
    out.SetFieldData(fields)
    writer = vtk.vtkXMLPolyDataWriter()
    writer.SetFileName(str(path))
    writer.SetInputData(out)
    writer.SetDataModeToBinary()
    writer.SetCompressorTypeToZLib()
    if not writer.Write():
        raise SceneError(f"{path.name}: VTK could not write the file")
    return {}


def _read_polydata(path: FsPath, sidecars: dict[str, FsPath]) -> pv.PolyData:
    with open(path, "rb") as fh:
        head = fh.read(200)
    if b"<VTKFile" not in head:
        raise SceneError(f"{path.name}: not a VTK XML PolyData file")
    reader = vtk.vtkXMLPolyDataReader()
    reader.SetFileName(str(path))
    toolkit_log.clear()
    reader.Update()
    out = reader.GetOutput()
    if reader.GetErrorCode() or out is None or out.GetNumberOfPoints() == 0:
        raise SceneError(
            toolkit_log.with_cause(f"{path.name}: VTK could not read points from the file")
        )
    return to_lps(pv.wrap(out), path)


def to_lps(poly: pv.PolyData, path: FsPath) -> pv.PolyData:
    """Points in LPS whatever ``SPACE`` the file names (RAS: x and y negated); the field
    array itself is dropped, as it describes the file, not the data."""
    space = "LPS"
    if SPACE in poly.field_data:
        space = str(poly.field_data[SPACE][0]).upper()
        poly.field_data.remove(SPACE)
    if space == "RAS":
        poly.points = np.asarray(poly.points) * [-1.0, -1.0, 1.0]
    elif space != "LPS":
        raise SceneError(f"{path.name}: unknown SPACE {space!r} (LPS or RAS)")
    return poly


# ---------------------------------------------------------------- PLUS sequence metafile


LPS_TO_RAS = np.diag([-1.0, -1.0, 1.0, 1.0])
FIELD_NAME = re.compile(r"[A-Za-z][A-Za-z0-9]*")
FRAME_KEYS = {"FrameNumber", "Timestamp", "UnfilteredTimestamp", "ImageStatus"}
TRANSFORM_KEYS = ("Transform", "TransformStatus")
PER_FRAME = re.compile(r"^Seq_Frame(\d+)_([A-Za-z][A-Za-z0-9]*)$")


def frame_fields(header: dict[str, str], n: int) -> dict[str, list[str]]:
    """A sequence header's free per-frame fields (``Seq_FrameNNNN_<Name>`` other than the
    frame number, timestamps, statuses and transforms), one string per frame, empty where a
    frame lacks the field."""
    out: dict[str, list[str]] = {}
    for key, value in header.items():
        m = PER_FRAME.match(key)
        if not m or m.group(2) in FRAME_KEYS or m.group(2).endswith(TRANSFORM_KEYS):
            continue
        i = int(m.group(1))
        if i < n:
            out.setdefault(m.group(2), [""] * n)[i] = value
    return out


POSE_SPACE = "ribpath_PoseSpace"  # the space the per-frame poses map into (RAS: Slicer's)


def _write_sweep(sweep: Sweep, path: FsPath) -> dict[str, FsPath]:
    """A PLUS sequence metafile. Poses map pixel indices (PLUS's convention, so the spacing
    sits in them) into the reference frame in RAS, which is how 3D Slicer reads a sequence
    file's transforms; ``ribpath_PoseSpace = RAS`` says so, and ribpath turns them back."""
    n, h, w = sweep.frames.shape
    sx, sy = sweep.spacing
    scale = np.diag([sx, sy, 1.0, 1.0])
    payload = zlib.compress(np.ascontiguousarray(sweep.frames).tobytes(), 1)
    lines = [
        "ObjectType = Image",
        "NDims = 3",
        "AnatomicalOrientation = LPS",
        "BinaryData = True",
        "BinaryDataByteOrderMSB = False",
        "CompressedData = True",
        f"CompressedDataSize = {len(payload)}",
        f"DimSize = {w} {h} {n}",
        "ElementNumberOfChannels = 1",
        "ElementSpacing = 1 1 1",
        "ElementType = MET_UCHAR",
        "Kinds = domain domain list",
        "UltrasoundImageOrientation = MF",
        "UltrasoundImageType = BRIGHTNESS",
        f"ribpath_PixelSpacing = {float(sx)!r} {float(sy)!r}",
        f"{POSE_SPACE} = RAS",
    ]
    for key, value in sorted(sweep.meta.items()):
        if not re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", key) or "\n" in str(value):
            raise DataError(f"sweep meta key {key!r} cannot be stored in a metafile header")
        lines.append(f"{key} = {value}")
    for i in range(n):
        m = (LPS_TO_RAS @ sweep.image_to_reference[i] @ scale).ravel()
        lines.append(f"Seq_Frame{i:04d}_FrameNumber = {i}")
        lines.append(
            f"Seq_Frame{i:04d}_ImageToReferenceTransform = " + " ".join(repr(float(v)) for v in m)
        )
        lines.append(f"Seq_Frame{i:04d}_ImageToReferenceTransformStatus = OK")
        lines.append(f"Seq_Frame{i:04d}_Timestamp = {float(sweep.timestamps[i])!r}")
        lines.append(f"Seq_Frame{i:04d}_ImageStatus = OK")
        for name, values in sorted(sweep.frame_fields.items()):
            if values[i]:
                lines.append(f"Seq_Frame{i:04d}_{name} = {values[i]}")
    lines.append("ElementDataFile = LOCAL")
    with open(path, "wb") as fh:
        fh.write(("\n".join(lines) + "\n").encode("ascii"))
        fh.write(payload)
    return {}


STANDARD_KEYS = {
    "ObjectType",
    "NDims",
    "AnatomicalOrientation",
    "BinaryData",
    "BinaryDataByteOrderMSB",
    "CompressedData",
    "CompressedDataSize",
    "DimSize",
    "ElementNumberOfChannels",
    "ElementSpacing",
    "ElementType",
    "Kinds",
    "UltrasoundImageOrientation",
    "UltrasoundImageType",
    "ribpath_PixelSpacing",
    POSE_SPACE,
    "ElementDataFile",
    "Offset",
    "TransformMatrix",
    "CenterOfRotation",
    "ElementByteOrderMSB",
}


def metafile_header(raw: bytes, name: str) -> tuple[dict[str, str], int]:
    """A MetaImage header's fields (up to and with ``ElementDataFile``) and where the data
    starts; a line without ``=`` or no ``ElementDataFile`` is refused naming the file."""
    header: dict[str, str] = {}
    pos = 0
    while True:
        end = raw.find(b"\n", pos)
        if end < 0:
            raise SceneError(f"{name}: metafile header has no ElementDataFile line")
        line = raw[pos:end].decode("latin-1").strip()
        pos = end + 1
        if not line:
            continue
        key, sep, value = line.partition("=")
        if not sep:
            raise SceneError(f"{name}: malformed metafile header line {line[:60]!r}")
        header[key.strip()] = value.strip()
        if key.strip() == "ElementDataFile":
            return header, pos


def read_sequence_metafile(path: FsPath) -> Sweep:
    """Read a PLUS sequence metafile (``.seq.mha``, local uncompressed or zlib data)."""
    raw = path.read_bytes()
    header, pos = metafile_header(raw, path.name)
    if header["ElementDataFile"] != "LOCAL":
        raise SceneError(f"{path.name}: only ElementDataFile = LOCAL is supported")
    try:
        w, h, n = (int(v) for v in header["DimSize"].split())
        if header.get("ElementType") != "MET_UCHAR" or header.get("NDims") != "3":
            raise SceneError(f"{path.name}: sweep must be a 3-D MET_UCHAR image")
        data = raw[pos:]
        if header.get("CompressedData", "False") == "True":
            inflate = zlib.decompressobj()
            data = inflate.decompress(data, w * h * n + 1)  # never more than the frames hold
            if inflate.unconsumed_tail:
                raise SceneError(f"{path.name}: pixel data inflates past {w * h * n} bytes")
        if len(data) != w * h * n:
            raise SceneError(
                f"{path.name}: pixel data holds {len(data)} bytes, expected {w * h * n}"
            )
        frames = np.frombuffer(data, dtype=np.uint8).reshape(n, h, w).copy()
        poses = np.empty((n, 4, 4))
        stamps = np.empty(n)
        for i in range(n):
            poses[i] = np.array(
                header[f"Seq_Frame{i:04d}_ImageToReferenceTransform"].split(), float
            ).reshape(4, 4)
            stamps[i] = float(header.get(f"Seq_Frame{i:04d}_Timestamp", i))
    except KeyError as exc:
        raise SceneError(f"{path.name}: metafile header lacks {exc.args[0]}") from None
    except (ValueError, zlib.error) as exc:
        raise SceneError(f"{path.name}: malformed metafile: {exc}") from None
    if header.get(POSE_SPACE) == "RAS":
        poses = LPS_TO_RAS @ poses
    if "ribpath_PixelSpacing" in header:
        sx, sy = (float(v) for v in header["ribpath_PixelSpacing"].split())
    else:
        sx, sy = (float(np.linalg.norm(poses[0, :3, c])) for c in (0, 1)) if n else (1.0, 1.0)
    poses[:, :3, 0] /= sx
    poses[:, :3, 1] /= sy
    if np.allclose(poses[:, :3, 2], 0):  # PLUS often stores a zero third column
        poses[:, :3, 2] = np.cross(poses[:, :3, 0], poses[:, :3, 1])
    meta = {
        k: v for k, v in header.items() if k not in STANDARD_KEYS and not k.startswith("Seq_Frame")
    }
    fields = {k: tuple(v) for k, v in frame_fields(header, n).items()}
    return Sweep(frames, poses, stamps, (sx, sy), meta, fields)


def _read_sweep(path: FsPath, sidecars: dict[str, FsPath]) -> Sweep:
    return read_sequence_metafile(path)


# ---------------------------------------------------------------- transforms


def write_npz(arrays: dict[str, np.ndarray], path: FsPath) -> None:
    """``numpy.savez`` with fixed zip timestamps, so the same arrays give the same bytes."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(arrays):
            buf = io.BytesIO()
            np.save(buf, np.asarray(arrays[name]), allow_pickle=False)
            zf.writestr(
                zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0)), buf.getvalue()
            )


def write_itk_displacement(field: sitk.Image, path: FsPath) -> None:
    """A displacement field as ITK and 3D Slicer read one: NIfTI intent 1006 (displacement
    vectors), vectors and grid in RAS as NIfTI stores them (ITK turns both back to LPS on
    reading); gzip with no time stamp, so the same field gives the same bytes."""
    import gzip

    import nibabel as nib

    arr = sitk.GetArrayFromImage(field).astype(np.float64)  # (z, y, x, 3), LPS vectors
    data = arr.transpose(2, 1, 0, 3)[:, :, :, None, :] * np.array([-1.0, -1.0, 1.0])
    d = np.array(field.GetDirection()).reshape(3, 3) * np.array(field.GetSpacing())
    affine = np.eye(4)
    affine[:3, :3] = np.diag([-1.0, -1.0, 1.0]) @ d
    affine[:3, 3] = np.array([-1.0, -1.0, 1.0]) * np.array(field.GetOrigin())
    img = nib.Nifti1Image(data, affine)
    img.header.set_intent(1006)  # NIFTI_INTENT_DISPVECT
    img.header.set_xyzt_units("mm")
    img.header.set_qform(affine, code=1)
    img.header.set_sform(affine, code=1)
    path.write_bytes(gzip.compress(img.to_bytes(), mtime=0))


def _write_transform(
    t: LinearTransform | DisplacementFieldTransform, path: FsPath
) -> dict[str, FsPath]:
    """ITK and Slicer read a transform file in the resampling direction (fixed -> moving),
    so the main file holds the inverse of the point map (patient -> template); the point map
    itself (template -> patient) travels in a sidecar named for it, read back exactly."""
    if isinstance(t, LinearTransform):
        sitk.WriteTransform(t.inverse().to_sitk(), str(path))
        return {}
    write_itk_displacement(t.resampling_field(), path)
    points = path.with_name(path.name.replace(".nii.gz", "") + ".points.nii.gz")
    sitk.WriteImage(t.field, str(points), useCompression=True)
    native = path.with_name(path.name + ".native.npz")
    write_npz(t.native, native)
    return {"points": points, "native": native}


def _read_transform(
    path: FsPath, sidecars: dict[str, FsPath]
) -> LinearTransform | DisplacementFieldTransform:
    if path.name.endswith(".tfm"):
        return LinearTransform.from_sitk(sitk.ReadTransform(str(path))).inverse()
    if "points" not in sidecars:
        raise SceneError(f"{path.name}: displacement field without its point-map sidecar")
    field = _read_image(sidecars["points"], {})
    native: dict[str, np.ndarray] = {}
    if "native" in sidecars:
        with np.load(sidecars["native"], allow_pickle=False) as npz:
            native = {k: npz[k] for k in npz.files}
    return DisplacementFieldTransform(field, native)


# ---------------------------------------------------------------- paths (Slicer markups)


def _orientation(w: Waypoint) -> np.ndarray:
    """A control point's orientation for Slicer (columns: x, y, z axes): z the probe's beam
    direction, x along its aperture, y completing a right-handed frame."""
    if w.direction is None:
        return np.eye(3)
    z = np.asarray(w.direction, float) / np.linalg.norm(w.direction)
    x = np.asarray(w.attrs.get("aperture", [1.0, 0.0, 0.0]), float)
    x = x - (x @ z) * z
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(z, [0.0, 0.0, 1.0] if abs(z[2]) < 0.9 else [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def _write_path(path_data: Path, path: FsPath) -> dict[str, FsPath]:
    """Slicer markups: one Curve per side (a curve across both sides would cross the
    sternum), the probe's direction in each control point's orientation."""
    curves: dict[str, list[dict[str, Any]]] = {}
    for w in path_data.waypoints:
        points = curves.setdefault(w.side, [])
        extra = {"side": w.side, "space": w.space, "safe": w.safe, "attrs": w.attrs}
        orientation = _orientation(w)
        if w.direction is not None:
            extra["direction"] = [float(v) for v in w.direction]
        points.append(
            {
                "id": w.id,
                "label": w.id,
                "description": json.dumps(extra, sort_keys=True, allow_nan=False),
                "position": [float(v) for v in w.position],
                "orientation": orientation.ravel().tolist(),
                "selected": True,
                "locked": True,
                "visibility": True,
                "positionStatus": "defined",
            }
        )
    doc = {
        "@schema": MARKUPS_SCHEMA,
        "markups": [
            {
                "type": "Curve",
                "name": f"path {side}" if side else "path",
                "coordinateSystem": "LPS",
                "coordinateUnits": "mm",
                "controlPoints": points,
            }
            for side, points in curves.items()
        ]
        or [
            {
                "type": "Curve",
                "coordinateSystem": "LPS",
                "coordinateUnits": "mm",
                "controlPoints": [],
            }
        ],
    }
    path.write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n")
    return {}


def _read_path(path: FsPath, sidecars: dict[str, FsPath]) -> Path:
    doc = json.loads(path.read_text())
    try:
        waypoints = []
        for markup, cp in ((m, cp) for m in doc["markups"] for cp in m["controlPoints"]):
            if markup.get("coordinateSystem", "LPS") != "LPS":
                raise SceneError(f"{path.name}: only LPS markups are supported")
            extra = json.loads(cp.get("description") or "{}")
            direction = extra.get("direction")
            waypoints.append(
                Waypoint(
                    id=str(cp.get("label") or cp["id"]),
                    position=np.array(cp["position"], float),
                    side=extra.get("side", ""),
                    space=extra.get("space", ""),
                    direction=None if direction is None else np.array(direction, float),
                    safe=extra.get("safe"),
                    attrs=extra.get("attrs", {}),
                )
            )
    except (KeyError, IndexError, TypeError, ValueError, AttributeError) as exc:
        raise SceneError(f"{path.name}: not a Slicer markups file ({exc})") from None
    return Path(waypoints)


# ---------------------------------------------------------------- tables and figures


def _write_table(table: dict, path: FsPath) -> dict[str, FsPath]:
    path.write_text(json.dumps(table, indent=1, sort_keys=True, allow_nan=False) + "\n")
    return {}


def _read_table(path: FsPath, sidecars: dict[str, FsPath]) -> dict:
    table = json.loads(path.read_text())
    if not isinstance(table, dict):
        raise SceneError(f"{path.name}: a table file must hold a JSON object")
    return table


def _write_figure(png: bytes, path: FsPath) -> dict[str, FsPath]:
    path.write_bytes(png)
    return {}


def _read_figure(path: FsPath, sidecars: dict[str, FsPath]) -> bytes:
    png = path.read_bytes()
    if not png.startswith(PNG_SIGNATURE):
        raise SceneError(f"{path.name}: not a PNG file")
    return png


FORMATS: dict[str, KindFormat] = {
    "image": KindFormat(".nii.gz", _validate_image, _write_image, _read_image),
    "labelmap": KindFormat(".nii.gz", _validate_labelmap, _write_labelmap, _read_image),
    "points": KindFormat(
        ".vtp", lambda d, m: _validate_polydata(d, m, mesh=False), _write_polydata, _read_polydata
    ),
    "mesh": KindFormat(
        ".vtp", lambda d, m: _validate_polydata(d, m, mesh=True), _write_polydata, _read_polydata
    ),
    "sweep": KindFormat(".seq.mha", _validate_sweep, _write_sweep, _read_sweep),
    "transform": KindFormat("", _validate_transform, _write_transform, _read_transform),
    "path": KindFormat(".mrk.json", _validate_path, _write_path, _read_path),
    "table": KindFormat(".json", _validate_table, _write_table, _read_table),
    "figure": KindFormat(".png", _validate_figure, _write_figure, _read_figure),
}


def file_name(node_id: str, kind: str, data: Any) -> str:
    """The storage file name of a node (transforms pick the suffix from their type)."""
    if kind == "transform":
        return node_id + (".tfm" if isinstance(data, LinearTransform) else ".nii.gz")
    return node_id + FORMATS[kind].suffix


def validate(kind: str, data: Any, meta: dict[str, Any]) -> None:
    """Raise ``DataError`` unless ``data`` is valid for ``kind``."""
    if kind not in FORMATS:
        raise DataError(f"unknown node kind '{kind}' (known: {', '.join(FORMATS)})")
    FORMATS[kind].validate(data, meta)


def same_data(kind: str, a: Any, b: Any, atol: float = 1e-6) -> bool:
    """Whether two in-memory values of ``kind`` hold the same data (points to ``atol`` mm)."""
    if kind in ("image", "labelmap"):
        return (
            a.GetSize() == b.GetSize()
            and a.GetPixelID() == b.GetPixelID()
            and np.allclose(a.GetOrigin(), b.GetOrigin(), atol=1e-6)
            and np.allclose(a.GetSpacing(), b.GetSpacing(), atol=1e-9)
            and np.allclose(a.GetDirection(), b.GetDirection(), atol=1e-9)
            and np.array_equal(sitk.GetArrayViewFromImage(a), sitk.GetArrayViewFromImage(b))
        )
    if kind in ("points", "mesh"):
        if a.n_points != b.n_points or not np.allclose(a.points, b.points, atol=atol, rtol=0):
            return False
        if kind == "mesh" and not np.array_equal(a.faces, b.faces):
            return False
        return set(a.point_data) == set(b.point_data) and all(
            np.array_equal(a.point_data[k], b.point_data[k]) for k in a.point_data
        )
    if kind == "sweep":
        return (
            np.array_equal(a.frames, b.frames)
            and np.allclose(a.image_to_reference, b.image_to_reference, atol=1e-9)
            and np.allclose(a.timestamps, b.timestamps, atol=1e-9)
            and np.allclose(a.spacing, b.spacing)
            and a.meta == b.meta
            and a.frame_fields == b.frame_fields
        )
    if kind == "transform":
        if type(a) is not type(b):
            return False
        if isinstance(a, LinearTransform):
            return bool(np.allclose(a.matrix, b.matrix, atol=1e-9))
        fa, fb = sitk.GetArrayViewFromImage(a.field), sitk.GetArrayViewFromImage(b.field)
        return (
            np.array_equal(fa, fb)
            and a.native.keys() == b.native.keys()
            and all(np.array_equal(a.native[k], b.native[k]) for k in a.native)
        )
    if kind == "path":
        return len(a.waypoints) == len(b.waypoints) and all(
            x.id == y.id
            and np.allclose(x.position, y.position, atol=atol, rtol=0)
            and (x.side, x.space, x.safe, x.attrs) == (y.side, y.space, y.safe, y.attrs)
            and (x.direction is None) == (y.direction is None)
            and (x.direction is None or np.allclose(x.direction, y.direction))
            for x, y in zip(a.waypoints, b.waypoints, strict=True)
        )
    return a == b
