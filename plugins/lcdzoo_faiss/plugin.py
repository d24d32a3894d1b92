"""Entry point of the Faiss indexes (imports nothing heavy: factories are named as strings)."""

from __future__ import annotations

import lcdzoo
from lcdzoo.api import DENSE


@lcdzoo.hookimpl
def lcdzoo_register_indexes(registry):
    from lcdzoo_faiss.config import FlatConfig

    registry.add(
        "faiss_flat",
        "lcdzoo_faiss.flat:FaissFlat",
        config=FlatConfig,
        accepts=DENSE,
        summary="exact search, inner product (cosine on normalised vectors) or L2",
    )
