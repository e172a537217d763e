"""PLUS recordings read as PLUS reads them, and `ribpath compound` against PLUS's own
reconstruction of the shared real recording."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import SimpleITK as sitk

from ribpath.cli import main
from ribpath.errors import SceneError
from ribpath.inputs import load_patient
from ribpath.plus import read_recording
from ribpath.scene.storage import _write_sweep
from ribpath_compound.plus_volume import compare
from tests.conftest import make_sweep

REAL = Path(__file__).resolve().parents[3] / "shared" / "data" / "real" / "us"
RECORDING = REAL / "SpinePhantomFreehand.igs.mha"
CONFIG = REAL / "PlusDeviceSet_SpinePhantomFreehandReconstructionOnly.xml"
PLUS_VOLUME = REAL / "SpinePhantomFreehandReconstructed.mha"
real = pytest.mark.skipif(not RECORDING.is_file(), reason="shared real recording not present")


def _edited(tmp_path: Path, old: str, new: str) -> Path:
    """A copy of the recording with one header line changed (the pixel data untouched)."""
    raw = RECORDING.read_bytes()
    cut = raw.index(b"ElementDataFile")
    header = raw[:cut].decode("latin-1")
    assert old in header
    path = tmp_path / "edited.igs.mha"
    path.write_bytes(header.replace(old, new, 1).encode("latin-1") + raw[cut:])
    return path


@pytest.fixture(scope="module")
def recording():
    return read_recording(RECORDING, CONFIG)


@real
def test_compound_overlays_plus_own_reconstruction(tmp_path, capsys):
    out = tmp_path / "volume.mha"
    code = main(["compound", str(RECORDING), "--config", str(CONFIG), "-o", str(out)])
    assert code == 0, capsys.readouterr().err
    score = compare(sitk.ReadImage(str(out)), sitk.ReadImage(str(PLUS_VOLUME)))
    assert score["ncc"] >= 0.90
    assert score["coverage"] >= 0.50


@real
def test_the_calibration_comes_from_the_configuration_with_its_scale(recording):
    assert recording.frames.shape == (21, 616, 820) and not recording.skipped
    sweep = load_patient(RECORDING, CONFIG).get("sweep").data
    assert 0.07 < sweep.spacing[0] < 0.1 and 0.07 < sweep.spacing[1] < 0.1  # mm per pixel
    with pytest.raises(SceneError, match="--config"):
        read_recording(RECORDING)  # the file alone has no ImageToProbe


@real
def test_a_frame_marked_invalid_is_skipped_and_counted(tmp_path, recording, capsys):
    path = _edited(
        tmp_path,
        "Seq_Frame0005_ProbeToTrackerTransformStatus = OK",
        "Seq_Frame0005_ProbeToTrackerTransformStatus = INVALID",
    )
    rec = read_recording(path, CONFIG)
    assert len(rec.frames) == 20 and rec.skipped == {"transform status not OK": 1}
    assert np.allclose(rec.pixel_to_reference[5], recording.pixel_to_reference[6])
    assert (
        main(["compound", str(path), "--config", str(CONFIG), "-o", str(tmp_path / "v.mha")]) == 0
    )
    assert "1 skipped" in capsys.readouterr().err


@real
def test_an_unmarked_near_recording_is_turned_to_plus_mf_orientation(tmp_path, recording):
    rec = read_recording(_edited(tmp_path, "= MFA", "= UNA"), CONFIG)
    assert np.array_equal(rec.frames, recording.frames[:, ::-1, ::-1])


@real
def test_a_tracker_pose_that_is_not_rigid_is_refused(tmp_path):
    raw = RECORDING.read_bytes()
    header = raw[: raw.index(b"ElementDataFile")].decode("latin-1")
    line = next(x for x in header.splitlines() if x.startswith("Seq_Frame0000_ProbeToTracker"))
    values = np.array(line.split("=")[1].split(), float)
    values[[0, 5, 10]] *= 1.1  # a scaled tracker pose
    path = _edited(tmp_path, line, line.split("=")[0] + "= " + " ".join(map(str, values)))
    with pytest.raises(SceneError, match="not rigid"):
        read_recording(path, CONFIG)


def test_our_own_sweep_round_trips_exactly_through_the_plus_reader(tmp_path):
    sweep = make_sweep(6, seed=3)
    path = tmp_path / "sweep.seq.mha"
    _write_sweep(sweep, path)
    back = read_recording(path).to_sweep()
    assert np.array_equal(back.frames, sweep.frames)
    assert np.allclose(back.image_to_reference, sweep.image_to_reference, atol=1e-9)
    assert np.allclose(back.spacing, sweep.spacing) and np.allclose(
        back.timestamps, sweep.timestamps
    )
    assert back.frame_fields == sweep.frame_fields
    # a frame the reader skips takes its fields with it
    header = path.read_bytes()
    path.write_bytes(
        header.replace(b"Seq_Frame0000_ImageStatus = OK", b"Seq_Frame0000_ImageStatus = INVALID")
    )
    assert (
        read_recording(path).frame_fields["IntercostalSpace"]
        == sweep.frame_fields["IntercostalSpace"][1:]
    )


def test_a_detached_mhd_recording_reads_like_the_local_one(tmp_path):
    sweep = make_sweep(4, seed=1)
    local = tmp_path / "a.seq.mha"
    _write_sweep(sweep, local)
    raw = local.read_bytes()
    cut = raw.index(b"ElementDataFile = LOCAL\n")
    header = raw[:cut].decode().replace("CompressedData = True", "CompressedData = False")
    (tmp_path / "b.raw").write_bytes(np.ascontiguousarray(sweep.frames).tobytes())
    (tmp_path / "b.mhd").write_text(header + "ElementDataFile = b.raw\n")
    a, b = read_recording(local), read_recording(tmp_path / "b.mhd")
    assert np.array_equal(a.frames, b.frames)
    assert np.allclose(a.pixel_to_reference, b.pixel_to_reference)


def test_a_slicer_nrrd_sequence_reads_like_the_metafile(tmp_path):
    """A ``.seq.nrrd`` (gzip data, per-frame fields as ``key:=value``) as Slicer's sequence
    export writes one, and a gzip bomb in one refused."""
    import gzip

    sweep = make_sweep(3, seed=2)
    n, h, w = sweep.frames.shape
    scale = np.diag([*sweep.spacing, 1.0, 1.0])
    lines = ["NRRD0004", "type: uint8", "dimension: 3", f"sizes: {w} {h} {n}", "encoding: gzip"]
    for i in range(n):
        m = (sweep.image_to_reference[i] @ scale).ravel()
        lines.append(
            f"Seq_Frame{i:04d}_ImageToReferenceTransform:=" + " ".join(str(float(v)) for v in m)
        )
        lines.append(f"Seq_Frame{i:04d}_Timestamp:={float(sweep.timestamps[i])}")
    head = ("\n".join(lines) + "\n\n").encode()
    path = tmp_path / "s.seq.nrrd"
    path.write_bytes(head + gzip.compress(sweep.frames.tobytes(), mtime=0))
    back = read_recording(path).to_sweep()
    assert np.array_equal(back.frames, sweep.frames)
    assert np.allclose(back.image_to_reference, sweep.image_to_reference, atol=1e-9)
    path.write_bytes(head + gzip.compress(b"\0" * (n * h * w * 50), mtime=0))
    with pytest.raises(SceneError, match="inflates past"):
        read_recording(path)
