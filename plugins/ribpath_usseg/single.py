"""``ribpath segment``: CUS-Net on B-mode frames that are not a tracked sweep.

Reads PNG / JPEG (greyscale or colour), NRRD, MHA / MHD and DICOM files, each one frame or a
stack of frames (a sweep without poses, a 3D Slicer volume sequence, a PLUS recording). The
pixel spacing comes from a PLUS configuration's calibration (``--config``), the file (ITK's
spacing, DICOM's PixelSpacing) or ``--spacing``, in that order; without any the frame is taken
to cover the training probe's field of view. A frame that would span more than any B-mode field
of view is refused (a PLUS recording stores its pixels as 1 mm). PLUS recordings are turned to
PLUS's MF orientation for the networks and their masks turned back. Writes one mask per input
on the input's own pixel grid (``<name>_mask.png`` for a frame, ``<name>_mask.nrrd`` for a
stack, ``<name>_mask.seq.nrrd`` for a Slicer volume sequence: a labelmap sequence; nonzero =
bone of the frame's class: 1 cartilage, 2 rib, 3 sternum, 4 bone of unknown type) and, with
``--json``, the class and class probabilities of every frame.
"""

from __future__ import annotations

import argparse
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ribpath import DataError
from ribpath.outputs import write_json
from ribpath.vocabulary import FRAME_CLASSES as CLASSES

from . import slicer_sequence

PICTURES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"}


# no B-mode field of view is this deep or wide: a frame that spans more at its stated spacing
# has no real spacing (a PLUS recording stores its pixels as 1 mm, its scale in a calibration)
MAX_FIELD_MM = 300.0


@dataclass
class Image:
    """Frames (N, H, W) uint8 of one file, their spacing (x, y mm) or None, the ITK image the
    mask takes its geometry from (None for pictures), and whether rows and columns were
    flipped to put the transducer on the top row and the marked side at column 0 (a PLUS
    recording's ``UltrasoundImageOrientation``), as the networks see frames."""

    path: Path
    frames: np.ndarray
    spacing: tuple[float, float] | None
    itk: Any = None
    flips: tuple[bool, bool] = (False, False)

    def flip(self, frames: np.ndarray) -> np.ndarray:
        """Frames on the file's own pixel grid turned as this image's were (and back: a flip
        undoes itself)."""
        from ribpath.plus import flipped

        return flipped(frames, self.flips)


def _to_uint8(a: np.ndarray, path: Path) -> np.ndarray:
    if a.dtype == np.uint8:
        return a
    if not np.issubdtype(a.dtype, np.number) or not np.isfinite(a).all():
        raise DataError(f"{path}: pixel values are not finite numbers")
    lo, hi = float(a.min()), float(a.max())
    return (
        np.zeros(a.shape, np.uint8)
        if hi <= lo
        else np.rint((a - lo) * 255 / (hi - lo)).astype(np.uint8)
    )


def read_image(path: Path, spacing: float | None, config: Path | None = None) -> Image:
    """One input file as greyscale frames, checked to span a plausible field of view."""
    image = _read(path, spacing, config)
    if image.spacing is not None:
        h, w = image.frames.shape[1:]
        deep, wide = h * image.spacing[1], w * image.spacing[0]
        if max(deep, wide) > MAX_FIELD_MM:
            raise DataError(
                f"{path}: {w} x {h} pixels at {image.spacing[0]:g} x {image.spacing[1]:g} mm span "
                f"{wide:.0f} x {deep:.0f} mm, more than any B-mode field of view "
                f"({MAX_FIELD_MM:.0f} mm); a PLUS recording keeps its pixel size in the Image to "
                "Probe calibration of its configuration: give that with --config"
            )
    return image


