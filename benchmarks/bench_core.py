"""Core speed: metrics for 10^6 candidates (target < 2 s) and ground truth for 10^5 poses (target < 10 s).

    .venv/bin/python benchmarks/bench_core.py [--candidates 1000000] [--poses 100000]

Both inputs are synthetic but shaped like the real thing: the candidates carry many tied scores
and queries with zero, one or several ground-truth frames; the trajectory drives a street grid at
1 m per frame, so places are revisited many times in both directions. The brute-force O(N^2)
reference is timed on a prefix and extrapolated, to give the speed-up as a ratio.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from lcdzoo import groundtruth
from lcdzoo.groundtruth import GroundTruth
from lcdzoo.metrics import evaluate


def grid_drive(n: int, block: float = 50.0, blocks: int = 6, seed: int = 0) -> np.ndarray:
    """KITTI-convention poses of a drive on a street grid, turning at random junctions."""
    rng = np.random.default_rng(seed)
    poses = np.tile(np.eye(4), (n, 1, 1))
    pos = np.zeros(2)
    heading = 0  # 0: +z, 1: +x, 2: -z, 3: -x
    steps = {0: (0, 1), 1: (1, 0), 2: (0, -1), 3: (-1, 0)}
    for t in range(n):
        dx, dz = steps[heading]
        nxt = pos + (dx, dz)
        if not (0 <= nxt[0] <= block * blocks and 0 <= nxt[1] <= block * blocks):
            heading = (heading + 2) % 4
        elif np.all(np.mod(pos, block) == 0) and rng.random() < 0.5:
            heading = (heading + rng.choice([1, 3])) % 4
        dx, dz = steps[heading]
        pos = pos + (dx, dz)
        yaw = heading * np.pi / 2
        c, s = np.cos(yaw), np.sin(yaw)
        poses[t, 0, 0], poses[t, 0, 2], poses[t, 2, 0], poses[t, 2, 2] = c, s, -s, c
        poses[t, 0, 3], poses[t, 2, 3] = pos[0] + rng.normal(0, 0.2), pos[1] + rng.normal(0, 0.2)
    return poses


def bench_metrics(n_candidates: int) -> None:
    k = 25
    nq = n_candidates // k
    n = nq + 200
    rng = np.random.default_rng(1)
    queries = np.arange(200, 200 + nq)
    ids = (queries[:, None] - 101 - rng.integers(0, 150, (nq, k))).clip(0)
    scores = np.round(rng.random((nq, k)), 3).astype(np.float32)  # ties
    has_loop = rng.random(nq) < 0.4
    q = np.repeat(queries[has_loop], 3)
    j = (q - 101 - rng.integers(0, 150, q.size)).clip(0)
    key = np.unique(q * n + j)
    gt = GroundTruth(key // n, key % n, n)
    evaluate(queries[:1000], ids[:1000], scores[:1000], gt, [1, 5, 10, 25])  # warm-up
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        evaluate(queries, ids, scores, gt, [1, 5, 10, 25])
        times.append(time.perf_counter() - t0)
    best = min(times)
    print(f"metrics: {nq * k:,} candidates ({nq:,} queries x {k}), K = 1, 5, 10, 25, {gt.n_pairs:,} gt pairs")
    print(f"  time: best {best:.3f} s, median {np.median(times):.3f} s of 3   target < 2 s   ratio to target {best / 2:.2f}")


def brute_force_prefix_s(poses: np.ndarray, m: int) -> float:
    """Seconds the O(N^2) comparison takes for the first m poses (distances, exclusion, angles)."""
    t0 = time.perf_counter()
    t, r = poses[:m, :3, 3], poses[:m, :3, :3]
    for start in range(0, m, 512):
        q = np.arange(start, min(start + 512, m))
        dist = np.linalg.norm(t[q, None, :] - t[None, :, :], axis=2)
        qq, jj = np.nonzero((dist < 1.5) & (q[:, None] - np.arange(m)[None, :] > 100))
        groundtruth.rotation_angles(r[q[qq]], r[jj])
    return time.perf_counter() - t0


def bench_groundtruth(n_poses: int) -> None:
    poses = grid_drive(n_poses)
    groundtruth.from_poses(poses[:2000])  # warm-up
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        gt = groundtruth.from_poses(poses, 1.5, 0.3, 100)
        times.append(time.perf_counter() - t0)
    best = min(times)
    m = min(n_poses, 10_000)
    brute = brute_force_prefix_s(poses, m) * (n_poses / m) ** 2
    print(f"ground truth: {n_poses:,} poses on a street grid, {gt.n_pairs:,} pairs, "
          f"{np.count_nonzero(gt.counts()):,} queries with a loop")
    print(f"  KD-tree: best {best:.3f} s, median {np.median(times):.3f} s of 3   target < 10 s   ratio to target {best / 10:.2f}")
    print(f"  brute force O(N^2), extrapolated from {m:,} poses: {brute:.1f} s   speed-up {brute / best:.0f}x")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--candidates", type=int, default=1_000_000)
    parser.add_argument("--poses", type=int, default=100_000)
    args = parser.parse_args()
    bench_metrics(args.candidates)
    bench_groundtruth(args.poses)


if __name__ == "__main__":
    main()
