"""CUS-Net inference: coarse mask -> class + CAM -> the fine network the class picks -> VAE.

Frames the classifier calls cartilage go through the cartilage fine network and, when their
mask is anatomically implausible, the VAE snap (nearest valid shape, fused with the mask); the
others through the mixed fine network, which marks bone and which of it is cartilage: in a frame
classed transition (a cartilage meeting a rib or the sternum) that cartilage is named, the rest
of the bone is of unknown type.
The classifier was trained with class-balanced cross-entropy, so its softmax answers as if
every class were equally common; the log of the training frames' class frequencies (stored with
its weights) is added to its logits before the argmax, the Bayes correction back to the class
mix a sweep has (logit adjustment, Menon et al., ICLR 2021).
Output mask values follow the simulator's: 1 cartilage, 2 rib, 3 sternum, and 4 for bone in a
frame classed background, or a transition frame's bone that is not cartilage (its type is not
known).
"""

from __future__ import annotations

import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from .data import BONE_VALUE, CARTILAGE, CLASSES, MASK_VALUES, TRANSITION, to_input
from .nets import MIXED_OUTPUTS, Classifier, FineNet, MaskVAE, coarse_net, unet
from .sequence import smooth_sweep
from .shape import BAND_PX, Snapper, plausible, repair
from .weights import SHIPPED, grid_spacing, head_outputs, load_config, load_part

MULTIPLE = 16  # the networks' output stride: a canvas side is a multiple of it

CARTILAGE_VALUE = MASK_VALUES["cartilage"]
VALUE_OF_CLASS = np.array(
    [BONE_VALUE, CARTILAGE_VALUE, MASK_VALUES["rib"], MASK_VALUES["sternum"], BONE_VALUE],
    np.uint8,
)  # indexed by CLASSES


@dataclass
class Segmentation:
    """Per-frame results at frame size, and seconds spent in each module."""

    masks: np.ndarray  # (N, H, W) uint8 mask values
    classes: np.ndarray  # (N,) int into CLASSES
    probabilities: np.ndarray  # (N, 5)
    coarse: np.ndarray | None = None  # (N, H, W) bool, when kept
    fine: np.ndarray | None = None  # (N, H, W) bool before the VAE, when kept
    snapped: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    seconds: dict[str, float] = field(default_factory=dict)


def _up(logits: torch.Tensor, h: int, w: int) -> np.ndarray:
    return (F.interpolate(logits, size=(h, w), mode="bilinear")[:, 0] > 0).numpy()


