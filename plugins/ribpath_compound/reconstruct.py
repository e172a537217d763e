"""Volume reconstruction from tracked frames, after PLUS's VolumeReconstructor.

Every pixel is carried into the reference frame by its frame's pose and splatted into an
axis-aligned grid: to the nearest voxel (PNN) or to its eight neighbours with trilinear weights.
Where several pixels meet in a voxel they are compounded (MEAN, MAXIMUM or LATEST). Two channels
are compounded together: the B-mode intensity over all frames, and the cartilage mask over the
frames that show cartilage (each with its own hit count); the voxels where frames of a
``core`` subset saw cartilage are marked apart. Holes (voxels no pixel
reached inside the swept region) are filled by normalised Gaussian convolution. Work is done a
chunk of frames at a time with torch scatter operations; no Python loop touches a pixel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.ndimage import gaussian_filter

from ribpath import DataError, ParamsError

CHUNK = 48  # frames per scatter


@dataclass
class Volume:
    """Compounded channels on a grid (z, y, x order, as numpy sees a SimpleITK image)."""

    origin: np.ndarray  # (3,) mm, centre of voxel (0, 0, 0), x y z
    spacing: float
    intensity: np.ndarray  # float32, 0-255
    cartilage: np.ndarray  # float32, fraction of the compounded frames' hits that were cartilage
    hits: np.ndarray  # float32, pixels that reached each voxel (all frames; weights if linear)
    cartilage_hits: np.ndarray  # float32, the same over the frames that show cartilage
    filled: np.ndarray  # bool, voxels given a value by hole filling
    core: np.ndarray | None  # bool, voxels where a core frame's mask was cartilage (None: all)

    @property
    def shape(self) -> tuple[int, int, int]:
        return self.intensity.shape  # type: ignore[return-value]

    def index_to_world(self, zyx: np.ndarray) -> np.ndarray:
        """Voxel indices (N, 3) z y x -> points (N, 3) x y z mm."""
        return self.origin + np.asarray(zyx, float)[:, ::-1] * self.spacing


def check_poses(poses: np.ndarray, name: str = "sweep") -> None:
    """Refuse pose matrices that are not rigid (rotation and translation only)."""
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or not np.isfinite(poses).all():
        raise DataError(f"{name}: poses must be finite (N, 4, 4) matrices")
    r = poses[:, :3, :3]
    err = np.abs(r @ np.swapaxes(r, 1, 2) - np.eye(3)).max((1, 2))
    bad = np.flatnonzero(
        (err > 1e-3) | (np.linalg.det(r) < 0) | (np.abs(poses[:, 3] - [0, 0, 0, 1]).max(1) > 1e-9)
    )
    if len(bad):
        raise DataError(
            f"{name}: pose of frame {bad[0]} is not rigid (rotation error {err[bad[0]]:.2g}); "
            f"{len(bad)} frame(s) in all"
        )


def frame_extent(poses: np.ndarray, width_mm: float, depth_mm: float) -> np.ndarray:
    """(2, 3) lower and upper corners of all frames' rectangles in the reference frame."""
    corners = np.array([[0, 0, 0], [width_mm, 0, 0], [0, depth_mm, 0], [width_mm, depth_mm, 0]])
    world = np.einsum("nij,kj->nki", poses[:, :3, :3], corners) + poses[:, None, :3, 3]
    return np.stack([world.min((0, 1)), world.max((0, 1))])


