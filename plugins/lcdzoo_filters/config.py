"""Config schemas of the filters (kept light: registering imports nothing heavy)."""

from __future__ import annotations

from dataclasses import dataclass

from lcdzoo.api import PartConfig


@dataclass
class TemporalConfig(PartConfig):
    support: int = 2  # previous consecutive queries that must agree
    radius: int = 10  # frames: how far an agreeing candidate of a previous query may lie
