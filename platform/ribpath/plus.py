"""Tracked ultrasound recordings as PLUS writes them, read the way PLUS reads them.

A PLUS sequence file (``.igs.mha``/``.seq.mha``, ``.mhd`` + raw, or Slicer's ``.seq.nrrd``) holds
B-mode frames and, per frame, the transforms the tracker reported (``ProbeToTrackerTransform``,
``ReferenceToTrackerTransform``, ... each with a ``...TransformStatus``). The calibration
(``ImageToProbe``: pixels to millimetres, so it carries a scale and a little shear) lives in the
PLUS configuration's ``CoordinateDefinitions``. As PLUS's transform repository does, the pose
of every frame is composed along the chain of known transforms from ``Image`` to the chosen
reference frame (default ``Reference``). Frames whose image or any transform used is not OK
are skipped and counted; ``UltrasoundImageOrientation`` is honoured by turning every frame to
PLUS's ``MF`` orientation, the one its calibration is defined for.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
import zlib
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path as FsPath

import numpy as np

from ribpath.errors import SceneError
from ribpath.scene import Sweep
from ribpath.scene.storage import POSE_SPACE, STANDARD_KEYS, frame_fields, metafile_header

TRANSFORM = re.compile(r"^Seq_Frame(\d+)_(\w+?)To(\w+?)Transform$")
RIGID_TOL = 1e-3  # tracker poses: |R R^T - I| and |det R - 1| at most this
MAX_PIXELS = 2**31  # no recording decompresses to more than this many bytes
PLUS_SUFFIXES = (".igs.mha", ".seq.mha", ".mha", ".mhd", ".seq.nrrd", ".nrrd")


@dataclass
class Recording:
    """Frames turned to MF orientation and their exact pixel -> reference affines."""

    frames: np.ndarray  # (N, H, W) uint8
    pixel_to_reference: np.ndarray  # (N, 4, 4): (column, row, 0, 1) -> reference mm
    timestamps: np.ndarray
    reference: str
    skipped: dict[str, int] = field(default_factory=dict)
    meta: dict[str, str] = field(default_factory=dict)
    frame_fields: dict[str, tuple[str, ...]] = field(default_factory=dict)

    def to_sweep(self) -> Sweep:
        """The recording as a ribpath ``Sweep``: rigid poses and a pixel spacing. The image
        axes' scales become the spacing; a calibration's shear (PLUS calibrations carry a
        little) is taken out by the nearest rotation (polar decomposition), and the largest
        displacement that causes anywhere in a frame is kept in ``meta``."""
        a = self.pixel_to_reference[:, :3, :2]
        sx = float(np.median(np.linalg.norm(a[:, :, 0], axis=1)))
        sy = float(np.median(np.linalg.norm(a[:, :, 1], axis=1)))
        scaled = a / np.array([sx, sy])
        u, _, vt = np.linalg.svd(scaled, full_matrices=False)
        xy = u @ vt  # the nearest orthonormal pair of columns
        poses = np.tile(np.eye(4), (len(a), 1, 1))
        poses[:, :3, :2] = xy
        poses[:, :3, 2] = np.cross(xy[:, :, 0], xy[:, :, 1])
        poses[:, :3, 3] = self.pixel_to_reference[:, :3, 3]
        h, w = self.frames.shape[1:]
        corner = np.array([(w - 1) * sx, (h - 1) * sy])
        err = np.linalg.norm(np.einsum("nij,j->ni", scaled - xy, corner), axis=1).max()
        meta = {
            **self.meta,
            "ribpath_ShearErrorMm": f"{err:.3f}",
            "ribpath_Reference": self.reference,
        }
        return Sweep(self.frames, poses, self.timestamps, (sx, sy), meta, self.frame_fields)


# ---------------------------------------------------------------- files


def _metaimage(path: FsPath) -> tuple[dict[str, str], bytes]:
    raw = path.read_bytes()
    header, pos = metafile_header(raw, str(path))
    where = header["ElementDataFile"]
    if where == "LOCAL":
        return header, raw[pos:]
    data_file = (path.parent / where).resolve()
    if data_file.parent != path.parent.resolve() or not data_file.is_file():
        raise SceneError(f"{path}: its data file {where!r} is not beside it")
    return header, data_file.read_bytes()


def _nrrd(path: FsPath) -> tuple[dict[str, str], bytes]:
    raw = path.read_bytes()
    end = raw.find(b"\n\n")
    if not raw.startswith(b"NRRD") or end < 0:
        raise SceneError(f"{path}: not a NRRD file")
    header: dict[str, str] = {}
    for line in raw[:end].decode("latin-1").splitlines()[1:]:
        if line.startswith("#") or not line.strip():
            continue
        key, sep, value = line.partition(":=")
        if not sep:
            key, sep, value = line.partition(":")
        header[key.strip()] = value.strip()
    data = raw[end + 2 :]
    if "data file" in header or "datafile" in header:
        name = header.get("data file", header.get("datafile", ""))
        data_file = (path.parent / name).resolve()
        if data_file.parent != path.parent.resolve() or not data_file.is_file():
            raise SceneError(f"{path}: its data file {name!r} is not beside it")
        data = data_file.read_bytes()
    if header.get("type") not in ("uchar", "unsigned char", "uint8", "uint8_t"):
        raise SceneError(f"{path}: frames must be 8-bit (NRRD type {header.get('type')!r})")
    sizes = header.get("sizes", "").split()
    if len(sizes) != 3:
        raise SceneError(f"{path}: a sequence is 3-D (NRRD sizes {header.get('sizes')!r})")
    out = {k: v for k, v in header.items() if k.startswith(("Seq_", "Ultrasound"))}
    out["DimSize"] = " ".join(sizes)
    out["ElementType"] = "MET_UCHAR"
    out["NDims"] = "3"
    encoding = header.get("encoding", "raw")
    if encoding in ("gzip", "gz"):
        try:
            w, h, n = (int(v) for v in sizes)
        except ValueError:
            raise SceneError(f"{path}: NRRD sizes {header['sizes']!r} are not integers") from None
        data = _inflate(data, path, w * h * n, gz=True)
    elif encoding != "raw":
        raise SceneError(f"{path}: NRRD encoding {encoding!r} is not supported (raw, gzip)")
    out["CompressedData"] = "False"
    return out, data


def _inflate(data: bytes, path: FsPath, limit: int, gz: bool = False) -> bytes:
    """zlib (or gzip) data inflated to at most ``limit`` bytes: a payload that would grow past
    what the header's frames hold is refused before it fills memory."""
    try:
        d = zlib.decompressobj(wbits=31 if gz else 15)
        out = d.decompress(data, limit + 1)
    except zlib.error as exc:
        raise SceneError(f"{path}: pixel data cannot be inflated ({exc})") from None
    if len(out) > limit or d.unconsumed_tail:
        raise SceneError(f"{path}: pixel data inflates past the {limit} bytes its frames hold")
    return out