def reconstruct(
    images: np.ndarray,
    cartilage: np.ndarray,
    use: np.ndarray,
    poses: np.ndarray,
    pixel_spacing: tuple[float, float],
    voxel_mm: float = 0.5,
    interpolation: str = "nearest",
    compounding: str = "mean",
    fill_mm: float = 1.0,
    margin_mm: float = 1.0,
    core: np.ndarray | None = None,
    unknown: np.ndarray | None = None,
) -> Volume:
    """Compound ``images`` (N, H, W) uint8 and the boolean ``cartilage`` masks of the frames
    where ``use`` (N,) is true, posed by ``poses`` (N, 4, 4: image mm -> reference mm);
    ``Volume.core`` marks where the frames where ``core`` is true saw cartilage (None when
    they are all the used ones). Pixels where ``unknown`` (N, H, W) is true (bone whose type
    the segmenter could not tell) are no evidence either way: the cartilage channel leaves
    them out."""
    if interpolation not in ("nearest", "linear"):
        raise ParamsError(f"interpolation: 'nearest' or 'linear', got {interpolation!r}")
    if compounding not in ("mean", "maximum", "latest"):
        raise ParamsError(f"compounding: 'mean', 'maximum' or 'latest', got {compounding!r}")
    if interpolation == "linear" and compounding != "mean":
        raise ParamsError("compounding: trilinear splatting compounds by 'mean' only")
    n, h, w = images.shape
    sx, sy = pixel_spacing
    lo, hi = frame_extent(poses, (w - 1) * sx, (h - 1) * sy)
    origin = np.floor((lo - margin_mm) / voxel_mm) * voxel_mm
    dims = np.ceil((hi + margin_mm - origin) / voxel_mm).astype(int) + 1  # x y z
    nvox = int(np.prod(dims))
    if nvox > 2**31 - 1:
        raise ParamsError(f"voxel_mm: {voxel_mm} mm gives {nvox} voxels; use a coarser grid")

    core = use if core is None else np.asarray(core, bool) & use
    apart = not np.array_equal(core, use)  # else the core is all the cartilage seen
    keys = ("i", "n", "c", "m", "k") if apart else ("i", "n", "c", "m")
    acc = {k: torch.zeros(nvox, dtype=torch.float32) for k in keys}
    if compounding != "mean":
        key = {k: torch.full((nvox,), -1, dtype=torch.int64) for k in ("i", "c")}
    col = torch.arange(w, dtype=torch.float32) * (sx / voxel_mm)
    row = torch.arange(h, dtype=torch.float32) * (sy / voxel_mm)
    strides = (1, int(dims[0]), int(dims[0] * dims[1]))
    for s in range(0, n, CHUNK):
        part = slice(s, min(n, s + CHUNK))
        rot = torch.from_numpy(poses[part, :3, :3]).float()
        off = torch.from_numpy((poses[part, :3, 3] - origin) / voxel_mm).float()
        # grid coordinates, per axis: an outer sum of a row term and a column term per frame
        g = [
            torch.addcmul(
                off[:, d, None, None] + col * rot[:, d, 0, None, None],
                row[:, None],
                rot[:, d, 1, None, None],
            )
            for d in range(3)
        ]
        val = torch.from_numpy(images[part]).float()
        frame_use = torch.from_numpy(use[part])
        unsure = None if unknown is None else unknown[part] & use[part, None, None]
        if unsure is not None and unsure.any():  # per pixel: the used frames' evidence
            frame_use = frame_use[:, None, None] & ~torch.from_numpy(unsure)
            cart = torch.from_numpy(cartilage[part]) & frame_use
        else:
            cart = torch.from_numpy(cartilage[part]) & frame_use[:, None, None]
        core_cart = cart & torch.from_numpy(core[part])[:, None, None] if apart else None
        if interpolation == "nearest":
            flat = _flat([torch.round(gd).to(torch.int32) for gd in g], strides)
            _scatter(acc, flat, val, cart, frame_use, None, core_cart)
            if compounding != "mean":
                fidx = torch.arange(part.start, part.stop)[:, None, None].expand(val.shape)
                _scatter_key(key, compounding, flat, fidx, val, cart, frame_use)
        else:
            base = [torch.floor(gd) for gd in g]
            frac = [gd - b for gd, b in zip(g, base, strict=True)]
            base = [b.to(torch.int32) for b in base]
            for corner in range(8):
                d = [(corner >> k) & 1 for k in range(3)]
                wgt = torch.ones_like(val)
                for k in range(3):
                    wgt *= frac[k] if d[k] else 1 - frac[k]
                flat = _flat([b + dk for b, dk in zip(base, d, strict=True)], strides)
                _scatter(acc, flat, val, cart, frame_use, wgt, core_cart)
    shape = (int(dims[2]), int(dims[1]), int(dims[0]))
    hits = acc["n"].view(shape).numpy()
    cart_hits = acc["m"].view(shape).numpy()
    if compounding == "mean":
        intensity = np.divide(
            acc["i"].view(shape).numpy(), hits, out=np.zeros(shape, np.float32), where=hits > 0
        )
        cart_frac = np.divide(
            acc["c"].view(shape).numpy(),
            cart_hits,
            out=np.zeros(shape, np.float32),
            where=cart_hits > 0,
        )
    else:
        intensity = (key["i"].clamp_min(0) % 256).float().view(shape).numpy()
        cart_frac = (key["c"].clamp_min(0) % 2).float().view(shape).numpy()
    intensity, filled = _fill(intensity, hits > 0, fill_mm / voxel_mm)
    cart_frac, _ = _fill(cart_frac, cart_hits > 0, fill_mm / voxel_mm)
    seen_core = acc["k"].view(shape).numpy() > 0 if apart else None
    return Volume(
        origin.astype(float),
        float(voxel_mm),
        intensity,
        cart_frac,
        hits,
        cart_hits,
        filled,
        seen_core,
    )


