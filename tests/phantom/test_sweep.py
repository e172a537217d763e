"""The simulated sweep: physics a sonographer would recognise, exact masks, PLUS-style poses."""

from __future__ import annotations

import numpy as np
import pytest

from ribpath.pipeline import run_source
from ribpath.registry import Registry
from ribpath.scene import Scene
from ribpath_phantom.bmode import CLASSES
from ribpath_phantom.method import make_anatomy
from ribpath_phantom.scan import Probe, scan_lines

PAPER = {"cartilage": 1042, "rib": 280, "sternum": 191, "transition": 574, "background": 107}
SEED = 21


@pytest.fixture(scope="module")
def patient():
    values = {"seed": SEED, "frames": 300, "tracking_noise_mm": 0, "tracking_noise_deg": 0}
    return run_source(Registry(only={"ribpath_phantom"}), "phantom.patient", values)


def _db(frames: np.ndarray, dynamic_range: float) -> np.ndarray:
    return frames.astype(float) / 255.0 * dynamic_range


def test_sweep_is_a_tracked_sequence_with_masks_on_the_same_poses(patient, tmp_path):
    sweep, masks = patient.get("sweep").data, patient.get("gt_sweep_masks").data
    assert sweep.frames.shape == (300, 240, 320)
    assert sweep.spacing == pytest.approx(Probe().spacing)
    assert np.array_equal(sweep.image_to_reference, masks.image_to_reference)
    assert np.all(np.diff(sweep.timestamps) > 0)
    assert set(np.unique(masks.frames)) <= {0, 1, 2, 3}
    i2p = np.array(sweep.meta["ImageToProbeTransform"].split(), float).reshape(4, 4)
    sx, sy = sweep.spacing  # PLUS's convention: pixel indices -> probe mm
    gram = i2p[:3, :3].T @ i2p[:3, :3]  # orthogonal columns scaled by the pixel spacing
    assert np.allclose(gram, np.diag([sx**2, sy**2, 1.0]))
    patient.save(tmp_path / "p")
    back = Scene.load(tmp_path / "p").get("sweep").data
    assert np.array_equal(back.frames, sweep.frames)
    assert np.allclose(back.image_to_reference, sweep.image_to_reference)


def test_class_mix_is_close_to_the_papers(patient):
    counts = patient.get("gt_sweep_classes").data["counts"]
    total, paper_total = sum(counts.values()), sum(PAPER.values())
    for name in CLASSES:
        ours, theirs = counts[name] / total, PAPER[name] / paper_total
        assert theirs / 2.5 <= ours <= theirs * 2.5, (name, counts)


def test_rib_casts_an_acoustic_shadow(patient):
    sweep, masks = patient.get("sweep").data, patient.get("gt_sweep_masks").data
    table = patient.get("gt_sweep_classes").data
    dr = table["settings"]["dynamic_range_db"]
    sy = sweep.spacing[1]
    under, open_ = [], []
    for i, name in enumerate(table["frame_class"]):
        m = masks.frames[i]
        rib_cols = np.flatnonzero((m == 2).any(axis=0))
        if name != "rib" or len(rib_cols) < 40:
            continue
        bottom = max(np.flatnonzero((m == 2).any(axis=1)))
        rows = slice(bottom + int(2 / sy), min(240, bottom + int(8 / sy)))
        free = np.flatnonzero(~(m > 0).any(axis=0))
        if len(free) < 20:
            continue
        img = _db(sweep.frames[i], dr)
        under.append(img[rows][:, rib_cols].mean())
        open_.append(img[rows][:, free].mean())
    assert len(under) >= 5
    assert np.mean(open_) - np.mean(under) >= 10.0


def _bright_line(column_db: np.ndarray, rows: slice, floor: float) -> bool:
    return bool(column_db[rows].max() >= floor + 12.0)


