"""Training and test data: B-mode frames, masks and frame classes from scene folders.

A data folder holds patient scenes (``ribpath phantom patient``, or recorded sweeps annotated in
the same layout): each with a ``sweep``, ``gt_sweep_masks`` and ``gt_sweep_classes``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from ribpath import DataError
from ribpath.scene import Scene

CLASSES = ("background", "cartilage", "rib", "sternum", "transition")
CARTILAGE = CLASSES.index("cartilage")
MASK_VALUES = {"cartilage": 1, "rib": 2, "sternum": 3}
BONE_VALUE = 4  # bone in a frame classed background or transition: its type is not known


@dataclass
class Frames:
    """Frames at full size, with their masks (simulator values) and class indices."""

    images: np.ndarray  # (N, H, W) uint8
    masks: np.ndarray  # (N, H, W) uint8
    classes: np.ndarray  # (N,) int64 into CLASSES
    subject: np.ndarray  # (N,) int: which scene each frame came from

    def __len__(self) -> int:
        return len(self.classes)

    def take(self, index: np.ndarray) -> Frames:
        return Frames(
            self.images[index], self.masks[index], self.classes[index], self.subject[index]
        )


def class_indices(table: dict, where: str) -> np.ndarray:
    """Class indices from a ``gt_sweep_classes``-style table, refusing unknown names."""
    names = table.get("frame_class")
    if not isinstance(names, list):
        raise DataError(f"{where}: the classes table has no 'frame_class' list")
    unknown = sorted(set(names) - set(CLASSES))
    if unknown:
        raise DataError(f"{where}: unknown frame classes {unknown}; expected {list(CLASSES)}")
    return np.array([CLASSES.index(n) for n in names], np.int64)


def load_folder(folder: str | Path) -> Frames:
    """Every annotated scene under ``folder`` (itself a scene, or a folder of scenes)."""
    root = Path(folder)
    if not root.is_dir():
        raise DataError(f"{root}: not a folder of scenes")
    scenes = (
        [root]
        if (root / "scene.json").exists()
        else sorted(p for p in root.iterdir() if (p / "scene.json").exists())
    )
    if not scenes:
        raise DataError(f"{root}: no scene folders (each needs a scene.json)")
    parts = []
    for i, path in enumerate(scenes):
        scene = Scene.load(path)
        missing = [n for n in ("sweep", "gt_sweep_masks", "gt_sweep_classes") if n not in scene]
        if missing:
            raise DataError(f"{path}: an annotated sweep needs nodes {missing}")
        images = scene.get("sweep").data.frames
        masks = scene.get("gt_sweep_masks").data.frames
        classes = class_indices(scene.get("gt_sweep_classes").data, str(path))
        if not (len(images) == len(masks) == len(classes)):
            raise DataError(f"{path}: frames, masks and classes differ in count")
        parts.append(Frames(images, masks, classes, np.full(len(classes), i)))
    return Frames(
        np.concatenate([p.images for p in parts]),
        np.concatenate([p.masks for p in parts]),
        np.concatenate([p.classes for p in parts]),
        np.concatenate([p.subject for p in parts]),
    )


def split(n: int, seed: int, fractions: tuple[float, float] = (0.6, 0.2)) -> tuple[np.ndarray, ...]:
    """Train / validation / test indices, 6:2:2 as in the paper."""
    order = np.random.default_rng(seed).permutation(n)
    a, b = int(fractions[0] * n), int((fractions[0] + fractions[1]) * n)
    return order[:a], order[a:b], order[b:]


def paper_test_set(classes: np.ndarray, subject: np.ndarray, seed: int) -> np.ndarray:
    """Per subject 50 background, 50 sternum, 50 rib, 50 transition and 500 cartilage frames
    (the paper's test protocol; fewer where a sweep has fewer), sorted."""
    want = {"background": 50, "sternum": 50, "rib": 50, "transition": 50, "cartilage": 500}
    rng = np.random.default_rng(seed)
    picked = []
    for s in np.unique(subject):
        for name, k in want.items():
            pool = np.flatnonzero((subject == s) & (classes == CLASSES.index(name)))
            picked.append(rng.choice(pool, min(k, len(pool)), replace=False))
    return np.sort(np.concatenate(picked))


def to_input(images: np.ndarray, width: int, height: int) -> torch.Tensor:
    """uint8 frames (N, H, W) -> float tensor (N, 1, height, width) in [0, 1]."""
    x = torch.from_numpy(np.ascontiguousarray(images)).float()[:, None] / 255.0
    return F.interpolate(x, size=(height, width), mode="area")


def to_target(binary: np.ndarray, width: int, height: int) -> torch.Tensor:
    """Binary masks (N, H, W) -> float tensor (N, 1, height, width), area-averaged, rounded."""
    x = torch.from_numpy(np.ascontiguousarray(binary)).float()[:, None]
    return (F.interpolate(x, size=(height, width), mode="area") >= 0.5).float()


def to_labels(masks: np.ndarray, width: int, height: int) -> torch.Tensor:
    """Mask values (N, H, W) -> per-pixel class (N, height, width), nearest neighbour."""
    x = torch.from_numpy(np.ascontiguousarray(masks)).float()[:, None]
    return F.interpolate(x, size=(height, width), mode="nearest")[:, 0].long()
