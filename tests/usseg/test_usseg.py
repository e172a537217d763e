"""US segmentation: CUS-Net's parts, a tiny training run, the shipped weights on an unseen
simulated sweep, the cartilage of transition frames, CAM localisation, the VAE snap, weights of
an older layout, and refusals."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from ribpath import DataError
from ribpath_usseg import CusNetParams, GroundTruthParams
from ribpath_usseg.cusnet import CusNet
from ribpath_usseg.data import CARTILAGE, TRANSITION, Frames, class_indices, to_target
from ribpath_usseg.evaluate import decay, dice_iou
from ribpath_usseg.method import run_cusnet, run_ground_truth
from ribpath_usseg.nets import CONFIGS, MIXED_OUTPUTS, Classifier, FineNet, MaskVAE, coarse_net
from ribpath_usseg.shape import fuse, plausible
from ribpath_usseg.train import Schedule, train_all
from ribpath_usseg.weights import SHIPPED, load_part


@pytest.fixture(scope="module")
def unseen():
    """A patient never used for training (seeds 1001-1004 made the shipped weights)."""
    from ribpath.pipeline import run_source
    from ribpath.registry import Registry

    reg = Registry(only=["ribpath_phantom"])
    scene = run_source(reg, "phantom.patient", {"seed": 77, "frames": 360}, "test")
    return {
        "sweep": scene.get("sweep").data,
        "gt_masks": scene.get("gt_sweep_masks").data,
        "gt_classes": scene.get("gt_sweep_classes").data,
    }


def test_parts_have_the_right_shapes_and_are_deterministic() -> None:
    cfg = CONFIGS["lite"]
    x = torch.rand(2, 1, cfg.height, cfg.width)
    outs = []
    for _ in range(2):
        torch.manual_seed(3)
        coarse, clf = coarse_net(cfg).eval(), Classifier(cfg).eval()
        fine, vae = FineNet(cfg, clf.features).eval(), MaskVAE(cfg).eval()
        with torch.no_grad():
            c = coarse(x)
            logits, feats = clf(torch.cat([x, c], 1))
            cam = clf.cam(feats, logits.argmax(1), (cfg.height, cfg.width))
            f = fine(torch.cat([x, cam], 1), feats)
            rec = vae.decode(vae.encode(torch.rand(2, 1, cfg.vae_height, cfg.vae_width))[0])
        assert c.shape == f.shape == (2, 1, cfg.height, cfg.width)
        assert logits.shape == (2, 5) and cam.min() >= 0 and cam.max() <= 1
        assert rec.shape == (2, 1, cfg.vae_height, cfg.vae_width)
        outs.append(torch.cat([c.flatten(), f.flatten(), logits.flatten()]))
    assert torch.equal(outs[0], outs[1])


def _frames(inputs: dict) -> Frames:
    classes = class_indices(inputs["gt_classes"], "test")
    return Frames(
        inputs["sweep"].frames,
        inputs["gt_masks"].frames,
        classes,
        np.zeros(len(classes), int),
    )


def test_tiny_training_run_learns_and_is_repeatable(unseen, tmp_path) -> None:
    frames = _frames(unseen).take(np.arange(0, 360, 8))
    tiny = Schedule(coarse=3, unet=1, classifier=2, fine_mixed=1, fine_cartilage=2, vae=3, bank=64)
    logs = []
    for run in ("a", "b"):
        rows: list[dict] = []
        train_all(frames, tmp_path / run, "lite", seed=4, schedule=tiny, log=rows.append)
        logs.append(rows)
    coarse = [r["train_loss"] for r in logs[0] if r.get("part") == "coarse"]
    assert coarse[-1] < coarse[0]
    a = (tmp_path / "a" / "coarse.safetensors").read_bytes()
    assert a == (tmp_path / "b" / "coarse.safetensors").read_bytes()
    assert (tmp_path / "a" / "vae.safetensors").read_bytes() == (
        tmp_path / "b" / "vae.safetensors"
    ).read_bytes()
    summary = json.loads((tmp_path / "a" / "training.json").read_text())
    assert summary["frames"] == len(frames) and "vae_bank" in summary
    seg = CusNet(tmp_path / "a").segment(frames.images[:8])
    assert seg.masks.shape == frames.images[:8].shape and seg.classes.shape == (8,)
    # the classifier keeps the class mix its balanced loss divided out (cusnet.py adds it back)
    part = tmp_path / "a" / "classifier.safetensors"
    stored = load_file(str(part))
    prior = stored["extra.class_prior"].float().numpy()
    share = np.bincount(frames.classes, minlength=len(prior)) / len(frames.classes)
    assert abs(prior.sum() - 1) < 1e-3 and np.abs(prior - share).max() < 0.12, (prior, share)
    # weights from before the prior was stored gain it on --resume, their record kept
    save_file({k: v for k, v in stored.items() if not k.startswith("extra.")}, str(part))
    longer = replace(tiny, classifier=5)  # a resumed part keeps the schedule it ran
    train_all(frames, tmp_path / "a", "lite", seed=4, schedule=longer, resume=True)
    assert torch.equal(load_file(str(part))["extra.class_prior"], stored["extra.class_prior"])
    again = json.loads((tmp_path / "a" / "training.json").read_text())
    assert again["classifier"] == summary["classifier"] and again["vae_bank"] == summary["vae_bank"]
    assert again["schedule"] == summary["schedule"]


def test_shipped_weights_segment_an_unseen_sweep(unseen) -> None:
    out = run_cusnet(unseen, CusNetParams())
    m = out["metrics"]
    assert m["cartilage_dice"] >= 0.8, m
    assert m["cartilage_sensitivity"] >= 0.9, m
    masks = out["masks"]
    assert masks.frames.shape == unseen["sweep"].frames.shape
    assert np.array_equal(masks.image_to_reference, unseen["sweep"].image_to_reference)
    assert len(out["classes"]["frame_class"]) == masks.n_frames
    again = run_cusnet(unseen, CusNetParams())
    assert np.array_equal(again["masks"].frames, masks.frames)


def _transition_frames(unseen: dict) -> tuple[np.ndarray, np.ndarray]:
    classes = class_indices(unseen["gt_classes"], "test")
    pick = classes == TRANSITION
    return unseen["sweep"].frames[pick], unseen["gt_masks"].frames[pick]


def test_the_cartilage_of_a_transition_frame_is_named(unseen) -> None:
    """A transition frame (a cartilage meeting its rib) holds the cartilage's lateral end: the
    mixed network names that cartilage (value 1) and leaves the rib's bone of unknown type
    (value 4), so compounding can take the ends without the rib."""
    frames, truth = _transition_frames(unseen)
    masks = CusNet().segment(frames, classes=np.full(len(frames), TRANSITION)).masks
    named, cart, rib = masks == 1, truth == 1, truth == 2
    dice = 2 * (named & cart).sum() / (named.sum() + cart.sum())
    assert dice >= 0.8, dice
    assert (named & rib).sum() <= 0.2 * rib.sum(), ((named & rib).sum(), rib.sum())
    assert ((masks == 4) & rib).sum() >= 0.5 * rib.sum()


def test_mixed_weights_that_name_no_cartilage_still_load(unseen, tmp_path) -> None:
    """A weights folder whose mixed network gives bone only (trained before it named
    cartilage) segments as it did: all of a transition frame's bone of unknown type. As a
    start for fine-tuning, its cartilage map begins as a copy of its bone map."""
    old = tmp_path / "old"
    shutil.copytree(SHIPPED, old)
    part = old / "fine_mixed.safetensors"
    stored = load_file(str(part))
    save_file({k: v[:1] if k.startswith("head.") else v for k, v in stored.items()}, str(part))
    frames = _transition_frames(unseen)[0]
    masks = CusNet(old).segment(frames[:8], classes=np.full(8, TRANSITION)).masks
    assert set(np.unique(masks)) == {0, 4}
    cfg = CONFIGS["lite"]
    fine = FineNet(cfg, Classifier(cfg).features, MIXED_OUTPUTS)
    with pytest.raises(DataError, match="fine_mixed.safetensors: weights do not fit"):
        load_part(old, "fine_mixed", fine)
    load_part(old, "fine_mixed", fine, widen_head=True)
    w = fine.head[0].weight
    assert w.shape[0] == MIXED_OUTPUTS and torch.equal(w[0], w[1])


def test_cam_peaks_inside_the_cartilage(unseen) -> None:
    net = CusNet()
    cfg = net.cfg
    true_cls = class_indices(unseen["gt_classes"], "test")
    idx = np.flatnonzero(true_cls == CARTILAGE)[:40]
    from ribpath_usseg.data import to_input

    x = to_input(unseen["sweep"].frames[idx], cfg.width, cfg.height)
    region = to_target(unseen["gt_masks"].frames[idx] == 1, cfg.width, cfg.height)[:, 0]
    with torch.no_grad():
        c = (net.coarse(x) > 0).float()
        _, feats = net.classifier(torch.cat([x, c], 1))
        cam = net.classifier.cam(feats, torch.full((len(idx),), CARTILAGE), (cfg.height, cfg.width))
    peak = cam[:, 0].flatten(1).argmax(1)
    grown = torch.nn.functional.max_pool2d(region[:, None], 9, 1, 4)[:, 0].flatten(1)
    inside = grown[torch.arange(len(idx)), peak] > 0
    # 31 of these 40 peaks land within 4 px of the cartilage with the shipped weights
    assert inside.float().mean() >= 0.75


def test_vae_snap_repairs_corrupted_masks(unseen) -> None:
    net = CusNet()
    cfg = net.cfg
    true_cls = class_indices(unseen["gt_classes"], "test")
    masks = unseen["gt_masks"].frames[true_cls == CARTILAGE] == 1
    masks = masks[masks.sum((1, 2)) > 2000][:40]
    rng = np.random.default_rng(0)
    decayed = np.stack([decay(m, rng) for m in masks])
    small = to_target(decayed, cfg.vae_width, cfg.vae_height)
    bad = np.array([not plausible(m) for m in small[:, 0].numpy().astype(bool)])
    assert bad.sum() >= 5  # holes and fragments make masks implausible
    snapped = net.snapper(small[bad])
    assert all(plausible(s) for s in snapped)  # every bank latent decodes to a valid shape
    prior = (
        torch.nn.functional.interpolate(
            torch.from_numpy(snapped[:, None]).float(), size=masks.shape[1:], mode="bilinear"
        )[:, 0].numpy()
        >= 0.5
    )
    repaired = np.stack([fuse(d, p) for d, p in zip(decayed[bad], prior, strict=True)])
    after, _ = dice_iou(repaired, masks[bad])
    assert after.mean() >= 0.75  # still the same cartilage
    back = to_target(repaired, cfg.vae_width, cfg.vae_height)[:, 0].numpy().astype(bool)
    # fusing keeps the mask's own edge, so a fragment lying along the shape can survive
    assert np.mean([plausible(m) for m in back]) >= 0.75


def test_ground_truth_passes_masks_through_and_refuses_without_them(unseen) -> None:
    out = run_ground_truth(unseen, GroundTruthParams())
    assert np.array_equal(out["masks"].frames, unseen["gt_masks"].frames)
    with pytest.raises(DataError, match="usseg.ground-truth needs .*gt_sweep_masks"):
        run_ground_truth({"sweep": unseen["sweep"]}, GroundTruthParams())


def test_a_bad_weights_folder_is_named(tmp_path) -> None:
    with pytest.raises(DataError, match="no config.json"):
        CusNet(tmp_path)
    (tmp_path / "config.json").write_text(json.dumps({"config": CONFIGS["lite"].to_dict()}))
    (tmp_path / "coarse.safetensors").write_bytes(b"not tensors")
    with pytest.raises(DataError, match="coarse.safetensors: not a safetensors file"):
        CusNet(tmp_path)


def test_a_sweep_of_another_probe_is_segmented_at_its_own_scale(unseen) -> None:
    """The same frames inside a larger field of view (a probe imaging wider and deeper at the
    same pixel spacing) give the same masks: the stage resamples by the sweep's spacing rather
    than stretching every frame to the training probe's size."""
    from ribpath.scene import Sweep

    sweep, part = unseen["sweep"], slice(0, 48)
    frames = sweep.frames[part]
    n, h, w = frames.shape
    wide = np.zeros((n, h + h // 2, w + w // 2), np.uint8)
    wide[:, :h, w // 4 : w // 4 + w] = frames
    poses, times = sweep.image_to_reference[part], sweep.timestamps[part]
    params = CusNetParams(class_memory_mm=0)
    a = run_cusnet({"sweep": Sweep(frames, poses, times, sweep.spacing)}, params)
    b = run_cusnet({"sweep": Sweep(wide, poses, times, sweep.spacing)}, params)
    assert b["masks"].frames.shape == wide.shape
    mine = b["masks"].frames[:, :h, w // 4 : w // 4 + w] > 0
    theirs = a["masks"].frames > 0
    dice = 2 * (mine & theirs).sum() / max(mine.sum() + theirs.sum(), 1)
    assert dice >= 0.85, dice
