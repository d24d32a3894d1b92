"""Shared fixtures (helpers live in tests/helpers.py)."""

from __future__ import annotations

import pytest

from tests.helpers import LoopSequence


@pytest.fixture(scope="session")
def loop_sequence() -> LoopSequence:
    return LoopSequence()
