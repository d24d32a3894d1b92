"""Validation of a run's ``metrics.json`` before anything is published or drawn from it.

A result that is malformed (a missing key, a wrong type) or inconsistent with itself (a curve
whose recall goes down, a p50 above the p95, more queries than frames) is rejected with one
message that names the file and the field, so a hand-edited or truncated result never reaches
the leaderboard.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from lcdzoo.errors import LcdzooError
from lcdzoo.results import SCHEMA_VERSION

EPS = 1e-9
SUMMARY_KEYS = ("ap", "max_recall_at_100p", "max_f1", "max_recall")
TIMING_KEYS = ("decode_ms", "encode_ms", "retrieve_ms", "total_ms_per_keyframe")


class ResultError(LcdzooError):
    """A result file is malformed or inconsistent; the message names the file and the field."""


class _Checker:
    def __init__(self, source: str):
        self.source = source

    def fail(self, field: str, problem: str) -> None:
        raise ResultError(
            f"{self.source}: {field}: {problem}. This is not a result lcdzoo wrote; rerun the "
            "experiment (python -m lcdzoo ...) and publish its run directory again."
        )

    def get(self, obj: dict, key: str, types: type | tuple, field: str, optional: bool = False) -> Any:
        if not isinstance(obj, dict) or key not in obj:
            if optional:
                return None
            self.fail(f"{field}.{key}" if field else key, "missing")
        value = obj[key]
        if value is None and optional:
            return None
        if isinstance(value, bool) and bool not in (types if isinstance(types, tuple) else (types,)):
            self.fail(f"{field}.{key}" if field else key, f"expected {_names(types)}, got a boolean")
        if not isinstance(value, types):
            self.fail(f"{field}.{key}" if field else key, f"expected {_names(types)}, got {type(value).__name__}")
        if isinstance(value, float) and not math.isfinite(value):
            self.fail(f"{field}.{key}" if field else key, f"not a finite number ({value})")
        return value

    def fraction(self, obj: dict, key: str, field: str) -> float | None:
        value = self.get(obj, key, (int, float), field, optional=True)
        if value is not None and not (-EPS <= value <= 1 + EPS):
            self.fail(f"{field}.{key}", f"{value} is outside [0, 1]")
        return value


def _names(types: type | tuple) -> str:
    return " or ".join(t.__name__ for t in (types if isinstance(types, tuple) else (types,)))


def _check_curve(c: _Checker, summary: dict, field: str) -> None:
    curve = c.get(summary, "curve", dict, field)
    arrays = {k: c.get(curve, k, list, f"{field}.curve") for k in ("precision", "recall", "threshold")}
    lengths = {k: len(v) for k, v in arrays.items()}
    if len(set(lengths.values())) != 1:
        c.fail(f"{field}.curve", f"arrays differ in length {lengths}")
    for name, values in arrays.items():
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in values):
            c.fail(f"{field}.curve.{name}", "holds a value that is not a finite number")
    p, r, t = arrays["precision"], arrays["recall"], arrays["threshold"]
    if any(not (-EPS <= v <= 1 + EPS) for v in p + r):
        c.fail(f"{field}.curve", "precision or recall outside [0, 1]")
    if any(b < a - EPS for a, b in zip(r, r[1:])):
        c.fail(f"{field}.curve.recall", "decreases as the threshold falls")
    if any(b > a + EPS for a, b in zip(t, t[1:])):
        c.fail(f"{field}.curve.threshold", "is not in descending order")
    max_recall = summary.get("max_recall")
    if r and max_recall is not None and abs(r[-1] - max_recall) > 1e-6:
        c.fail(f"{field}.max_recall", f"{max_recall} but the curve ends at recall {r[-1]}")


def _check_summary(c: _Checker, summary: Any, field: str) -> None:
    if not isinstance(summary, dict):
        c.fail(field, f"expected an object, got {type(summary).__name__}")
    values = {k: c.fraction(summary, k, field) for k in SUMMARY_KEYS}
    for k in ("ap", "max_recall_at_100p"):
        if values[k] is not None and values["max_recall"] is not None and values[k] > values["max_recall"] + 1e-6:
            c.fail(f"{field}.{k}", f"{values[k]} exceeds the curve's maximum recall {values['max_recall']}")
    _check_curve(c, summary, field)


def _check_timing(c: _Checker, timing: dict) -> None:
    for key in TIMING_KEYS:
        t = c.get(timing, key, dict, "timing")
        stats = {s: c.get(t, s, (int, float), f"timing.{key}", optional=True) for s in ("mean", "p50", "p95", "max")}
        if any(v is not None and v < 0 for v in stats.values()):
            c.fail(f"timing.{key}", f"negative time {stats}")
        p50, p95, mx = stats["p50"], stats["p95"], stats["max"]
        if None not in (p50, p95, mx) and not (p50 <= p95 + 1e-9 and p95 <= mx + 1e-9):
            c.fail(f"timing.{key}", f"p50 {p50} <= p95 {p95} <= max {mx} does not hold")
    budget = c.get(timing, "budget_ms", (int, float), "timing")
    within = c.get(timing, "within_budget_p95", bool, "timing", optional=True)
    p95 = timing["total_ms_per_keyframe"].get("p95")
    if within is not None and p95 is not None and within != (p95 <= budget):
        c.fail("timing.within_budget_p95", f"says {within} but the p95 is {p95:.3f} ms against {budget} ms")


def validate_metrics(metrics: Any, source: str) -> dict[str, Any]:
    """Check ``metrics`` (a parsed metrics.json) and return it; raise ResultError naming ``source``."""
    c = _Checker(source)
    if not isinstance(metrics, dict):
        c.fail("(top level)", f"expected an object, got {type(metrics).__name__}")
    version = c.get(metrics, "schema_version", int, "")
    if version != SCHEMA_VERSION:
        c.fail("schema_version", f"{version}, but this lcdzoo reads version {SCHEMA_VERSION}")
    for key in ("dataset", "descriptor", "index", "filter"):
        if not c.get(metrics, key, str, "").strip():
            c.fail(key, "empty")
    counts = {k: c.get(metrics, k, int, "") for k in ("n_frames", "n_queries", "n_queries_with_loop", "n_gt_pairs")}
    if any(v < 0 for v in counts.values()):
        c.fail("n_*", f"negative count {counts}")
    if counts["n_queries"] > counts["n_frames"]:
        c.fail("n_queries", f"{counts['n_queries']} queries but only {counts['n_frames']} frames")
    if counts["n_queries_with_loop"] > counts["n_queries"]:
        c.fail("n_queries_with_loop", f"{counts['n_queries_with_loop']} exceeds the {counts['n_queries']} queries")
    if counts["n_queries_with_loop"] > counts["n_gt_pairs"]:
        c.fail("n_gt_pairs", f"{counts['n_gt_pairs']} pairs cannot give {counts['n_queries_with_loop']} queries a loop")

    top_k = c.get(metrics, "top_k", dict, "")
    if not top_k:
        c.fail("top_k", "empty")
    for k in top_k:
        if not k.isdigit() or int(k) < 1:
            c.fail("top_k", f"key {k!r} is not a positive integer K")
    per_query = c.get(metrics, "per_query", dict, "")
    recall_at_n = c.get(metrics, "recall_at_n", dict, "")
    if set(per_query) != set(top_k):
        c.fail("per_query", f"has K {sorted(per_query)} but top_k has {sorted(top_k)}")
    previous = -1.0
    for k in sorted(top_k, key=int):
        _check_summary(c, top_k[k], f"top_k.{k}")
        _check_summary(c, per_query[k], f"per_query.{k}")
        n_true = top_k[k].get("n_true_candidates")
        n_cand = top_k[k].get("n_candidates")
        if isinstance(n_true, int) and isinstance(n_cand, int) and not 0 <= n_true <= n_cand <= int(k) * counts["n_queries"]:
            c.fail(f"top_k.{k}", f"{n_true} true of {n_cand} candidates does not fit {counts['n_queries']} queries x {k}")
        value = c.fraction(recall_at_n, k, "recall_at_n")
        if value is not None:
            if value < previous - EPS:
                c.fail(f"recall_at_n.{k}", f"{value} is below Recall@ a smaller K ({previous})")
            previous = value

    _check_timing(c, c.get(metrics, "timing", dict, ""))
    dinfo = c.get(metrics, "descriptor_info", dict, "")
    c.get(dinfo, "bytes_per_frame", (int, float), "descriptor_info")
    fit = dinfo.get("fit_split", dinfo.get("fitted_on"))  # the runner's account (older runs: fitted_on)
    if not isinstance(fit, str):
        c.fail("descriptor_info.fit_split", "missing or not a string (what the descriptor was fitted on)")
    c.get(c.get(metrics, "index_info", dict, ""), "memory_bytes", int, "index_info")
    env = c.get(metrics, "environment", dict, "")
    c.get(env, "packages", dict, "environment")
    c.get(env, "git", dict, "environment")
    c.get(env, "cpu", str, "environment")
    return metrics


def load_metrics(path: Path) -> dict[str, Any]:
    """Read and validate a metrics.json; every failure is a ResultError that names the file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ResultError(f"{path}: cannot be read ({exc.strerror}); is this a complete lcdzoo run directory?") from None
    try:
        metrics = json.loads(text, parse_constant=lambda name: _reject_constant(path, name))
    except json.JSONDecodeError as exc:
        raise ResultError(f"{path}: not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg}).") from None
    return validate_metrics(metrics, str(path))


def _reject_constant(path: Path, name: str) -> Any:
    raise ResultError(f"{path}: holds {name}, which is not a number JSON allows; the file was not written by lcdzoo.")
