"""``faiss_flat``: exact nearest-neighbour search, the past only, in the stream and in batch mode.

The vectors live in a Faiss ``IndexFlat``. A stream search scans only the prefix ``[0, max_id)``
(``kernel=faiss``, the default: Faiss's SIMD distance kernel over the contiguous prefix;
``kernel=blas``: a matrix-vector product over the prefix view on BLAS's threads), so later ids are
never read and the ``k`` result slots are never spent on recent frames.
:meth:`FaissFlat.search_causal` evaluates all queries at once with blocked matrix products and a
causal mask. All three paths return identical ids and bit-identical scores (``lcdzoo_faiss.exact``
says why). Scores are higher-is-better: the inner product (cosine on L2-normalised vectors) or, for
``metric=l2``, the negative squared L2 distance. Padding is id -1 with score -inf.
"""

from __future__ import annotations

from typing import Any

import faiss
import numpy as np

from lcdzoo.api import DENSE, Index
from lcdzoo.errors import ConfigError, PluginOutputError
from lcdzoo_faiss import exact
from lcdzoo_faiss.config import FlatConfig

__all__ = ["FaissFlat", "FlatConfig"]


def check_metric(metric: str) -> str:
    if metric not in ("ip", "l2"):
        raise ConfigError(f"index.metric must be 'ip' or 'l2', got '{metric}'")
    return metric


class FaissFlat(Index):
    accepts = DENSE

    def __init__(self, config: FlatConfig):
        self.metric = check_metric(config.metric)
        if config.kernel not in ("blas", "faiss"):
            raise ConfigError(f"index.kernel must be 'blas' or 'faiss', got '{config.kernel}'")
        if config.batch_block < 1024:
            raise ConfigError(f"index.batch_block must be at least 1024 floats, got {config.batch_block}")
        self.kernel = config.kernel
        self.batch_block = int(config.batch_block)
        self._index: faiss.Index | None = None
        self._max_norm = 0.0
        self._norms2 = np.zeros(0, dtype=np.float32)  # squared norms (l2), capacity grows by doubling
        self._scratch = np.zeros(0, dtype=np.float32)  # one query's prefix scores, capacity grows by doubling

    def _ensure(self, d: int) -> faiss.Index:
        if self._index is None:
            self._index = faiss.IndexFlatIP(d) if self.metric == "ip" else faiss.IndexFlatL2(d)
        elif self._index.d != d:
            raise PluginOutputError(
                f"faiss_flat: vectors of dimension {d} given to an index of dimension {self._index.d}"
            )
        return self._index

    def database(self) -> np.ndarray:
        """A zero-copy ``(n, d)`` view of the stored vectors (valid until the next :meth:`add`)."""
        if self._index is None or self._index.ntotal == 0:
            return np.zeros((0, 0 if self._index is None else self._index.d), dtype=np.float32)
        n, d = int(self._index.ntotal), int(self._index.d)
        return faiss.rev_swig_ptr(self._index.get_xb(), n * d).reshape(n, d)

    def add(self, vectors: np.ndarray) -> None:
        vectors = np.ascontiguousarray(vectors, dtype=np.float32)
        if vectors.ndim != 2:
            raise PluginOutputError(f"faiss_flat: expected (n, d) vectors, got shape {vectors.shape}")
        self._ensure(vectors.shape[1]).add(vectors)
        if len(vectors):
            norms = np.linalg.norm(vectors.astype(np.float64), axis=1)
            self._max_norm = max(self._max_norm, float(norms.max()))
            if self.metric == "l2":
                self._store_norms2(np.einsum("ij,ij->i", vectors, vectors))
            if len(self) > self._scratch.shape[0]:
                self._scratch = np.zeros(max(len(self), 2 * self._scratch.shape[0], 1024), dtype=np.float32)

    def _store_norms2(self, values: np.ndarray) -> None:
        start = len(self) - len(values)
        if len(self) > self._norms2.shape[0]:
            grown = np.zeros(max(len(self), 2 * self._norms2.shape[0], 1024), dtype=np.float32)
            grown[:start] = self._norms2[:start]
            self._norms2 = grown
        self._norms2[start : len(self)] = values

    def _empty(self, n: int, k: int) -> tuple[np.ndarray, np.ndarray]:
        return np.full((n, k), -np.inf, np.float32), np.full((n, k), -1, np.int64)

    def search(self, queries: np.ndarray, k: int, max_id: int) -> tuple[np.ndarray, np.ndarray]:
        queries = np.ascontiguousarray(queries, dtype=np.float32)
        n = queries.shape[0]
        max_id = min(int(max_id), len(self))
        if max_id <= 0 or k <= 0:
            return self._empty(n, max(k, 0))
        self._ensure(queries.shape[1])
        db = self.database()
        if n == 1 and self.kernel == "faiss":  # the stream's call, once per frame: nothing around it
            return exact.prefix_search_scan(db, queries[0], k, max_id, self.metric, self._max_norm, self._scratch)
        scores, ids = self._empty(n, k)
        for i in range(n):
            if self.kernel == "blas":
                s, j = exact.prefix_search_blas(
                    db, queries[i], k, max_id, self.metric, self._max_norm, self._norms_or_none()
                )
            else:
                s, j = exact.prefix_search_scan(db, queries[i], k, max_id, self.metric, self._max_norm, self._scratch)
            scores[i], ids[i] = s[0], j[0]
        return scores, ids

    def search_causal(
        self, queries: np.ndarray, k: int, max_ids: np.ndarray, timings: dict[str, float] | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """All queries at once, query ``i`` among ids ``[0, max_ids[i])``: exactly what :meth:`search` returns.

        ``timings``, when given, receives the seconds of each stage (``exact.causal_search_blocks``)."""
        queries = np.ascontiguousarray(queries, dtype=np.float32)
        max_ids = np.asarray(max_ids)
        if queries.ndim != 2 or max_ids.shape != (queries.shape[0],):
            raise PluginOutputError(
                f"faiss_flat.search_causal: expected (n, d) queries and n max_ids, got shapes "
                f"{queries.shape} and {max_ids.shape}"
            )
        if len(self) == 0 or k <= 0:
            return self._empty(queries.shape[0], max(k, 0))
        self._ensure(queries.shape[1])
        return exact.causal_search_blocks(
            self.database(),
            queries,
            k,
            max_ids,
            self.metric,
            self._max_norm,
            self.batch_block,
            self._norms_or_none(),
            timings,
        )

    def _norms_or_none(self) -> np.ndarray | None:
        return self._norms2[: len(self)] if self.metric == "l2" else None

    def __len__(self) -> int:
        return 0 if self._index is None else int(self._index.ntotal)

    def memory_bytes(self) -> int:
        return 0 if self._index is None else int(self._index.ntotal) * int(self._index.d) * 4

    def info(self) -> dict[str, Any]:
        return {
            "factory": "Flat",
            "metric": self.metric,
            "exact": True,
            "kernel": self.kernel,
            "search_params": {},
            "train_source": None,
            "train_size": 0,
        }
