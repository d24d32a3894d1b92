"""lcdzoo: a plugin framework and benchmark harness for loop closure detection (LCD).

Importing the package does no work: plugins are discovered only when a registry is built
(:func:`lcdzoo.registry.build_registry`), so importing lcdzoo stays cheap and side-effect free.
"""

from __future__ import annotations

import pluggy

__version__ = "0.1.0"

#: Marker for plugin hook implementations: ``@lcdzoo.hookimpl``.
hookimpl = pluggy.HookimplMarker("lcdzoo")

__all__ = ["__version__", "hookimpl"]