def test_pleural_line_shows_under_cartilage_not_under_rib(patient):
    sweep, masks = patient.get("sweep").data, patient.get("gt_sweep_masks").data
    table = patient.get("gt_sweep_classes").data
    dr, sy = table["settings"]["dynamic_range_db"], sweep.spacing[1]
    seen_cart, seen_rib = [], []
    for i, name in enumerate(table["frame_class"]):
        m, img = masks.frames[i], _db(sweep.frames[i], dr)
        floor = np.median(img)
        if name == "cartilage":
            cols = np.flatnonzero((m == 1).sum(axis=0) > int(6 / sy))
            if len(cols) < 10:
                continue
            profile = img[:, cols].mean(axis=1)
            bottom = int(np.median([np.flatnonzero(m[:, c] == 1).max() for c in cols]))
            window = slice(bottom - 3, bottom + int(6 / sy))
            seen_cart.append(_bright_line(profile, window, floor))
        elif name == "rib":
            cols = np.flatnonzero((m == 2).any(axis=0))
            if len(cols) < 40:
                continue
            profile = img[:, cols].mean(axis=1)
            bottom = max(np.flatnonzero((m == 2).any(axis=1)))
            window = slice(bottom + int(2 / sy), min(240, bottom + int(15 / sy)))
            seen_rib.append(_bright_line(profile, window, floor))
    assert len(seen_cart) >= 10 and len(seen_rib) >= 5
    assert np.mean(seen_cart) >= 0.9
    assert np.mean(seen_rib) <= 0.1


def test_mask_edges_map_onto_the_true_surfaces(patient):
    """Top edges of cartilage and bone masks, through ImageToReference, lie on the anatomy.

    Where a cartilage enters the sternum, its visible top edge is the sternum's lower face, so
    each edge is scored against the nearest cartilage or bone surface.
    """
    masks = patient.get("gt_sweep_masks").data
    pose = np.array(patient.get("gt_anatomy").data["pose"])
    anatomy = make_anatomy(SEED)
    tubes = [t for n, t in anatomy.tubes.items() if n != "spine"]
    worst = {"cartilage": 0.0, "bone": 0.0}
    for i in range(0, masks.n_frames, 7):
        m = masks.frames[i]
        for kind, values in (("cartilage", (1,)), ("bone", (2, 3))):
            hit = np.isin(m, values)
            cols = np.flatnonzero(hit.any(axis=0))
            if not len(cols):
                continue
            rows = np.argmax(hit[:, cols], axis=0)
            world = masks.pixel_to_reference(i, rows.astype(float), cols.astype(float))
            body = (world - pose[:3, 3]) @ pose[:3, :3]
            undeformed = anatomy.deformation.inverse(body)
            dist = np.min([np.abs(t.locate(undeformed)[0]) for t in tubes], axis=0)
            worst[kind] = max(worst[kind], float(dist.max()))
    assert worst["cartilage"] <= 0.5 and worst["bone"] <= 0.5, worst


def test_same_seed_same_frames():
    reg = Registry(only={"ribpath_phantom"})
    values = {"seed": 3, "frames": 20}
    a = run_source(reg, "phantom.patient", values).get("sweep").data
    b = run_source(reg, "phantom.patient", values).get("sweep").data
    assert np.array_equal(a.frames, b.frames)
    assert np.array_equal(a.image_to_reference, b.image_to_reference)


def test_a_sweep_without_bmode_frames_has_the_same_poses_masks_and_classes():
    reg = Registry(only={"ribpath_phantom"})
    values = {"seed": 3, "frames": 20}
    full = run_source(reg, "phantom.patient", values)
    bare = run_source(reg, "phantom.patient", {**values, "bmode": False})
    assert full.get("sweep").data.frames.any() and not bare.get("sweep").data.frames.any()
    for name in ("sweep", "gt_sweep_masks"):
        a, b = full.get(name).data, bare.get(name).data
        assert np.array_equal(a.image_to_reference, b.image_to_reference)
        assert np.array_equal(a.timestamps, b.timestamps) and a.meta == b.meta
    assert np.array_equal(
        full.get("gt_sweep_masks").data.frames, bare.get("gt_sweep_masks").data.frames
    )
    assert full.get("gt_sweep_classes").data == bare.get("gt_sweep_classes").data


