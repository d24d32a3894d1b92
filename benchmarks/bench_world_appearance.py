"""The thumbnail baseline on the embedded world with no appearance change and with strong change,
and the confident false positives that the aliasing facades produce.

Runs the main job twice (``python -m lcdzoo descriptor=thumbnail index=faiss_flat dataset=world
dataset.appearance=none|strong``), prints AP@1/5/10/25 side by side, then the top-1 false positives
with the highest scores: score, query, candidate, their distance, how much of the facades they show
share a style (histogram intersection of the facade styles per image column), and whether the two
frames are on aliasing twin streets. Saves the top false-positive pair of each run as a figure.

    .venv/bin/python benchmarks/bench_world_appearance.py                 # default world (~5 min cold)
    .venv/bin/python benchmarks/bench_world_appearance.py --preset tiny   # seconds
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
KS = ("1", "5", "10", "25")


def run_job(appearance: str, preset: str, out: Path, reuse: bool) -> Path:
    run_dir = out / appearance
    if reuse and (run_dir / "metrics.json").exists():
        print(f"reusing {run_dir}")
        return run_dir
    cmd = [sys.executable, "-m", "lcdzoo", "descriptor=thumbnail", "index=faiss_flat", "dataset=world",
           f"dataset.preset={preset}", f"dataset.appearance={appearance}", "dataset.progress=false",
           "eval.progress=false", f"hydra.run.dir={run_dir}"]
    print("$", " ".join(cmd[1:]), flush=True)
    subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
    return run_dir


def false_positives(run_dir: Path, seq, top: int) -> list[dict]:
    import pandas as pd

    cand = pd.read_parquet(run_dir / "candidates.parquet")
    gt = pd.read_parquet(run_dir / "ground_truth.parquet")
    metrics = json.loads((run_dir / "metrics.json").read_text())
    n = int(metrics["n_sequence_frames"])
    truth = set((gt["query"].to_numpy() * n + gt["match"].to_numpy()).tolist())
    first = cand[cand["rank"] == 0].copy()
    first["true"] = [(q * n + c) in truth for q, c in zip(first["query"], first["candidate"])]
    tp_scores = np.sort(first.loc[first["true"], "score"].to_numpy())
    threshold = metrics["top_k"]["1"].get("max_f1_threshold")
    fps = first[~first["true"] & (first["candidate"] >= 0)].sort_values("score", ascending=False).head(top)
    styles, sides = seq.arrays("style_hist").astype(float), seq.arrays("side_hist").astype(np.int64)
    twin_of = {int(k): v for k, v in seq.meta.get("twin_groups", {}).items()}
    xz = seq.poses[:, [0, 2], 3]
    rows = []
    for q, c, s in zip(fps["query"], fps["candidate"], fps["score"]):
        hq, hc = styles[q], styles[c]
        inter = float(np.minimum(hq, hc).sum() / max(1.0, min(hq.sum(), hc.sum())))
        dq = set(np.argsort(-sides[q])[:2][np.sort(-sides[q])[:2] < 0].tolist())
        dc = set(np.argsort(-sides[c])[:2][np.sort(-sides[c])[:2] < 0].tolist())
        twin = any(a != b and a in twin_of and twin_of.get(b) == twin_of[a] for a in dq for b in dc)
        rows.append({
            "score": float(s), "query": int(q), "candidate": int(c),
            "distance_m": float(np.linalg.norm(xz[q] - xz[c])),
            "style_overlap": inter, "same_main_style": bool(np.argmax(hq) == np.argmax(hc)), "twin": twin,
            "above_tp": float(np.searchsorted(tp_scores, s) / max(1, len(tp_scores))),
            "above_threshold": threshold is not None and s >= threshold,
        })
    return rows


def save_figure(pairs: list[tuple[str, dict]], seqs: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(pairs), 2, figsize=(10, 2.0 * len(pairs) + 0.4), squeeze=False)
    for r, (appearance, fp) in enumerate(pairs):
        seq = seqs[appearance]
        for c, (k, what) in enumerate(((fp["query"], "query"), (fp["candidate"], "retrieved"))):
            axes[r, c].imshow(seq.load(k), cmap="gray")
            axes[r, c].set_xticks([])
            axes[r, c].set_yticks([])
            title = f"appearance={appearance}: {what} frame {k}"
            if c == 1:
                title += (f"\nscore {fp['score']:.3f} (above {100 * fp['above_tp']:.0f}% of true matches), "
                          f"{fp['distance_m']:.0f} m away, styles shared {100 * fp['style_overlap']:.0f}%"
                          f"{', twin street' if fp['twin'] else ''}")
            axes[r, c].set_title(title, fontsize=7)
    fig.suptitle("thumbnail + faiss_flat: the most confident top-1 false positive", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="default", choices=["default", "tiny"])
    parser.add_argument("--out", default="", help="run folders (default: a temporary folder)")
    parser.add_argument("--reuse", action="store_true", help="reuse finished runs found in --out")
    parser.add_argument("--top", type=int, default=5, help="false positives listed per run")
    parser.add_argument("--figure", default=str(ROOT / "docs" / "world_top_false_positive.png"))
    args = parser.parse_args()
    from lcdzoo.registry import build_registry

    print(f"cpus: {os.cpu_count()}, load average: {os.getloadavg()[0]:.1f}")
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="bench_world_appearance_"))
    looks = ("none", "strong")
    metrics, seqs, fps = {}, {}, {}
    spec = build_registry().get("dataset", "world")
    for appearance in looks:
        run_dir = run_job(appearance, args.preset, out, args.reuse)
        metrics[appearance] = json.loads((run_dir / "metrics.json").read_text())
        seqs[appearance] = spec.create({"preset": args.preset, "appearance": appearance, "progress": False})
        fps[appearance] = false_positives(run_dir, seqs[appearance], args.top)
    m0 = metrics[looks[0]]
    print(f"\nworld preset {args.preset}: {m0['n_frames']} frames, {m0['n_queries']} queries, "
          f"{m0['n_queries_with_loop']} with a loop, {m0['n_gt_pairs']} ground-truth pairs")
    print(f"{'appearance':10} " + " ".join(f"{'AP@' + k:>7}" for k in KS) + f" {'R@1':>7} {'maxR@100%P@1':>13}")
    for a in looks:
        tk = metrics[a]["top_k"]
        print(f"{a:10} " + " ".join(f"{tk[k]['ap']:7.3f}" for k in KS)
              + f" {metrics[a]['recall_at_n']['1']:7.3f} {tk['1']['max_recall_at_100p']:13.3f}")
    print("ratio strong/none: " + " ".join(
        f"AP@{k} {metrics['strong']['top_k'][k]['ap'] / max(metrics['none']['top_k'][k]['ap'], 1e-12):.2f}" for k in KS))
    for a in looks:
        print(f"\ntop-1 false positives, appearance={a} (max-F1 threshold@1: "
              f"{metrics[a]['top_k']['1'].get('max_f1_threshold', float('nan')):.3f})")
        print(f"{'score':>7} {'query':>6} {'cand':>6} {'dist m':>7} {'styles shared':>13} {'same main style':>15} "
              f"{'twin street':>11} {'> TPs':>6} {'accepted@maxF1':>14}")
        for r in fps[a]:
            print(f"{r['score']:7.3f} {r['query']:6d} {r['candidate']:6d} {r['distance_m']:7.1f} "
                  f"{100 * r['style_overlap']:12.0f}% {str(r['same_main_style']):>15} {str(r['twin']):>11} "
                  f"{100 * r['above_tp']:5.0f}% {str(r['above_threshold']):>14}")
    pairs = [(a, fps[a][0]) for a in looks if fps[a]]
    if pairs:
        Path(args.figure).parent.mkdir(parents=True, exist_ok=True)
        save_figure(pairs, seqs, Path(args.figure))
        print(f"\nsaved {args.figure}")
    print(f"runs in {out}")


if __name__ == "__main__":
    main()
