"""``ribpath compound``: the B-mode volume of any tracked recording, as PLUS's
VolumeReconstructor makes it, with the settings of the configuration's VolumeReconstruction
element, in the recording's reference frame (so it overlays PLUS's own output unmoved)."""

from __future__ import annotations

import argparse
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import SimpleITK as sitk

from ribpath import ParamsError
from ribpath.plus import read_config, read_recording

from .reconstruct import Volume, reconstruct

INTERPOLATION = {"NEAREST_NEIGHBOR": "nearest", "NEAREST": "nearest", "LINEAR": "linear"}
COMPOUNDING = {"MEAN": "mean", "MAXIMUM": "maximum", "LATEST": "latest"}


@dataclass(frozen=True)
class Settings:
    """What PLUS's VolumeReconstruction element sets (and what ribpath uses when absent)."""

    spacing_mm: float = 0.5
    clip_origin: tuple[int, int] = (0, 0)
    clip_size: tuple[int, int] | None = None
    interpolation: str = "linear"
    compounding: str = "mean"
    fill_holes: bool = False

    @classmethod
    def of(cls, element: ET.Element | None, source: str) -> Settings:
        """Settings from a ``VolumeReconstruction`` element; unknown values are refused."""
        if element is None:
            return cls()
        a = element.attrib

        def numbers(key: str, n: int, kind=float) -> tuple | None:
            if key not in a:
                return None
            try:
                values = tuple(kind(v) for v in a[key].split())
            except ValueError:
                values = ()
            if len(values) != n:
                raise ParamsError(f"{source}: VolumeReconstruction {key}={a[key]!r}: {n} numbers")
            return values

        spacing = numbers("OutputSpacing", 3) or (cls.spacing_mm,) * 3
        if max(spacing) - min(spacing) > 1e-6 or min(spacing) <= 0:
            raise ParamsError(f"{source}: OutputSpacing {spacing}: only an isotropic grid")
        interp = a.get("Interpolation", "LINEAR").upper()
        mode = a.get("CompoundingMode", {"OFF": "LATEST"}.get(a.get("Compounding", ""), "MEAN"))
        if interp not in INTERPOLATION:
            raise ParamsError(f"{source}: Interpolation={interp!r} ({', '.join(INTERPOLATION)})")
        if mode.upper() not in COMPOUNDING:
            raise ParamsError(f"{source}: CompoundingMode={mode!r} ({', '.join(COMPOUNDING)})")
        return cls(
            spacing_mm=float(spacing[0]),
            clip_origin=numbers("ClipRectangleOrigin", 2, int) or (0, 0),
            clip_size=numbers("ClipRectangleSize", 2, int),
            interpolation=INTERPOLATION[interp],
            compounding=COMPOUNDING[mode.upper()],
            fill_holes=a.get("FillHoles", "OFF").upper() == "ON",
        )


def compound_recording(
    path: Path, config: Path | None, reference: str = "Reference"
) -> tuple[Volume, dict[str, Any]]:
    """Reconstruct the B-mode volume of a PLUS recording; returns it and what was done."""
    rec = read_recording(path, config, reference)
    element = read_config(config)[1] if config else None
    s = Settings.of(element, str(config or path))
    frames, affines = rec.frames, rec.pixel_to_reference.copy()
    _, h, w = frames.shape
    x0, y0 = s.clip_origin
    cw, ch = s.clip_size or (w - x0, h - y0)
    if not (0 <= x0 < w and 0 <= y0 < h and cw > 0 and ch > 0):
        raise ParamsError(f"ClipRectangle {s.clip_origin} {s.clip_size} misses the {w}x{h} frames")
    frames = frames[:, y0 : min(h, y0 + ch), x0 : min(w, x0 + cw)]
    affines[:, :3, 3] += affines[:, :3, 0] * x0 + affines[:, :3, 1] * y0
    if s.interpolation == "linear" and s.compounding != "mean":
        raise ParamsError(f"{config}: LINEAR interpolation compounds by MEAN only here")
    none = np.zeros(frames.shape, bool)
    volume = reconstruct(
        frames,
        none,
        np.zeros(len(frames), bool),
        affines,  # pixel units: the affine itself carries the calibration's scale and shear
        (1.0, 1.0),
        voxel_mm=s.spacing_mm,
        interpolation=s.interpolation,
        compounding=s.compounding,
        fill_mm=2 * s.spacing_mm if s.fill_holes else 0.0,
        margin_mm=0.0,
    )
    info = {
        "frames": len(frames),
        "skipped": rec.skipped,
        "reference": reference,
        "settings": s.__dict__,
        "shape_zyx": list(volume.shape),
    }
    return volume, info


def write_volume(volume: Volume, path: Path) -> None:
    """The intensity as an 8-bit MetaImage at the volume's grid, written beside and renamed
    into place, so a failed write never leaves half a file."""
    img = sitk.GetImageFromArray(np.clip(np.rint(volume.intensity), 0, 255).astype(np.uint8))
    img.SetOrigin(tuple(float(v) for v in volume.origin))
    img.SetSpacing((volume.spacing,) * 3)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp{''.join(path.suffixes)}")
    try:
        sitk.WriteImage(img, str(tmp), useCompression=True)
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)


def command(args: argparse.Namespace, registry: Any) -> int:
    from rich.console import Console

    out = Path(args.output)
    if not out.name.lower().endswith((".mha", ".mhd", ".nrrd", ".nii", ".nii.gz")):
        raise ParamsError(f"-o {out}: give a volume file (.mha, .nrrd or .nii.gz)")
    source = Path(args.sweep).resolve()
    if out.resolve() == source or (args.config and out.resolve() == Path(args.config).resolve()):
        raise ParamsError(f"-o {out}: is an input of this command")
    config = Path(args.config) if args.config else None
    volume, info = compound_recording(Path(args.sweep), config, args.reference)
    write_volume(volume, out)
    skipped = sum(info["skipped"].values())
    why = ", ".join(f"{v} {k}" for k, v in info["skipped"].items())
    Console(stderr=True, highlight=False).print(
        f"compounded {info['frames']} frames ({skipped} skipped{': ' + why if why else ''}) "
        f"into {' x '.join(map(str, info['shape_zyx'][::-1]))} voxels of "
        f"{volume.spacing} mm: {out}",
        markup=False,
    )
    return 0


def compare(ours: sitk.Image, reference: sitk.Image) -> dict[str, float]:
    """Ours resampled (linear) onto the reference volume's grid: normalised cross-correlation
    over the voxels both hold data in (non-zero), and the share of the reference's non-zero
    voxels ours covers."""
    moved = sitk.Resample(
        sitk.Cast(ours, sitk.sitkFloat32), reference, sitk.Transform(), sitk.sitkLinear, 0.0
    )
    a = sitk.GetArrayFromImage(moved).astype(float)
    b = sitk.GetArrayFromImage(reference).astype(float)
    theirs, mine = b > 0, a > 0
    both = theirs & mine
    if both.sum() < 2:
        return {"ncc": 0.0, "coverage": 0.0, "overlap_voxels": float(both.sum())}
    x, y = a[both] - a[both].mean(), b[both] - b[both].mean()
    ncc = float((x * y).sum() / np.sqrt((x * x).sum() * (y * y).sum()))
    return {
        "ncc": ncc,
        "coverage": float(both.sum() / theirs.sum()),
        "overlap_voxels": float(both.sum()),
    }