def _flat(ijk: list[torch.Tensor], strides: tuple[int, int, int]) -> torch.Tensor:
    """Flat voxel index (int32) of per-axis integer grid coordinates."""
    out = ijk[0].clone()
    out.add_(ijk[1], alpha=strides[1]).add_(ijk[2], alpha=strides[2])
    return out


def _scatter(acc, flat, val, cart, frame_use, wgt, core_cart) -> None:
    """Sums per voxel: intensity and hits over all frames; hits over the used frames;
    cartilage over those, and over the core frames (only the few cartilage pixels are
    scattered)."""
    ones = torch.ones_like(val) if wgt is None else wgt
    acc["i"].index_add_(0, flat.view(-1), (val if wgt is None else val * wgt).view(-1))
    acc["n"].index_add_(0, flat.view(-1), ones.view(-1))
    if frame_use.any():
        acc["m"].index_add_(0, flat[frame_use].view(-1), ones[frame_use].view(-1))
    if cart.any():
        acc["c"].index_add_(0, flat[cart], ones[cart])
    if core_cart is not None and core_cart.any():
        acc["k"].index_add_(0, flat[core_cart], ones[core_cart])


def _scatter_key(key, compounding, flat, fidx, val, cart, frame_use) -> None:
    """MAXIMUM keeps the largest value; LATEST the latest frame's (its brightest pixel there).
    Both as one integer maximum, so the result does not depend on scatter order."""
    c = cart.long()
    if compounding == "maximum":
        ki, kc = val.long(), c
    else:
        ki, kc = fidx * 256 + val.long(), fidx * 2 + c
    key["i"].scatter_reduce_(0, flat.view(-1).long(), ki.reshape(-1), "amax")
    sel = frame_use
    if sel.any():
        key["c"].scatter_reduce_(0, flat[sel].view(-1).long(), kc[sel].reshape(-1), "amax")


def _fill(values: np.ndarray, known: np.ndarray, sigma_vox: float) -> tuple[np.ndarray, np.ndarray]:
    """Normalised Gaussian convolution into empty voxels near known ones (PLUS's Gaussian hole
    filling); voxels with no known neighbour within two sigma stay empty."""
    if sigma_vox <= 0 or known.all() or not known.any():
        return values, np.zeros(values.shape, bool)
    k = known.astype(np.float32)
    num = gaussian_filter(values * k, sigma_vox, truncate=2.0)
    den = gaussian_filter(k, sigma_vox, truncate=2.0)
    holes = ~known & (den > 1e-3)
    out = values.copy()
    out[holes] = num[holes] / den[holes]
    return out, holes
