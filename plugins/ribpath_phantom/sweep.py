"""A simulated robotic sweep: acquisition, B-mode frames, masks and classes, as scene data."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ribpath.scene import Sweep

from .anatomy import Anatomy
from .bmode import CLASSES, MASK_VALUES, Settings, bmode, label_frames, masks_and_classes
from .scan import Acquisition, Probe, acquire

BATCH = 32


@dataclass(frozen=True)
class SimulatedSweep:
    sweep: Sweep
    masks: Sweep
    classes: dict
    acquisition: Acquisition


def simulate_sweep(
    anatomy: Anatomy,
    pose: np.ndarray,
    frames: int,
    rng: np.random.Generator,
    pressure_mm: float = 0.0,
    temporal_offset_s: float = 0.0,
    noise_mm: float = 0.0,
    noise_deg: float = 0.0,
    probe: Probe | None = None,
    tracking_rng: np.random.Generator | None = None,
    images: bool = True,
) -> SimulatedSweep:
    """Scan ``anatomy`` (posed by ``pose`` in the robot frame) with ``frames`` frames.

    ``rng`` draws the images (settings, speckle), ``tracking_rng`` the tracking noise, so turning
    the noise on or off leaves the images as they were. Without ``images`` the frames stay
    black (the B-mode simulation is most of the time) and the rest is as with them."""
    probe = probe or Probe()
    track = tracking_rng or np.random.default_rng(0)
    acq = acquire(
        anatomy, pose, probe, frames, track, pressure_mm, temporal_offset_s, noise_mm, noise_deg
    )
    settings = Settings.sample(rng)
    n = len(acq.timestamps)
    bmode_frames = np.zeros((n, probe.height_px, probe.width_px), np.uint8)
    masks = np.empty_like(bmode_frames)
    classes = np.empty(n, np.int64)
    for start in range(0, n, BATCH):
        part = slice(start, min(n, start + BATCH))
        labels = label_frames(anatomy, probe, acq.image_to_body[part])
        if images:
            bmode_frames[part] = bmode(labels, probe, settings, rng)
        masks[part], classes[part] = masks_and_classes(labels, probe)
    # PLUS's ImageToProbe maps pixel indices to probe millimetres, so the spacing sits in it
    pixels = probe.image_to_probe() @ np.diag([*probe.spacing, 1.0, 1.0])
    i2p = " ".join(repr(float(v)) for v in pixels.ravel())
    meta = {
        "ImageToProbeTransform": i2p,
        "ribpath_Probe": f"linear {probe.aperture_mm} mm, {probe.frequency_mhz} MHz, "
        f"depth {probe.depth_mm} mm",
        "ribpath_TemporalOffset": repr(float(temporal_offset_s)),
        "ribpath_SpeedMmPerS": f"{acq.speed_mm_s:.3f}",
    }
    # the protocol's record of which intercostal space each lateral line followed
    fields = {"IntercostalSpace": acq.spaces}
    poses, stamps = acq.image_to_reference, acq.timestamps
    sweep = Sweep(bmode_frames, poses, stamps, probe.spacing, meta, fields)
    mask_meta = {"ribpath_MaskValues": " ".join(f"{k}={v}" for k, v in MASK_VALUES.items())}
    mask_sweep = Sweep(masks, poses, stamps, probe.spacing, mask_meta, fields)
    names = [CLASSES[c] for c in classes]
    table = {
        "classes": list(CLASSES),
        "frame_class": names,
        "counts": {c: names.count(c) for c in CLASSES},
        "mask_values": MASK_VALUES,
        "settings": settings.record(),
    }
    return SimulatedSweep(sweep, mask_sweep, table, acq)
