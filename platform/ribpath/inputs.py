"""Reading users' own data: CT files, sweeps, point files, and template/patient scenes."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path as FsPath

import numpy as np
import pyvista as pv
import SimpleITK as sitk

from ribpath import toolkit_log
from ribpath.errors import RibpathError, SceneError
from ribpath.plus import PLUS_SUFFIXES, is_plus_file, read_recording
from ribpath.scene import LinearTransform, Node, Scene
from ribpath.scene.storage import check_geometry, check_nifti_complete, label_values, validate

CT_SUFFIXES = (".nii", ".nii.gz", ".nrrd", ".nhdr", ".mha", ".mhd")


MODALITY = "0008|0060"


def _itk_error(path: FsPath, what: str, exc: RuntimeError) -> SceneError:
    """ITK's multi-line exception folded into one line naming the file."""
    lines = str(exc).strip().splitlines()
    return SceneError(f"{path}: {what} ({lines[-1] if lines else ''})")


SERIES_UID = "0020|000e"


def _dicom_series(folder: FsPath, series: str | None) -> list[str]:
    """The files of the CT series to read: ``series`` when given, else the CT series with
    the most slices. Non-CT series (MR, SEG, RTSTRUCT, ...) are never taken."""
    uids = sitk.ImageSeriesReader.GetGDCMSeriesIDs(str(folder))
    if not uids:
        raise SceneError(f"{folder}: folder holds no DICOM series and no scene.json")
    if series is not None and series not in uids:
        raise SceneError(f"{folder}: no DICOM series {series} (series: {', '.join(uids)})")
    found: dict[str, list[str]] = {}
    modalities: dict[str, str] = {}
    for uid in [series] if series else uids:
        names = sitk.ImageSeriesReader.GetGDCMSeriesFileNames(str(folder), uid)
        head = sitk.ImageFileReader()
        head.SetFileName(names[0])
        head.ReadImageInformation()
        modality = head.GetMetaData(MODALITY).strip() if head.HasMetaDataKey(MODALITY) else "?"
        modalities[uid] = modality
        if modality == "CT":
            found[uid] = names
    if not found:
        seen = ", ".join(f"{m} ({u})" for u, m in modalities.items())
        raise SceneError(f"{folder}: no CT series among the DICOM series found: {seen}")
    return max(found.values(), key=len)


def read_ct(path: FsPath, series: str | None = None) -> sitk.Image:
    """A 3-D CT in HU from NIfTI, NRRD, MetaImage or a DICOM folder (the CT series with the
    most slices, or ``series``; GDCM applies RescaleSlope/RescaleIntercept). Refuses what is
    not 3-D or not in Hounsfield units, naming the file and what was found."""
    try:
        if path.is_dir():
            names = _dicom_series(path, series)
            reader = sitk.ImageSeriesReader()
            reader.SetFileNames(names)
            img = reader.Execute()
        else:
            if path.name.lower().endswith((".nii", ".nii.gz")):
                check_nifti_complete(path)
            img = sitk.ReadImage(str(path))
    except RuntimeError as exc:
        raise _itk_error(path, "cannot read as a CT image", exc) from None
    if img.GetDimension() != 3 or img.GetNumberOfComponentsPerPixel() != 1 or 1 in img.GetSize():
        size = "x".join(map(str, img.GetSize()))
        raise SceneError(
            f"{path}: a CT must be a 3-D scalar image, got {size} "
            f"({img.GetDimension()}-D, {img.GetNumberOfComponentsPerPixel()} "
            "components)"
        )
    check_geometry(img, path)
    stats = sitk.MinimumMaximumImageFilter()
    stats.Execute(img)
    lo, hi = stats.GetMinimum(), stats.GetMaximum()
    if lo > -500 or hi <= lo:
        raise SceneError(
            f"{path}: values {lo:.0f}..{hi:.0f} are not Hounsfield units (a CT holds air near "
            "-1000 HU; rescale it to HU first)"
        )
    return img


LABEL_SUFFIXES = (".seg.nrrd", ".nii", ".nii.gz", ".nrrd", ".mha", ".mhd")


