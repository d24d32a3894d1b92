"""10^7 frames: an approximate preset's recall against exact search and its time per query, at sizes
that do not fit twice in memory.

    nice -n 19 .venv/bin/python benchmarks/bench_large.py --n 10000000 --nlist 8192 \\
        --factory 'IVF{nlist}_HNSW32,Flat' --train-size 200000 --nprobes 8 16 32 64

The vectors are the scaling benchmark's clustered synthetic set (``bench_retrieval.clustered``, d = 128,
the same centres, training set and queries), generated in chunks of ``--chunk`` rows from seeded
generators: each chunk is added to the index (a registered preset, built through the registry) and
scanned once for the exact answer (a float32 matrix product against the queries, the best
``K + exclusion`` per query kept), then dropped, so only the index holds the N vectors. The queries
search ids ``[0, N - exclusion)``. Reported: build time (training, adding), the index's
``memory_bytes()``, the process's peak RSS, and per search setting the time per query one at a time
(the stream's call) and in one batch of all queries (Faiss's threads over queries), with recall@1
and @25 against exact. ``--max-rss-gb`` / ``--max-minutes`` stop adding early: the table then says
the N that fitted.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_retrieval import clustered, recall_vs_exact  # noqa: E402

from lcdzoo.registry import build_registry  # noqa: E402
from lcdzoo.threads import limit_threads  # noqa: E402


def rss_gb() -> float:
    """The process's resident memory now (``/proc/self/statm``), GB."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e9


def peak_rss_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 1e9


def merge_best(best_s: np.ndarray, best_i: np.ndarray, scores: np.ndarray, start: int, keep: int):
    """The best ``keep`` (score desc) of the running best and this chunk's scores (ids from ``start``)."""
    top = np.argpartition(-scores, min(keep, scores.shape[1] - 1), axis=1)[:, :keep]
    s = np.concatenate([best_s, np.take_along_axis(scores, top, 1)], axis=1)
    i = np.concatenate([best_i, top + start], axis=1)
    order = np.argsort(-s, axis=1, kind="stable")[:, :keep]
    return np.take_along_axis(s, order, 1), np.take_along_axis(i, order, 1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=10_000_000)
    ap.add_argument("--d", type=int, default=128)
    ap.add_argument("--preset", default="faiss_ivf")
    ap.add_argument("--factory", default=None, help="index.factory override (e.g. 'IVF{nlist}_HNSW32,Flat')")
    ap.add_argument("--nlist", type=int, default=8192)
    ap.add_argument("--train-size", type=int, default=200_000)
    ap.add_argument("--nprobes", type=int, nargs="+", default=[8, 16, 32, 64])
    ap.add_argument("--queries", type=int, default=200)
    ap.add_argument("--exclusion", type=int, default=100)
    ap.add_argument("--chunk", type=int, default=250_000)
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--max-rss-gb", type=float, default=12.0)
    ap.add_argument("--max-minutes", type=float, default=30.0, help="stop adding after this long (build included)")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args()
    k, started = 25, time.perf_counter()
    registry = build_registry()
    rng = np.random.default_rng(0)  # as bench_retrieval's parts 2 and 3: centres, training set, queries
    centres = rng.standard_normal((1000, a.d), dtype=np.float32)
    train = clustered(a.train_size, a.d, rng, centres)
    queries = clustered(a.queries, a.d, rng, centres)
    over = {"nlist": a.nlist, "train_size": a.train_size, **({"factory": a.factory} if a.factory else {})}
    index = registry.get("index", a.preset).create(over)
    keep = k + a.exclusion
    best_s = np.full((a.queries, 0), -np.inf, np.float32)
    best_i = np.zeros((a.queries, 0), np.int64)
    with limit_threads(a.threads) as threads:
        print(f"threads {threads}; load {os.getloadavg()[0]:.1f}; {a.preset} {over}", flush=True)
        t0 = time.perf_counter()
        index.train(train)
        train_s = time.perf_counter() - t0
        del train
        print(f"trained {index.info()['factory']} on {a.train_size} vectors in {train_s:.1f} s", flush=True)
        add_s, n, stopped = 0.0, 0, ""
        while n < a.n:
            m = min(a.chunk, a.n - n)
            x = clustered(m, a.d, np.random.default_rng([a.n, n]), centres)
            t0 = time.perf_counter()
            index.add(x)
            add_s += time.perf_counter() - t0
            best_s, best_i = merge_best(best_s, best_i, queries @ x.T, n, keep)
            n += m
            del x
            if n % (10 * a.chunk) == 0 or n == a.n:
                print(f"  {n:>10} added, {add_s:.0f} s adding, RSS {rss_gb():.2f} GB", flush=True)
            if rss_gb() > a.max_rss_gb:
                stopped = f"stopped at RSS {rss_gb():.1f} GB > {a.max_rss_gb} GB"
            elif (time.perf_counter() - started) / 60 > a.max_minutes:
                stopped = f"stopped after {a.max_minutes} min"
            if stopped and n < a.n:
                print(f"  {stopped}: N = {n}", flush=True)
                break
        max_id = n - a.exclusion
        truth = np.full((a.queries, k), -1, np.int64)
        for r in range(a.queries):
            ok = best_i[r][best_i[r] < max_id][:k]
            truth[r, : len(ok)] = ok
        mem = index.memory_bytes()
        print(f"N = {n}, d = {a.d}: train {train_s:.1f} s, add {add_s:.1f} s, memory_bytes {mem / 1e9:.2f} GB, "
              f"peak RSS {peak_rss_gb():.2f} GB, load {os.getloadavg()[0]:.1f}")
        print(f"{'nprobe':>7} {'ms/query (one)':>15} {'ms/query (batch)':>17} {'R@1':>6} {'R@25':>6}")
        rows = []
        for p in a.nprobes:
            index.config.nprobe = p
            index.search(queries[:1], k, max_id)
            ids = np.empty((a.queries, k), np.int64)
            t0 = time.perf_counter()
            for r in range(a.queries):
                ids[r] = index.search(queries[r : r + 1], k, max_id)[1][0]
            one = (time.perf_counter() - t0) * 1e3 / a.queries
            t0 = time.perf_counter()
            batch_ids = index.search(queries, k, max_id)[1]
            batch = (time.perf_counter() - t0) * 1e3 / a.queries
            row = {"N": n, "d": a.d, "preset": a.preset, "factory": index.info()["factory"], "nprobe": p,
                   "ms_per_query": one, "ms_per_query_batch": batch, "recall_at_1": recall_vs_exact(ids, truth, 1),
                   "recall_at_25": recall_vs_exact(ids, truth, k), "batch_same": bool(np.array_equal(ids, batch_ids)),
                   "train_s": train_s, "add_s": add_s, "memory_bytes": mem, "peak_rss_gb": peak_rss_gb(),
                   "threads": threads, "load": os.getloadavg()[0], "stopped": stopped}
            rows.append(row)
            print(f"{p:>7} {one:>15.3f} {batch:>17.3f} {row['recall_at_1']:>6.3f} {row['recall_at_25']:>6.3f}", flush=True)
    if a.json is not None:
        a.json.write_text(json.dumps(rows, indent=1, default=float))
        print(f"wrote {a.json}")


if __name__ == "__main__":
    main()
