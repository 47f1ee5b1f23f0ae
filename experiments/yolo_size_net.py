"""A network of YOLOv8n's size and layout (random weights) for the latency comparison.

Ultralytics is not a dependency (AGPL-3.0, pulls torchvision and GUI OpenCV) and no weights may be
downloaded, so this rebuilds YOLOv8n's layers from its published configuration (width 0.25,
depth 0.33: Conv/C2f/SPPF backbone, PAN neck, decoupled head with DFL, 80 classes) to time an
ONNX graph of the same size (about 3.2 M parameters, 8.7 GFLOPs at 640x640). Box decoding and
NMS are not included, so the figure is a lower bound for a real YOLOv8n.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn


class Conv(nn.Sequential):
    def __init__(self, c1: int, c2: int, k: int = 1, s: int = 1) -> None:
        super().__init__(nn.Conv2d(c1, c2, k, s, k // 2, bias=False), nn.BatchNorm2d(c2), nn.SiLU())


class Bottleneck(nn.Module):
    def __init__(self, c: int, shortcut: bool) -> None:
        super().__init__()
        self.cv1, self.cv2, self.add = Conv(c, c, 3), Conv(c, c, 3), shortcut

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.cv2(self.cv1(x))
        return x + y if self.add else y


class C2f(nn.Module):
    def __init__(self, c1: int, c2: int, n: int, shortcut: bool) -> None:
        super().__init__()
        self.c = c2 // 2
        self.cv1 = Conv(c1, 2 * self.c)
        self.cv2 = Conv((2 + n) * self.c, c2)
        self.m = nn.ModuleList(Bottleneck(self.c, shortcut) for _ in range(n))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = list(self.cv1(x).chunk(2, 1))
        for m in self.m:
            y.append(m(y[-1]))
        return self.cv2(torch.cat(y, 1))


class SPPF(nn.Module):
    def __init__(self, c1: int, c2: int) -> None:
        super().__init__()
        self.cv1, self.cv2 = Conv(c1, c1 // 2), Conv(c1 * 2, c2)
        self.m = nn.MaxPool2d(5, 1, 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.cv1(x)
        y1 = self.m(x)
        y2 = self.m(y1)
        return self.cv2(torch.cat([x, y1, y2, self.m(y2)], 1))


class YOLOv8nSize(nn.Module):
    def __init__(self, nc: int = 80, reg_max: int = 16) -> None:
        super().__init__()
        self.b0 = nn.Sequential(
            Conv(3, 16, 3, 2), Conv(16, 32, 3, 2), C2f(32, 32, 1, True), Conv(32, 64, 3, 2), C2f(64, 64, 2, True)
        )
        self.b1 = nn.Sequential(Conv(64, 128, 3, 2), C2f(128, 128, 2, True))
        self.b2 = nn.Sequential(Conv(128, 256, 3, 2), C2f(256, 256, 1, True), SPPF(256, 256))
        self.up = nn.Upsample(scale_factor=2, mode="nearest")
        self.h1 = C2f(384, 128, 1, False)
        self.h2 = C2f(192, 64, 1, False)
        self.d1, self.h3 = Conv(64, 64, 3, 2), C2f(192, 128, 1, False)
        self.d2, self.h4 = Conv(128, 128, 3, 2), C2f(384, 256, 1, False)
        c2, c3 = 64, 80
        self.box = nn.ModuleList(
            nn.Sequential(Conv(c, c2, 3), Conv(c2, c2, 3), nn.Conv2d(c2, 4 * reg_max, 1)) for c in (64, 128, 256)
        )
        self.cls = nn.ModuleList(
            nn.Sequential(Conv(c, c3, 3), Conv(c3, c3, 3), nn.Conv2d(c3, nc, 1)) for c in (64, 128, 256)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        p3 = self.b0(x)
        p4 = self.b1(p3)
        p5 = self.b2(p4)
        t4 = self.h1(torch.cat([self.up(p5), p4], 1))
        o3 = self.h2(torch.cat([self.up(t4), p3], 1))
        o4 = self.h3(torch.cat([self.d1(o3), t4], 1))
        o5 = self.h4(torch.cat([self.d2(o4), p5], 1))
        outs = [torch.cat([b(o), c(o)], 1).flatten(2) for o, b, c in zip((o3, o4, o5), self.box, self.cls, strict=True)]
        return torch.cat(outs, 2)


def export_yolov8n_size(path: Path) -> tuple[Path, int]:
    """Export (once) and return the ONNX path and the parameter count."""
    net = YOLOv8nSize().eval()
    n = sum(p.numel() for p in net.parameters())
    if not path.is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.onnx.export(
            net,
            (torch.zeros(1, 3, 640, 640),),
            str(path),
            input_names=["images"],
            output_names=["out"],
            dynamic_axes={"images": {2: "h", 3: "w"}},
            opset_version=17,
            dynamo=False,
        )
    return path, n