def read_labelmap(path: str | FsPath) -> tuple[sitk.Image, dict[int, str]]:
    """A label map and its ``{value: name}`` table, from

    - TotalSegmentator's multi-label NIfTI (names from its label table, stored in the NIfTI
      header as a Caret XML extension) or any integer image (values named ``label_<v>``);
    - TotalSegmentator's folder of per-class masks (``<class>.nii.gz``, one file a class);
    - a 3D Slicer segmentation ``.seg.nrrd`` (segment names and label values from its header,
      each layer of a multi-layer file merged).
    """
    p = FsPath(path)
    if not p.exists():
        raise SceneError(f"{p}: no such file or folder")
    try:
        if p.is_dir():
            return _mask_folder(p)
        if not p.name.lower().endswith(LABEL_SUFFIXES):
            raise SceneError(f"{p}: not a label map ({', '.join(LABEL_SUFFIXES)} or a folder)")
        img = sitk.ReadImage(str(p))
    except RuntimeError as exc:
        raise _itk_error(p, "cannot read as a label map", exc) from None
    check_geometry(img, p)
    if p.name.lower().endswith(".seg.nrrd"):
        return _slicer_segmentation(img, p)
    if img.GetNumberOfComponentsPerPixel() != 1 or img.GetDimension() != 3:
        raise SceneError(f"{p}: a label map must be a 3-D scalar image")
    if "float" in img.GetPixelIDTypeAsString():
        raise SceneError(f"{p}: a label map must have an integer pixel type")
    img = sitk.Cast(img, sitk.sitkUInt16)
    values = label_values(sitk.GetArrayViewFromImage(img))
    table = _caret_table(p) if p.name.lower().endswith((".nii", ".nii.gz")) else {}
    names = {int(v): table.get(int(v), f"label_{int(v)}") for v in values if v}
    return img, names


def _caret_table(path: FsPath) -> dict[int, str]:
    """Label names from a NIfTI header's Caret XML extension (what TotalSegmentator writes)."""
    import xml.etree.ElementTree as ET

    import nibabel as nib

    out: dict[int, str] = {}
    for ext in nib.load(str(path)).header.extensions:
        text = ext.get_content()
        if not isinstance(text, bytes) or b"<LabelTable>" not in text:
            continue
        try:
            root = ET.fromstring(text.decode("utf-8", "replace").strip())
        except ET.ParseError:
            continue
        for label in root.iter("Label"):
            if label.get("Key", "").isdigit() and (label.text or "").strip():
                out[int(label.get("Key"))] = label.text.strip()
    return out


def _mask_folder(folder: FsPath) -> tuple[sitk.Image, dict[int, str]]:
    files = sorted(f for f in folder.iterdir() if f.name.lower().endswith((".nii", ".nii.gz")))
    if not files:
        raise SceneError(f"{folder}: folder holds no per-class masks (<class>.nii.gz)")
    first = sitk.ReadImage(str(files[0]))
    check_geometry(first, files[0])
    out = np.zeros(sitk.GetArrayViewFromImage(first).shape, np.uint16)
    names: dict[int, str] = {}
    for value, f in enumerate(files, start=1):
        img = first if value == 1 else sitk.ReadImage(str(f))
        if img.GetSize() != first.GetSize() or not np.allclose(
            img.GetOrigin(), first.GetOrigin(), atol=1e-3
        ):
            raise SceneError(f"{f}: mask is not on the grid of {files[0].name}")
        mask = sitk.GetArrayViewFromImage(img) > 0
        if mask.any():
            out[mask & (out == 0)] = value
            names[value] = f.name.split(".")[0]
    labels = sitk.GetImageFromArray(out)
    labels.CopyInformation(first)
    return labels, names


def _slicer_segmentation(img: sitk.Image, path: FsPath) -> tuple[sitk.Image, dict[int, str]]:
    """Merge a Slicer ``.seg.nrrd`` (one layer, or one vector component a layer) into one
    label map; values renumbered 1..N in segment order."""
    keys = set(img.GetMetaDataKeys())
    n = img.GetNumberOfComponentsPerPixel()
    layers = [sitk.VectorIndexSelectionCast(img, k) for k in range(n)] if n > 1 else [img]
    arrays = [sitk.GetArrayFromImage(layer) for layer in layers]
    if arrays[0].ndim != 3:
        raise SceneError(f"{path}: a segmentation must be 3-D")
    out = np.zeros(arrays[0].shape, np.uint16)
    names: dict[int, str] = {}
    i = 0
    while f"Segment{i}_Name" in keys:
        layer = int(img.GetMetaData(f"Segment{i}_Layer")) if f"Segment{i}_Layer" in keys else 0
        value = (
            int(img.GetMetaData(f"Segment{i}_LabelValue"))
            if (f"Segment{i}_LabelValue" in keys)
            else 1
        )
        if layer >= len(arrays):
            raise SceneError(f"{path}: Segment{i} is in layer {layer}, the file has {len(arrays)}")
        mask = arrays[layer] == value
        if mask.any():
            out[mask & (out == 0)] = i + 1
            names[i + 1] = img.GetMetaData(f"Segment{i}_Name")
        i += 1
    if not names:
        raise SceneError(f"{path}: no segment with voxels (Segment<N>_Name/_LabelValue)")
    labels = sitk.GetImageFromArray(out)
    labels.SetOrigin(img.GetOrigin())
    labels.SetSpacing(img.GetSpacing())
    labels.SetDirection(img.GetDirection())
    return labels, names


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
            return _polydata_points(p)
        else:
            raise SceneError(f"{p}: unknown point file type (use .vtp, .ply, .txt or .npy)")
    except (ValueError, OSError) as exc:
        raise SceneError(f"{p}: cannot read points ({exc})") from None
    if arr.ndim != 2 or arr.shape[1] != 3 or len(arr) == 0:
        hint = " (planar points: add a z column)" if arr.ndim == 2 and arr.shape[1] == 2 else ""
        raise SceneError(f"{p}: expected N x 3 coordinates, got shape {arr.shape}{hint}")
    if not np.all(np.isfinite(arr)):
        raise SceneError(f"{p}: coordinates hold NaN or infinite values")
    return pv.PolyData(arr.astype(float))


