#!/usr/bin/env python3
"""Trains the project's LEGO brick detector and exports it as a YOLOv5-layout ONNX model.

The data set comes from the project's own renderer (hw_mocks/examples/render_dataset.rs):
frames rendered at 640x480 from random viewpoints of the shipped scenes with randomised
colours, obstacles, ground, light and noise, letterboxed to 256x256 exactly as the Rust
detector letterboxes. See docs/perception.md for the whole procedure and the figures.

    bash models/rebuild.sh        # renders the data, pins the environment, runs this script

Reproducible: a fixed seed for torch and numpy, a fixed number of epochs (the one-cycle
schedule runs to its end), deterministic torch algorithms, a fixed thread count, no data
loader workers, and an export without timestamps. On the same CPU type and thread count the
output is bit for bit the same; see models/rebuild.sh for the tolerance elsewhere.
This is AOD's own code (Apache-2.0) and imports nothing from Ultralytics.

The network ("tiny-yolo-lego"): six 3x3 conv + BN + SiLU layers to stride 8, one 1x1 head
with one anchor (16x16 px) per cell, YOLOv5's box parametrisation (xy = 2s - 0.5 + grid,
wh = (2s)^2 * anchor) decoded inside the graph, so the output is [1, 1024, 6] rows
(cx, cy, w, h, obj, cls) in input pixels with sigmoids applied, like a YOLOv5 export.
Metadata: names, stride, imgsz (ultralytics keys).

Loss (YOLOv5-like): 1 - CIoU on the cell holding the box centre and its two nearest
neighbours; objectness BCE on every cell, the target on assigned cells being IoU x v where
v = min(1, visible_fraction / 0.7) (the brick's unoccluded share), so the confidence falls as
the obstacle hides the brick; class BCE on assigned cells. Bricks less than 15 % visible are
not labelled. Training runs on random 128x128 crops (stride-aligned) for speed.
"""

import argparse
import math
import time

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

STRIDE = 8
ANCHOR = 16.0
SIZE = 256
MIN_VISIBLE = 0.15


def load(dirname):
    import csv

    rows = list(csv.DictReader(open(f"{dirname}/labels.csv")))
    images = np.fromfile(f"{dirname}/images.u8", dtype=np.uint8).reshape(len(rows), SIZE, SIZE, 3)
    boxes = np.zeros((len(rows), 4), np.float32)
    vis = np.zeros(len(rows), np.float32)
    for i, r in enumerate(rows):
        vis[i] = float(r["visible_fraction"])
        boxes[i] = [float(r[k]) for k in ("vx0", "vy0", "vx1", "vy1")]
    has = (vis >= MIN_VISIBLE) & ((boxes[:, 2] - boxes[:, 0]) >= 2) & ((boxes[:, 3] - boxes[:, 1]) >= 2)
    return images, boxes, vis, has, rows


def conv(cin, cout, s=1, d=1):
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, s, padding=d, dilation=d, bias=False),
        nn.BatchNorm2d(cout),
        nn.SiLU(),
    )


class Net(nn.Module):
    def __init__(self):
        super().__init__()
        self.body = nn.Sequential(
            conv(3, 16, 2),
            conv(16, 32, 2),
            conv(32, 32),
            conv(32, 64, 2),
            conv(64, 64),
            conv(64, 64, d=2),
        )
        self.head = nn.Conv2d(64, 6, 1)
        with torch.no_grad():
            self.head.bias.zero_()
            self.head.bias[4] = -4.0  # objectness prior (most cells are empty)

    def forward(self, x):
        return self.head(self.body(x))  # [B, 6, H/8, W/8] raw


def decode(raw):
    """Raw head output -> [B, N, 6] (cx, cy, w, h, obj, cls) in input pixels."""
    b, _, h, w = raw.shape
    s = raw.sigmoid()
    gy, gx = torch.meshgrid(torch.arange(h, dtype=s.dtype), torch.arange(w, dtype=s.dtype), indexing="ij")
    cx = (s[:, 0] * 2 - 0.5 + gx) * STRIDE
    cy = (s[:, 1] * 2 - 0.5 + gy) * STRIDE
    bw = (s[:, 2] * 2) ** 2 * ANCHOR
    bh = (s[:, 3] * 2) ** 2 * ANCHOR
    out = torch.stack([cx, cy, bw, bh, s[:, 4], s[:, 5]], dim=-1)
    return out.reshape(b, h * w, 6)