def read_header_and_frames(path: FsPath) -> tuple[dict[str, str], np.ndarray]:
    """The header fields and the (N, H, W) uint8 frames of a sequence file, as stored."""
    try:
        if path.name.lower().endswith(".nrrd"):
            header, data = _nrrd(path)
        else:
            header, data = _metaimage(path)
    except KeyError as exc:
        raise SceneError(f"{path}: metafile header lacks {exc.args[0]}") from None
    if header.get("ElementType") != "MET_UCHAR" or header.get("NDims") != "3":
        raise SceneError(f"{path}: a recording must hold 3-D 8-bit frames (MET_UCHAR)")
    try:
        w, h, n = (int(v) for v in header["DimSize"].split())
    except (KeyError, ValueError):
        raise SceneError(f"{path}: DimSize must be three integers") from None
    if min(w, h, n) <= 0 or w * h * n > MAX_PIXELS:
        raise SceneError(f"{path}: DimSize {w} {h} {n} is empty or too large")
    if header.get("CompressedData", "False") == "True":
        data = _inflate(data, path, w * h * n)
    if len(data) < w * h * n:
        raise SceneError(f"{path}: pixel data holds {len(data)} bytes, expected {w * h * n}")
    frames = np.frombuffer(data[: w * h * n], dtype=np.uint8).reshape(n, h, w).copy()
    return header, frames


