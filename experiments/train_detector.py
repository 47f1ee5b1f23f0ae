"""Train the learned heatmap detector and export it to ONNX (needs the ``train`` extra).

    pip install -e ".[train]"
    python experiments/detector_data.py --n 48000 --seed 1000       # training crops
    python experiments/train_detector.py --iters 4000                 # -> autonav/models/heatmap_v1.onnx

The shipped models were made in four stages, each starting from the last one's weights
(``experiments/out/detector/heatmap_stage*.pt``; logs ``train_stage*.log`` there):

    D=experiments/out/detector
    # 1. pixel-space crops
    python experiments/detector_data.py --n 48000 --seed 1000 --out $D/crops.npz
    python experiments/train_detector.py --iters 4000 --out /tmp/s1/heatmap_v1.onnx      # -> stage1.pt
    # 2. helix-heavy pixel-space crops
    python experiments/detector_data.py --n 24000 --seed 2000 --helix-frac 0.8 --out $D/crops_helix.npz
    python experiments/train_detector.py --init $D/heatmap_stage1.pt --data $D/crops.npz $D/crops_helix.npz \
        --iters 2000 --out autonav/models/heatmap_v1.onnx                                 # -> stage2.pt
    # 3. helices rendered by the simulator's camera (experiments/detector_data_sim.py, seeds 7000+)
    python experiments/detector_data_sim.py --n 16000 --out $D/crops_sim.npz
    python experiments/train_detector.py --init $D/heatmap_stage2.pt \
        --data $D/crops_sim.npz $D/crops_helix.npz $D/crops.npz --mix 0.45 0.3 0.25 \
        --iters 1500 --lr 1e-3 --seed 3 --out /tmp/s3/heatmap_v1.onnx                     # -> stage3.pt
    # 4. thin helices, DS-heavy (seeds 8000+)
    python experiments/detector_data_sim.py --n 16000 --seed 8000 --ds-frac 0.6 --max-diameter-px 8 \
        --out $D/crops_sim_thin.npz
    python experiments/train_detector.py --init $D/heatmap_stage3.pt \
        --data $D/crops_sim_thin.npz $D/crops_sim.npz $D/crops_helix.npz $D/crops.npz --mix 0.35 0.25 0.2 0.2 \
        --iters 2500 --lr 7e-4 --seed 4 --out autonav/models/heatmap_helix_v1.onnx

Stage 2's net is the default model (``heatmap_v1.onnx``); stage 4's (``heatmap_helix_v1.onnx``)
is used for helices: it is better on them and worse on beads.

Each run also writes its weights to ``$D/<out stem>.pt``; copy them to ``heatmap_stageN.pt``.

The net (about 45k parameters) is fully convolutional: stride-2 output with two channels,

- channel 0: location logits; a softmax over a window gives the sub-pixel centre (DSNT),
- channel 1: presence logits per cell (CenterNet-style), trained with robot-free crops and
  distractors (fiducials, wires, clips, subtraction ghosts), so an empty frame says "none".

The per-image mean/std normalisation is part of the graph (it absorbs brightness-control
gain jumps). Decoding (argmax of presence, then a local soft-argmax of the location logits)
is in numpy, in :mod:`autonav.perception.learned`. Training uses only the seeded synthetic
crops made here; no weights are downloaded.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

STRIDE = 2


def block(cin: int, cout: int, stride: int = 1, dil: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, stride=stride, padding=dil, dilation=dil, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


class HeatNet(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.s1 = nn.Sequential(block(1, 16, 2), block(16, 16))
        self.s2 = nn.Sequential(block(16, 32, 2), block(32, 32), block(32, 32, dil=2), block(32, 32, dil=4))
        self.fuse = block(48, 24)
        self.head = nn.Conv2d(24, 2, 1)

    def forward(self, img_u8: torch.Tensor) -> torch.Tensor:
        x = img_u8 / 255.0
        mean = x.mean(dim=(2, 3), keepdim=True)
        std = x.std(dim=(2, 3), keepdim=True)
        x = (x - mean) / (std + 0.02)
        a = self.s1(x)
        b = self.s2(a)
        b = F.interpolate(b, size=a.shape[2:], mode="bilinear", align_corners=False)
        return self.head(self.fuse(torch.cat([a, b], dim=1)))


def cell_grid(h: int, w: int) -> tuple[torch.Tensor, torch.Tensor]:
    # Output cell (i, j) covers input pixels STRIDE*j .. STRIDE*j + STRIDE - 1; its centre in px:
    ys = torch.arange(h, dtype=torch.float32) * STRIDE + (STRIDE - 1) / 2
    xs = torch.arange(w, dtype=torch.float32) * STRIDE + (STRIDE - 1) / 2
    return ys, xs


def losses(out: torch.Tensor, centers: torch.Tensor, presence: torch.Tensor) -> tuple[torch.Tensor, dict[str, float]]:
    n, _, h, w = out.shape
    ys, xs = cell_grid(h, w)
    loc, pres = out[:, 0], out[:, 1]
    pos = presence > 0.5
    c = torch.nan_to_num(centers)
    d2 = (xs[None, None, :] - c[:, 0, None, None]) ** 2 + (ys[None, :, None] - c[:, 1, None, None]) ** 2
    sig = float(STRIDE)
    g = torch.exp(-d2 / (2 * sig * sig))
    # Presence map: Gaussian bump at the robot, zero elsewhere and on robot-free crops.
    tgt = torch.where(pos[:, None, None], g, torch.zeros_like(g))
    wts = 1.0 + 20.0 * tgt
    l_pres = F.binary_cross_entropy_with_logits(pres, tgt, weight=wts)
    # Frame-level presence: the max cell must say yes/no.
    l_frame = F.binary_cross_entropy_with_logits(pres.flatten(1).max(dim=1).values, presence)
    l_loc = torch.zeros(())
    l_xy = torch.zeros(())
    if pos.any():
        lp = loc[pos].flatten(1)
        gp = g[pos].flatten(1)
        gp = gp / gp.sum(dim=1, keepdim=True)
        l_loc = -(gp * F.log_softmax(lp, dim=1)).sum(dim=1).mean()
        # Sub-pixel loss on the decoder used at inference: a soft-argmax in a 7x7-cell window
        # around the centre cell (jittered by one cell, as the argmax may be).
        cp = c[pos]
        jit = torch.randint(-1, 2, cp.shape)
        ci = (cp[:, 1] / STRIDE).floor().long().clamp(0, h - 1) + jit[:, 1]
        cj = (cp[:, 0] / STRIDE).floor().long().clamp(0, w - 1) + jit[:, 0]
        ii = torch.arange(h)[None, :, None]
        jj = torch.arange(w)[None, None, :]
        inside = ((ii - ci[:, None, None]).abs() <= 3) & ((jj - cj[:, None, None]).abs() <= 3)
        lw = loc[pos].masked_fill(~inside, -1e4).flatten(1)
        p = F.softmax(lw, dim=1).view(-1, h, w)
        ex = (p.sum(dim=1) * xs).sum(dim=1)
        ey = (p.sum(dim=2) * ys).sum(dim=1)
        l_xy = F.smooth_l1_loss(torch.stack([ex, ey], 1), cp, beta=0.5)
    total = l_pres + 0.5 * l_frame + 0.3 * l_loc + 2.0 * l_xy
    return total, {
        "pres": float(l_pres.detach()),
        "frame": float(l_frame.detach()),
        "loc": float(l_loc.detach()),
        "xy_px": float(l_xy.detach()),
    }


def augment(imgs: np.ndarray, centers: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Random flips and quarter turns (the centre is transformed with the image)."""
    out = imgs.copy()
    c = centers.copy()
    size = imgs.shape[-1]
    for i in range(len(out)):
        k = int(rng.integers(0, 4))
        x, y = c[i]
        for _ in range(k):  # np.rot90 turns counter-clockwise: (x, y) -> (y, size-1-x)
            x, y = y, size - 1 - x
        im = np.rot90(out[i], k)
        if rng.random() < 0.5:
            im = im[:, ::-1]
            x = size - 1 - x
        out[i] = im
        c[i] = (x, y)
    return out, c