def test_tracking_noise_and_temporal_offset_change_only_the_recorded_poses():
    reg = Registry(only={"ribpath_phantom"})
    base = {"seed": 4, "frames": 30, "tracking_noise_mm": 0, "tracking_noise_deg": 0}
    clean = run_source(reg, "phantom.patient", base).get("sweep").data
    noisy = run_source(reg, "phantom.patient", {**base, "tracking_noise_mm": 0.2}).get("sweep").data
    late = run_source(reg, "phantom.patient", {**base, "temporal_offset_ms": 10}).get("sweep").data
    assert np.array_equal(noisy.frames, clean.frames)  # the images do not change
    jitter = np.linalg.norm(
        noisy.image_to_reference[:, :3, 3] - clean.image_to_reference[:, :3, 3], axis=1
    )
    assert 0.1 < np.sqrt(np.mean(jitter**2)) / np.sqrt(3) < 0.35
    speed = float(clean.meta["ribpath_SpeedMmPerS"])
    lag = np.linalg.norm(
        late.image_to_reference[1:-4, :3, 3] - clean.image_to_reference[1:-4, :3, 3], axis=1
    )
    assert np.median(lag) == pytest.approx(0.01 * speed, rel=0.15)


@pytest.mark.parametrize("seed", [SEED, 351, 451])
def test_lateral_lines_image_cartilages_2_to_5_to_their_lateral_ends(seed):
    anatomy = make_anatomy(seed)
    lateral = [line for line in scan_lines(anatomy) if line.plane == "sagittal"]
    half_view = Probe().aperture_mm / 2 - anatomy.subject.cartilage_height_mm / 2
    for name, tube in anatomy.tubes.items():
        if not name.startswith("cartilage_") or int(name[-1]) not in (2, 3, 4, 5):
            continue
        x, z = tube.centre[:, 0], tube.centre[:, 2]
        gaps = []
        for line in lateral:
            xz = line.at(np.linspace(0, 1, 2000))
            order = np.argsort(xz[:, 0])
            gaps.append(np.abs(z - np.interp(x, xz[order, 0], xz[order, 1])))
        assert np.all(np.min(gaps, axis=0) < half_view), name


def test_the_saved_sweep_read_as_slicer_reads_it_lands_on_the_true_cartilage(patient, tmp_path):
    """Slicer takes a sequence file's ImageToReference as pixel indices -> RAS: the cartilage
    pixels of the true masks, placed that way and turned to LPS, lie on the true surface."""
    import SimpleITK as sitk
    from scipy.spatial import cKDTree

    root = patient.save(tmp_path / "p")
    seq = sitk.ImageFileReader()
    seq.SetFileName(str(root / "gt_sweep_masks.seq.mha"))
    seq.ReadImageInformation()
    masks = patient.get("gt_sweep_masks").data
    surface = cKDTree(patient.get("gt_cartilage_surface").data.points)
    frames = [i for i in range(masks.n_frames) if (masks.frames[i] == 3).sum() > 50][:5]
    assert frames
    for i in frames:
        m = np.array(seq.GetMetaData(f"Seq_Frame{i:04d}_ImageToReferenceTransform").split(), float)
        rows, cols = np.nonzero(masks.frames[i] == 3)
        pix = np.stack([cols, rows, np.zeros_like(rows), np.ones_like(rows)]).astype(float)
        ras = (m.reshape(4, 4) @ pix)[:3].T
        gap, _ = surface.query(ras * [-1, -1, 1])  # RAS -> LPS
        assert np.median(gap) < 2.0, i
    # each lateral line names the space it follows, as a per-frame field ITK and PLUS read
    spaces = [seq.GetMetaData(f"Seq_Frame{i:04d}_IntercostalSpace") for i in (0, 1)]
    assert spaces == ["2-3", "2-3"]
    last = masks.n_frames - 1  # a parasternal line's frame follows no space
    assert not seq.HasMetaDataKey(f"Seq_Frame{last:04d}_IntercostalSpace")
    named = [s for s in masks.frame_fields["IntercostalSpace"] if s]
    assert sorted(set(named)) == ["2-3", "3-4", "4-5"]


