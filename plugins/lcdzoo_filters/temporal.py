"""``temporal``: temporal consistency, the check ORB-SLAM and the paper put after retrieval.

A true loop closure is seen by several consecutive keyframes: when the camera revisits a place,
the previous queries retrieved candidates near the same place too. A candidate ``c`` of query
``q_i`` is accepted only when each of the ``support`` previous queries has a candidate within
``radius`` frames of ``c`` (in either direction, so revisits driven the other way pass too).
An isolated match, the typical perceptual-aliasing false positive, has no such support and is
rejected. The first ``support`` queries have no history and are rejected.

``radius`` is in frames: with ``eval.keyframe_stride`` s, consecutive queries are s frames apart,
so scale it with the stride.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lcdzoo.api import Candidates, Filter, Sequence
from lcdzoo.errors import ConfigError
from lcdzoo_filters.config import TemporalConfig


class TemporalConsistency(Filter):
    def __init__(self, config: TemporalConfig):
        if config.support < 1 or config.radius < 0:
            raise ConfigError(f"filter.support must be >= 1 and filter.radius >= 0, got {config.support}, {config.radius}")
        self.support, self.radius = int(config.support), int(config.radius)

    def apply(self, candidates: Candidates, sequence: Sequence) -> np.ndarray:
        ids = candidates.ids
        q, _ = ids.shape
        accepted = ids >= 0
        accepted[: min(self.support, q)] = False
        for m in range(1, self.support + 1):
            if m >= q:
                break
            current, previous = ids[m:], ids[:-m]
            close = (np.abs(current[:, :, None] - previous[:, None, :]) <= self.radius) & (previous[:, None, :] >= 0)
            accepted[m:] &= close.any(axis=2)
        return accepted

    def info(self) -> dict[str, Any]:
        return {"support": self.support, "radius": self.radius}
