"""Training and test data: B-mode frames, masks and frame classes from scene folders.

A data folder holds patient scenes (``ribpath phantom patient``, or recorded sweeps annotated in
the same layout): each with a ``sweep``, ``gt_sweep_masks`` and ``gt_sweep_classes``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from ribpath import DataError
from ribpath.scene import Scene
from ribpath.vocabulary import FRAME_CLASSES, MASK_VALUES, UNKNOWN_BONE_MASK

from . import slicer_sequence

CLASSES = FRAME_CLASSES
CARTILAGE = CLASSES.index("cartilage")
TRANSITION = CLASSES.index("transition")
BONE_VALUE = UNKNOWN_BONE_MASK


@dataclass
class Frames:
    """Frames at full size, with their masks (simulator values) and class indices."""

    images: np.ndarray  # (N, H, W) uint8
    masks: np.ndarray  # (N, H, W) uint8
    classes: np.ndarray  # (N,) int64 into CLASSES
    subject: np.ndarray  # (N,) int: which scene each frame came from
    spacing: tuple[float, float] | None = None  # (x, y) mm per pixel of every frame

    def __len__(self) -> int:
        return len(self.classes)

    def take(self, index: np.ndarray) -> Frames:
        return Frames(
            self.images[index],
            self.masks[index],
            self.classes[index],
            self.subject[index],
            self.spacing,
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
    parts, spacings = [], set()
    for i, path in enumerate(scenes):
        scene = Scene.load(path)
        missing = [n for n in ("sweep", "gt_sweep_masks", "gt_sweep_classes") if n not in scene]
        if missing:
            raise DataError(f"{path}: an annotated sweep needs nodes {missing}")
        sweep = scene.get("sweep").data
        images = sweep.frames
        spacings.add(tuple(round(float(v), 6) for v in sweep.spacing[:2]))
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
        _one_spacing(spacings, root),
    )


def _one_spacing(spacings: set, where: Path) -> tuple[float, float]:
    if len(spacings) != 1:
        raise DataError(
            f"{where}: sweeps of different pixel spacing {sorted(spacings)}; "
            "resample them to one spacing first"
        )
    return next(iter(spacings))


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
    x = torch.from_numpy(np.require(images, requirements=["C", "W"])).float()[:, None] / 255.0
    return F.interpolate(x, size=(height, width), mode="area")


def to_target(binary: np.ndarray, width: int, height: int) -> torch.Tensor:
    """Binary masks (N, H, W) -> float tensor (N, 1, height, width), area-averaged, rounded."""
    x = torch.from_numpy(np.require(binary, requirements=["C", "W"])).float()[:, None]
    return (F.interpolate(x, size=(height, width), mode="area") >= 0.5).float()


def to_labels(masks: np.ndarray, width: int, height: int) -> torch.Tensor:
    """Mask values (N, H, W) -> per-pixel class (N, height, width), nearest neighbour."""
    x = torch.from_numpy(np.require(masks, requirements=["C", "W"])).float()[:, None]
    return F.interpolate(x, size=(height, width), mode="nearest")[:, 0].long()


# Annotated frames: a folder a site fills from its own scanner (docs/usseg.md, "Fine-tuning").
FRAMES_TABLE = "classes.csv"  # image, class[, frame][, spacing_mm]; one row per frame


def is_frames_folder(folder: str | Path) -> bool:
    return (Path(folder) / FRAMES_TABLE).is_file()


def load_frames_folder(
    folder: str | Path, grid: tuple[float, float], size: tuple[int, int]
) -> Frames:
    """Annotated frames (``images/``, ``masks/``, ``classes.csv``), each resampled to the
    networks' ``grid`` spacing (x, y mm) and cut or padded to ``size`` (rows, cols) around its
    mask. A frame's mask is the file in ``masks/`` named like its image with ``_mask`` and any
    suffix (``frame001_mask.png``; nonzero: the bone of the frame's class). An image may be a
    stack (NRRD, MHA, a 3D Slicer volume sequence ``.seq.nrrd``) with its masks a stack of the
    same frames (a labelmap sequence): the ``frame`` column then says which row is which
    frame (0-based)."""
    import csv

    root = Path(folder)
    table = root / FRAMES_TABLE
    try:
        with table.open(newline="", encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        raise DataError(f"{table}: not a readable CSV ({e})") from None
    if not rows or not {"image", "class"} <= set(rows[0]):
        raise DataError(f"{table}: needs a header with columns image and class, and rows")
    read = _FolderReader(root)
    images, masks, classes = [], [], []
    for n, row in enumerate(rows, start=2):
        where = f"{table} line {n}"
        cls = row["class"].strip()
        if cls not in CLASSES:
            raise DataError(f"{where}: unknown class {cls!r}; expected one of {list(CLASSES)}")
        spacing = _number(row.get("spacing_mm"), where, "spacing_mm", float)
        k = _number(row.get("frame"), where, "frame", int)
        name = row["image"].strip()
        img = read(root / "images" / name, spacing)
        frame = _pick(img.frames, k, img.path, where)
        mask_path = read.mask_path(name)
        if mask_path is None and cls != "background":
            raise DataError(
                f"{where}: {root / 'masks' / (name.split('.')[0] + '_mask.png')} is missing "
                "(only background frames may omit it)"
            )
        mask = np.zeros_like(frame)
        if mask_path is not None and slicer_sequence.is_bundle(mask_path):
            stack, seen = read.bundle(mask_path, img)
            stack = img.flip(stack)
            if not _pick(seen, k, img.path, where) and cls != "background":
                raise DataError(f"{where}: {mask_path} has no segmentation of frame {k}")
        elif mask_path is not None:
            stack = img.flip(read(mask_path, spacing).frames)  # as its image is turned
        if mask_path is not None:
            if len(stack) != len(img.frames):
                raise DataError(
                    f"{mask_path}: {len(stack)} frames, its image has {len(img.frames)}"
                )
            mask = _pick(stack, k, mask_path, where)
        if mask.shape != frame.shape:
            raise DataError(f"{mask_path}: {mask.shape} pixels, its frame has {frame.shape}")
        if img.spacing is None:
            raise DataError(f"{where}: no pixel spacing: add a spacing_mm column or use NRRD/MHA")
        value = MASK_VALUES.get(cls, BONE_VALUE)
        f_img, f_mask = _to_grid(
            frame, (mask > 0).astype(np.uint8) * value, img.spacing, grid, size
        )
        images.append(f_img)
        masks.append(f_mask)
        classes.append(CLASSES.index(cls))
    return Frames(
        np.stack(images),
        np.stack(masks),
        np.array(classes, np.int64),
        np.arange(len(classes)),
        grid,
    )


class _FolderReader:
    """Reads the files of an annotated-frames folder, each stack once (it serves many rows);
    single frames are not held, so a large folder costs only its resampled frames."""

    def __init__(self, root: Path) -> None:
        self.root, self.held = root, {}
        masks = root / "masks"
        self.masks = sorted(p.name for p in masks.iterdir()) if masks.is_dir() else []

    def __call__(self, path: Path, spacing: float | None) -> Any:
        from .single import read_image

        key = (path, spacing)
        if key in self.held:
            return self.held[key]
        image = read_image(path, spacing)
        if len(image.frames) > 1:
            self.held[key] = image
        return image

    def bundle(self, path: Path, image: Any) -> tuple[np.ndarray, np.ndarray]:
        """A segmentation sequence bundle's masks on ``image``'s frames, read once."""
        if path not in self.held:
            self.held[path] = slicer_sequence.bundle_masks(path, image.itk)
        return self.held[path]

    def mask_path(self, image: str) -> Path | None:
        stem = image.split(".")[0]
        found = [m for m in self.masks if m.split(".")[0] == f"{stem}_mask"]
        if len(found) > 1:
            raise DataError(f"{self.root / 'masks'}: {found} are all masks of {image}; keep one")
        return self.root / "masks" / found[0] if found else None


def _number(text: str | None, where: str, column: str, kind: type) -> Any:
    """An optional number column of ``classes.csv`` (None when empty)."""
    if text is None or not text.strip():
        return None
    try:
        return kind(text)
    except ValueError:
        raise DataError(f"{where}: {column} {text!r} is not a number") from None


def _pick(stack: np.ndarray, k: int | None, path: Path, where: str) -> np.ndarray:
    """Frame ``k`` of a file's frames; a stack needs its ``frame`` column."""
    if k is None:
        if len(stack) > 1:
            raise DataError(
                f"{where}: {path} holds {len(stack)} frames; say which in a frame column"
            )
        return stack[0]
    if not 0 <= k < len(stack):
        raise DataError(f"{where}: frame {k} is not in {path} ({len(stack)} frames)")
    return stack[k]


def _to_grid(
    frame: np.ndarray,
    mask: np.ndarray,
    spacing: tuple[float, float],
    grid: tuple[float, float],
    size: tuple[int, int],
) -> tuple[np.ndarray, np.ndarray]:
    """A frame and its mask at ``grid`` spacing, cut or zero-padded to ``size`` around the
    mask's centre (the frame's centre when the mask is empty)."""
    h, w = frame.shape
    th = max(1, round(h * spacing[1] / grid[1]))
    tw = max(1, round(w * spacing[0] / grid[0]))
    img = F.interpolate(
        torch.from_numpy(frame.astype(np.float32))[None, None], size=(th, tw), mode="area"
    )[0, 0].numpy()
    m = F.interpolate(
        torch.from_numpy(mask.astype(np.float32))[None, None], size=(th, tw), mode="nearest"
    )[0, 0].numpy()
    ys, xs = np.nonzero(m)
    cy, cx = (ys.mean(), xs.mean()) if len(ys) else (th / 2, tw / 2)
    out_i = np.zeros(size, np.uint8)
    out_m = np.zeros(size, np.uint8)
    y0 = int(np.clip(round(cy - size[0] / 2), 0, max(0, th - size[0]))) if th > size[0] else 0
    x0 = int(np.clip(round(cx - size[1] / 2), 0, max(0, tw - size[1]))) if tw > size[1] else 0
    cut_i = img[y0 : y0 + size[0], x0 : x0 + size[1]]
    cut_m = m[y0 : y0 + size[0], x0 : x0 + size[1]]
    out_i[: cut_i.shape[0], : cut_i.shape[1]] = np.clip(np.rint(cut_i), 0, 255)
    out_m[: cut_m.shape[0], : cut_m.shape[1]] = cut_m
    return out_i, out_m


def export_frames(frames: Frames, folder: str | Path, spacing: tuple[float, float]) -> Path:
    """Write ``frames`` in the annotated-frames layout (what a site's annotation tool would
    produce; used to check fine-tuning on phantom frames). Pixels are square only if
    ``spacing`` is: the spacing_mm column holds the axial (y) spacing, so frames are first
    resampled to it."""
    from PIL import Image

    root = Path(folder)
    (root / "images").mkdir(parents=True, exist_ok=True)
    (root / "masks").mkdir(exist_ok=True)
    s = float(spacing[1])
    lines = ["image,class,spacing_mm"]
    for k in range(len(frames)):
        h, w = frames.images[k].shape
        size = (round(w * spacing[0] / s), h)
        name = f"frame{k:05d}.png"
        Image.fromarray(frames.images[k]).resize(size, Image.Resampling.BILINEAR).save(
            root / "images" / name
        )
        mask = (frames.masks[k] > 0).astype(np.uint8) * 255
        Image.fromarray(mask).resize(size, Image.Resampling.NEAREST).save(
            root / "masks" / f"frame{k:05d}_mask.png"
        )
        lines.append(f"{name},{CLASSES[int(frames.classes[k])]},{s!r}")
    (root / FRAMES_TABLE).write_text("\n".join(lines) + "\n", encoding="utf-8")
    return root
