"""Figures and tables of the paper for one or several runs: ``python -m lcdzoo.report RUN_DIR...``.

- ``pr.py``: Fine-Grained Top-K PR curves, methods overlaid (the paper's Fig. 7-10);
- ``similarity.py``: the frame-to-frame similarity heatmap (Fig. 3) beside the ground truth;
- ``trajectory.py``: ground-truth loop clusters on the trajectory (Fig. 4) and the accepted
  true and false loop closures;
- ``pairs.py``: the top false-positive pairs side by side (Fig. 5-6);
- ``timing.py``: the timing table (Table I) and the per-keyframe latency histogram.

Every figure is written with the Agg backend and no timestamps, so the same runs give the same files.
"""
