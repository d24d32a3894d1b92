"""Exact top-K over a database prefix that gives identical results however the scores were computed.

Why: the stream scores one query at a time (a matrix-vector product, or Faiss's single-query kernel)
while batch mode scores many queries with a blocked matrix product. The two round differently in
float32, so a naive top-K can differ between them when two scores are within rounding of each other.

How results are made identical *by construction*:

1. Any kernel gives float32 scores ``s`` with ``|s - r| <= E`` against the reference score ``r`` of
   the same pair (below), where ``E`` is a rigorous worst-case bound on float32 dot-product rounding:
   ``gamma(d) * |q| * max|x|`` for each of ``s`` and ``r`` (``gamma(n) = n u / (1 - n u)``,
   ``u = 2**-24``; for L2 the magnitude is ``(|q| + max|x|)**2``), with a safety margin.
2. With ``tau`` the K-th best ``s`` of the prefix, every pair among the true top-K by ``r`` has
   ``s >= tau - 2E`` (proof: K pairs have ``r >= tau - E``, so the K-th best ``r`` is at least that).
   Each kernel keeps that *window* of candidates, a superset of the reference top-K.
3. The window is re-scored with one fixed pair function (Faiss's ``fvec_inner_product`` /
   ``fvec_L2sqr`` on the two rows, whose result depends only on the two rows), and sorted by
   (score descending, id ascending). Both paths therefore return the same ids and bit-identical scores.

The window is a few candidates wider than K in practice (``E`` is about 5e-4 in cosine at d = 4096).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import faiss
import numpy as np

_U = 2.0**-24  # unit roundoff of float32
_SAFETY = 1.5  # margin over the worst-case bound (norms and the bound itself are computed in float64)
_FLOOR = np.float32(np.finfo(np.float32).min)  # lowest finite float32: masked entries (-inf) stay below


def gamma(n: int) -> float:
    """Higham's ``gamma_n``: relative error bound of an n-term float32 dot product, any summation order."""
    nu = n * _U
    return nu / (1.0 - nu)


def window(d: int, query_norm: float | np.ndarray, max_norm: float, metric: str) -> float | np.ndarray:
    """Half-width ``2E`` of the candidate window below the K-th score (see the module docstring)."""
    if metric == "ip":
        magnitude = np.asarray(query_norm, dtype=np.float64) * max_norm
        bound = gamma(d + 2) * magnitude
    else:
        magnitude = (np.asarray(query_norm, dtype=np.float64) + max_norm) ** 2
        bound = gamma(d + 4) * magnitude
    return 2.0 * (2.0 * _SAFETY * bound) + 1e-30  # 2E, with E covering both kernels' errors


@contextlib.contextmanager
def single_thread(work: int, threshold: int = 1 << 20) -> Iterator[None]:
    """Run a small Faiss call on one OpenMP thread: for tiny work, waking a thread pool costs more
    (milliseconds on a loaded machine) than the call itself. Results do not depend on thread count."""
    if work >= threshold:
        yield
        return
    previous = faiss.omp_get_max_threads()
    faiss.omp_set_num_threads(1)
    try:
        yield
    finally:
        faiss.omp_set_num_threads(previous)


def pair_scores(queries: np.ndarray, database: np.ndarray, ids: np.ndarray, metric: str) -> np.ndarray:
    """Reference scores of ``queries[i]`` against ``database[ids[i, j]]`` (-inf where ``ids < 0``).

    Higher is better: the inner product, or the negative squared L2 distance. The value of each pair
    depends only on the two rows, so every search path that calls this agrees bit for bit.
    """
    queries = np.ascontiguousarray(queries, dtype=np.float32)
    ids = np.ascontiguousarray(ids, dtype=np.int64)
    nx, ny = ids.shape
    out = np.empty((nx, ny), dtype=np.float32)
    if nx == 0 or ny == 0:
        return out
    sp = faiss.swig_ptr
    d = database.shape[1]
    with single_thread(nx * ny * d):
        if metric == "ip":
            faiss.fvec_inner_products_by_idx(sp(out), sp(queries), sp(database), sp(ids), d, nx, ny)
        else:
            faiss.fvec_L2sqr_by_idx(sp(out), sp(queries), sp(database), sp(ids), d, nx, ny)
    if metric == "l2":
        np.negative(out, out=out)
    out[ids < 0] = -np.inf
    return out