@dataclass(frozen=True)
class Grid:
    """Where frames sit on the networks' input: resized to ``size`` (rows, cols) at the grid's
    pixel spacing, on a zero ``canvas`` at least as large as the training frames, whose sides
    are multiples of the output stride."""

    size: tuple[int, int]
    canvas: tuple[int, int]

    @classmethod
    def of(
        cls,
        frame: tuple[int, int],
        spacing: tuple[float, float] | None,
        net: tuple[int, int],
        grid: tuple[float, float] | None,
    ) -> Grid:
        if spacing is None or grid is None:  # frames of the training probe: its grid
            size = net
        else:
            size = (
                max(1, round(frame[0] * spacing[1] / grid[1])),
                max(1, round(frame[1] * spacing[0] / grid[0])),
            )
        canvas = tuple(-(-max(a, b) // MULTIPLE) * MULTIPLE for a, b in zip(size, net, strict=True))
        return cls(size, canvas)

    def place(self, images: np.ndarray) -> torch.Tensor:
        x = to_input(images, self.size[1], self.size[0])
        pad = (0, self.canvas[1] - self.size[1], 0, self.canvas[0] - self.size[0])
        return F.pad(x, pad)

    def crop(self, t: torch.Tensor) -> torch.Tensor:
        return t[..., : self.size[0], : self.size[1]]


class CusNet:
    """All CUS-Net parts loaded from a weights folder (the shipped ``lite`` by default)."""

    def __init__(self, folder: str | Path | None = None) -> None:
        self.folder = Path(folder) if folder else SHIPPED
        cfg = self.cfg = load_config(self.folder)
        self.coarse = coarse_net(cfg)
        load_part(self.folder, "coarse", self.coarse)
        self.classifier = Classifier(cfg)
        held = load_part(self.folder, "classifier", self.classifier)
        prior = held.get("class_prior")  # absent from weights trained before it was stored
        self.log_prior = torch.log(prior.float()) if prior is not None else torch.zeros(1)
        self.fine = {}
        for part, outputs in (("fine_mixed", MIXED_OUTPUTS), ("fine_cartilage", 1)):
            outputs = head_outputs(self.folder, part, outputs)  # 1: a bone-only mixed network
            self.fine[part] = FineNet(cfg, self.classifier.features, outputs)
            load_part(self.folder, part, self.fine[part])
        self.vae = MaskVAE(cfg)
        bank = load_part(self.folder, "vae", self.vae)["bank"].float().numpy()
        self.snapper = Snapper(self.vae, bank)
        self.grid_spacing = grid_spacing(self.folder)
        for m in (self.coarse, self.classifier, self.vae, *self.fine.values()):
            m.eval()

    def segment(
        self,
        images: np.ndarray,
        batch: int = 32,
        vae: bool = True,
        keep: bool = False,
        fine_for_all: str | None = None,
        spacing: tuple[float, float] | None = None,
        classes: np.ndarray | None = None,
    ) -> Segmentation:
        """Segment and classify frames (N, H, W) uint8.

        ``spacing`` (x, y mm per pixel) resamples frames of another size or probe to the
        networks' grid and maps the masks back (None: frames of the training probe, resized
        to the grid). ``keep`` also returns the coarse and pre-VAE fine masks;
        ``fine_for_all`` names one fine network to run on every frame whatever its class;
        ``classes`` (N,) gives each frame's class instead of the classifier's argmax (its CAM
        and fine network follow that class)."""
        n, h, w = images.shape
        cfg = self.cfg
        grid = Grid.of((h, w), spacing, (cfg.height, cfg.width), self.grid_spacing)
        masks = np.zeros((n, h, w), np.uint8)
        classes_out = np.zeros(n, np.int64)
        probs = np.zeros((n, len(CLASSES)), np.float32)
        coarse_all = np.zeros((n, h, w), bool) if keep else None
        fine_all = np.zeros((n, h, w), bool) if keep else None
        snapped = np.zeros(n, bool)
        sec: dict[str, float] = defaultdict(float)

        def tick(name: str, t0: float) -> float:
            t = time.perf_counter()
            sec[name] += t - t0
            return t

        with torch.no_grad():
            for s in range(0, n, batch):
                part = slice(s, min(n, s + batch))
                t = time.perf_counter()
                x = grid.place(images[part])
                c = self.coarse(x)
                t = tick("coarse", t)
                logits, feats = self.classifier(torch.cat([x, (c > 0).float()], 1))
                logits = logits + self.log_prior
                cls = logits.argmax(1) if classes is None else torch.from_numpy(classes[part])
                t = tick("classification", t)
                cam = self.classifier.cam(feats, cls, grid.canvas)
                t = tick("cam", t)
                fine = torch.zeros_like(c)
                named = torch.full_like(c, -1.0)  # the mixed network's cartilage logits
                is_cart = cls == CARTILAGE
                routes = (("fine_cartilage", is_cart), ("fine_mixed", ~is_cart))
                if fine_for_all:
                    routes = ((fine_for_all, torch.ones_like(is_cart)),)
                for name, sel in routes:
                    if sel.any():
                        out = self.fine[name](torch.cat([x, cam], 1)[sel], feats[sel])
                        fine[sel] = out[:, :1]
                        if out.shape[1] > 1:
                            named[sel] = out[:, 1:]
                t = tick("fine", t)
                fine = grid.crop(fine)
                binary = _up(fine, h, w)
                if keep:
                    coarse_all[part] = _up(grid.crop(c), h, w)
                    fine_all[part] = binary
                if vae and is_cart.any():
                    binary, snapped[part] = self._shape(fine, binary, is_cart.numpy(), h, w)
                    t = tick("vae", t)
                cls_np = cls.numpy()
                masks[part] = binary * VALUE_OF_CLASS[cls_np][:, None, None]
                trans = np.flatnonzero(cls_np == TRANSITION)  # only these name cartilage
                if len(trans):
                    m = masks[s + trans]
                    m[binary[trans] & _up(grid.crop(named[trans]), h, w)] = CARTILAGE_VALUE
                    masks[s + trans] = m
                classes_out[part] = cls_np
                probs[part] = torch.softmax(logits, 1).numpy()
        return Segmentation(masks, classes_out, probs, coarse_all, fine_all, snapped, dict(sec))

    def along_sweep(
        self,
        images: np.ndarray,
        seg: Segmentation,
        origins: np.ndarray,
        memory_mm: float,
        batch: int = 32,
        vae: bool = True,
        spacing: tuple[float, float] | None = None,
    ) -> Segmentation:
        """``seg`` of a tracked sweep with each frame's class decided along the probe's path
        (``sequence.smooth_sweep``: ``origins`` (N, 3) mm, a frame's evidence carried about
        ``memory_mm`` of travel); frames whose class changes are segmented again by that class's
        CAM and fine network (``spacing`` as in :meth:`segment`). ``probabilities`` become the
        posteriors."""
        prior = np.exp(self.log_prior.numpy()) * np.ones(len(CLASSES))  # uniform if none
        post = smooth_sweep(seg.probabilities, prior, origins, memory_mm)
        classes = post.argmax(1)
        changed = np.flatnonzero(classes != seg.classes)
        masks, snapped = seg.masks.copy(), seg.snapped.copy()
        seconds = dict(seg.seconds)
        if len(changed):
            again = self.segment(
                images[changed], batch, vae, spacing=spacing, classes=classes[changed]
            )
            masks[changed], snapped[changed] = again.masks, again.snapped
            for k, v in again.seconds.items():
                seconds[k] = seconds.get(k, 0.0) + v
        return Segmentation(
            masks, classes, post.astype(np.float32), snapped=snapped, seconds=seconds
        )

    def _shape(
        self, fine: torch.Tensor, binary: np.ndarray, is_cart: np.ndarray, h: int, w: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """Snap implausible cartilage masks to the nearest valid shape. The VAE knows shapes
        in a window of the training frames' size: the window around each mask is what it sees
        (the whole frame for frames of the training probe)."""
        cfg = self.cfg
        rows, cols = fine.shape[-2:]
        wh, ww = min(cfg.height, rows), min(cfg.width, cols)
        windows = []
        for k in range(len(fine)):
            ys, xs = np.nonzero(fine[k, 0].numpy() > 0)
            cy, cx = (ys.mean(), xs.mean()) if len(ys) else (rows / 2, cols / 2)
            y0 = int(np.clip(round(cy - wh / 2), 0, rows - wh))
            x0 = int(np.clip(round(cx - ww / 2), 0, cols - ww))
            windows.append((y0, x0))
        crops = torch.stack(
            [fine[k, :, y : y + wh, x : x + ww] for k, (y, x) in enumerate(windows)]
        )
        small = F.interpolate(crops, size=(cfg.vae_height, cfg.vae_width), mode="bilinear") > 0
        small_np = small[:, 0].numpy()
        bad = np.array([c and not plausible(m) for c, m in zip(is_cart, small_np, strict=True)])
        if bad.any():
            snapped = self.snapper(small[bad].float())
            prior = F.interpolate(
                torch.from_numpy(snapped[:, None]).float(), size=(wh, ww), mode="bilinear"
            )
            band = max(1, round(BAND_PX * w / 320))
            binary = binary.copy()
            for j, k in enumerate(np.flatnonzero(bad)):
                y, x = windows[k]
                canvas = torch.zeros(1, 1, rows, cols)
                canvas[..., y : y + wh, x : x + ww] = prior[j]
                up = F.interpolate(canvas, size=(h, w), mode="bilinear")[0, 0].numpy() >= 0.5
                binary[k], bad[k] = repair(binary[k], up, band)
        return binary, bad


class UNetBaseline:
    """The plain U-Net: per-pixel classes; a frame's class follows from what it shows."""

    def __init__(self, folder: str | Path | None = None) -> None:
        self.folder = Path(folder) if folder else SHIPPED
        self.cfg = load_config(self.folder)
        self.net = unet(self.cfg)
        load_part(self.folder, "unet", self.net)
        self.net.eval()
        self.grid_spacing = grid_spacing(self.folder)

    def segment(
        self,
        images: np.ndarray,
        batch: int = 32,
        min_pixels: int = 60,
        spacing: tuple[float, float] | None = None,
    ) -> Segmentation:
        """Per-pixel classes of frames (N, H, W); ``spacing`` as in :meth:`CusNet.segment`."""
        n, h, w = images.shape
        grid = Grid.of((h, w), spacing, (self.cfg.height, self.cfg.width), self.grid_spacing)
        masks = np.zeros((n, h, w), np.uint8)
        with torch.no_grad():
            for s in range(0, n, batch):
                x = grid.place(images[s : s + batch])
                logits = F.interpolate(grid.crop(self.net(x)), size=(h, w), mode="bilinear")
                masks[s : s + batch] = logits.argmax(1).numpy().astype(np.uint8)
        counts = np.stack([(masks == v).sum((1, 2)) for v in (1, 2, 3)], 1) >= min_pixels
        cart, rib, stern = counts.T
        classes = np.full(n, CLASSES.index("background"))
        classes[rib] = CLASSES.index("rib")
        classes[stern & ~rib] = CLASSES.index("sternum")
        classes[cart] = CARTILAGE
        classes[cart & (rib | stern)] = CLASSES.index("transition")
        probs = np.eye(len(CLASSES), dtype=np.float32)[classes]
        return Segmentation(masks, classes, probs)
