"""Shared fixtures (helpers live in tests/helpers.py)."""

from __future__ import annotations

import pytest

from tests.helpers import LoopSequence


@pytest.fixture(scope="session")
def loop_sequence() -> LoopSequence:
    return LoopSequence()


@pytest.fixture(scope="module")
def module_cache(tmp_path_factory):
    """A private ``LCDZOO_CACHE`` shared by one test module: fitted parts and generated worlds are
    reused between its tests (each costs seconds) and never touch ~/.cache."""
    folder = tmp_path_factory.mktemp("cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("LCDZOO_CACHE", str(folder))
        yield folder