def select(
    queries: np.ndarray, database: np.ndarray, cand: np.ndarray, k: int, metric: str
) -> tuple[np.ndarray, np.ndarray]:
    """Re-score candidate ids (``(n, m)``, -1 padded) and keep the best ``k``: score desc, id asc."""
    n = cand.shape[0]
    scores = pair_scores(queries, database, cand, metric)
    out_s = np.full((n, k), -np.inf, dtype=np.float32)
    out_i = np.full((n, k), -1, dtype=np.int64)
    if cand.shape[1] == 0:
        return out_s, out_i
    # lexsort: last key is primary. Padding (-1, -inf) sorts last because its score is lowest.
    sort_ids = np.where(cand < 0, np.iinfo(np.int64).max, cand)
    order = np.lexsort((sort_ids, -scores.astype(np.float64)), axis=1)[:, :k]
    m = order.shape[1]
    out_s[:, :m] = np.take_along_axis(scores, order, axis=1)
    out_i[:, :m] = np.take_along_axis(cand, order, axis=1)
    out_i[~np.isfinite(out_s)] = -1
    out_s[out_i < 0] = -np.inf
    return out_s, out_i


def kth_largest(scores: np.ndarray, k: int) -> float:
    """The ``k``-th largest value of a 1-D array (its length is at least ``k``)."""
    if k == 1:
        return float(scores.max())
    n = scores.shape[0]
    return float(np.partition(scores, n - k)[n - k])


