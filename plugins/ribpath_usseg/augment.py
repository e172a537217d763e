"""Training-time randomisation of frames, so the networks hold on scanners they never saw.

An albumentations pipeline, applied per frame with its targets: flips; scale, shift and tilt
(another depth, pixel spacing, probe position or crop); lower resolution; blur (a larger
speckle grain); a random gain curve over depth (TGC); gamma, brightness and contrast (gain and
dynamic range); multiplicative and additive noise. The simulator already varies frequency,
TGC, dynamic range and echogenicity between sweeps; this adds what happens after the image is
formed. Seeded: the same seed gives the same frames.
"""

from __future__ import annotations

from typing import Any

import albumentations as A
import cv2
import numpy as np
import torch


class DepthGain(A.ImageOnlyTransform):
    """A smooth random gain curve over depth (rows), as the slide controls of a console set it."""

    def __init__(self, db: float = 6.0, knots: int = 5, p: float = 0.5) -> None:
        super().__init__(p=p)
        self.db, self.knots = db, knots

    def get_params(self) -> dict[str, Any]:
        return {"curve": self.random_generator.uniform(-self.db, self.db, self.knots)}

    def apply(self, img: np.ndarray, curve: np.ndarray, **params: Any) -> np.ndarray:
        rows = np.linspace(0.0, 1.0, img.shape[0])
        gain = 10.0 ** (np.interp(rows, np.linspace(0.0, 1.0, len(curve)), curve) / 20.0)
        shape = (-1,) + (1,) * (img.ndim - 1)
        return np.clip(img * gain.reshape(shape).astype(img.dtype), 0.0, 1.0)


def pipeline(seed: int) -> A.Compose:
    """The randomisation, drawn from ``seed``."""
    return A.Compose(
        [
            A.HorizontalFlip(p=0.5),
            A.Affine(
                scale={"x": (0.75, 1.35), "y": (0.8, 1.3)},
                translate_percent={"x": (-0.12, 0.12), "y": (-0.1, 0.1)},
                rotate=(-10, 10),
                border_mode=cv2.BORDER_CONSTANT,
                fill=0,
                fill_mask=0,
                p=0.7,
            ),
            A.Downscale(scale_range=(0.35, 0.9), p=0.3),
            A.GaussianBlur(sigma_limit=(0.3, 1.6), p=0.4),
            DepthGain(p=0.5),
            A.RandomGamma(gamma_limit=(60, 170), p=0.6),
            A.RandomBrightnessContrast(brightness_limit=0.25, contrast_limit=0.35, p=0.6),
            A.MultiplicativeNoise(multiplier=(0.75, 1.25), elementwise=True, p=0.3),
            A.GaussNoise(std_range=(0.01, 0.07), p=0.4),
        ],
        seed=seed,
    )


class Augmenter:
    """Applies :func:`pipeline` to a batch: images (N, 1, h, w) in [0, 1] and any number of
    per-pixel targets ((N, 1, h, w) or (N, h, w)), which move with the image and keep their
    values (nearest neighbour)."""

    def __init__(self, seed: int) -> None:
        self.transform = pipeline(seed)

    def __call__(self, x: torch.Tensor, *maps: torch.Tensor) -> tuple[torch.Tensor, ...]:
        xs, outs = [], [[] for _ in maps]
        for i in range(len(x)):
            r = self.transform(
                image=x[i, 0].numpy().astype(np.float32),
                masks=[
                    (m[i, 0] if m.dim() == 4 else m[i]).numpy().astype(np.float32) for m in maps
                ],
            )
            xs.append(torch.from_numpy(np.ascontiguousarray(r["image"], np.float32)))
            for k, m in enumerate(r["masks"]):
                outs[k].append(torch.from_numpy(np.ascontiguousarray(m, np.float32)))
        result = [torch.stack(xs)[:, None].clamp(0, 1)]
        for o, m in zip(outs, maps, strict=True):
            t = torch.stack(o)
            result.append((t[:, None] if m.dim() == 4 else t).to(m.dtype))
        return tuple(result)


def flip(g: torch.Generator, *maps: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """Random left-right flip of masks (the VAE's shapes: a mirrored cartilage is a cartilage)."""
    n = len(maps[0])
    mirror = (torch.rand(n, generator=g) < 0.5).view(-1, 1, 1, 1)
    return tuple(torch.where(mirror, m.flip(-1), m) for m in maps)