class Export(nn.Module):
    def __init__(self, net):
        super().__init__()
        self.net = net

    def forward(self, images):
        return decode(self.net(images))


def ciou(p, t):
    """p, t: [..., 4] cx, cy, w, h."""
    px0, py0, px1, py1 = p[..., 0] - p[..., 2] / 2, p[..., 1] - p[..., 3] / 2, p[..., 0] + p[..., 2] / 2, p[..., 1] + p[..., 3] / 2
    tx0, ty0, tx1, ty1 = t[..., 0] - t[..., 2] / 2, t[..., 1] - t[..., 3] / 2, t[..., 0] + t[..., 2] / 2, t[..., 1] + t[..., 3] / 2
    iw = (torch.min(px1, tx1) - torch.max(px0, tx0)).clamp(0)
    ih = (torch.min(py1, ty1) - torch.max(py0, ty0)).clamp(0)
    inter = iw * ih
    union = p[..., 2] * p[..., 3] + t[..., 2] * t[..., 3] - inter + 1e-7
    iou = inter / union
    cw = torch.max(px1, tx1) - torch.min(px0, tx0)
    ch = torch.max(py1, ty1) - torch.min(py0, ty0)
    c2 = cw ** 2 + ch ** 2 + 1e-7
    rho2 = (p[..., 0] - t[..., 0]) ** 2 + (p[..., 1] - t[..., 1]) ** 2
    v = (4 / math.pi ** 2) * (torch.atan(t[..., 2] / (t[..., 3] + 1e-7)) - torch.atan(p[..., 2] / (p[..., 3] + 1e-7))) ** 2
    with torch.no_grad():
        alpha = v / (v - iou + 1 + 1e-7)
    return iou - (rho2 / c2 + v * alpha), iou


def batch_targets(boxes, vis, has, offx, offy, gh, gw):
    """Assigned cells: the centre cell and its two nearest neighbours (YOLOv5's rule)."""
    idx, cells, tbox, tvis = [], [], [], []
    for i in range(len(boxes)):
        if not has[i]:
            continue
        x0, y0, x1, y1 = boxes[i]
        cx, cy = (x0 + x1) / 2 - offx[i], (y0 + y1) / 2 - offy[i]
        w, h = x1 - x0, y1 - y0
        if not (0 <= cx < gw * STRIDE and 0 <= cy < gh * STRIDE):
            continue
        gx, gy = cx / STRIDE, cy / STRIDE
        ix, iy = int(gx), int(gy)
        cand = [(ix, iy)]
        cand.append((ix - 1, iy) if gx - ix < 0.5 else (ix + 1, iy))
        cand.append((ix, iy - 1) if gy - iy < 0.5 else (ix, iy + 1))
        for (a, b) in cand:
            if 0 <= a < gw and 0 <= b < gh:
                idx.append(i)
                cells.append(b * gw + a)
                tbox.append([cx, cy, w, h])
                tvis.append(min(1.0, vis[i] / 0.7))
    return (
        torch.tensor(idx, dtype=torch.long),
        torch.tensor(cells, dtype=torch.long),
        torch.tensor(tbox, dtype=torch.float32).reshape(-1, 4),
        torch.tensor(tvis, dtype=torch.float32),
    )


