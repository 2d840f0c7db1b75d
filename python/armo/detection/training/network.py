"""The default detector's network (PyTorch; training only — inference runs the exported ONNX).

A small fully convolutional encoder–decoder of depthwise-separable blocks (MobileNet-style) with
two heads at stride 4, as the paper's HRNet has a keypoint and a segmentation head:

    grey image → stem (3×3, stride 2) → stride 4: 32 ch → stride 8: 64 → stride 16: 96
                                        ↖ + up ← 64 ↖ + up ←────────────┘
    stride-4 features (32 ch) → 1×1 → K heatmaps (sigmoid, [0, 1]); → 1×1 → 4 class logits

Fully convolutional, so it trains on crops around the mouse and runs on whole 640×480 frames
(any size that is a multiple of 16). About 0.36 GFLOP (180 M multiply-adds) per 640×480
frame: sized so that inference and decoding reach 60 frames/s on 2 CPU cores.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

__all__ = ["DetectorNet", "STRIDE", "SIZE_MULTIPLE"]

STRIDE = 4
SIZE_MULTIPLE = 16


class SeparableBlock(nn.Module):
    """3×3 depthwise + 1×1 pointwise convolution, batch norm, ReLU; residual when shapes match."""

    def __init__(self, c_in: int, c_out: int, stride: int = 1) -> None:
        super().__init__()
        self.depthwise = nn.Conv2d(c_in, c_in, 3, stride=stride, padding=1, groups=c_in, bias=False)
        self.bn1 = nn.BatchNorm2d(c_in)
        self.pointwise = nn.Conv2d(c_in, c_out, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(c_out)
        self.residual = stride == 1 and c_in == c_out

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.bn1(self.depthwise(x)))
        y = self.bn2(self.pointwise(y))
        return F.relu(y + x if self.residual else y)


class DetectorNet(nn.Module):
    """Keypoint heatmaps and segmentation logits from a grey image (see the module docs)."""

    def __init__(self, n_keypoints: int, n_classes: int = 4, widths: tuple[int, int, int, int] = (16, 32, 64, 96)) -> None:
        super().__init__()
        w0, w1, w2, w3 = widths
        self.stem = nn.Sequential(nn.Conv2d(1, w0, 3, stride=2, padding=1, bias=False), nn.BatchNorm2d(w0), nn.ReLU())
        self.level1 = nn.Sequential(SeparableBlock(w0, w1, 2), SeparableBlock(w1, w1))
        self.level2 = nn.Sequential(SeparableBlock(w1, w2, 2), SeparableBlock(w2, w2))
        self.level3 = nn.Sequential(SeparableBlock(w2, w3, 2), SeparableBlock(w3, w3))
        self.lateral3 = nn.Conv2d(w3, w2, 1)
        self.up2 = SeparableBlock(w2, w2)
        self.lateral2 = nn.Conv2d(w2, w1, 1)
        self.up1 = SeparableBlock(w1, w1)
        self.keypoint_head = nn.Conv2d(w1, n_keypoints, 1)
        self.segmentation_head = nn.Conv2d(w1, n_classes, 1)
        nn.init.constant_(self.keypoint_head.bias, -4.0)  # heatmaps start near 0

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        heatmap_logits, segmentation = self.heatmap_logits(image)
        return torch.sigmoid(heatmap_logits), segmentation

    def heatmap_logits(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Like forward, but the heatmaps before the sigmoid (for a numerically stable loss)."""
        s4 = self.level1(self.stem(image))
        s8 = self.level2(s4)
        s16 = self.level3(s8)
        u8 = self.up2(s8 + F.interpolate(self.lateral3(s16), scale_factor=2.0, mode="bilinear", align_corners=False))
        u4 = self.up1(s4 + F.interpolate(self.lateral2(u8), scale_factor=2.0, mode="bilinear", align_corners=False))
        return self.keypoint_head(u4), self.segmentation_head(u4)