def prefix_search_blas(
    database: np.ndarray,
    query: np.ndarray,
    k: int,
    max_id: int,
    metric: str,
    max_norm: float,
    norms2: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Exact top-``k`` of one query among ``database[:max_id]`` with a BLAS matrix-vector product.

    For ``l2``, ``norms2`` holds the squared norms of the database rows (computed when absent).
    """
    prefix = database[:max_id]
    q = np.ascontiguousarray(query, dtype=np.float32).reshape(-1)
    s = prefix @ q
    if metric == "l2":
        n2 = np.einsum("ij,ij->i", prefix, prefix) if norms2 is None else norms2[:max_id]
        s *= 2.0
        s -= n2
        s -= np.float32(q @ q)
    if max_id <= k:
        cand = np.arange(max_id, dtype=np.int64)
    else:
        tau = kth_largest(s, k)
        w = window(database.shape[1], float(np.linalg.norm(q.astype(np.float64))), max_norm, metric)
        cand = np.flatnonzero(s >= tau - w).astype(np.int64)
    return select(q[None, :], database, cand[None, :], k, metric)


def prefix_search_faiss(
    index: faiss.Index, database: np.ndarray, query: np.ndarray, k: int, max_id: int, metric: str, max_norm: float
) -> tuple[np.ndarray, np.ndarray]:
    """Exact top-``k`` of one query with Faiss's flat search and ``IDSelectorRange(0, max_id)``.

    Fetches ``k`` plus a margin, widening until the window below the K-th score is complete.
    """
    q = np.ascontiguousarray(query, dtype=np.float32).reshape(1, -1)
    params = faiss.SearchParameters(sel=faiss.IDSelectorRange(0, max_id))
    w = window(database.shape[1], float(np.linalg.norm(q.astype(np.float64))), max_norm, metric)
    fetch = min(max_id, k + max(8, k))
    while True:
        with single_thread(0):  # one query runs on one thread anyway
            dist, ids = index.search(q, fetch, params=params)
        s = dist[0] if metric == "ip" else -dist[0]
        found = int((ids[0] >= 0).sum())
        if found <= k:
            cand = ids[0][:found]
            break
        tau = s[k - 1]
        if fetch >= max_id or s[fetch - 1] < tau - w:
            cand = ids[0][(s >= tau - w) & (ids[0] >= 0)]
            break
        fetch = min(max_id, fetch * 4)
    return select(q, database, cand[None, :].astype(np.int64), k, metric)


def causal_search_blocks(
    database: np.ndarray,
    queries: np.ndarray,
    k: int,
    max_ids: np.ndarray,
    metric: str,
    max_norm: float,
    block_elements: int = 1 << 22,
    norms2: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Exact top-``k`` of every query ``i`` among ``database[:max_ids[i]]``: blocked GEMM + causal mask.

    Queries are processed in order of ``max_ids`` in blocks whose score matrix holds about
    ``block_elements`` floats; each block multiplies against the prefix its last query may see, masks
    the ids a query may not see, and keeps the candidate window (module docstring) found with a cheap
    lower bound of the K-th score: the smallest of K strided column maxima (K distinct entries).
    """
    queries = np.ascontiguousarray(queries, dtype=np.float32)
    n, d = queries.shape
    max_ids = np.minimum(np.asarray(max_ids, dtype=np.int64), database.shape[0])
    out_s = np.full((n, k), -np.inf, dtype=np.float32)
    out_i = np.full((n, k), -1, dtype=np.int64)
    order = np.argsort(max_ids, kind="stable")
    order = order[max_ids[order] > 0]
    if order.size == 0:
        return out_s, out_i
    # float32 norms (pairwise summation, relative error far below the window's 1.5x safety margin),
    # nudged up: converting the queries to float64 first cost 0.24 s of a 0.97 s batch at d = 4096
    qnorm = np.linalg.norm(queries, axis=1).astype(np.float64) * (1.0 + 1e-5)
    widths = window(d, qnorm, max_norm, metric)
    xnorm2 = None
    if metric == "l2":
        xnorm2 = np.einsum("ij,ij->i", database, database) if norms2 is None else norms2
    start = 0
    while start < order.size:
        width_cols = int(max_ids[order[min(order.size - 1, start + 15)]])
        rows = max(16, min(512, block_elements // max(width_cols, 1)))  # 512: least slack for GEMM speed (measured 2048..256)
        block = order[start : start + rows]
        start += rows
        bmax = max_ids[block]
        m = int(bmax[-1])
        s = np.empty((block.size, m), dtype=np.float32)
        np.matmul(queries[block], database[:m].T, out=s)
        if metric == "l2":
            s *= 2.0
            s -= xnorm2[None, :m]
            s -= np.einsum("ij,ij->i", queries[block], queries[block])[:, None]
        lo = int(bmax[0])
        if lo < m:  # causal mask inside the block's last columns
            mask = np.arange(lo, m)[None, :] >= bmax[:, None]
            s[:, lo:m][mask] = -np.inf
        # the exact K-th score of every row (introselect), then the window below it (module docstring);
        # a row with fewer than K visible ids has tau = -inf and keeps all of them
        kk = min(k, m)
        tau = np.partition(s, m - kk, axis=1)[:, m - kk]
        thr = np.maximum(tau.astype(np.float64) - widths[block], _FLOOR).astype(np.float32)
        r, c = np.nonzero(s >= thr[:, None])
        counts = np.bincount(r, minlength=block.size)
        offsets = np.concatenate(([0], np.cumsum(counts)))
        cand = np.full((block.size, max(int(counts.max()), 1)), -1, dtype=np.int64)
        cand[r, np.arange(r.size) - offsets[r]] = c
        bs, bi = select(queries[block], database, cand, k, metric)
        out_s[block], out_i[block] = bs, bi
    return out_s, out_i
