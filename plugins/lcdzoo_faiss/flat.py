"""``faiss_flat``: exact nearest-neighbour search with Faiss, the past only.

The exclusion window is applied inside the search with ``IDSelectorRange(0, max_id)``: Faiss
scans only the prefix of the database, so the ``k`` result slots are never spent on recent frames
and the cost is that of a prefix scan. Scores are higher-is-better: the inner product (cosine on
L2-normalised vectors) or, for ``metric=l2``, the negative squared L2 distance.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import faiss
import numpy as np

from lcdzoo.api import DENSE, Index, PartConfig
from lcdzoo.errors import ConfigError, PluginOutputError


@dataclass
class FlatConfig(PartConfig):
    metric: str = "ip"  # "ip" (inner product) or "l2"


class FaissFlat(Index):
    accepts = DENSE

    def __init__(self, config: FlatConfig):
        if config.metric not in ("ip", "l2"):
            raise ConfigError(f"index.metric must be 'ip' or 'l2', got '{config.metric}'")
        self.metric = config.metric
        self._index: faiss.Index | None = None

    def _ensure(self, d: int) -> faiss.Index:
        if self._index is None:
            self._index = faiss.IndexFlatIP(d) if self.metric == "ip" else faiss.IndexFlatL2(d)
        elif self._index.d != d:
            raise PluginOutputError(f"faiss_flat: vectors of dimension {d} given to an index of dimension {self._index.d}")
        return self._index

    def add(self, vectors: np.ndarray) -> None:
        vectors = np.ascontiguousarray(vectors, dtype=np.float32)
        self._ensure(vectors.shape[1]).add(vectors)

    def search(self, queries: np.ndarray, k: int, max_id: int) -> tuple[np.ndarray, np.ndarray]:
        queries = np.ascontiguousarray(queries, dtype=np.float32)
        n = queries.shape[0]
        max_id = min(int(max_id), len(self))
        if max_id <= 0:
            return np.full((n, k), -np.inf, np.float32), np.full((n, k), -1, np.int64)
        index = self._ensure(queries.shape[1])
        params = faiss.SearchParameters(sel=faiss.IDSelectorRange(0, max_id))
        scores, ids = index.search(queries, k, params=params)
        if self.metric == "l2":
            scores = -scores
        scores = scores.astype(np.float32, copy=False)
        scores[ids < 0] = -np.inf
        return scores, ids.astype(np.int64, copy=False)

    def __len__(self) -> int:
        return 0 if self._index is None else int(self._index.ntotal)

    def memory_bytes(self) -> int:
        return 0 if self._index is None else int(self._index.ntotal) * int(self._index.d) * 4

    def info(self) -> dict[str, Any]:
        return {"factory": "Flat", "metric": self.metric, "exact": True}
