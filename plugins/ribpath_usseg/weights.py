"""Weights on disk: one safetensors file per part, and the config that rebuilds the modules.

safetensors holds tensors only (no pickled code), so a weights folder from anywhere is safe to
load. The shipped ``lite`` weights live in this package's ``weights/lite`` folder.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from safetensors import safe_open
from safetensors.torch import load_file, save_file
from torch import nn

from ribpath import DataError

from .nets import NetConfig

SHIPPED = Path(__file__).parent / "weights" / "lite"
PARTS = ("coarse", "unet", "classifier", "fine_mixed", "fine_cartilage", "vae")


def save_part(
    folder: Path, name: str, model: nn.Module, extra: dict[str, torch.Tensor] | None = None
) -> Path:
    """Write ``folder/name.safetensors`` (written to a temporary name first, then renamed)."""
    tensors = {k: _stored(v.detach()) for k, v in model.state_dict().items()}
    tensors.update({f"extra.{k}": _stored(v) for k, v in (extra or {}).items()})
    path = folder / f"{name}.safetensors"
    tmp = path.with_suffix(".tmp")
    save_file(tensors, str(tmp))
    tmp.replace(path)
    return path


def _stored(t: torch.Tensor) -> torch.Tensor:
    """Floating tensors are kept in half precision (half the size; CUS-Net's masks and
    classes are unchanged by it, docs/usseg.md)."""
    return (t.half() if t.is_floating_point() else t).contiguous()


def record_config(folder: Path, cfg: NetConfig, frames: Any) -> None:
    """Write ``config.json``: the networks' config and, when the frames' pixel spacing is known,
    the spacing of the networks' grid (what :func:`grid_spacing` reads back)."""
    doc: dict[str, Any] = {"config": cfg.to_dict()}
    if frames.spacing is not None:
        h, w = frames.images.shape[1:]
        sx, sy = frames.spacing
        doc["grid_spacing_mm"] = [sx * w / cfg.width, sy * h / cfg.height]
    (folder / "config.json").write_text(json.dumps(doc, indent=1) + "\n")


def grid_spacing(folder: Path) -> tuple[float, float] | None:
    """(x, y) mm per pixel of the networks' input grid, or None for weights that predate it."""
    value = json.loads((folder / "config.json").read_text()).get("grid_spacing_mm")
    if value is None:
        return None
    if not (isinstance(value, list) and len(value) == 2 and all(v > 0 for v in value)):
        raise DataError(f"{folder / 'config.json'}: grid_spacing_mm must be two positive numbers")
    return float(value[0]), float(value[1])


def load_config(folder: Path) -> NetConfig:
    path = folder / "config.json"
    if not path.is_file():
        raise DataError(f"{folder}: not a weights folder (no config.json)")
    try:
        return NetConfig.from_dict(json.loads(path.read_text())["config"])
    except (ValueError, KeyError, TypeError) as e:
        raise DataError(f"{path}: not a CUS-Net config ({e})") from None


def head_outputs(folder: Path, name: str, default: int) -> int:
    """How many logit maps part ``name``'s stored head gives (``default`` when there is no such
    file: :func:`load_part` then says so). Mixed networks trained before it also named
    cartilage give one."""
    path = folder / f"{name}.safetensors"
    try:
        with safe_open(str(path), "pt") as f:
            return f.get_slice("head.0.weight").get_shape()[0]
    except Exception:  # missing or unreadable: load_part reports it
        return default


def load_part(
    folder: Path, name: str, model: nn.Module, widen_head: bool = False
) -> dict[str, torch.Tensor]:
    """Load ``name`` into ``model``; return the extra tensors stored beside the weights.

    ``widen_head``: where the stored head gives fewer maps than the model's (a mixed network
    from before it named cartilage), each missing map starts as a copy of the first: a start
    for fine-tuning, never weights to segment with."""
    path = folder / f"{name}.safetensors"
    if not path.is_file():
        raise DataError(f"{path}: missing (train with 'ribpath train usseg')")
    try:
        tensors = load_file(str(path))
    except Exception as e:  # safetensors raises its own error types
        raise DataError(f"{path}: not a safetensors file ({e})") from None
    extra = {k[6:]: v for k, v in tensors.items() if k.startswith("extra.")}
    own = model.state_dict()
    state = {
        k: v.to(own[k].dtype) if k in own else v
        for k, v in tensors.items()
        if not k.startswith("extra.")
    }
    if widen_head:
        for k, v in state.items():
            if k.startswith("head.") and k in own and len(v) < len(own[k]):
                state[k] = v[:1].expand_as(own[k]).clone()
    try:
        model.load_state_dict(state)
    except RuntimeError as e:
        first = str(e).splitlines()[0]
        raise DataError(f"{path}: weights do not fit the config ({first})") from None
    return extra
