"""What bf16 costs in accuracy for ``dinov2`` and ``gem``: cosine of bf16 against fp32 descriptors on real frames.

DINOv2 under ``precision=bf16`` holds bf16 weights (every op in bf16, LayerNorm and softmax too);
the old path, float32 weights under ``torch.autocast`` (norms and softmax in float32), is shown beside
it. No DINOv2 release is bundled, and a randomly initialised ViT maps every image to almost the same
vector (cosine 1.00000 between any two frames, measured), which hides the rounding; so the DINOv2 rows
need ``--checkpoint`` (a file you downloaded). ``gem`` runs on its offline ImageNet weights.
Frames: Gardens Point day_left (every 4th), at the descriptors' default input sizes.

    .venv/bin/python benchmarks/bench_bf16_accuracy.py [--frames 50] [--checkpoint dinov2_vits14_pretrain.pth]
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parent.parent


def frames(count: int) -> list[np.ndarray]:
    folder = Path(os.environ.get("LCDZOO_DATASETS") or REPO.parent / "shared" / "datasets") / "gardens_point" / "day_left"
    paths = sorted(folder.glob("Image*.jpg"))[::4][:count]
    if not paths:
        raise SystemExit(f"no Gardens Point frames under {folder} (set LCDZOO_DATASETS)")
    return [cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB) for p in paths]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=50)
    parser.add_argument("--checkpoint", default="", help="a DINOv2 weights file (else seeded random weights)")
    args = parser.parse_args()
    from lcdzoo_vit.config import DinoV2Config, GeMConfig
    from lcdzoo_vit.dinov2 import DinoV2Descriptor
    from lcdzoo_vit.gem import GeMDescriptor

    class AutocastDinoV2(DinoV2Descriptor):
        bf16_weights = False  # float32 weights, torch.autocast per call

    images = frames(args.frames)
    rows: dict[str, tuple] = {
        "gem lite0 (autocast)": (GeMDescriptor, GeMConfig, dict(name="gem", device="cpu", threads=2), {}),
    }
    if args.checkpoint:
        dino = dict(name="dinov2", device="cpu", threads=2, checkpoint=args.checkpoint)
        rows.update({
            "dinov2 cls, bf16 weights": (DinoV2Descriptor, DinoV2Config, dino, {}),
            "dinov2 cls, fp32 weights + autocast": (AutocastDinoV2, DinoV2Config, dino, {}),
            "dinov2 gem, bf16 weights": (DinoV2Descriptor, DinoV2Config, dino, {"pooling": "gem"}),
        })
    else:
        print("(no --checkpoint: the DINOv2 rows are skipped; random ViT weights give every frame the same vector)")
    print(f"bf16 vs fp32 descriptors, {len(images)} Gardens Point frames; top-1 same: each frame's nearest other frame agrees")
    print(f"  {'descriptor':<46} {'mean cos':>9} {'min cos':>9} {'top-1 same':>11}")
    for label, (cls, cfg, base, extra) in rows.items():
        ref = cls(cfg(**base, **extra, precision="fp32")).encode(images)
        low = cls(cfg(**base, **extra, precision="bf16")).encode(images)
        cos = (ref * low).sum(1)
        sim_ref, sim_low = ref @ ref.T, low @ low.T
        np.fill_diagonal(sim_ref, -2), np.fill_diagonal(sim_low, -2)
        same = float(np.mean(sim_ref.argmax(1) == sim_low.argmax(1)))
        print(f"  {label:<46} {cos.mean():9.5f} {cos.min():9.5f} {same:11.3f}")


if __name__ == "__main__":
    main()
