"""Finding finished runs and importing them into ``leaderboard/runs/<name>/``.

A run directory is one with a ``metrics.json`` (lcdzoo writes it last, so its presence marks a
complete run); a Hydra multirun sweep is a folder of such directories, found recursively. The
imported copy holds only what ``publish`` needs, kept small for the repository: ``metrics.json``
with its curves thinned to :data:`CURVE_POINTS` points (summaries are the run's own, computed
on every point), the resolved ``config.yaml`` and Hydra's ``overrides.yaml`` (the command line).
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lcdzoo.atomic import write_text_atomic
from lcdzoo.leaderboard.schema import ResultError, load_metrics

CURVE_POINTS = 200
RUN_FILES = ("metrics.json", "config.yaml", "overrides.yaml")


@dataclass
class Run:
    """A run as the leaderboard sees it: its folder name, metrics, config and command line."""

    name: str
    metrics: dict[str, Any]
    config_yaml: str
    overrides: list[str]
    digests: dict[str, str]  # file name -> sha256 of the committed copy

    @property
    def config_hash(self) -> str:
        return config_hash(self.config_yaml)


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def config_hash(config_yaml: str) -> str:
    """Hash of the resolved configuration, ignoring display-only settings (eval.progress)."""
    import yaml

    cfg = yaml.safe_load(config_yaml) or {}
    if isinstance(cfg.get("eval"), dict):
        cfg["eval"].pop("progress", None)
    if isinstance(cfg.get("dataset"), dict):
        cfg["dataset"].pop("progress", None)
    return sha256(json.dumps(cfg, sort_keys=True).encode())[:16]


def find_run_dirs(paths: list[Path]) -> list[Path]:
    """Every directory at or under ``paths`` holding a metrics.json, sorted; an error if none."""
    found: set[Path] = set()
    for path in paths:
        path = Path(path)
        if not path.exists():
            raise ResultError(f"{path}: no such run directory.")
        if path.is_file():
            raise ResultError(f"{path}: give the run directory (the folder holding metrics.json), not a file.")
        hits = [path] if (path / "metrics.json").is_file() else [m.parent for m in path.rglob("metrics.json")]
        if not hits:
            raise ResultError(f"{path}: holds no metrics.json; the run did not finish, or this is not a run directory.")
        found.update(p.resolve() for p in hits)
    return sorted(found)


def slug(text: str) -> str:
    """A file-name-safe form of a part name (names may hold any character)."""
    return re.sub(r"[^a-z0-9_.-]+", "-", str(text).lower()).strip("-.") or "x"


def base_name(metrics: dict[str, Any]) -> str:
    parts = [metrics["dataset"], metrics["descriptor"], metrics["index"]]
    if metrics.get("filter") not in (None, "none"):
        parts.append(metrics["filter"])
    return "__".join(slug(p) for p in parts)


def _thin(curve: dict[str, list[float]], limit: int) -> dict[str, list[float]]:
    """Keep ``limit`` points: half evenly along the curve's length in (recall, precision), half
    evenly by rank, first and last always, so steep and flat stretches both keep their shape."""
    n = len(curve["threshold"])
    if n <= limit:
        return curve
    r, p = np.asarray(curve["recall"]), np.asarray(curve["precision"])
    length = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(r), np.diff(p)))])
    by_length = np.searchsorted(length, np.linspace(0.0, length[-1], limit // 2)) if length[-1] > 0 else []
    by_rank = np.linspace(0, n - 1, limit - limit // 2).round().astype(np.int64)
    keep = np.unique(np.concatenate([by_rank, np.minimum(by_length, n - 1), [0, n - 1]]).astype(np.int64))
    return {k: [v[i] for i in keep] for k, v in curve.items()}


def slim(metrics: dict[str, Any], limit: int = CURVE_POINTS) -> dict[str, Any]:
    """A copy of ``metrics`` with every curve thinned to ``limit`` points (first and last kept)."""
    out = json.loads(json.dumps(metrics))
    for group in ("top_k", "per_query"):
        for summary in out[group].values():
            summary["curve"] = _thin(summary["curve"], limit)
    return out


def compact_json(obj: Any) -> str:
    """Indented JSON with every list of numbers on one line (small files, readable diffs)."""
    text = json.dumps(obj, indent=2, allow_nan=False)
    return re.sub(r"\[\s+([^\[\]{}\"]*?)\s+\]", lambda m: "[" + re.sub(r"\s+", " ", m.group(1)) + "]", text) + "\n"


def _read_overrides(run_dir: Path) -> list[str]:
    import yaml

    path = run_dir / ".hydra" / "overrides.yaml"
    if not path.is_file():
        path = run_dir / "overrides.yaml"
    if not path.is_file():
        return []
    items = yaml.safe_load(path.read_text()) or []
    return [str(x) for x in items if not str(x).startswith("hydra.")]


def import_runs(run_dirs: list[Path], runs_root: Path) -> list[str]:
    """Copy the runs into ``runs_root`` (validated, slimmed); returns their names.

    A run replaces a committed one of the same name (descriptor, index, dataset, filter); runs of
    one batch that share a name (a sweep) are told apart by their config hash.
    """
    loaded = []
    for run_dir in run_dirs:
        metrics = load_metrics(run_dir / "metrics.json")
        config_path = run_dir / "config.yaml"
        if not config_path.is_file():
            raise ResultError(f"{config_path}: missing; a complete lcdzoo run writes config.yaml before metrics.json.")
        config_yaml = config_path.read_text()
        loaded.append((base_name(metrics), metrics, config_yaml, _read_overrides(run_dir)))
    counts: dict[str, int] = {}
    for name, *_ in loaded:
        counts[name] = counts.get(name, 0) + 1
    names = []
    for name, metrics, config_yaml, overrides in loaded:
        if counts[name] > 1:
            name = f"{name}__{config_hash(config_yaml)[:8]}"
        folder = runs_root / name
        write_text_atomic(folder / "metrics.json", compact_json(slim(metrics)))
        write_text_atomic(folder / "config.yaml", config_yaml)
        write_text_atomic(folder / "overrides.yaml", "".join(f"- {json.dumps(o)}\n" for o in overrides))
        names.append(name)
    return names


def load_runs(runs_root: Path) -> list[Run]:
    """Every committed run under ``runs_root``, validated, sorted by name."""
    import yaml

    runs = []
    if not runs_root.is_dir():
        return runs
    for folder in sorted(p for p in runs_root.iterdir() if p.is_dir()):
        extra = sorted(p.name for p in folder.iterdir() if p.name not in RUN_FILES)
        if extra:
            raise ResultError(f"{folder}: unexpected files {extra}; a leaderboard run holds only {list(RUN_FILES)}.")
        for name in RUN_FILES:
            if not (folder / name).is_file():
                raise ResultError(f"{folder / name}: missing; import the run with `python -m lcdzoo.leaderboard publish RUN_DIR`.")
        metrics = load_metrics(folder / "metrics.json")
        config_yaml = (folder / "config.yaml").read_text()
        try:
            overrides = [str(o) for o in (yaml.safe_load((folder / "overrides.yaml").read_text()) or [])]
        except yaml.YAMLError as exc:
            raise ResultError(f"{folder / 'overrides.yaml'}: not valid YAML ({exc}).") from None
        digests = {name: sha256((folder / name).read_bytes()) for name in RUN_FILES}
        runs.append(Run(folder.name, metrics, config_yaml, overrides, digests))
    return runs