def _polydata_points(p: FsPath) -> pv.PolyData:
    """The points of a VTK-readable file, in LPS (a ``.vtp``'s ``SPACE`` field honoured), with
    its ``label`` array and names when it carries them (labelled clouds, as ribpath writes)."""
    from ribpath.scene.storage import to_lps

    toolkit_log.clear()
    data = pv.read(p)
    if data.n_points == 0:
        raise SceneError(toolkit_log.with_cause(f"{p}: holds no points"))
    out = pv.PolyData(np.asarray(data.points, float))
    if "SPACE" in data.field_data:
        out.field_data["SPACE"] = data.field_data["SPACE"]
    if "label" in data.point_data and "label_names" in data.field_data:
        out.point_data["label"] = np.asarray(data.point_data["label"], np.int32)
        out.field_data["label_names"] = data.field_data["label_names"]
    out = to_lps(out, p)
    if not np.all(np.isfinite(out.points)):
        raise SceneError(f"{p}: coordinates hold NaN or infinite values")
    return out


def read_initial(path: str | FsPath) -> LinearTransform:
    """A starting pose from an ITK/Slicer linear transform file. Such a file holds the
    resampling direction (fixed -> moving, i.e. patient -> template), so the template ->
    patient point map is its inverse, as ribpath's own transform files are read."""
    p = FsPath(path)
    if not p.is_file():
        raise SceneError(f"{p}: no such file")
    try:
        return LinearTransform.from_sitk(sitk.ReadTransform(str(p))).inverse()
    except RuntimeError as exc:
        raise _itk_error(p, "not an ITK transform file", exc) from None
    except RibpathError as exc:
        raise SceneError(f"{p}: {exc} (give a linear transform)") from None


def import_scene(target: Scene, source: Scene, prefix_ground_truth: str = "") -> None:
    """Add every node of ``source`` to ``target``; ground truth ids ``gt_*`` get a prefix.

    The template's ground truth becomes ``template_gt_*`` so it never collides with the
    patient's ``gt_*`` in a run scene.
    """
    for node in source:
        if prefix_ground_truth and node.id.startswith("gt_"):
            node = replace(node, id=prefix_ground_truth + node.id)
        target.add(node)


def load_template(
    path: str | FsPath, labels: str | FsPath | None = None, series: str | None = None
) -> Scene:
    """A template scene folder, or a CT file / DICOM folder wrapped as node ``ct``; a label
    map beside it (``labels``) becomes node ``ct_segmentation``."""
    p = FsPath(path)
    if (p / "scene.json").is_file():
        scene = Scene.load(p)
    elif not p.exists():
        raise SceneError(f"{p}: no such file or folder")
    elif p.is_file() and not p.name.lower().endswith(CT_SUFFIXES):
        raise SceneError(f"{p}: not a scene folder or a CT file ({', '.join(CT_SUFFIXES)})")
    else:
        scene = Scene([Node("ct", "image", read_ct(p, series), "template", {"source": str(p)})])
    if labels is not None:
        img, names = read_labelmap(labels)
        meta = {"source": str(labels), "labels": {str(k): v for k, v in names.items()}}
        scene.add(Node("ct_segmentation", "labelmap", img, "template", meta))
    return scene


def load_patient(
    path: str | FsPath, config: str | FsPath | None = None, reference: str = "Reference"
) -> Scene:
    """A patient scene folder, or a PLUS recording (``.igs.mha``/``.seq.mha``, ``.mhd``, Slicer
    ``.seq.nrrd``; calibration from the PLUS ``config``) wrapped as node ``sweep``."""
    p = FsPath(path)
    if (p / "scene.json").is_file():
        return Scene.load(p)
    if is_plus_file(p):
        rec = read_recording(p, config, reference)
        sweep = rec.to_sweep()
        meta = {"source": str(p), "skipped_frames": rec.skipped, "reference": reference}
        try:
            validate("sweep", sweep, meta)
        except RibpathError as exc:
            raise SceneError(f"{p}: {exc}") from None
        return Scene([Node("sweep", "sweep", sweep, "patient", meta)])
    raise SceneError(f"{p}: not a scene folder or a PLUS recording ({', '.join(PLUS_SUFFIXES)})")
