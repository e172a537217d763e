"""The CUS-Net parts as torch modules, in two sizes (``lite`` for CPUs, ``paper`` as published).

Coarse segmentation is segmentation-models-pytorch's DeepLabV3+; the classifier is a timm
backbone with its own global-average-pooling + linear head, so the class activation map (CAM,
Zhou et al.) is exact; the fine network is a DeepLabV3+ whose ASPP output is fused with the
classifier's high-level features and passed through CBAM (Woo et al.) before the decoder.
"""

from __future__ import annotations

import itertools
from dataclasses import asdict, dataclass

import segmentation_models_pytorch as smp
import timm
import torch
import torch.nn.functional as F
from segmentation_models_pytorch.base import SegmentationHead
from segmentation_models_pytorch.decoders.deeplabv3.decoder import DeepLabV3PlusDecoder
from segmentation_models_pytorch.encoders import get_encoder
from torch import nn

N_CLASSES = 5  # background, cartilage, rib, sternum, transition (the simulator's CLASSES)
UNET_CLASSES = 4  # per pixel: background, cartilage, rib, sternum (the mask values)


@dataclass(frozen=True)
class NetConfig:
    """Sizes of every part; saved beside the weights so a folder loads without guessing."""

    name: str
    width: int  # network input, pixels (frames are resized to it and masks back)
    height: int
    seg_encoder: str  # smp encoder of the coarse and fine DeepLabV3+ ("tu-" = from timm)
    classifier: str  # timm backbone of the classifier
    decoder_channels: int
    atrous_rates: tuple[int, int, int]
    unet_channels: tuple[int, ...]
    vae_width: int = 128  # the VAE works on cartilage masks at this size
    vae_height: int = 96
    latent: int = 32  # 2**5, the paper's choice

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> NetConfig:
        d = dict(d)
        d["atrous_rates"] = tuple(d["atrous_rates"])
        d["unet_channels"] = tuple(d["unet_channels"])
        return cls(**d)


CONFIGS = {
    "lite": NetConfig(
        "lite",
        192,
        144,
        "tu-mobilenetv3_small_050",
        "mobilenetv3_small_050",
        64,
        (2, 4, 6),
        (64, 32, 24, 16, 8),
    ),
    "paper": NetConfig(
        "paper",
        320,
        240,
        "tu-xception65",
        "legacy_xception",
        256,
        (6, 12, 18),
        (256, 128, 64, 32, 16),
    ),
}


def coarse_net(cfg: NetConfig) -> nn.Module:
    """DeepLabV3+ on the B-mode image -> one logit map of bone (any of the three bones)."""
    return smp.DeepLabV3Plus(
        cfg.seg_encoder,
        encoder_weights=None,
        in_channels=1,
        classes=1,
        decoder_channels=cfg.decoder_channels,
        decoder_atrous_rates=cfg.atrous_rates,
    )


def unet(cfg: NetConfig) -> nn.Module:
    """The plain U-Net baseline: per-pixel background / cartilage / rib / sternum."""
    return smp.Unet(
        cfg.seg_encoder,
        encoder_weights=None,
        in_channels=1,
        classes=UNET_CLASSES,
        decoder_channels=cfg.unet_channels,
    )


