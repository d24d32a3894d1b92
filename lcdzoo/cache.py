"""Where fitted state and generated data are cached: ``$LCDZOO_CACHE`` or ``~/.cache/lcdzoo``.

Cached files are keyed by a hash of everything that determines them (:func:`content_key`), so a
changed configuration never reuses stale state, and are written atomically.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any


def cache_root() -> Path:
    """The cache folder (created on first use, not at import)."""
    root = Path(os.environ.get("LCDZOO_CACHE") or Path.home() / ".cache" / "lcdzoo").expanduser()
    root.mkdir(parents=True, exist_ok=True)
    return root


def cache_dir(*parts: str) -> Path:
    """A sub-folder of the cache, e.g. ``cache_dir("world", key)``."""
    path = cache_root().joinpath(*parts)
    path.mkdir(parents=True, exist_ok=True)
    return path


def content_key(*items: Any, length: int = 16) -> str:
    """A short stable hash of JSON-serialisable items (configs, file lists, versions)."""
    blob = json.dumps(items, sort_keys=True, default=str, separators=(",", ":")).encode()
    return hashlib.sha256(blob).hexdigest()[:length]
