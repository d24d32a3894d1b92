"""Aggregation: one flat row per run (the leaderboard's columns) and its provenance.

Columns follow the issue: descriptor, index, filter, AP at every K, maximum recall at 100 %
precision, per-query Recall@K, encode and retrieval p50/p95, ms per keyframe against the 100 ms
budget, descriptor bytes, index memory, what the descriptor was fitted on, weights and device.
"""

from __future__ import annotations

import shlex
from pathlib import PurePath
from typing import Any

from lcdzoo.leaderboard.collect import Run

DEFAULT_K = (1, 5, 10, 25)


def all_k(runs: list[Run]) -> list[int]:
    """Every K that any run computed, sorted."""
    ks = {int(k) for r in runs for k in r.metrics["top_k"]}
    return sorted(ks)


def _weights(dinfo: dict[str, Any]) -> str:
    """What the descriptor's learned state came from, short enough for a table cell."""
    if dinfo.get("weights"):
        return PurePath(str(dinfo["weights"])).name
    if isinstance(dinfo.get("checkpoint"), dict) and dinfo["checkpoint"].get("path"):
        return PurePath(str(dinfo["checkpoint"]["path"])).name
    vocab = dinfo.get("vocabulary")
    if isinstance(vocab, dict):
        words = vocab.get("n_words")
        return f"vocabulary {words} words" + (f" ({str(vocab['sha256'])[:8]})" if vocab.get("sha256") else "")
    return "none"


def _device(metrics: dict[str, Any]) -> str:
    env = metrics["environment"]
    dinfo = metrics["descriptor_info"]
    name = dinfo.get("device_name") if dinfo.get("device_name") not in (None, "cpu") else None
    device = str(dinfo.get("device") or "cpu")
    if device.startswith("cuda") or name:
        return f"{device} ({name or env.get('gpu') or 'GPU'})"
    return f"cpu, {env.get('threads', '?')} threads ({env.get('cpu', '?')})"


def _timing(t: dict[str, Any], key: str, stat: str) -> float | None:
    return t.get(key, {}).get(stat)


def row(run: Run, ks: list[int]) -> dict[str, Any]:
    """The leaderboard row of one run; None where a value does not exist (a K it did not compute)."""
    m = run.metrics
    t = m["timing"]
    out: dict[str, Any] = {
        "run": run.name,
        "dataset": m["dataset"],
        "descriptor": m["descriptor"],
        "index": m["index"],
        "filter": m["filter"],
        "mode": m.get("mode"),
        "n_frames": m["n_frames"],
        "n_queries": m["n_queries"],
        "n_queries_with_loop": m["n_queries_with_loop"],
        "n_gt_pairs": m["n_gt_pairs"],
    }
    for k in ks:
        s = m["top_k"].get(str(k), {})
        out[f"ap@{k}"] = s.get("ap")
    for k in ks:
        out[f"max_recall_100p@{k}"] = m["top_k"].get(str(k), {}).get("max_recall_at_100p")
    for k in ks:
        out[f"max_f1@{k}"] = m["top_k"].get(str(k), {}).get("max_f1")
    for k in ks:
        out[f"per_query_ap@{k}"] = m["per_query"].get(str(k), {}).get("ap")
    for k in ks:
        out[f"recall_at_n@{k}"] = m["recall_at_n"].get(str(k))
    for key, label in (("encode_ms", "encode"), ("retrieve_ms", "retrieve"), ("total_ms_per_keyframe", "total")):
        for stat in ("p50", "p95"):
            out[f"{label}_ms_{stat}"] = _timing(t, key, stat)
    out["add_ms_p50"] = _timing(t, "add_ms", "p50")  # index insertion, outside T (newer runs only)
    out["total_ms_mean"] = _timing(t, "total_ms_per_keyframe", "mean")
    out["budget_ms"] = t["budget_ms"]
    out["within_budget_p95"] = t.get("within_budget_p95")
    out["encode_total_s"] = t.get("encode_total_s")
    out["retrieve_total_s"] = t.get("retrieve_total_s")
    out["descriptor_bytes"] = m["descriptor_info"]["bytes_per_frame"]
    out["index_memory_bytes"] = m["index_info"]["memory_bytes"]
    dinfo = m["descriptor_info"]
    out["fitted_on"] = dinfo.get("fit_split", dinfo.get("fitted_on"))
    out["index_trained_on"] = m["index_info"].get("trained_on") or "nothing (no training needed)"
    out["weights"] = _weights(m["descriptor_info"])
    out["device"] = _device(m)
    vs_exact = m.get("retrieval_recall_vs_exact") or {}
    out["recall_vs_exact@1"] = vs_exact.get(str(min(ks))) if ks else None
    out[f"recall_vs_exact@{max(ks) if ks else 0}"] = vs_exact.get(str(max(ks))) if ks else None
    out.update(provenance(run))
    return out


def provenance(run: Run) -> dict[str, Any]:
    """Where the result came from: git revision, packages, machine, config hash, file digests."""
    env = run.metrics["environment"]
    git = env.get("git", {})
    packages = env.get("packages", {})
    return {
        "git_commit": git.get("commit"),
        "git_dirty": git.get("dirty"),
        "packages": ";".join(f"{k}={v}" for k, v in sorted(packages.items())),
        "python": env.get("python"),
        "machine": env.get("machine"),
        "cpu": env.get("cpu"),
        "cpu_count": env.get("cpu_count"),
        "gpu": env.get("gpu"),
        "platform": env.get("platform"),
        "command": " ".join(["python -m lcdzoo", *(shlex.quote(o) for o in run.overrides)]),
        "config_hash": run.config_hash,
        "metrics_sha256": run.digests["metrics.json"],
    }


def sort_key(r: dict[str, Any], ks: list[int]) -> tuple:
    """Rows within a dataset: best AP at the smallest K first, then by name (deterministic)."""
    ap = r.get(f"ap@{ks[0]}") if ks else None
    return (-(ap if ap is not None else -1.0), r["run"])


def rows_by_dataset(runs: list[Run]) -> tuple[list[int], dict[str, list[dict[str, Any]]]]:
    """Rows grouped by dataset (datasets sorted by name, rows by :func:`sort_key`)."""
    ks = all_k(runs)
    groups: dict[str, list[dict[str, Any]]] = {}
    for run in runs:
        r = row(run, ks)
        groups.setdefault(r["dataset"], []).append(r)
    return ks, {d: sorted(groups[d], key=lambda r: sort_key(r, ks)) for d in sorted(groups)}
