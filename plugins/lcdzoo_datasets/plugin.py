"""Entry point of the dataset loaders (imports nothing heavy)."""

from __future__ import annotations

import lcdzoo


@lcdzoo.hookimpl
def lcdzoo_register_datasets(registry):
    pass