def _read(path: Path, spacing: float | None, config: Path | None) -> Image:
    if not path.is_file():
        raise DataError(f"{path}: no such file")
    given = (spacing, spacing) if spacing else None
    if path.suffix.lower() in PICTURES:
        from PIL import Image as Pil
        from PIL import UnidentifiedImageError

        try:
            with Pil.open(path) as im:
                frame = np.array(im.convert("L"))
        except (UnidentifiedImageError, OSError) as e:
            raise DataError(f"{path}: not a readable picture ({e})") from None
        return Image(path, frame[None], given)
    import SimpleITK as sitk

    try:
        img = sitk.ReadImage(str(path))
    except RuntimeError as e:
        first = str(e).strip().splitlines()[-1] if str(e).strip() else "unreadable"
        raise DataError(f"{path}: not a readable image ({first})") from None
    if slicer_sequence.is_sequence(img):
        return Image(
            path, _to_uint8(slicer_sequence.frames(img, path), path), _spacing(img, path), img
        )
    if img.GetNumberOfComponentsPerPixel() in (3, 4):  # colour: luminance
        img = (
            sitk.VectorIndexSelectionCast(img, 0) * 0.299
            + sitk.VectorIndexSelectionCast(img, 1) * 0.587
            + sitk.VectorIndexSelectionCast(img, 2) * 0.114
        )
    elif img.GetNumberOfComponentsPerPixel() != 1:
        raise DataError(f"{path}: {img.GetNumberOfComponentsPerPixel()} components per pixel")
    a = sitk.GetArrayFromImage(img)
    if a.ndim == 2:
        a = a[None]
    if a.ndim != 3 or min(a.shape) < 1:
        raise DataError(f"{path}: expected a 2-D frame or a stack of frames, got {a.shape}")
    dicom_without = img.HasMetaDataKey("0008|0060") and not img.HasMetaDataKey("0028|0030")
    known = None if dicom_without else _spacing(img, path)
    if config is not None:
        known = _calibrated(config)
    elif (inline := _recorded_calibration(img, path)) is not None:
        known = inline
    image = Image(path, _to_uint8(a, path), known or given, img, _plus_flips(img, path))
    image.frames = image.flip(image.frames)
    return image


def _calibrated(config: Path) -> tuple[float, float]:
    """Pixel spacing (x, y mm) from a PLUS configuration's Image to Probe calibration: the
    lengths of its first two columns."""
    from ribpath.plus import read_config

    edges, _ = read_config(config)
    if ("Image", "Probe") in edges:
        m = edges[("Image", "Probe")]
    elif ("Probe", "Image") in edges:
        m = np.linalg.inv(edges[("Probe", "Image")])
    else:
        raise DataError(f"{config}: no ImageToProbe calibration in its CoordinateDefinitions")
    return _pixel_size(m)


def _pixel_size(image_to_probe: np.ndarray) -> tuple[float, float]:
    """Pixel spacing (x, y mm): the lengths of an Image to Probe matrix's first two columns."""
    sx, sy = np.linalg.norm(image_to_probe[:3, :2], axis=0)
    return float(sx), float(sy)


def _recorded_calibration(img: Any, path: Path) -> tuple[float, float] | None:
    """Pixel spacing from an Image to Probe calibration the recording carries itself (in its
    header, as ribpath's sweeps do, or with its first frame), None where it carries none."""
    for key in ("ImageToProbeTransform", "Seq_Frame0000_ImageToProbeTransform"):
        if img.HasMetaDataKey(key):
            try:
                m = np.array(img.GetMetaData(key).split(), float).reshape(4, 4)
            except ValueError:
                raise DataError(f"{path}: {key} is not 16 numbers") from None
            size = _pixel_size(m)
            if not all(np.isfinite(v) and v > 0 for v in size):
                raise DataError(f"{path}: {key} gives pixel spacing {size}, not positive")
            return size
    return None


def _plus_flips(img: Any, path: Path) -> tuple[bool, bool]:
    """The flips that bring a PLUS recording (its ``UltrasoundImageOrientation``) to MF;
    none for other files."""
    from ribpath.plus import orientation_flips

    key = "UltrasoundImageOrientation"
    return (
        orientation_flips(img.GetMetaData(key), path) if img.HasMetaDataKey(key) else (False, False)
    )


