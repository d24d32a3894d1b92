"""The published leaderboard: ``python -m lcdzoo.leaderboard publish [RUN_DIRS...]`` and ``check``.

- ``schema.py``: validation of a run's metrics.json (malformed or inconsistent: rejected, named);
- ``collect.py``: finding runs (single and sweeps), importing them into ``leaderboard/runs/``;
- ``rows.py``: one row per run, with provenance;
- ``tables.py``: README.md, results.csv, results.json;
- ``html.py``: index.html (sortable tables, the plots; works from disk);
- ``plots.py``: per-dataset PR curves and latency against the budget;
- ``publish.py``: publish and check (byte-for-byte regeneration).
"""