def load_onnx_weights(net: HeatNet, path: Path) -> None:
    """Start from a shipped ONNX model: its convolutions carry their batch norms folded in.

    Each conv gets the folded kernel and each batch norm becomes the identity plus the folded
    bias (mean 0, variance 1 - eps, scale 1), so the net in eval mode computes what the ONNX
    file does; training then re-learns the statistics.
    """
    import onnx
    from onnx import numpy_helper

    model = onnx.load(str(path))
    init = {t.name: numpy_helper.to_array(t) for t in model.graph.initializer}
    convs = [n for n in model.graph.node if n.op_type == "Conv"]
    blocks = [m for m in net.modules() if isinstance(m, nn.Sequential) and isinstance(m[0], nn.Conv2d)]
    if len(convs) != len(blocks) + 1:
        raise SystemExit(f"{path}: {len(convs)} convolutions, the net has {len(blocks) + 1}")
    with torch.no_grad():
        for node, blk in zip(convs[:-1], blocks, strict=True):
            conv, bn = blk[0], blk[1]
            w, b = init[node.input[1]], init[node.input[2]]
            conv.weight.copy_(torch.from_numpy(w))
            bn.weight.fill_(1.0)
            bn.bias.copy_(torch.from_numpy(b))
            bn.running_mean.zero_()
            bn.running_var.fill_(1.0 - bn.eps)
        net.head.weight.copy_(torch.from_numpy(init[convs[-1].input[1]]))
        net.head.bias.copy_(torch.from_numpy(init[convs[-1].input[2]]))