def _spacing(img: Any, path: Path) -> tuple[float, float]:
    own = tuple(float(v) for v in img.GetSpacing()[:2])
    if not all(np.isfinite(v) and v > 0 for v in own):
        raise DataError(f"{path}: pixel spacing {own} is not positive")
    return own


def _write_atomic(path: Path, write) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}-", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_mask(image: Image, masks: np.ndarray, out: Path) -> Path:
    """The mask of ``image`` on its own grid: a PNG for a picture or single frame, a labelmap
    sequence for a Slicer volume sequence, else NRRD with the input's geometry."""
    stem = image.path.name.split(".")[0]
    if image.itk is not None and slicer_sequence.is_sequence(image.itk):
        target = out / f"{stem}_mask.seq.nrrd"
        _write_atomic(target, lambda p: slicer_sequence.write_labelmap(masks, image.itk, Path(p)))
        return target
    if image.itk is None or (len(masks) == 1 and image.itk.GetDimension() == 2):
        from PIL import Image as Pil

        target = out / f"{stem}_mask.png"
        _write_atomic(target, lambda p: Pil.fromarray(masks[0]).save(p, format="PNG"))
        return target
    import SimpleITK as sitk

    m = sitk.GetImageFromArray(masks if image.itk.GetDimension() == 3 else masks[0])
    m.CopyInformation(image.itk)
    target = out / f"{stem}_mask.nrrd"
    _write_atomic(target, lambda p: sitk.WriteImage(m, p, useCompression=True))
    return target


def command(args: argparse.Namespace, registry: Any) -> int:
    """Segment every input; write masks and the JSON summary."""
    from .cusnet import CusNet, UNetBaseline

    if args.spacing is not None and not (np.isfinite(args.spacing) and args.spacing > 0):
        raise DataError(f"--spacing: must be a positive number of mm per pixel, got {args.spacing}")
    config = Path(args.config) if args.config else None
    images = [read_image(Path(p), args.spacing, config) for p in args.images]
    stems = [i.path.name.split(".")[0] for i in images]
    if len(set(stems)) != len(stems):
        raise DataError("inputs: two files share a name; their masks would overwrite each other")
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    weights = args.weights or None
    net = CusNet(weights) if args.method == "usseg.cusnet" else UNetBaseline(weights)
    rows = []
    for image in images:
        seg = net.segment(image.frames, spacing=image.spacing)
        target = write_mask(image, image.flip(seg.masks), out)
        for k in range(len(image.frames)):
            rows.append(
                {
                    "file": str(image.path),
                    "frame": k,
                    "class": CLASSES[int(seg.classes[k])],
                    "probabilities": {
                        c: round(float(p), 4)
                        for c, p in zip(CLASSES, seg.probabilities[k], strict=True)
                    },
                    "mask": str(target),
                    "spacing_mm": list(image.spacing) if image.spacing else None,
                    "mask_pixels": int((seg.masks[k] > 0).sum()),
                }
            )
    doc = {"method": args.method, "frames": rows}
    if args.json:
        write_json(args.json, doc)
    for r in rows:
        best = r["probabilities"][r["class"]]
        print(f"{r['file']}[{r['frame']}]: {r['class']} (p = {best:.2f}), {r['mask_pixels']} px")
    return 0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("images", nargs="+", help="B-mode frames: PNG, JPEG, NRRD, MHA, DICOM")
    p.add_argument("-o", "--output", required=True, help="folder for the masks")
    p.add_argument("--method", choices=["usseg.cusnet", "usseg.unet"], default="usseg.cusnet")
    p.add_argument("--weights", default="", help="weights folder ('' = the shipped ones)")
    p.add_argument(
        "--spacing", type=float, help="mm per pixel, for files that do not say (PNG, JPEG)"
    )
    p.add_argument(
        "--config",
        metavar="XML",
        help="PLUS configuration of a PLUS recording: its Image to Probe calibration gives "
        "the pixel spacing",
    )
    p.add_argument("--json", help="write every frame's class and probabilities here")
