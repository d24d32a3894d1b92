"""Errors of the NetVLAD plugin, derived from lcdzoo's user-facing error classes."""

from __future__ import annotations

from lcdzoo.errors import ConfigError


class CheckpointError(ConfigError):
    """A weights file is missing, unsafe (carries code) or not in a supported layout."""
