"""Entry point of the built-in filters (imports nothing heavy)."""

from __future__ import annotations

import lcdzoo


@lcdzoo.hookimpl
def lcdzoo_register_filters(registry):
    from lcdzoo_filters.config import TemporalConfig

    registry.add(
        "temporal",
        "lcdzoo_filters.temporal:TemporalConsistency",
        config=TemporalConfig,
        summary="accept a candidate only when the previous queries retrieved the same place (ORB-SLAM style)",
    )