def loss_fn(raw, idx, cells, tbox, tvis):
    out = decode(raw)  # [B, N, 6]
    obj_t = torch.zeros(out.shape[:2])
    lbox = torch.tensor(0.0)
    lcls = torch.tensor(0.0)
    if len(idx):
        p = out[idx, cells]
        c, iou = ciou(p[:, :4], tbox)
        lbox = (1 - c).mean()
        obj_t[idx, cells] = iou.detach().clamp(0) * tvis
        lcls = F.binary_cross_entropy(p[:, 5].clamp(1e-6, 1 - 1e-6), torch.ones_like(p[:, 5]))
    lobj = F.binary_cross_entropy(out[..., 4].clamp(1e-6, 1 - 1e-6), obj_t)
    return 0.05 * lbox + 1.0 * lobj * 4.0 + 0.5 * lcls, (lbox.item(), lobj.item(), lcls.item())


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True)
    ap.add_argument("--out", default="models/lego_brick.onnx")
    ap.add_argument("--epochs", type=int, default=8)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--crop", type=int, default=128)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--name", default="lego_brick", help="the class's name in the model's metadata")
    ap.add_argument(
        "--description",
        default="AOD tiny-yolo-lego: 2x2 LEGO brick detector trained on the project's renderer (YOLOv5 output layout)",
    )
    ap.add_argument("--limit", type=int, default=0, help="use only the first N frames (quick determinism checks)")
    args = ap.parse_args()
    # Determinism: seeded generators, deterministic kernels, a fixed thread count (a CPU
    # reduction's order depends on how the work is split).
    torch.manual_seed(args.seed)
    np.random.seed(args.seed)
    torch.set_num_threads(args.threads)
    torch.set_num_interop_threads(1)
    torch.use_deterministic_algorithms(True)

    images, boxes, vis, has, _ = load(args.data)
    if args.limit:
        images, boxes, vis, has = images[:args.limit], boxes[:args.limit], vis[:args.limit], has[:args.limit]
    print(f"train {len(images)} images ({has.sum()} labelled), torch {torch.__version__}, {args.threads} threads")
    net = Net()
    opt = torch.optim.AdamW(net.parameters(), lr=3e-3, weight_decay=1e-4)
    steps_per_epoch = len(images) // args.batch
    total = steps_per_epoch * args.epochs
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=3e-3, total_steps=total, pct_start=0.1)
    start = time.time()
    c = args.crop
    for epoch in range(args.epochs):
        net.train()
        perm = np.random.permutation(len(images))
        acc = np.zeros(3)
        for bi in range(steps_per_epoch):
            sel = perm[bi * args.batch:(bi + 1) * args.batch]
            # Crops biased towards the brick half of the time, stride-aligned.
            offx = np.zeros(len(sel), np.int64)
            offy = np.zeros(len(sel), np.int64)
            for k, i in enumerate(sel):
                if has[i] and np.random.rand() < 0.6:
                    cx = (boxes[i, 0] + boxes[i, 2]) / 2
                    cy = (boxes[i, 1] + boxes[i, 3]) / 2
                    ox = int(np.clip(cx - np.random.uniform(16, c - 16), 0, SIZE - c))
                    oy = int(np.clip(cy - np.random.uniform(16, c - 16), 0, SIZE - c))
                else:
                    ox = np.random.randint(0, SIZE - c + 1)
                    oy = np.random.randint(0, SIZE - c + 1)
                offx[k] = ox // STRIDE * STRIDE
                offy[k] = oy // STRIDE * STRIDE
            batch = np.stack([images[i, oy:oy + c, ox:ox + c] for i, ox, oy in zip(sel, offx, offy)])
            x = torch.from_numpy(batch).permute(0, 3, 1, 2).float() / 255.0
            # Photometric jitter.
            x = (x * torch.empty(len(sel), 1, 1, 1).uniform_(0.8, 1.2) + torch.empty(len(sel), 1, 1, 1).uniform_(-0.08, 0.08)).clamp(0, 1)
            t = batch_targets(boxes[sel], vis[sel], has[sel], offx, offy, c // STRIDE, c // STRIDE)
            raw = net(x)
            loss, parts = loss_fn(raw, *t)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            acc += parts
        el = time.time() - start
        print(f"epoch {epoch + 1}/{args.epochs} box {acc[0] / steps_per_epoch:.4f} obj {acc[1] / steps_per_epoch:.5f} cls {acc[2] / steps_per_epoch:.4f}  {el:.0f}s", flush=True)

    net.eval()
    model = Export(net)
    dummy = torch.zeros(1, 3, SIZE, SIZE)
    torch.onnx.export(model, (dummy,), args.out, input_names=["images"], output_names=["output0"], opset_version=17, dynamo=False)
    import onnx

    m = onnx.load(args.out)
    meta = {
        "names": "{0: '%s'}" % args.name,
        "stride": str(STRIDE),
        "imgsz": f"[{SIZE}, {SIZE}]",
        "task": "detect",
        "description": args.description,
        "author": "aod models/train.py",
        "license": "Apache-2.0",
        "training": f"seed {args.seed}, {args.epochs} epochs, batch {args.batch}, crop {c}, {args.threads} threads, torch {torch.__version__}",
    }
    for k, v in meta.items():
        p = m.metadata_props.add()
        p.key, p.value = k, v
    onnx.checker.check_model(m)
    onnx.save(m, args.out)
    print(f"wrote {args.out} after {time.time() - start:.0f}s")


if __name__ == "__main__":
    main()
