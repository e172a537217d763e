"""`ribpath segment` on frames that are not a tracked sweep, the real cartilage frame, and
fine-tuning from a folder of annotated frames."""

from __future__ import annotations

import gzip
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import SimpleITK as sitk
from PIL import Image

from ribpath.cli import main
from ribpath_usseg.cusnet import CusNet
from ribpath_usseg.data import CLASSES, export_frames, load_frames_folder
from ribpath_usseg.weights import SHIPPED, grid_spacing

BENCH = Path(__file__).resolve().parents[2] / "benchmarks" / "realframe.py"


def _realframe():
    spec = importlib.util.spec_from_file_location("realframe", BENCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def phantom_frames():
    """Cartilage and other frames of a simulated patient the shipped weights never saw."""
    from ribpath.pipeline import run_source
    from ribpath.registry import Registry
    from ribpath_usseg.data import Frames, class_indices

    scene = run_source(
        Registry(only=["ribpath_phantom"]), "phantom.patient", {"seed": 91, "frames": 160}
    )
    sweep = scene.get("sweep").data
    classes = class_indices(scene.get("gt_sweep_classes").data, "test")
    frames = Frames(
        sweep.frames,
        scene.get("gt_sweep_masks").data.frames,
        classes,
        np.zeros(len(classes), int),
        tuple(sweep.spacing[:2]),
    )
    return frames


def test_segment_writes_masks_on_each_inputs_grid(phantom_frames, tmp_path) -> None:
    k = int(np.flatnonzero(phantom_frames.classes == CLASSES.index("cartilage"))[0])
    frame = phantom_frames.images[k]
    Image.fromarray(frame).save(tmp_path / "one.png")
    stack = sitk.GetImageFromArray(phantom_frames.images[k : k + 3])
    stack.SetSpacing((*phantom_frames.spacing, 1.0))
    stack.SetOrigin((5.0, -2.0, 0.0))
    sitk.WriteImage(stack, str(tmp_path / "three.nrrd"))
    out = tmp_path / "out"
    sx = phantom_frames.spacing[0]
    rc = main(
        [
            "segment",
            str(tmp_path / "one.png"),
            str(tmp_path / "three.nrrd"),
            "-o",
            str(out),
            "--spacing",
            str(sx),
            "--json",
            str(out / "s.json"),
        ]
    )
    assert rc == 0
    doc = json.loads((out / "s.json").read_text(encoding="utf-8"))
    assert [r["frame"] for r in doc["frames"]] == [0, 0, 1, 2]
    for r in doc["frames"]:
        assert set(r["probabilities"]) == set(CLASSES)
        assert abs(sum(r["probabilities"].values()) - 1) < 1e-2
        assert r["class"] == max(r["probabilities"], key=r["probabilities"].get)
    mask = np.asarray(Image.open(out / "one_mask.png"))
    assert mask.shape == frame.shape and set(np.unique(mask)) <= {0, 1, 2, 3, 4}
    back = sitk.ReadImage(str(out / "three_mask.nrrd"))
    assert back.GetSize() == stack.GetSize()
    assert back.GetOrigin() == stack.GetOrigin() and back.GetSpacing() == stack.GetSpacing()
    # the spacing from the NRRD file itself: a square-pixel frame from its PNG and --spacing
    # agrees with the same frame read with its own (non-square) spacing
    assert doc["frames"][1]["spacing_mm"] == pytest.approx(list(phantom_frames.spacing))


def _slicer_sequence(
    path: Path, frames: np.ndarray, spacing, node_class: str, list_last: bool = False
) -> None:
    """Frames (N, H, W) as 3D Slicer saves a volume sequence: the list axis first (Slicer 4)
    or, with ``list_last``, fourth (Slicer 5: ``kinds: domain domain domain list``)."""
    n, h, w = frames.shape
    grid = [f"({-spacing[0]},0,0)", f"(0,{-spacing[1]},0)", "(0,0,1)"]
    axis = 3 if list_last else 0
    header = [
        "NRRD0004",
        "type: unsigned char",
        "dimension: 4",
        "space: right-anterior-superior",
        f"sizes: {w} {h} 1 {n}" if list_last else f"sizes: {n} {w} {h} 1",
        "space directions: " + " ".join([*grid, "none"] if list_last else ["none", *grid]),
        "kinds: domain domain domain list" if list_last else "kinds: list domain domain domain",
        'labels: "" "" "" "time"' if list_last else 'labels: "time" "" "" ""',
        "endian: little",
        "encoding: gzip",
        "space origin: (12.5,-3,7)",
        f"axis {axis} index type:=numeric",
        f"axis {axis} index values:=" + " ".join(f"{0.1 * k:g}" for k in range(n)),
        f"DataNodeClassName:={node_class}",
    ]
    order = frames if list_last else np.moveaxis(frames, 0, -1)
    data = np.ascontiguousarray(order).astype(np.uint8).tobytes()
    path.write_bytes("\n".join(header).encode() + b"\n\n" + gzip.compress(data))


@pytest.mark.parametrize("list_last", [False, True])
def test_segment_reads_a_slicer_volume_sequence_and_writes_a_labelmap_sequence(
    phantom_frames, tmp_path, list_last
) -> None:
    pick = [
        int(np.flatnonzero(phantom_frames.classes == CLASSES.index(c))[0])
        for c in ("cartilage", "rib", "background")
    ]
    frames = phantom_frames.images[pick]
    _slicer_sequence(
        tmp_path / "sweep.seq.nrrd",
        frames,
        phantom_frames.spacing,
        "vtkMRMLScalarVolumeNode",
        list_last,
    )
    out = tmp_path / "out"
    assert main(["segment", str(tmp_path / "sweep.seq.nrrd"), "-o", str(out)]) == 0
    back = sitk.ReadImage(str(out / "sweep_mask.seq.nrrd"))  # as Slicer's ITK reads it
    assert back.GetMetaData("NRRD_kinds[pixel]") == "list"
    assert back.GetMetaData("DataNodeClassName") == "vtkMRMLLabelMapVolumeNode"
    assert back.GetMetaData("axis 0 index values").split() == ["0", "0.1", "0.2"]
    given = sitk.ReadImage(str(tmp_path / "sweep.seq.nrrd"))
    assert back.GetSize() == given.GetSize() and back.GetOrigin() == given.GetOrigin()
    assert back.GetSpacing() == given.GetSpacing()
    assert back.GetDirection() == given.GetDirection()
    masks = np.moveaxis(sitk.GetArrayFromImage(back)[0], -1, 0)
    # each frame's mask, in the sequence's order: what the frames give as a plain stack
    alone = CusNet().segment(frames, spacing=phantom_frames.spacing)
    assert np.array_equal(masks, alone.masks)
    assert (masks[0] == 1).sum() > 100 and (masks[1] == 2).any() and not (masks[1] == 1).any()


def _plus_recording(path: Path, frames: np.ndarray, orientation: str) -> None:
    """Frames (in MF orientation) written as PLUS writes a recording: pixels as 1 mm, the
    frames turned to ``orientation``, a per-frame pose."""
    turned = frames[:, :: -1 if orientation[1] == "N" else 1, :: -1 if orientation[0] == "U" else 1]
    img = sitk.GetImageFromArray(np.ascontiguousarray(turned))
    img.SetMetaData("UltrasoundImageOrientation", orientation + "A")
    for k in range(len(frames)):
        img.SetMetaData(
            f"Seq_Frame{k:04d}_ProbeToTrackerTransform", "1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1"
        )
    sitk.WriteImage(img, str(path), useCompression=True)


def test_segment_reads_a_plus_recording_with_its_calibration(phantom_frames, tmp_path, capsys):
    """A PLUS recording says 1 mm per pixel: without its configuration the frames would span
    metres and are refused; with it they take the calibration's pixel size, are turned to MF
    for the networks, and their masks come back on the file's own grid (a recording written
    upside down and mirrored gets the same masks, turned)."""
    k = int(np.flatnonzero(phantom_frames.classes == CLASSES.index("cartilage"))[0])
    frames = np.tile(phantom_frames.images[k : k + 2], (1, 2, 2))  # 400 px: over 300 mm at 1 mm
    sx, sy = phantom_frames.spacing
    config = tmp_path / "PlusDeviceSet.xml"
    config.write_text(
        '<PlusConfiguration version="2.1"><CoordinateDefinitions><Transform From="Image" '
        f'To="Probe" Matrix="0 {sy} 0 0  {sx} 0 0 0  0 0 {sx} 0  0 0 0 1"/>'
        "</CoordinateDefinitions></PlusConfiguration>",
        encoding="utf-8",
    )
    _plus_recording(tmp_path / "mf.igs.mha", frames, "MF")
    _plus_recording(tmp_path / "un.igs.mha", frames, "UN")
    out = tmp_path / "out"
    assert main(["segment", str(tmp_path / "mf.igs.mha"), "-o", str(out)]) == 1
    err = capsys.readouterr().err
    assert "mf.igs.mha" in err and "--config" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()  # refused before anything was written
    args = ["-o", str(out), "--config", str(config), "--json", str(tmp_path / "s.json")]
    assert main(["segment", str(tmp_path / "mf.igs.mha"), str(tmp_path / "un.igs.mha"), *args]) == 0
    doc = json.loads((tmp_path / "s.json").read_text(encoding="utf-8"))
    assert doc["frames"][0]["spacing_mm"] == pytest.approx([sx, sy])
    mf = sitk.GetArrayFromImage(sitk.ReadImage(str(out / "mf_mask.nrrd")))
    un = sitk.GetArrayFromImage(sitk.ReadImage(str(out / "un_mask.nrrd")))
    assert (mf > 0).any()
    np.testing.assert_array_equal(un, mf[:, ::-1, ::-1])
    assert [r["class"] for r in doc["frames"][:2]] == [r["class"] for r in doc["frames"][2:]]


def test_segment_reads_a_sweep_that_carries_its_own_calibration(tmp_path) -> None:
    """A sweep written by ``ribpath phantom patient`` keeps its Image to Probe calibration in
    its header (1 mm pixels otherwise, as PLUS writes them): ``ribpath segment`` takes the
    pixel size from it, with no configuration, and writes the masks on the sweep's grid."""
    from ribpath.pipeline import run_source
    from ribpath.registry import Registry
    from ribpath.scene import Scene

    scene = run_source(
        Registry(only=["ribpath_phantom"]), "phantom.patient", {"seed": 91, "frames": 6}
    )
    Scene([scene.get("sweep")]).save(tmp_path / "scene")
    sweep = next((tmp_path / "scene").glob("*.seq.mha"))
    out, doc = tmp_path / "out", tmp_path / "s.json"
    assert main(["segment", str(sweep), "-o", str(out), "--json", str(doc)]) == 0
    rows = json.loads(doc.read_text(encoding="utf-8"))["frames"]
    assert len(rows) == 6
    assert rows[0]["spacing_mm"] == pytest.approx(scene.get("sweep").data.spacing[:2])
    mask = sitk.ReadImage(rows[0]["mask"])
    assert mask.GetSize() == sitk.ReadImage(str(sweep)).GetSize()


def test_segment_refuses_bad_inputs(tmp_path, capsys) -> None:
    (tmp_path / "bad.png").write_bytes(b"not a picture")
    assert main(["segment", str(tmp_path / "bad.png"), "-o", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err
    assert "bad.png" in err and len(err.strip().splitlines()) == 1
    assert main(["segment", str(tmp_path / "none.png"), "-o", str(tmp_path / "o")]) == 1
    assert "none.png" in capsys.readouterr().err
    Image.fromarray(np.zeros((20, 20), np.uint8)).save(tmp_path / "z.png")
    assert (
        main(["segment", str(tmp_path / "z.png"), "-o", str(tmp_path / "o"), "--spacing", "-1"])
        == 1
    )
    assert "--spacing" in capsys.readouterr().err


def test_the_real_cartilage_frame_is_cartilage_and_matches_the_papers_mask(tmp_path) -> None:
    rf = _realframe()
    if not rf.FRAME.is_file():
        pytest.skip("shared real frame not present")
    img, spacing = rf.frame()
    seg = CusNet().segment(img[None], spacing=spacing)
    assert CLASSES[int(seg.classes[0])] == "cartilage", seg.probabilities[0]
    truth = rf.paper_mask(img.shape)
    mask = seg.masks[0] == 1
    dice = 2 * (mask & truth).sum() / (mask.sum() + truth.sum())
    assert dice >= 0.70, dice


def test_fine_tuning_from_annotated_frames(phantom_frames, tmp_path) -> None:
    pick = np.concatenate([np.flatnonzero(phantom_frames.classes == c)[:12] for c in range(5)])
    folder = export_frames(phantom_frames.take(pick), tmp_path / "site", phantom_frames.spacing)
    grid = grid_spacing(SHIPPED)
    loaded = load_frames_folder(folder, grid, (144, 192))
    assert loaded.images.shape == (len(pick), 144, 192)
    # frames at another spacing land on the networks' grid where the simulator's frames land
    cart = loaded.masks == 1
    assert cart.any()
    out = tmp_path / "tuned"
    rc = main(
        [
            "train",
            "usseg",
            "--data",
            str(folder),
            "-o",
            str(out),
            "--epochs-scale",
            "0.07",
            "--bank",
            "64",
        ]
    )
    assert rc == 0
    assert grid_spacing(out) == pytest.approx(grid)
    seg = CusNet(out).segment(phantom_frames.images[:4])
    assert seg.masks.shape == phantom_frames.images[:4].shape


def test_annotated_frames_from_a_slicer_sequence_and_its_labelmap_sequence(
    phantom_frames, tmp_path
) -> None:
    """Frames annotated in 3D Slicer: one volume sequence, its labelmap sequence, and a row
    per frame naming it; the same frames as single files load the same."""
    pick = [int(np.flatnonzero(phantom_frames.classes == c)[0]) for c in range(5)]
    sub = phantom_frames.take(np.array(pick))
    site, single = tmp_path / "site", tmp_path / "single"
    for folder in (site, single):
        (folder / "images").mkdir(parents=True)
        (folder / "masks").mkdir()
    _slicer_sequence(
        site / "images" / "sweep.seq.nrrd", sub.images, sub.spacing, "vtkMRMLScalarVolumeNode"
    )
    _slicer_sequence(
        site / "masks" / "sweep_mask.seq.nrrd",
        (sub.masks > 0).astype(np.uint8),
        sub.spacing,
        "vtkMRMLLabelMapVolumeNode",
    )
    order = [3, 0, 4]  # rows in any order, not every frame
    names = [CLASSES[int(sub.classes[k])] for k in order]
    rows = [f"sweep.seq.nrrd,{k},{c}" for k, c in zip(order, names, strict=True)]
    (site / "classes.csv").write_text("image,frame,class\n" + "\n".join(rows) + "\n")
    lines = ["image,class"]
    for k, c in zip(order, names, strict=True):
        for kind, a in (("images", sub.images[k]), ("masks", (sub.masks[k] > 0) * 1)):
            one = sitk.GetImageFromArray(a.astype(np.uint8))
            one.SetSpacing(sub.spacing)
            name = f"f{k}.nrrd" if kind == "images" else f"f{k}_mask.nrrd"
            sitk.WriteImage(one, str(single / kind / name))
        lines.append(f"f{k}.nrrd,{c}")
    (single / "classes.csv").write_text("\n".join(lines) + "\n")
    a = load_frames_folder(site, (0.2, 0.243), (144, 192))
    b = load_frames_folder(single, (0.2, 0.243), (144, 192))
    assert np.array_equal(a.images, b.images) and np.array_equal(a.masks, b.masks)
    assert a.classes.tolist() == [int(sub.classes[k]) for k in order]
    (site / "classes.csv").write_text("image,class\nsweep.seq.nrrd,rib\n")
    with pytest.raises(Exception, match="holds 5 frames; say which"):
        load_frames_folder(site, (0.2, 0.243), (144, 192))
    (site / "classes.csv").write_text("image,frame,class\nsweep.seq.nrrd,7,rib\n")
    with pytest.raises(Exception, match="frame 7 is not in"):
        load_frames_folder(site, (0.2, 0.243), (144, 192))


def test_annotated_frames_folder_is_checked(tmp_path) -> None:
    site = tmp_path / "site"
    (site / "images").mkdir(parents=True)
    Image.fromarray(np.zeros((30, 40), np.uint8)).save(site / "images" / "a.png")
    (site / "classes.csv").write_text(
        "image,class,spacing_mm\na.png,cartilage,0.1\n", encoding="utf-8"
    )
    with pytest.raises(Exception, match="a_mask.png"):
        load_frames_folder(site, (0.2, 0.24), (144, 192))
    (site / "classes.csv").write_text("image,class,spacing_mm\na.png,bone,0.1\n", encoding="utf-8")
    with pytest.raises(Exception, match="unknown class 'bone'"):
        load_frames_folder(site, (0.2, 0.24), (144, 192))
    (site / "classes.csv").write_text("image,class\na.png,background\n", encoding="utf-8")
    with pytest.raises(Exception, match="spacing"):
        load_frames_folder(site, (0.2, 0.24), (144, 192))


def _slicer_bundle(path: Path, items: dict, spacing) -> None:
    """Segmentations as 3D Slicer saves a sequence of them (``.seq.mrb``): a zipped scene with
    one Segmentation node and storage node per item, each ``.seg.nrrd`` cropped to its segments'
    extent (RAS, the frame grid of ``_slicer_sequence``), and the ``SequenceIndex`` node.
    ``items``: index value -> mask (H, W), or a list of masks for overlapping layers."""
    import zipfile

    root = path.name[: -len(".seq.mrb")]
    nodes, index = [], []
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        for n, (value, layers) in enumerate(items.items(), start=1):
            layers = np.array(layers if isinstance(layers, list) else [layers], np.uint8)
            ys, xs = np.nonzero(layers.any(axis=0))
            j0, j1, i0, i1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
            cut = layers[:, j0:j1, i0:i1]
            many = len(cut) > 1
            grid = [f"({-spacing[0]},0,0)", f"(0,{-spacing[1]},0)", "(0,0,1)"]
            header = [
                "NRRD0004",
                "type: unsigned char",
                f"dimension: {4 if many else 3}",
                "space: right-anterior-superior",
                "sizes: " + (f"{len(cut)} " if many else "") + f"{i1 - i0} {j1 - j0} 1",
                "space directions: " + " ".join((["none"] if many else []) + grid),
                "kinds: " + ("list " if many else "") + "domain domain domain",
                "encoding: gzip",
                f"space origin: ({12.5 - spacing[0] * i0},{-3 - spacing[1] * j0},7)",
                f"Segmentation_ReferenceImageExtentOffset:={i0} {j0} 0",
                "Segmentation_MasterRepresentation:=Binary labelmap",
            ]
            for s in range(len(cut)):
                header += [f"Segment{s}_ID:=Segment_{s + 1}", f"Segment{s}_LabelValue:=1"]
                header += [f"Segment{s}_Layer:={s}", f"Segment{s}_Name:=bone {s + 1}"]
            data = np.ascontiguousarray(np.moveaxis(cut, 0, -1) if many else cut[0]).tobytes()
            name = f"Segmentation {n}_{n - 1}.seg.nrrd"  # a space: stored URL-encoded
            zf.writestr(
                f"{root}/Data/{name}",
                "\n".join(header).encode() + b"\n\n" + gzip.compress(data),
            )
            nodes.append(
                f'<Segmentation id="vtkMRMLSegmentationNode{n}" name="Segmentation {n}" '
                f'references="display:vtkMRMLSegmentationDisplayNode{n};'
                f'storage:vtkMRMLSegmentationStorageNode{n};"></Segmentation>\n'
                f'<SegmentationStorage id="vtkMRMLSegmentationStorageNode{n}" '
                f'name="SegmentationStorage" fileName="Data/{name.replace(" ", "%20")}" '
                'useCompression="1"></SegmentationStorage>'
            )
            index.append(f"vtkMRMLSegmentationNode{n}:{value}")
        nodes.append(
            '<Sequence id="vtkMRMLSequenceNode1" name="Sequence" singletonTag="SequenceIndex" '
            'indexName="time" indexUnit="s" indexType="numeric" '
            f'numericIndexValueTolerance="0.001" indexValues="{";".join(index)}"></Sequence>'
        )
        scene = '<?xml version="1.0" encoding="UTF-8"?>\n<MRML version="Slicer4.4.0">\n'
        zf.writestr(f"{root}/{root}.mrml", scene + "\n".join(nodes) + "\n</MRML>\n")


def test_annotated_frames_from_a_slicer_segmentation_sequence_bundle(
    phantom_frames, tmp_path
) -> None:
    """A volume sequence whose frames a user segmented in Slicer's Segment Editor, only some of
    them, the segmentation sequence saved as a ``.seq.mrb``: each item lands on its own frame
    (matched by index value, put back from its cropped extent, every layer counted), as the
    same masks given as single files do; a frame without an item may only be background."""
    pick = [int(np.flatnonzero(phantom_frames.classes == c)[0]) for c in range(5)]
    sub = phantom_frames.take(np.array(pick))
    bone = (sub.masks > 0).astype(np.uint8)
    site, single = tmp_path / "site", tmp_path / "single"
    for folder in (site, single):
        (folder / "images").mkdir(parents=True)
        (folder / "masks").mkdir()
    _slicer_sequence(
        site / "images" / "sweep.seq.nrrd", sub.images, sub.spacing, "vtkMRMLScalarVolumeNode"
    )
    top = bone[4].copy()
    top[top.shape[0] // 2 :] = 0
    items = {"0.4": [top, bone[4] - top], "0.1": bone[1], "0.30000001": bone[3]}
    _slicer_bundle(site / "masks" / "sweep_mask.seq.mrb", items, sub.spacing)
    order = [3, 0, 4, 1]  # background frame 0 has no item: an empty mask
    names = [CLASSES[int(sub.classes[k])] for k in order]
    rows = [f"sweep.seq.nrrd,{k},{c}" for k, c in zip(order, names, strict=True)]
    (site / "classes.csv").write_text("image,frame,class\n" + "\n".join(rows) + "\n")
    lines = ["image,class"]
    for k, c in zip(order, names, strict=True):
        for kind, a in (("images", sub.images[k]), ("masks", bone[k] * (k != 0))):
            one = sitk.GetImageFromArray(a.astype(np.uint8))
            one.SetSpacing(sub.spacing)
            sitk.WriteImage(one, str(single / kind / f"f{k}{'_mask' * (kind == 'masks')}.nrrd"))
        lines.append(f"f{k}.nrrd,{c}")
    (single / "classes.csv").write_text("\n".join(lines) + "\n")
    a = load_frames_folder(site, (0.2, 0.243), (144, 192))
    b = load_frames_folder(single, (0.2, 0.243), (144, 192))
    assert np.array_equal(a.images, b.images) and np.array_equal(a.masks, b.masks)
    assert all(a.masks[n].any() for n in (0, 2, 3)) and not a.masks[1].any()
    (site / "classes.csv").write_text(f"image,frame,class\nsweep.seq.nrrd,2,{CLASSES[2]}\n")
    with pytest.raises(Exception, match="has no segmentation of frame 2"):
        load_frames_folder(site, (0.2, 0.243), (144, 192))
    _slicer_bundle(site / "masks" / "sweep_mask.seq.mrb", {"0.7": bone[1]}, sub.spacing)
    with pytest.raises(Exception, match="'0.7' matches no frame"):
        load_frames_folder(site, (0.2, 0.243), (144, 192))
    (site / "masks" / "sweep_mask.seq.mrb").write_bytes(b"not a zip")
    with pytest.raises(Exception, match="sweep_mask.seq.mrb: not a readable Slicer sequence"):
        load_frames_folder(site, (0.2, 0.243), (144, 192))
