"""Reading users' own data: CT files, sweeps, point files, and template/patient scenes."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path as FsPath

import numpy as np
import pyvista as pv
import SimpleITK as sitk

from ribpath.errors import RibpathError, SceneError
from ribpath.scene import Node, Scene, read_sequence_metafile

CT_SUFFIXES = (".nii", ".nii.gz", ".nrrd", ".nhdr", ".mha", ".mhd")


def read_ct(path: FsPath) -> sitk.Image:
    """A CT in HU from NIfTI, NRRD, MetaImage or a DICOM series folder."""
    try:
        if path.is_dir():
            reader = sitk.ImageSeriesReader()
            names = reader.GetGDCMSeriesFileNames(str(path))
            if not names:
                raise SceneError(f"{path}: folder holds no DICOM series and no scene.json")
            reader.SetFileNames(names)
            return reader.Execute()
        return sitk.ReadImage(str(path))
    except RuntimeError as exc:
        lines = str(exc).strip().splitlines()
        raise SceneError(
            f"{path}: cannot read as a CT image ({lines[-1] if lines else ''})"
        ) from None


def read_points(path: str | FsPath) -> pv.PolyData:
    """A point set from ``.vtp``/``.ply``/``.vtk`` (VTK readers) or ``.txt``/``.npy`` (N x 3)."""
    p = FsPath(path)
    if not p.is_file():
        raise SceneError(f"{p}: no such file")
    try:
        if p.suffix in (".txt", ".csv", ".xyz"):
            arr = np.loadtxt(p, delimiter="," if p.suffix == ".csv" else None, ndmin=2)
        elif p.suffix == ".npy":
            arr = np.load(p, allow_pickle=False)
        elif p.suffix in (".vtp", ".ply", ".vtk", ".stl", ".obj"):
            return pv.PolyData(pv.read(p).points.astype(float))
        else:
            raise SceneError(f"{p}: unknown point file type (use .vtp, .ply, .txt or .npy)")
    except (ValueError, OSError) as exc:
        raise SceneError(f"{p}: cannot read points ({exc})") from None
    if arr.ndim != 2 or arr.shape[1] not in (2, 3) or len(arr) == 0:
        raise SceneError(f"{p}: expected N x 3 coordinates, got shape {arr.shape}")
    if arr.shape[1] == 2:
        arr = np.column_stack([arr, np.zeros(len(arr))])
    if not np.all(np.isfinite(arr)):
        raise SceneError(f"{p}: coordinates hold NaN or infinite values")
    return pv.PolyData(arr.astype(float))


def import_scene(target: Scene, source: Scene, prefix_ground_truth: str = "") -> None:
    """Add every node of ``source`` to ``target``; ground truth ids ``gt_*`` get a prefix.

    The template's ground truth becomes ``template_gt_*`` so it never collides with the
    patient's ``gt_*`` in a run scene.
    """
    for node in source:
        if prefix_ground_truth and node.id.startswith("gt_"):
            node = replace(node, id=prefix_ground_truth + node.id)
        target.add(node)


def load_template(path: str | FsPath) -> Scene:
    """A template scene folder, or a CT file / DICOM folder wrapped as node ``ct``."""
    p = FsPath(path)
    if (p / "scene.json").is_file():
        return Scene.load(p)
    if not p.exists():
        raise SceneError(f"{p}: no such file or folder")
    if p.is_file() and not p.name.lower().endswith(CT_SUFFIXES):
        raise SceneError(f"{p}: not a scene folder or a CT file ({', '.join(CT_SUFFIXES)})")
    return Scene([Node("ct", "image", read_ct(p), "template", {"source": str(p)})])


def load_patient(path: str | FsPath) -> Scene:
    """A patient scene folder, or a PLUS ``.seq.mha`` sweep wrapped as node ``sweep``."""
    p = FsPath(path)
    if (p / "scene.json").is_file():
        return Scene.load(p)
    if p.is_file() and p.name.endswith((".seq.mha", ".mha")):
        try:
            return Scene([Node("sweep", "sweep", read_sequence_metafile(p), "patient")])
        except RibpathError as exc:
            raise SceneError(f"{p}: {exc}") from None
    raise SceneError(f"{p}: not a scene folder or a .seq.mha sweep")
