"""Retrieval speed of the Faiss indexes, measured against floors taken in the same run.

Part 1 (KITTI 00's length, N = 4541 frames, exclusion 100, K = 25, d = 4096 and 256):
- streaming, one query at a time (``faiss_flat``, both kernels): total time, and its ratio to the
  memory-bandwidth floor = bytes of the prefixes scanned / read bandwidth of a large array;
- batch mode (``faiss_flat.search_causal``): total time, its ratio to the matrix-multiply floor =
  causal FLOPs (2 d sum(max_id)) / measured float32 GEMM rate, and to the paper's 2.870 s.
Part 1b (``--stage-floors``): the stages an exact bf16-screened batch cannot skip (its products, the
float32 re-scoring of its certified window, and of the top-K alone), each timed alone against the
same-run GEMM floor: how far below the floor the batch could go without changing kernel or bound.
Part 2 (scaling, synthetic clustered vectors, d = 128 by default): for every preset and N from 10^3
to 10^6, time per query (one query at a time, max_id = N - 100), the index's memory, and recall@1
and @25 against exact search on the same queries.

Part 3 (``--curve N``): recall@1/@25 against exact search vs ms per query, per approximate preset over
its search-time grid (nprobe, efSearch, k_factor), on N synthetic vectors; the cheapest setting at
recall@25 >= ``--target`` is marked. Part 4 (``--curve-data FILE.npz``): the same curves on a real
dataset's descriptors (``benchmarks/capture_vectors.py``), the index trained on the run's training
split and fed in stream order with the run's exclusion, so each setting's recall is the one the main
job would record in ``retrieval_recall_vs_exact``. ``--curve-variants 'preset:field=value;...'`` adds
a preset built with other construction fields. The preset defaults are chosen from these curves.

Part 1 reports the best of ``--repeats`` runs of each mode, and measures its floor as often, in
turn, so that a noisy neighbour on the host slows neither side alone; each timing starts after a
pause (:func:`settle`) in which the previous step's BLAS threads stop spinning.

Run: ``.venv/bin/python benchmarks/bench_retrieval.py`` (about 10 minutes on 2 cores);
``--sizes 1000 10000`` or ``--skip-part2`` for a quick run. Threads: ``--threads`` (0 = all cores) sets BLAS, OpenMP
and torch together (``lcdzoo.threads.limit_threads``).
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from lcdzoo.environment import cpu_flags
from lcdzoo.registry import build_registry
from lcdzoo.threads import limit_threads

PAPER_RETRIEVAL_S = 2.870  # NetVLAD + Faiss, KITTI 00, all 4541 frames (the paper's table)


def unit(x: np.ndarray) -> np.ndarray:
    return (x / np.linalg.norm(x, axis=1, keepdims=True)).astype(np.float32)


def trajectory_vectors(n: int, d: int, seed: int) -> np.ndarray:
    """Descriptors along a route that revisits places: a smooth random walk plus loops."""
    rng = np.random.default_rng(seed)
    places = np.cumsum(rng.standard_normal((n, d)).astype(np.float32) * 0.05, axis=0)
    revisit = slice(n // 2, n // 2 + n // 5)
    places[revisit] = places[: n // 5] + 0.02 * rng.standard_normal((n // 5, d)).astype(np.float32)
    return unit(places + 0.5 * rng.standard_normal(d).astype(np.float32))


def read_bandwidth(threads: int, nbytes: int = 1 << 28) -> float:
    """Bytes/s reading a large float32 array: the best of 5 reads by each of three readers (numpy's
    ``max`` on one thread, on ``threads`` Python threads, and Faiss's OpenMP row norms)."""
    import faiss

    a = np.ones(nbytes // 4, dtype=np.float32)
    parts = np.array_split(a, threads)
    rows = a.reshape(-1, 256)
    norms = np.empty(rows.shape[0], dtype=np.float32)

    def omp_norms() -> None:
        faiss.fvec_norms_L2sqr(faiss.swig_ptr(norms), faiss.swig_ptr(rows), 256, rows.shape[0])

    best = np.inf
    with ThreadPoolExecutor(threads) as pool:
        for reader in (lambda: np.max(a), lambda: list(pool.map(np.max, parts)), omp_norms):
            for _ in range(5):
                t = time.perf_counter()
                reader()
                best = min(best, time.perf_counter() - t)
    return a.nbytes / best


def gemm_rate(d: int) -> float:
    """FLOP/s of a float32 matrix product shaped like the batch mode's largest blocks (best of 3);
    of the shapes measured (128..4096 rows and columns) this one runs fastest, so the floor is strict."""
    rng = np.random.default_rng(0)
    a = rng.standard_normal((1024, d), dtype=np.float32)
    b = rng.standard_normal((4096, d), dtype=np.float32)
    best = np.inf
    for _ in range(3):
        t = time.perf_counter()
        a @ b.T
        best = min(best, time.perf_counter() - t)
    return 2.0 * 1024 * 4096 * d / best


SETTLE_S = 0.25  # pause before each timed configuration (settle)


def settle() -> None:
    """Let other libraries' worker threads go quiet before a timing starts. numpy's OpenBLAS keeps its
    workers busy-waiting for ~0.2 s after a product, on the cores the next configuration needs: the
    bf16 batch at d = 4096 took 0.217 s right after the GEMM-floor measurement, 0.196 s after 0.03 s,
    0.173 s after 0.1 s, 0.162 s after 0.2 s and 0.164 s after 0.4 s (best of 5 each, one process)."""
    time.sleep(SETTLE_S)


def stream_pass(index, x: np.ndarray, max_ids: np.ndarray, k: int) -> tuple[float, np.ndarray]:
    """One pass of the stream (search the past, then add); the seconds spent in ``search`` only."""
    t_total = 0.0
    ids = np.full((len(x), k), -1, np.int64)
    for t in range(len(x)):
        if max_ids[t] > 0:
            t0 = time.perf_counter()
            _, ids[t] = (a[0] for a in index.search(x[t : t + 1], k, int(max_ids[t])))
            t_total += time.perf_counter() - t0
        index.add(x[t : t + 1])
    return t_total, ids


def _row(d: int, mode: str, precision: str, kernel: str, total: float, floor: float, identical: bool, **extra) -> dict:
    return {
        "d": d, "mode": mode, "precision": precision, "kernel": kernel, "total_s": total, "floor_s": floor,
        "ratio": total / floor, "vs_paper": total / PAPER_RETRIEVAL_S, "identical": identical, **extra,
    }


def part1(
    registry, n: int, dims: list[int], k: int, exclusion: int, threads: int, repeats: int, precisions: list[str],
    blas: bool = True,
) -> tuple[list[str], list[dict]]:
    """Best of ``repeats`` for every timing and every floor, measured in turn (the host is noisy).

    Every configuration is compared with the float32 stream (``kernel=faiss, precision=fp32``, the
    reference): ``identical`` means the same ids and bit-identical scores for every query."""
    bw = read_bandwidth(threads)
    lines = [f"read bandwidth (256 MiB array, {threads} threads): {bw / 1e9:.1f} GB/s"]
    lines.append(
        f"{'d':>5} {'mode':<30} {'total s':>9} {'floor s':>9} {'ratio':>6} {'vs paper':>9} {'re-scored':>10} identical"
    )
    records: list[dict] = []
    streams = [("faiss", "fp32")] + [("blas", "fp32")] * blas + [("faiss", p) for p in precisions if p != "fp32"]
    for d in dims:
        x = trajectory_vectors(n, d, seed=d)
        max_ids = np.maximum(np.arange(n) - exclusion, 0)
        q = np.flatnonzero(max_ids > 0)
        pairs = float(max_ids.sum())
        scanned = pairs * d * 4
        best = {key: np.inf for key in streams}
        ids: dict = {}
        shares: dict = {}
        for _ in range(repeats):  # in turn: a noisy neighbour slows every configuration alike
            bw = max(bw, read_bandwidth(threads)) if repeats > 1 else bw
            for kernel, precision in streams:
                index = registry.get("index", "faiss_flat").create(
                    {"kernel": kernel, "precision": precision, "bf16_from": 0}
                )
                settle()
                t_total, ids[kernel, precision] = stream_pass(index, x, max_ids, k)
                best[kernel, precision] = min(best[kernel, precision], t_total)
                shares[kernel, precision] = index.info()["rescored_share"]
        reference = ids["faiss", "fp32"]
        mem_floor = scanned / bw
        for kernel, precision in streams:
            same = bool(np.array_equal(ids[kernel, precision], reference))
            share = shares[kernel, precision]
            records.append(_row(d, "stream", precision, kernel, best[kernel, precision], mem_floor, same,
                                rescored_share=share))
        queries, query_max = x[q], max_ids[q]  # the caller's arrays, made before the clock starts
        rate = 0.0
        batch = {p: (np.inf, {}, None) for p in precisions}
        indexes = {}
        for p in precisions:
            indexes[p] = registry.get("index", "faiss_flat").create({"precision": p})
            indexes[p].add(x)
            indexes[p].search_causal(queries[:64], k, query_max[:64])  # warm-up: kernels compiled per shape
        for _ in range(max(repeats, 3)):
            rate = max(rate, gemm_rate(d))
            for p in precisions:
                timings: dict[str, float] = {}
                settle()
                t0 = time.perf_counter()
                _, bids = indexes[p].search_causal(queries, k, query_max, timings=timings)
                elapsed = time.perf_counter() - t0
                if elapsed < batch[p][0]:
                    batch[p] = (elapsed, timings, bids)
        gemm_floor = 2.0 * d * pairs / rate
        for p in precisions:
            elapsed, stages, bids = batch[p]
            same = bool(np.array_equal(bids, reference[q]))
            rescored = stages.pop("rescored", 0.0)
            records.append(_row(d, "batch", p, "gemm", elapsed, gemm_floor, same, rescored_share=rescored / pairs,
                                gemm_gflops=rate / 1e9, stages_s=stages))
        for r in records[-len(streams) - len(precisions):]:
            label = f"{r['mode']}, {r['kernel']}, {r['precision']}"
            share = "" if r["rescored_share"] is None else f"{r['rescored_share']:.4f}"
            lines.append(
                f"{d:>5} {label:<30} {r['total_s']:>9.3f} {r['floor_s']:>9.3f} {r['ratio']:>6.2f} "
                f"{r['vs_paper']:>8.3f}x {share:>10} {r['identical']}"
            )
            if r["mode"] == "batch":
                lines.append(
                    f"{'':>5} {'  of which':<30} "
                    + ", ".join(f"{name} {sec:.3f} s ({sec / r['floor_s']:.2f})" for name, sec in r["stages_s"].items())
                    + f"; float32 GEMM {rate / 1e9:.0f} GFLOP/s"
                )
    return lines, records


def stage_floors(registry, n: int, dims: list[int], k: int, exclusion: int, repeats: int) -> tuple[list[str], list[dict]]:
    """Part 1b (``--stage-floors``): the stages every exact bf16-screened batch must run, each alone.

    The bf16 products of the causal triangle (the grid pieces ``search_causal`` computes), the
    float32 re-scoring of the certified window with the fixed pair kernel, and of the final top-K
    alone (the least any exact method re-scores), against the same-run float32 GEMM floor: their sum
    is the least ratio a batch can reach without changing the kernel or the bound, before the bound,
    the window search and the selection. Reads ``faiss_flat``'s internals (a diagnostic)."""
    import torch
    from lcdzoo_faiss import exact, screen

    lines, records = [], []
    for d in dims:
        x = trajectory_vectors(n, d, seed=d)
        max_ids = np.maximum(np.arange(n) - exclusion, 0)
        q = np.flatnonzero(max_ids > 0)
        queries, query_max = np.ascontiguousarray(x[q]), max_ids[q]
        index = registry.get("index", "faiss_flat").create({"precision": "bf16"})
        index.add(x)
        windows: list[np.ndarray] = []
        capture = exact._window_candidates

        def recording(*args, windows=windows, capture=capture, **kwargs):
            windows.append(capture(*args, **kwargs))
            return windows[-1]

        exact._window_candidates = recording
        try:
            _, top = index.search_causal(queries, k, query_max)
        finally:
            exact._window_candidates = capture
        store = index._bf16()
        # search_causal's blocks: consecutive runs of the queries (their max_ids are sorted already)
        ends = np.cumsum([len(w) for w in windows])
        blocks = [slice(int(e - len(w)), int(e)) for e, w in zip(ends, windows)]
        pieces = []
        for b in blocks:
            bmax = query_max[b]
            width = int(np.prod(exact._layout(int(bmax[-1]), k)))
            buf = torch.empty((b.stop - b.start, width), dtype=torch.bfloat16)
            qh, _ = store.bound(queries[b], np.zeros(b.stop - b.start), 1.0)
            tiles, _ = screen.grid_tiles(bmax, min(width, store.rows.shape[0]), screen._piece_columns(d))
            pieces.append((buf, qh, tiles))
        best = {"gemm": np.inf, "products": np.inf, "window": np.inf, "top_k": np.inf}
        for _ in range(max(repeats, 3)):
            settle()
            t0 = time.perf_counter()
            for buf, qh, tiles in pieces:
                for a, b1, c0, c1 in tiles:
                    torch.matmul(qh[a:b1], store.rows[c0:c1].T, out=buf[a:b1, c0:c1])
            best["products"] = min(best["products"], time.perf_counter() - t0)
            for name, ids in (("window", windows), ("top_k", [top[b] for b in blocks])):
                t0 = time.perf_counter()
                for b, block_ids in zip(blocks, ids):
                    exact.pair_scores(queries[b], x, block_ids, "ip")
                best[name] = min(best[name], time.perf_counter() - t0)
        for _ in range(3):
            best["gemm"] = min(best["gemm"], 2.0 * d * float(query_max.sum()) / gemm_rate(d))
        floor = best["gemm"]
        pairs = {"window": int(sum((w >= 0).sum() for w in windows)), "top_k": int((top >= 0).sum())}
        lines.append(
            f"{d:>5} stages alone: float32 GEMM floor {floor:.3f} s; bf16 products {best['products']:.3f} s "
            f"({best['products'] / floor:.2f}); re-score the window ({pairs['window']} pairs) {best['window']:.3f} s "
            f"({best['window'] / floor:.2f}); the top-K only ({pairs['top_k']}) {best['top_k']:.3f} s "
            f"({best['top_k'] / floor:.2f}); products + window {(best['products'] + best['window']) / floor:.2f}x"
        )
        records.append({"d": d, "mode": "stages", "precision": "bf16", "floor_s": floor,
                        **{f"{name}_s": sec for name, sec in best.items() if name != "gemm"},
                        "window_pairs": pairs["window"], "top_k_pairs": pairs["top_k"]})
    return lines, records


SCALING_PRESETS = {  # every preset at its defaults
    "faiss_flat": {},
    "faiss_ivf": {},
    "faiss_hnsw": {},
    "faiss_ivfpq": {},
    "faiss_sq8": {},
    "faiss_factory": {},
}


def clustered(n: int, d: int, rng: np.random.Generator, centres: np.ndarray) -> np.ndarray:
    """Clustered unit vectors: a random centre plus noise with a decaying spectrum (low intrinsic dim)."""
    scale = (np.arange(1, d + 1, dtype=np.float32) ** -0.5) * 0.6
    out = np.empty((n, d), dtype=np.float32)
    for s in range(0, n, 200_000):
        m = min(n, s + 200_000) - s
        out[s : s + m] = centres[rng.integers(0, len(centres), m)] + rng.standard_normal((m, d), dtype=np.float32) * scale
    return unit(out)


def part2(registry, sizes: list[int], d: int, k: int, n_queries: int, train_size: int) -> list[dict]:
    """Each preset is trained once on the same training set; every N gets a fresh trained copy."""
    rng = np.random.default_rng(0)
    centres = rng.standard_normal((1000, d), dtype=np.float32)
    train = clustered(train_size, d, rng, centres)
    queries = clustered(n_queries, d, rng, centres)
    trained = {}
    for name, over in SCALING_PRESETS.items():
        extra = {} if name == "faiss_flat" else {"train_size": train_size}
        index = registry.get("index", name).create({**over, **extra})
        t0 = time.perf_counter()
        needed = index.needs_training
        if needed:
            index.train(train)
        trained[name] = (index if needed else None, time.perf_counter() - t0)
    print(f"training, once on {train_size} vectors: " + ", ".join(f"{n} {t:.1f} s" for n, (_, t) in trained.items()))
    print(f"{'N':>8} {'index':<12} {'factory':<22} {'ms/query':>9} {'memory MB':>10} {'R@1':>6} {'R@25':>6} {'add s':>8}")
    records: list[dict] = []
    for n in sizes:
        base = clustered(n, d, np.random.default_rng(n), centres)
        max_id = max(1, n - 100)
        exact_ids = None
        for name in SCALING_PRESETS:
            model = trained[name][0]
            index = model.trained_copy() if model is not None else registry.get("index", name).create(SCALING_PRESETS[name])
            t0 = time.perf_counter()
            index.add(base)
            build = time.perf_counter() - t0
            ids = np.empty((n_queries, k), np.int64)
            index.search(queries[:1], k, max_id)  # warm-up
            t0 = time.perf_counter()
            for i in range(n_queries):
                ids[i] = index.search(queries[i : i + 1], k, max_id)[1][0]
            per_query = (time.perf_counter() - t0) * 1e3 / n_queries
            if exact_ids is None:
                exact_ids = ids.copy()
            r1 = float(np.mean(ids[:, 0] == exact_ids[:, 0]))
            r25 = float(np.mean([len(set(a) & set(b)) / k for a, b in zip(ids.tolist(), exact_ids.tolist(), strict=True)]))
            info = index.info()
            print(
                f"{n:>8} {name:<12} {info['factory']:<22} {per_query:>9.3f} {index.memory_bytes() / 1e6:>10.1f} "
                f"{r1:>6.3f} {r25:>6.3f} {build:>8.1f}", flush=True
            )
            records.append({"part": 2, "N": n, "d": d, "index": name, "factory": info["factory"],
                            "precision": info.get("precision"), "ms_per_query": per_query,
                            "memory_bytes": index.memory_bytes(), "recall_at_1": r1, "recall_at_25": r25,
                            "add_s": build})
            del index
            gc.collect()
        del base
    return records


CURVES = {  # preset -> (its construction overrides, the search-time grid swept on one built index)
    "faiss_ivf": ({}, [{"nprobe": p} for p in (4, 8, 16, 32, 48, 64, 128, 256)]),
    "faiss_hnsw": ({}, [{"efSearch": e} for e in (16, 32, 64, 96, 128, 192, 256)]),
    "faiss_ivfpq": ({}, [{"nprobe": p, "k_factor": f} for p in (16, 32, 64) for f in (8, 16, 32, 64, 128)]),
    "faiss_sq8": ({}, [{"k_factor": f} for f in (1, 2, 4, 8, 16)]),
    "faiss_factory": ({}, [{"nprobe": p} for p in (4, 8, 16, 32, 48, 64, 128, 256)]),
}


def curves(presets: list[str] | None, variants: list[str]) -> dict[str, tuple[str, dict, list[dict]]]:
    """label -> (preset, construction overrides, grid): the presets asked for, then each variant
    ``preset:field=value;...`` (the preset's grid on an index built with those overrides)."""
    out = {name: (name, over, grid) for name, (over, grid) in CURVES.items() if not presets or name in presets}
    for v in variants:
        name, _, fields = v.partition(":")
        over = {}
        for item in filter(None, fields.split(";")):
            key, _, value = item.partition("=")
            over[key] = int(value) if value.lstrip("-").isdigit() else value
        out[f"{name}[{fields}]"] = (name, {**CURVES[name][0], **over}, CURVES[name][1])
    return out


def set_search(index, settings: dict) -> None:
    """Search-time parameters on a built index: ``nprobe`` / ``efSearch`` are read from its config
    at every search, ``k_factor`` from its refine stage."""
    for name, value in settings.items():
        setattr(index.config, name, value)
        refine = index._layers.refine if index._layers is not None else None
        if name == "k_factor" and refine is not None:
            refine.k_factor = float(value)


def recall_vs_exact(ids: np.ndarray, truth: np.ndarray, kk: int) -> float:
    """Recall@kk against exact search as the main job computes it (``lcdzoo.metrics.exact_recall``):
    exact ids found among the first kk candidates, over the exact ids there are (-1: none)."""
    a, b = np.asarray(ids)[:, :kk], np.asarray(truth)[:, :kk]
    found = [len(set(x[x >= 0].tolist()) & set(y[y >= 0].tolist())) for x, y in zip(a, b, strict=True)]
    total = int(np.sum(truth[:, :kk] >= 0))
    return float(np.sum(found) / total) if total else 1.0


def mark_cheapest(name: str, rows: list[dict], target: float) -> None:
    """Print a preset's curve; ``chosen``: the fastest setting at recall@25 >= ``target``."""
    ok = [r for r in rows if r["recall_at_25"] >= target]
    best = min(ok, key=lambda r: r["ms_per_query"]) if ok else None
    for r in rows:
        r["chosen"] = r is best
        setting = ",".join(f"{a}={b}" for a, b in r["settings"].items())
        mark = f"  <- cheapest at R@25 >= {target:.2f}" if r is best else ""
        print(f"{name:<13} {r['factory']:<30} {setting:<22} {r['ms_per_query']:>9.3f} {r['recall_at_1']:>6.3f} "
              f"{r['recall_at_25']:>6.3f} {r['memory_bytes'] / 1e6:>8.1f} {r['build_s']:>7.1f}{mark}", flush=True)
    if best is None:
        print(f"{name:<13} no setting reaches R@25 >= {target}")


CURVE_HEADER = f"{'index':<13} {'factory':<30} {'setting':<22} {'ms/query':>9} {'R@1':>6} {'R@25':>6} {'MB':>8} {'build s':>7}"


def part3(
    registry, n: int, d: int, k: int, n_queries: int, train_size: int, target: float, presets: list[str] | None = None,
    variants: tuple[str, ...] = (),
) -> list[dict]:
    """Recall@K against exact search vs latency, per approximate preset, over its search-time grid;
    marks the cheapest setting that reaches ``target`` (the preset defaults are chosen from this)."""
    rng = np.random.default_rng(0)
    centres = rng.standard_normal((1000, d), dtype=np.float32)
    train = clustered(train_size, d, rng, centres)
    queries = clustered(n_queries, d, rng, centres)
    base = clustered(n, d, np.random.default_rng(n), centres)
    max_id = max(1, n - 100)
    flat = registry.get("index", "faiss_flat").create({})
    flat.add(base)
    exact_ids = flat.search_causal(queries, k, np.full(n_queries, max_id))[1]  # exact: what search returns
    del flat
    records: list[dict] = []
    print(CURVE_HEADER)
    for name, (preset, over, grid) in curves(presets, variants).items():
        index = registry.get("index", preset).create({**over, "train_size": train_size})
        t0 = time.perf_counter()
        if index.needs_training:
            index.train(train)
        index.add(base)
        build = time.perf_counter() - t0
        rows = []
        for settings in grid:
            set_search(index, settings)
            index.search(queries[:1], k, max_id)
            ids = np.empty((n_queries, k), np.int64)
            t0 = time.perf_counter()
            for i in range(n_queries):
                ids[i] = index.search(queries[i : i + 1], k, max_id)[1][0]
            per_query = (time.perf_counter() - t0) * 1e3 / n_queries
            rows.append({"part": 3, "data": f"synthetic {n}", "N": n, "d": d, "index": name,
                         "factory": index.info()["factory"], "settings": settings, "ms_per_query": per_query,
                         "recall_at_1": recall_vs_exact(ids, exact_ids, 1),
                         "recall_at_25": recall_vs_exact(ids, exact_ids, k),
                         "memory_bytes": index.memory_bytes(), "build_s": build})
        mark_cheapest(name, rows, target)
        records += rows
        del index
        gc.collect()
    return records


def part4(registry, path: Path, target: float, presets: list[str] | None = None, variants: tuple[str, ...] = ()) -> list[dict]:
    """The curves on a real dataset's descriptors (``benchmarks/capture_vectors.py``), in stream
    order as the main job runs: each keyframe searches its prefix ``[0, max_id)`` with every
    setting of the grid in turn, then is added; recall against the exact stream (``faiss_flat``)."""
    data = np.load(path)
    train, vectors, max_ids, k = data["train"], data["vectors"], data["max_ids"], int(data["k"])
    q_rows = np.flatnonzero(max_ids > 0)
    flat = registry.get("index", "faiss_flat").create({})
    flat.add(vectors)
    truth = flat.search_causal(vectors[q_rows], k, max_ids[q_rows])[1]
    del flat
    print(f"{path.name}: {len(vectors)} keyframes, d = {vectors.shape[1]}, {len(q_rows)} queries, "
          f"{len(train)} training vectors, K = {k}")
    print(CURVE_HEADER)
    records: list[dict] = []
    for name, (preset, over, grid) in curves(presets, variants).items():
        index = registry.get("index", preset).create(dict(over))
        t0 = time.perf_counter()
        if index.needs_training:
            index.train(train)
        build = time.perf_counter() - t0
        ids = np.full((len(grid), len(q_rows), k), -1, np.int64)
        spent = np.zeros(len(grid))
        add_s, row = 0.0, 0
        for i in range(len(vectors)):
            if max_ids[i] > 0:
                for j, settings in enumerate(grid):
                    set_search(index, settings)
                    t0 = time.perf_counter()
                    ids[j, row] = index.search(vectors[i : i + 1], k, int(max_ids[i]))[1][0]
                    spent[j] += time.perf_counter() - t0
                row += 1
            t0 = time.perf_counter()
            index.add(vectors[i : i + 1])
            add_s += time.perf_counter() - t0
        rows = [{"part": 4, "data": path.stem, "N": len(vectors), "d": int(vectors.shape[1]), "index": name,
                 "factory": index.info()["factory"], "settings": settings,
                 "ms_per_query": spent[j] * 1e3 / max(len(q_rows), 1),
                 "recall_at_1": recall_vs_exact(ids[j], truth, 1), "recall_at_25": recall_vs_exact(ids[j], truth, k),
                 "memory_bytes": index.memory_bytes(), "build_s": build + add_s}
                for j, settings in enumerate(grid)]
        mark_cheapest(name, rows, target)
        records += rows
        del index
        gc.collect()
    return records


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=0, help="BLAS/OpenMP threads (0: all cores)")
    ap.add_argument("--frames", type=int, default=4541)
    ap.add_argument("--dims", type=int, nargs="+", default=[4096, 256])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 10_000, 100_000, 1_000_000])
    ap.add_argument("--scaling-dim", type=int, default=128)
    ap.add_argument("--queries", type=int, default=200)
    ap.add_argument("--train-size", type=int, default=20_000)
    ap.add_argument("--skip-part1", action="store_true")
    ap.add_argument("--skip-part2", action="store_true")
    ap.add_argument("--curve", type=int, default=0, metavar="N",
                    help="part 3: the recall-latency curve of every approximate preset on N synthetic vectors")
    ap.add_argument("--target", type=float, default=0.95, help="part 3: the recall@25 a preset must reach")
    ap.add_argument("--curve-presets", nargs="+", default=None, help="parts 3 and 4: only these presets")
    ap.add_argument("--curve-variants", nargs="+", default=[], metavar="PRESET:FIELD=VALUE;...",
                    help="parts 3 and 4: also a preset built with other construction fields (e.g. 'faiss_ivfpq:m=64;dout=960')")
    ap.add_argument("--curve-data", type=Path, nargs="+", default=[], metavar="NPZ",
                    help="part 4: the curves on real descriptors, in stream order (benchmarks/capture_vectors.py)")
    ap.add_argument("--repeats", type=int, default=3, help="part 1: best of this many runs, floors too")
    ap.add_argument("--precisions", nargs="+", default=None,
                    help="part 1: faiss_flat precisions to compare (default: fp32, and bf16 where the CPU has AMX)")
    ap.add_argument("--no-blas", action="store_true", help="part 1: skip the kernel=blas stream (slow on a loaded host)")
    ap.add_argument("--stage-floors", action="store_true",
                    help="part 1b: the bf16 batch's necessary stages (products, re-scoring), each timed alone")
    ap.add_argument("--json", type=Path, default=None, help="write every row as a list of objects to this file")
    args = ap.parse_args()
    registry = build_registry()
    from lcdzoo_faiss import screen

    precisions = args.precisions or (["fp32", "bf16"] if screen.fast_bf16() else ["fp32"])
    records: list[dict] = []
    machine = {"amx_bf16": "amx_bf16" in cpu_flags(), "ONEDNN_MAX_CPU_ISA": os.environ.get("ONEDNN_MAX_CPU_ISA"),
               "load": os.getloadavg()[0]}
    with limit_threads(args.threads) as threads:
        print(f"threads: {threads}; AMX-BF16: {machine['amx_bf16']}; load {machine['load']:.1f}")
        if not args.skip_part1:
            print(f"\n== Part 1: N = {args.frames}, exclusion 100, K = 25 ==")
            lines, rows = part1(registry, args.frames, args.dims, 25, 100, threads, args.repeats, precisions,
                                not args.no_blas)
            for line in lines:
                print(line, flush=True)
            records += [{"part": 1, "threads": threads, **machine, **r} for r in rows]
        if args.stage_floors:
            print(f"\n== Part 1b: the bf16 batch's stages alone, N = {args.frames}, K = 25 ==")
            lines, rows = stage_floors(registry, args.frames, args.dims, 25, 100, args.repeats)
            for line in lines:
                print(line, flush=True)
            records += [{"part": "1b", "threads": threads, **machine, **r} for r in rows]
        if not args.skip_part2:
            print(f"\n== Part 2: scaling, d = {args.scaling_dim}, {args.queries} queries, K = 25, exact = faiss_flat ==")
            records += part2(registry, args.sizes, args.scaling_dim, 25, args.queries, args.train_size)
        if args.curve:
            print(f"\n== Part 3: recall-latency curves, N = {args.curve}, d = {args.scaling_dim}, K = 25 ==")
            records += part3(registry, args.curve, args.scaling_dim, 25, args.queries, args.train_size, args.target,
                             args.curve_presets, args.curve_variants)
        for path in args.curve_data:
            print(f"\n== Part 4: recall-latency curves on {path} (stream order, exclusion as the run's) ==")
            records += part4(registry, path, args.target, args.curve_presets, args.curve_variants)
    if args.json is not None:
        args.json.write_text(json.dumps(records, indent=1, default=float))
        print(f"wrote {len(records)} rows to {args.json}")


if __name__ == "__main__":
    main()
