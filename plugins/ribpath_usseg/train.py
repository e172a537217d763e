"""Train every CUS-Net part from annotated sweeps, in the paper's order, and save the weights.

Order: coarse DeepLabV3+ (Dice); the classifier on B-mode + coarse mask
(class-balanced cross-entropy); the two fine networks on B-mode + CAM with the classifier's
features (mixed: Dice on bone plus Dice on the cartilage among it, the latter only on frames
whose bone is typed; cartilage: (1 - alpha) Dice + alpha boundary loss, alpha 0.01 + 0.01 per
epoch); the VAE on true cartilage masks (BCE + KL) and its bank of valid latents; last the
U-Net baseline (cross-entropy + Dice), which the chain does not use. Frames of the
training subjects are split 6:2:2 (paper); the validation part drives the learning-rate halving
and picks each part's best epoch.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ribpath import DataError
from ribpath_usseg import FINE_TUNE_LR

from .augment import Augmenter, flip
from .data import (
    BONE_VALUE,
    CARTILAGE,
    CLASSES,
    Frames,
    is_frames_folder,
    load_folder,
    load_frames_folder,
    split,
    to_input,
    to_labels,
    to_target,
)
from .losses import boundary_loss, dice_loss, signed_distance, vae_loss
from .nets import CONFIGS, MIXED_OUTPUTS, Classifier, FineNet, MaskVAE, NetConfig, coarse_net, unet
from .shape import build_bank
from .weights import SHIPPED, grid_spacing, load_config, load_part, record_config, save_part

Log = Callable[[dict[str, Any]], None]


@dataclass(frozen=True)
class Schedule:
    """Epochs and learning rates of each part (from scratch, so higher rates than the paper's
    pretrained fine-tuning: see docs/usseg.md)."""

    coarse: int = 14
    unet: int = 6
    classifier: int = 16
    fine_mixed: int = 8
    fine_cartilage: int = 14
    vae: int = 40
    lr: float = 1e-3
    batch: int = 16
    bank: int = 110_000

    @classmethod
    def scaled(cls, factor: float, bank: int | None = None) -> Schedule:
        """All epoch counts times ``factor`` (at least 1): quick runs and tests."""
        base = cls()
        return cls(
            *(
                max(1, round(getattr(base, f) * factor))
                for f in ("coarse", "unet", "classifier", "fine_mixed", "fine_cartilage", "vae")
            ),
            lr=base.lr,
            batch=base.batch,
            bank=base.bank if bank is None else bank,
        )


@dataclass
class Prepared:
    """Frames at network size, their targets and the split."""

    x: torch.Tensor  # (N, 1, h, w)
    bone: torch.Tensor  # (N, 1, h, w)
    cart: torch.Tensor  # (N, 1, h, w)
    labels: torch.Tensor  # (N, h, w) mask values 0-3
    classes: torch.Tensor  # (N,)
    vae_cart: torch.Tensor  # (N, 1, vh, vw)
    parts: dict[str, np.ndarray] = field(default_factory=dict)


def prepare(frames: Frames, cfg: NetConfig, seed: int) -> Prepared:
    w, h = cfg.width, cfg.height
    train, val, test = split(len(frames), seed)
    return Prepared(
        to_input(frames.images, w, h),
        to_target(frames.masks > 0, w, h),
        to_target(frames.masks == 1, w, h),
        to_labels(frames.masks, w, h),
        torch.from_numpy(frames.classes),
        to_target(frames.masks == 1, cfg.vae_width, cfg.vae_height),
        {"train": train, "val": val, "test": test},
    )


def fit(
    name: str,
    model: nn.Module,
    loss_on: Callable[[np.ndarray, int, bool], torch.Tensor],
    train_idx: np.ndarray,
    val_idx: np.ndarray,
    epochs: int,
    lr: float,
    batch: int,
    seed: int,
    log: Log,
) -> dict[str, Any]:
    """Adam, learning rate halved when the validation loss stalls, best epoch kept.

    ``loss_on(indices, epoch, training)`` returns the batch loss."""
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.ReduceLROnPlateau(opt, factor=0.5, patience=2)
    rng = np.random.default_rng(seed)
    best, best_state, history = np.inf, None, []
    for epoch in range(epochs):
        start = time.perf_counter()
        model.train()
        order = rng.permutation(train_idx)
        losses = []
        for s in range(0, len(order) - batch + 1 if len(order) >= batch else 1, batch):
            opt.zero_grad()
            loss = loss_on(order[s : s + batch], epoch, True)
            loss.backward()
            opt.step()
            losses.append(loss.item())
        model.eval()
        with torch.no_grad():
            val = [
                loss_on(val_idx[s : s + 64], epoch, False).item() * len(val_idx[s : s + 64])
                for s in range(0, len(val_idx), 64)
            ]
        val_loss = sum(val) / max(len(val_idx), 1)
        sched.step(val_loss)
        row = {
            "part": name,
            "epoch": epoch + 1,
            "train_loss": float(np.mean(losses)),
            "val_loss": val_loss,
            "lr": opt.param_groups[0]["lr"],
            "seconds": time.perf_counter() - start,
        }
        history.append(row)
        log(row)
        if val_loss < best:
            best = val_loss
            best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
    if best_state is not None:
        model.load_state_dict(best_state)
    model.eval()
    return {"best_val_loss": best, "history": history}


def _init_from_coarse(fine: FineNet, coarse: nn.Module) -> None:
    """Start a fine network from the trained coarse one (paper: 'initialized the same as the
    coarse segmentation network'); the CAM input channel starts at zero weight."""
    src = {**{f"encoder.{k}": v for k, v in coarse.encoder.state_dict().items()}}
    src.update({f"decoder.{k}": v for k, v in coarse.decoder.state_dict().items()})
    src.update({f"head.{k}": v for k, v in coarse.segmentation_head.state_dict().items()})
    own = fine.state_dict()
    for k, v in src.items():
        if k not in own:
            continue
        if own[k].shape == v.shape:
            own[k] = v.clone()
        elif v.dim() == 4 and own[k].shape[1] == 2 and v.shape[1] == 1:
            own[k] = torch.cat([v, torch.zeros_like(v)], 1)
    fine.load_state_dict(own)


def _batched(fn: Callable[[torch.Tensor], torch.Tensor], x: torch.Tensor, n: int = 64):
    with torch.no_grad():
        return torch.cat([fn(x[s : s + n]) for s in range(0, len(x), n)])


def train_all(
    frames: Frames,
    out: Path,
    config: str = "lite",
    seed: int = 0,
    schedule: Schedule | None = None,
    log: Log | None = None,
    resume: bool = False,
    start: Path | None = None,
) -> dict[str, Any]:
    """Train all parts on ``frames``; write weights, ``config.json``, ``log.jsonl``.

    With ``resume``, parts whose weights are already in ``out`` (an interrupted run with the
    same config) are loaded instead of trained, keep their ``training.json`` record, and gain
    any extra tensor their part now stores (the classifier's class prior); the rest are
    trained as usual. With ``start`` (a weights folder of the same config), every part starts
    from its weights there (fine-tuning), and the classifier keeps their class prior: the
    class mix of a sweep belongs to the scanning protocol, not to a set of annotated frames."""
    cfg = CONFIGS[config]
    if start is not None and load_config(start) != cfg:
        raise DataError(f"{start}: holds weights of another config than {config!r}")
    sch = schedule or Schedule()
    out.mkdir(parents=True, exist_ok=True)
    if resume and (out / "config.json").exists() and load_config(out) != cfg:
        raise DataError(f"{out}: holds weights of another config; resume needs the same one")
    record_config(out, cfg, frames)
    torch.manual_seed(seed)
    logfile = (out / "log.jsonl").open("a" if resume else "w")
    record_path = out / "training.json"
    previous = json.loads(record_path.read_text()) if resume and record_path.is_file() else {}
    resumed: set[str] = set()

    def record(row: dict[str, Any]) -> None:
        logfile.write(json.dumps(row) + "\n")
        logfile.flush()
        if log:
            log(row)

    def train_part(name: str, model: nn.Module, loss, idx_tr, idx_va, epochs, batch, extra=None):
        """Fit and save one part, or load it when resuming and its weights exist. ``extra``:
        name -> function making a tensor stored beside the weights."""
        extra = extra or {}
        if resume and (out / f"{name}.safetensors").exists():
            held = load_part(out, name, model)
            model.eval()
            record({"part": name, "resumed": True})
            resumed.add(name)
            missing = {k: make() for k, make in extra.items() if k not in held}
            if missing:  # weights from a run before that extra was stored
                save_part(out, name, model, {**held, **missing})
            return previous.get(name, {"resumed": True})
        if start is not None:
            held = load_part(start, name, model, widen_head=True)
            extra = {**extra, **{k: (lambda v=v: v) for k, v in held.items() if k == "class_prior"}}
        result = fit(name, model, loss, idx_tr, idx_va, epochs, sch.lr, batch, seed, record)
        save_part(out, name, model, {k: make() for k, make in extra.items()})
        return result

    d = prepare(frames, cfg, seed)
    tr, va = d.parts["train"], d.parts["val"]
    g = torch.Generator().manual_seed(seed)
    augment = Augmenter(seed)
    summary: dict[str, Any] = {"config": cfg.to_dict(), "seed": seed, "frames": len(frames)}
    started = time.perf_counter()

    # 1. coarse segmentation: all bone
    torch.manual_seed(seed + 1)
    coarse = coarse_net(cfg)

    def coarse_loss(i: np.ndarray, epoch: int, training: bool) -> torch.Tensor:
        x, y = d.x[i], d.bone[i]
        if training:
            x, y = augment(x, y)
        return dice_loss(coarse(x), y)

    summary["coarse"] = train_part("coarse", coarse, coarse_loss, tr, va, sch.coarse, sch.batch)

    # 2. classifier on B-mode + coarse mask, classes balanced
    coarse_mask = (_batched(coarse, d.x) > 0).float()
    torch.manual_seed(seed + 3)
    clf = Classifier(cfg)
    counts = torch.bincount(d.classes[tr], minlength=5).float().clamp_min(1)
    weight = counts.sum() / (len(counts) * counts)

    def clf_loss(i: np.ndarray, epoch: int, training: bool) -> torch.Tensor:
        x, m = d.x[i], coarse_mask[i]
        if training:
            x, m = augment(x, m)
        return F.cross_entropy(clf(torch.cat([x, m], 1))[0], d.classes[i], weight=weight)

    def prior() -> torch.Tensor:  # the class mix the balanced loss divided out (cusnet.py)
        return counts / counts.sum()

    summary["classifier"] = train_part(
        "classifier", clf, clf_loss, tr, va, sch.classifier, sch.batch, {"class_prior": prior}
    )
    for p in clf.parameters():
        p.requires_grad_(False)

    # 3. fine networks on B-mode + CAM, fused with the classifier's features
    size = (cfg.height, cfg.width)

    def fine_inputs(x: torch.Tensor, m: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        with torch.no_grad():
            logits, feats = clf(torch.cat([x, m], 1))
            cam = clf.cam(feats, logits.argmax(1), size)
        return torch.cat([x, cam], 1), feats

    dist = torch.from_numpy(signed_distance(d.cart.numpy()))
    typed = ~(d.labels == BONE_VALUE).flatten(1).any(1)  # frames whose bone has its types
    for part, outputs, idx_tr, idx_va, epochs in (
        ("fine_mixed", MIXED_OUTPUTS, tr, va, sch.fine_mixed),
        (
            "fine_cartilage",
            1,
            tr[d.classes[tr] == CARTILAGE],
            va[d.classes[va] == CARTILAGE],
            sch.fine_cartilage,
        ),
    ):
        torch.manual_seed(seed + 4)
        fine = FineNet(cfg, clf.features, outputs)
        _init_from_coarse(fine, coarse)
        mixed = part == "fine_mixed"

        def fine_loss(i, epoch, training, fine=fine, mixed=mixed):
            x, m, bone, cart, dm = d.x[i], coarse_mask[i], d.bone[i], d.cart[i], dist[i]
            if training:
                x, m, bone, cart, dm = augment(x, m, bone, cart, dm)
            inp, feats = fine_inputs(x, m)
            logits = fine(inp, feats)
            if mixed:  # bone, and the cartilage among it where the frame's types are known
                k = typed[i]
                named = dice_loss(logits[k, 1:], cart[k]) if k.any() else logits.sum() * 0
                return dice_loss(logits[:, :1], bone) + named
            alpha = min(0.01 * (epoch + 1), 1.0)
            return (1 - alpha) * dice_loss(logits, cart) + alpha * boundary_loss(logits, dm)

        summary[part] = train_part(part, fine, fine_loss, idx_tr, idx_va, epochs, sch.batch)

    # 4. VAE on the true cartilage masks of cartilage frames, then the bank of valid latents
    torch.manual_seed(seed + 5)
    vae = MaskVAE(cfg)
    cart_tr = tr[(d.classes[tr] == CARTILAGE).numpy()]
    cart_va = va[(d.classes[va] == CARTILAGE).numpy()]
    gv = torch.Generator().manual_seed(seed + 6)

    def vae_step(i: np.ndarray, epoch: int, training: bool) -> torch.Tensor:
        y = d.vae_cart[i]
        if training:
            (y,) = flip(g, y)
        logits, mu, logvar = vae(y, gv if training else None)
        return vae_loss(logits, y, mu, logvar)

    def vae_bank() -> torch.Tensor:
        with torch.no_grad():
            latents = vae.encode(d.vae_cart[np.concatenate([cart_tr, cart_va])])[0].numpy()

        def progress(k: int) -> None:
            record({"part": "vae_bank", "accepted": k})

        bank, summary["vae_bank"] = build_bank(vae, latents, sch.bank, seed, progress=progress)
        return torch.from_numpy(bank)

    summary["vae"] = train_part(
        "vae", vae, vae_step, cart_tr, cart_va, sch.vae, 32, {"bank": vae_bank}
    )

    # 5. the U-Net baseline (not in the chain): per-pixel classes, cross-entropy + bone Dice
    torch.manual_seed(seed + 2)
    base = unet(cfg)

    def unet_loss(i: np.ndarray, epoch: int, training: bool) -> torch.Tensor:
        x, y = d.x[i], d.labels[i]
        if training:
            x, y = augment(x, y)
        logits = base(x)
        fg = torch.logsumexp(logits[:, 1:], 1, keepdim=True) - logits[:, :1]
        # bone of unknown type (annotated transition or background frames): bone for the
        # Dice term, no class for the cross-entropy
        typed = y.masked_fill(y == BONE_VALUE, -100)
        return F.cross_entropy(logits, typed, ignore_index=-100) + dice_loss(
            fg, (y > 0).float()[:, None]
        )

    summary["unet"] = train_part("unet", base, unet_loss, tr, va, sch.unet, sch.batch)

    summary = {**previous, **summary}  # a resumed part keeps what its own run recorded
    summary["seconds"] = time.perf_counter() - started + float(previous.get("seconds", 0.0))
    # a resumed part keeps the epochs its own run gave it (and the VAE its bank size)
    kept = {**dict.fromkeys(resumed, True), "bank": "vae" in resumed}
    ran = previous.get("schedule") or {}
    summary["schedule"] = {
        k: ran[k] if kept.get(k) and k in ran else v for k, v in asdict(sch).items()
    }
    record_path.write_text(json.dumps(summary, indent=1, default=float) + "\n")
    logfile.close()
    return summary


# frames of each class a fine-tuning set should hold (the classifier and the fine networks
# learn a scanner's look from a few dozen each; the cartilage network needs the most)
RECOMMENDED = {"background": 30, "cartilage": 100, "rib": 30, "sternum": 30, "transition": 20}


def command(args: argparse.Namespace, registry: Any) -> int:
    """``ribpath train usseg``: train, or fine-tune on annotated frames, every part."""
    from rich.console import Console

    from .evaluate import evaluate

    console = Console(stderr=True)
    out = Path(args.output)
    frames_layout = is_frames_folder(args.data)
    start = Path(args.start) if args.start else (SHIPPED if frames_layout else None)
    if frames_layout:
        grid = grid_spacing(start)
        if grid is None:
            raise DataError(f"{start}: these weights do not record their grid spacing")
        cfg = CONFIGS[args.config]
        frames = load_frames_folder(args.data, grid, (cfg.height, cfg.width))
        counts = np.bincount(frames.classes, minlength=len(CLASSES))
        for name, have in zip(CLASSES, counts, strict=True):
            need = RECOMMENDED[name]
            note = "" if have >= need else f"  (fewer than the {need} recommended)"
            console.print(f"{name:>11}: {have} frames{note}")
    else:
        frames = load_folder(args.data)
    test = load_folder(args.test) if args.test else None
    schedule = Schedule.scaled(args.epochs_scale, args.bank)
    lr = args.lr or (FINE_TUNE_LR if start else schedule.lr)
    schedule = replace(schedule, lr=lr)
    what = f"fine-tuning {start}" if start else f"training CUS-Net {args.config}"
    console.print(f"{what} on {len(frames)} frames from {args.data}, learning rate {lr:g}")

    def show(row: dict[str, Any]) -> None:
        if "epoch" in row:
            console.print(
                f"{row['part']:>15} epoch {row['epoch']:>3}  train {row['train_loss']:.4f}  "
                f"val {row['val_loss']:.4f}  lr {row['lr']:.2g}  {row['seconds']:.0f} s"
            )

    summary = train_all(
        frames, out, args.config, args.seed, schedule, show, args.resume, start=start
    )
    console.print(f"trained in {summary['seconds']:.0f} s; weights in {out}")
    if test is not None:
        metrics = evaluate(out, test, args.seed)
        (out / "metrics.json").write_text(json.dumps(metrics, indent=1) + "\n")
        console.print(f"metrics on {args.test}: {out / 'metrics.json'}")
    return 0