def test_psf_from_the_field_simulator_is_narrowest_at_the_focus():
    from ribpath_phantom.acoustics import psf

    p = psf(7.5, 20.0, 35.0, 35.0 / 480, 38.4 / 320)
    env = np.abs(p.axial)
    axial_fwhm = (env >= env.max() / 2).sum() * p.dz
    assert 0.05 <= axial_fwhm <= 0.4  # a 7.5 MHz pulse of ~90 % bandwidth
    widths = [(row >= row.max() / 2).sum() * p.dx for row in p.lateral]
    focus = int(np.argmin(np.abs(p.depths - 20.0)))
    assert widths[focus] <= widths[-1] and widths[focus] <= widths[1]
    assert 0.1 <= widths[focus] <= 1.0


def test_specular_echo_fades_as_the_surface_turns_from_the_beam():
    from ribpath_phantom.bmode import Settings, bmode

    probe = Probe()
    h, n = probe.height_px, probe.scanlines
    rows, cols = np.mgrid[0:h, 0:n]
    flat = np.where(rows < 120, 3, 11).astype(np.uint8)  # muscle over a rib
    steep = np.where(rows < 120 + 1.5 * (cols - n / 2), 3, 11).astype(np.uint8)  # ~55 degrees
    img = bmode(np.stack([flat, steep]), probe, Settings(), np.random.default_rng(0))
    x = np.arange(probe.width_px) // (probe.width_px // n)
    surface_flat = np.full(probe.width_px, 120)
    surface_steep = np.clip(np.rint(120 + 1.5 * (x - n / 2)).astype(int), 0, h - 1)
    inside = (surface_steep > 10) & (surface_steep < h - 10)

    def brightness(frame, surface):
        return np.mean(
            [frame[surface[c] - 2 : surface[c] + 3, c].max() for c in np.flatnonzero(inside)]
        )

    assert brightness(img[0], surface_flat) >= brightness(img[1], surface_steep) + 20


def test_simulated_cartilage_frames_look_like_real_ones(patient):
    """The realism figures (docs/simulator.md) of the test patient's cartilage frames, at the
    sweep's own settings: hypoechoic cartilage, a bright pleura, grain of B-mode speckle."""
    from ribpath_phantom.bmode import label_frames
    from ribpath_phantom.realism import regions_from_labels, statistics

    sweep = patient.get("sweep").data
    table = patient.get("gt_sweep_classes").data
    probe = Probe()
    anatomy = make_anatomy(SEED)
    pose = np.array(patient.get("gt_anatomy").data["pose"])
    cart = [i for i, c in enumerate(table["frame_class"]) if c == "cartilage"][::6][:8]
    image_to_body = np.linalg.inv(pose) @ sweep.image_to_reference[cart]  # no tracking noise
    labels = np.repeat(label_frames(anatomy, probe, image_to_body), 2, axis=2)
    stats = [
        statistics(sweep.frames[i], regions_from_labels(lab, probe.spacing), probe.spacing)
        for i, lab in zip(cart, labels, strict=True)
    ]
    med = {k: float(np.nanmedian([s[k] for s in stats])) for k in stats[0]}
    assert med["cartilage_contrast_db"] <= -2.0, med
    assert med["pleura_db"] >= 3.0, med
    assert med["lung_db"] <= med["pleura_db"] - 3.0, med
    assert 0.15 <= med["speckle_axial_mm"] <= 2.0, med
    assert 20 <= med["soft_mean"] <= 160, med
