"""Atomic writes: an interrupted write leaves the previous file whole and no temporary behind."""

from __future__ import annotations

import json

import pytest

from lcdzoo.atomic import write_atomic, write_json_atomic


def test_interrupted_write_keeps_the_old_file(tmp_path):
    path = tmp_path / "metrics.json"
    write_json_atomic(path, {"ap": 0.5})

    def half_then_crash(tmp):
        with open(tmp, "w") as fh:
            fh.write('{"ap": 0.')
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_atomic(path, half_then_crash)
    assert json.loads(path.read_text()) == {"ap": 0.5}
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.json"]


def test_nan_is_refused_rather_than_written(tmp_path):
    with pytest.raises(ValueError):
        write_json_atomic(tmp_path / "m.json", {"ap": float("nan")})
    assert not (tmp_path / "m.json").exists()