def read_config(path: FsPath) -> tuple[dict[tuple[str, str], np.ndarray], ET.Element | None]:
    """A PLUS configuration's fixed transforms (``CoordinateDefinitions``) and its
    ``VolumeReconstruction`` element."""
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError) as exc:
        raise SceneError(f"{path}: not a readable PLUS configuration ({exc})") from None
    fixed: dict[tuple[str, str], np.ndarray] = {}
    for t in root.iter("Transform"):
        a, b, text = t.get("From"), t.get("To"), t.get("Matrix")
        if not (a and b and text):
            continue
        try:
            m = np.array(text.split(), float).reshape(4, 4)
        except ValueError:
            raise SceneError(f"{path}: transform {a}To{b} is not 16 numbers") from None
        if not np.all(np.isfinite(m)) or abs(np.linalg.det(m[:3, :3])) < 1e-12:
            raise SceneError(f"{path}: transform {a}To{b} is not an invertible matrix")
        fixed[(a, b)] = m
    return fixed, root.find(".//VolumeReconstruction")


def orientation_flips(orientation: str, path: FsPath) -> tuple[bool, bool]:
    """Whether rows and columns must be flipped to turn frames of a PLUS
    ``UltrasoundImageOrientation`` (M/U: marked side at the first/last column; F/N: far from
    the transducer at the last/first row) to MF."""
    code = (orientation or "MF").strip().upper()
    if len(code) < 2 or code[0] not in "MU" or code[1] not in "FN":
        raise SceneError(f"{path}: unknown UltrasoundImageOrientation {orientation!r}")
    return code[1] == "N", code[0] == "U"


def flipped(frames: np.ndarray, flips: tuple[bool, bool]) -> np.ndarray:
    """Frames (N, H, W) with rows and/or columns reversed (``orientation_flips``'s pair); a
    flip undoes itself."""
    rows, cols = flips
    return np.ascontiguousarray(frames[:, :: -1 if rows else 1, :: -1 if cols else 1])


def _orient(frames: np.ndarray, orientation: str, path: FsPath) -> np.ndarray:
    """Frames turned to MF (marked side at column 0, far from the transducer at the last row)."""
    return flipped(frames, orientation_flips(orientation, path))


def _chain(edges: dict[tuple[str, str], np.ndarray], start: str, goal: str):
    """The transforms from ``start`` to ``goal`` (each used forwards or inverted), breadth
    first over the known ones, as PLUS's transform repository finds them."""
    graph: dict[str, list[tuple[str, tuple[str, str], bool]]] = {}
    for a, b in edges:
        graph.setdefault(a, []).append((b, (a, b), False))
        graph.setdefault(b, []).append((a, (a, b), True))
    seen, todo = {start: []}, deque([start])
    while todo:
        node = todo.popleft()
        if node == goal:
            return seen[node]
        for nxt, key, inverse in graph.get(node, []):
            if nxt not in seen:
                seen[nxt] = [*seen[node], (key, inverse)]
                todo.append(nxt)
    return None


def _rigid(m: np.ndarray) -> bool:
    r = m[:3, :3]
    return bool(
        np.abs(r @ r.T - np.eye(3)).max() <= RIGID_TOL
        and abs(np.linalg.det(r) - 1) <= RIGID_TOL
        and np.allclose(m[3], [0, 0, 0, 1])
    )