class Classifier(nn.Module):
    """Frame class from the B-mode image and the coarse mask (2 channels); GAP + linear head."""

    def __init__(self, cfg: NetConfig) -> None:
        super().__init__()
        self.backbone = timm.create_model(
            cfg.classifier, pretrained=False, in_chans=2, num_classes=0, global_pool=""
        )
        self.features = int(self.backbone.num_features)
        self.fc = nn.Linear(self.features, N_CLASSES)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Logits (B, 5) and the last feature maps (B, C, h, w) the CAM and the fine net use."""
        f = self.backbone.forward_features(x)
        return self.fc(f.mean((2, 3))), f

    def cam(self, features: torch.Tensor, cls: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
        """Class activation maps of classes ``cls`` (B,), upsampled to ``size``, in [0, 1]."""
        w = self.fc.weight[cls]  # (B, C)
        m = torch.relu(torch.einsum("bc,bchw->bhw", w, features))[:, None]
        m = F.interpolate(m, size=size, mode="bilinear", align_corners=False)
        return m / m.amax((2, 3), keepdim=True).clamp_min(1e-6)


class CBAM(nn.Module):
    """Convolutional block attention: channel attention, then spatial attention."""

    def __init__(self, channels: int, reduction: int = 8, kernel: int = 7) -> None:
        super().__init__()
        hidden = max(channels // reduction, 4)
        self.mlp = nn.Sequential(
            nn.Conv2d(channels, hidden, 1), nn.ReLU(), nn.Conv2d(hidden, channels, 1)
        )
        self.spatial = nn.Conv2d(2, 1, kernel, padding=kernel // 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        pooled = self.mlp(x.mean((2, 3), keepdim=True)) + self.mlp(x.amax((2, 3), keepdim=True))
        x = x * torch.sigmoid(pooled)
        s = torch.cat([x.mean(1, keepdim=True), x.amax(1, keepdim=True)], 1)
        return x * torch.sigmoid(self.spatial(s))


MIXED_OUTPUTS = 2  # the mixed network's logit maps: bone, and the cartilage among it


class FineNet(nn.Module):
    """DeepLabV3+ on B-mode + CAM; ASPP output fused with the classifier's features, CBAM.

    ``outputs`` logit maps: 1 for the cartilage network (cartilage); 2 for the mixed network
    (bone, and which of it is cartilage: a transition frame shows both)."""

    def __init__(self, cfg: NetConfig, classifier_features: int, outputs: int = 1) -> None:
        super().__init__()
        dc = cfg.decoder_channels
        self.encoder = get_encoder(cfg.seg_encoder, in_channels=2, depth=5, output_stride=16)
        self.decoder = DeepLabV3PlusDecoder(
            self.encoder.out_channels, 5, dc, cfg.atrous_rates, 16, True, 0.5
        )
        self.fuse = nn.Sequential(
            nn.Conv2d(dc + classifier_features, dc, 1, bias=False), nn.BatchNorm2d(dc), nn.ReLU()
        )
        self.cbam = CBAM(dc)
        self.head = SegmentationHead(dc, outputs, upsampling=4)

    def forward(self, x: torch.Tensor, classifier_features: torch.Tensor) -> torch.Tensor:
        feats = self.encoder(x)
        a = self.decoder.aspp(feats[-1])
        c = F.interpolate(classifier_features, size=a.shape[-2:], mode="bilinear")
        a = self.decoder.up(self.cbam(self.fuse(torch.cat([a, c], 1))))
        low = self.decoder.block1(feats[2])
        return self.head(self.decoder.block2(torch.cat([a, low], 1)))


class MaskVAE(nn.Module):
    """A convolutional VAE of cartilage masks (Painchaud et al.'s shape prior), latent 32."""

    def __init__(self, cfg: NetConfig, width: int = 16) -> None:
        super().__init__()
        chans = [1, width, 2 * width, 4 * width, 4 * width]
        down: list[nn.Module] = []
        up: list[nn.Module] = []
        for a, b in itertools.pairwise(chans):
            down += [nn.Conv2d(a, b, 4, 2, 1), nn.BatchNorm2d(b), nn.LeakyReLU(0.2)]
        for a, b in zip(chans[:0:-1], chans[-2::-1], strict=True):
            up += [nn.ConvTranspose2d(a, b, 4, 2, 1)]
            up += [nn.BatchNorm2d(b), nn.LeakyReLU(0.2)] if b != 1 else []
        self.grid = (chans[-1], cfg.vae_height // 16, cfg.vae_width // 16)
        flat = chans[-1] * self.grid[1] * self.grid[2]
        self.down = nn.Sequential(*down)
        self.mu = nn.Linear(flat, cfg.latent)
        self.logvar = nn.Linear(flat, cfg.latent)
        self.expand = nn.Linear(cfg.latent, flat)
        self.up = nn.Sequential(*up)

    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.down(x).flatten(1)
        return self.mu(h), self.logvar(h)

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """Logits of the mask (B, 1, vae_height, vae_width)."""
        return self.up(torch.relu(self.expand(z)).view(-1, *self.grid))

    def forward(self, x: torch.Tensor, generator: torch.Generator | None = None) -> tuple:
        mu, logvar = self.encode(x)
        eps = torch.randn(mu.shape, generator=generator, dtype=mu.dtype)
        return self.decode(mu + eps * torch.exp(0.5 * logvar)), mu, logvar
