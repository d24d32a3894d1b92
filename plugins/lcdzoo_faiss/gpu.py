"""GPU search for the Faiss indexes, with a correct exclusion although GPU indexes ignore selectors.

Faiss's classic GPU indexes (``GpuIndexFlat``, ``GpuIndexIVFFlat``, ``GpuIndexIVFPQ``, ...) do not
honour ``IDSelectorRange``: a plain search would return recent frames and spend the K slots on
them. The fallback keeps the CPU index as the master copy and a GPU copy beside it, and searches
the GPU for ``k + (ntotal - max_id)`` neighbours: at most ``ntotal - max_id`` of them are excluded
ids, so after dropping those at least the first ``k`` prefix results remain, in order. When that
count exceeds the GPU's largest K (2048 in Faiss) or the index type has no GPU version, the search
runs on the CPU master with the selector. In the causal stream ``ntotal - max_id`` is the exclusion
window (about 100 frames), so the GPU path is the common one.

This module is only used when ``faiss.get_num_gpus() > 0`` (a faiss-gpu build with a device);
``overfetch_filter`` is the pure part, tested on CPU with an index searched without a selector.
The GPU path itself cannot be tested on a CPU-only machine.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import faiss
import numpy as np

GPU_MAX_K = 2048

SearchFn = Callable[[np.ndarray, int, int], tuple[np.ndarray, np.ndarray]]


def overfetch_filter(
    search_all: Callable[[np.ndarray, int], tuple[np.ndarray, np.ndarray]],
    queries: np.ndarray,
    k: int,
    max_id: int,
    ntotal: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Top-``k`` among ids below ``max_id`` from a search that cannot exclude: fetch more, then filter."""
    fetch = min(ntotal, k + max(0, ntotal - max_id))
    dist, ids = search_all(queries, fetch)
    n = queries.shape[0]
    out_d = np.full((n, k), np.nan, dtype=np.float32)
    out_i = np.full((n, k), -1, dtype=np.int64)
    for r in range(n):
        ok = (ids[r] >= 0) & (ids[r] < max_id)
        keep_d, keep_i = dist[r][ok][:k], ids[r][ok][:k]
        out_d[r, : len(keep_i)], out_i[r, : len(keep_i)] = keep_d, keep_i
    return out_d, out_i


class GpuMirror:
    """A GPU copy of a CPU Faiss index, kept in sync on add, searched with over-fetch and filter."""

    def __init__(self, gpu_index: Any, resources: Any):
        self.gpu_index, self.resources = gpu_index, resources

    @classmethod
    def create(cls, cpu_index: faiss.Index, nprobe: int) -> GpuMirror | None:
        """A mirror on GPU 0 (IVF searched with ``nprobe``), or None when the type has no GPU version."""
        try:
            res = faiss.StandardGpuResources()
            gpu_index = faiss.index_cpu_to_gpu(res, 0, cpu_index)
        except (RuntimeError, AttributeError):
            return None
        if hasattr(gpu_index, "nprobe"):
            gpu_index.nprobe = int(nprobe)
        return cls(gpu_index, res)

    def add(self, vectors: np.ndarray) -> None:
        self.gpu_index.add(vectors)

    def search(self, queries: np.ndarray, k: int, max_id: int, cpu_search: SearchFn) -> tuple[np.ndarray, np.ndarray]:
        ntotal = int(self.gpu_index.ntotal)
        if k + max(0, ntotal - max_id) > GPU_MAX_K:
            return cpu_search(queries, k, max_id)
        return overfetch_filter(lambda q, kk: self.gpu_index.search(q, kk), queries, k, max_id, ntotal)