def export_onnx(net: HeatNet, path: Path) -> None:
    """Export for onnxruntime: uint8-valued float input (n, 1, h, w), any n, h, w."""
    net.eval()
    path.parent.mkdir(parents=True, exist_ok=True)
    dummy = torch.zeros(1, 1, 96, 96)
    torch.onnx.export(
        net,
        (dummy,),
        str(path),
        input_names=["image_u8"],
        output_names=["logits"],
        # A dynamic batch lets the detector run its test-time views in one call.
        dynamic_axes={"image_u8": {0: "n", 2: "h", 3: "w"}, "logits": {0: "n", 2: "h2", 3: "w2"}},
        opset_version=17,
        dynamo=False,
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, nargs="+", default=[Path("experiments/out/detector/crops.npz")])
    ap.add_argument(
        "--init", type=Path, default=None, help="start from these weights (fine-tuning): a .pt state or a shipped .onnx"
    )
    ap.add_argument("--iters", type=int, default=4000)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--lr", type=float, default=3e-3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("autonav/models/heatmap_v1.onnx"))
    ap.add_argument(
        "--mix",
        type=float,
        nargs="+",
        default=None,
        help="sampling weight per --data file (default: uniform over all crops); with it, the first "
        "500 crops of every file (a tenth of a smaller one) are the validation set",
    )
    a = ap.parse_args()
    torch.manual_seed(a.seed)
    torch.set_num_threads(a.threads)
    rng = np.random.default_rng(a.seed)
    parts = [np.load(p) for p in a.data]
    if a.mix is None:
        imgs = np.concatenate([d["images"] for d in parts])
        centers = np.concatenate([d["centers_px"] for d in parts])
        presence = np.concatenate([d["presence"] for d in parts])
        n_val = 1000
        vi, vc, vp = imgs[:n_val], centers[:n_val], presence[:n_val]
        ti, tc, tp = imgs[n_val:], centers[n_val:], presence[n_val:]
        weights = np.full(len(ti), 1.0 / len(ti))
    else:
        if len(a.mix) != len(parts) or min(a.mix) < 0 or sum(a.mix) <= 0:
            ap.error("--mix needs one non-negative weight per --data file")
        # The first 500 crops of each file (a tenth of a smaller file) validate.
        nv = [min(500, len(d["presence"]) // 10) for d in parts]
        vi = np.concatenate([d["images"][:k] for d, k in zip(parts, nv, strict=True)])
        vc = np.concatenate([d["centers_px"][:k] for d, k in zip(parts, nv, strict=True)])
        vp = np.concatenate([d["presence"][:k] for d, k in zip(parts, nv, strict=True)])
        ti = np.concatenate([d["images"][k:] for d, k in zip(parts, nv, strict=True)])
        tc = np.concatenate([d["centers_px"][k:] for d, k in zip(parts, nv, strict=True)])
        tp = np.concatenate([d["presence"][k:] for d, k in zip(parts, nv, strict=True)])
        sizes = [len(d["presence"]) - k for d, k in zip(parts, nv, strict=True)]
        weights = np.concatenate([np.full(n, w / n) for n, w in zip(sizes, a.mix, strict=True)])
        weights /= weights.sum()
    net = HeatNet()
    if a.init is not None and a.init.suffix == ".onnx":
        load_onnx_weights(net, a.init)
    elif a.init is not None:
        net.load_state_dict(torch.load(a.init))
    opt = torch.optim.AdamW(net.parameters(), lr=a.lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=a.lr, total_steps=a.iters, pct_start=0.1)
    t0 = time.time()
    log = []
    for it in range(a.iters):
        idx = rng.integers(0, len(ti), a.batch) if a.mix is None else rng.choice(len(ti), a.batch, p=weights)
        bi, bc = augment(ti[idx], tc[idx], rng)
        x = torch.from_numpy(bi[:, None].astype(np.float32))
        net.train()
        loss, parts = losses(net(x), torch.from_numpy(bc), torch.from_numpy(tp[idx]))
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        if it % 100 == 0 or it == a.iters - 1:
            net.eval()
            with torch.no_grad():
                vo = net(torch.from_numpy(vi[:, None].astype(np.float32)))
                vl, vparts = losses(vo, torch.from_numpy(vc), torch.from_numpy(vp))
            rec = {"iter": it, "s": round(time.time() - t0, 1), "train": parts, "val": vparts}
            log.append(rec)
            print(json.dumps(rec), flush=True)
    export_onnx(net, a.out)
    n_params = sum(p.numel() for p in net.parameters())
    meta = {
        "params": n_params,
        "stride": STRIDE,
        "iters": a.iters,
        "batch": a.batch,
        "train_seconds": round(time.time() - t0, 1),
        "data": [str(p) for p in a.data],
        "mix": a.mix,
        "init": None if a.init is None else str(a.init),
        "final": log[-1],
    }
    a.out.with_suffix(".json").write_text(json.dumps(meta, indent=2) + "\n")
    torch.save(net.state_dict(), Path("experiments/out/detector") / (a.out.stem + ".pt"))
    print(json.dumps({"params": n_params, "onnx_bytes": a.out.stat().st_size, "seconds": round(time.time() - t0, 1)}))


if __name__ == "__main__":
    main()