def read_recording(
    path: str | FsPath,
    config: str | FsPath | None = None,
    reference: str = "Reference",
    image: str = "Image",
) -> Recording:
    """Read a PLUS recording (with its configuration, when the calibration is there) into
    frames and exact pixel -> ``reference`` affines; frames not OK are skipped and counted."""
    path = FsPath(path)
    if not path.is_file():
        raise SceneError(f"{path}: no such file")
    header, frames = read_header_and_frames(path)
    fixed, _ = read_config(FsPath(config)) if config else ({}, None)
    n = frames.shape[0]
    per_frame: dict[int, dict[tuple[str, str], str]] = {}
    for key, value in header.items():
        m = TRANSFORM.match(key)
        if m:
            per_frame.setdefault(int(m.group(1)), {})[(m.group(2), m.group(3))] = value
    frames = _orient(frames, header.get("UltrasoundImageOrientation", "MF"), path)
    affines, keep, stamps = [], [], []
    skipped: dict[str, int] = {}
    names = sorted({k for d in per_frame.values() for k in d})
    for i in range(n):
        tag = f"Seq_Frame{i:04d}_"
        if header.get(tag + "ImageStatus", "OK").upper() != "OK":
            skipped["image status not OK"] = skipped.get("image status not OK", 0) + 1
            continue
        edges = dict(fixed)
        bad = set()
        for (a, b), text in per_frame.get(i, {}).items():
            try:
                m = np.array(text.split(), float).reshape(4, 4)
            except ValueError:
                raise SceneError(f"{path}: {tag}{a}To{b}Transform is not 16 numbers") from None
            status = header.get(f"{tag}{a}To{b}TransformStatus", "OK").upper()
            if status != "OK" or not np.all(np.isfinite(m)):
                bad.add((a, b))
                continue
            if (a, b) not in fixed and not (a == image or b == image) and not _rigid(m):
                raise SceneError(
                    f"{path}: frame {i}: {a}To{b}Transform is not rigid (a tracker pose must be "
                    f"a rotation and translation within {RIGID_TOL})"
                )
            edges[(a, b)] = m
        chain = _chain(edges, image, reference)
        if chain is None:
            unusable = _chain({**edges, **{k: np.eye(4) for k in bad}}, image, reference)
            if unusable is not None:
                skipped["transform status not OK"] = skipped.get("transform status not OK", 0) + 1
                continue
            raise SceneError(
                f"{path}: no chain of transforms from {image} to {reference} (per frame: "
                f"{', '.join(f'{a}To{b}' for a, b in names) or 'none'}; fixed: "
                f"{', '.join(f'{a}To{b}' for a, b in fixed) or 'none'}; an {image}ToProbe "
                "calibration comes from the PLUS configuration: give --config)"
            )
        total = np.eye(4)
        for key, inverse in chain:
            m = edges[key]
            total = (np.linalg.inv(m) if inverse else m) @ total
        if header.get(POSE_SPACE) == "RAS":
            total = np.diag([-1.0, -1.0, 1.0, 1.0]) @ total  # ribpath's own file: back to LPS
        affines.append(total)
        keep.append(i)
        stamps.append(float(header.get(tag + "Timestamp", i)))
    if not keep:
        raise SceneError(f"{path}: no frame with an OK image and OK transforms ({skipped})")
    meta = {
        k: v
        for k, v in header.items()
        if not k.startswith("Seq_Frame") and k not in STANDARD_KEYS | {"CompressedDataSize"}
    }
    fields = {k: tuple(v[i] for i in keep) for k, v in frame_fields(header, n).items()}
    return Recording(
        frames[keep], np.array(affines), np.array(stamps), reference, skipped, meta, fields
    )


def is_plus_file(path: FsPath) -> bool:
    return path.is_file() and path.name.lower().endswith(PLUS_SUFFIXES)
