"""Ground truth from poses against an O(N^2) reference on every KITTI pose file, and its command."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from lcdzoo import groundtruth
from lcdzoo.errors import ConfigError
from lcdzoo.poses import read_poses
from tests.helpers import need_shared, shared_datasets


def brute_force(poses: np.ndarray, max_dist: float, max_angle: float, exclusion: int) -> set[tuple[int, int]]:
    t, r = poses[:, :3, 3], poses[:, :3, :3]
    pairs = set()
    for start in range(0, len(poses), 256):
        q = np.arange(start, min(start + 256, len(poses)))
        dist = np.linalg.norm(t[q, None, :] - t[None, :, :], axis=2)
        qq, jj = np.nonzero((dist < max_dist) & (q[:, None] - np.arange(len(poses))[None, :] > exclusion))
        qq = q[qq]
        rel = np.einsum("nba,nbc->nac", r[qq], r[jj])  # R_q^T R_j
        angle = np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1))
        pairs |= {(int(a), int(b)) for a, b in zip(qq[angle < max_angle], jj[angle < max_angle])}
    return pairs


KITTI = ["00", "02", "05", "06", "08"]


@pytest.mark.parametrize("seq", KITTI)
def test_kdtree_equals_brute_force_on_kitti(seq):
    path = need_shared("kitti_poses", f"{seq}.txt")
    poses, _ = read_poses(path, "kitti")
    gt = groundtruth.from_poses(poses, 1.5, 0.3, 100)
    assert set(zip(gt.query.tolist(), gt.match.tolist())) == brute_force(poses, 1.5, 0.3, 100)
    assert np.all(gt.query - gt.match > 100)
    if seq == "00":
        assert gt.n_pairs > 1000  # KITTI 00 revisits a lot


def test_exclusion_boundary_and_strict_thresholds():
    poses = np.tile(np.eye(4), (5, 1, 1))
    gt = groundtruth.from_poses(poses, 1.5, 0.3, exclusion=2)
    assert list(zip(gt.query.tolist(), gt.match.tolist())) == [(3, 0), (4, 0), (4, 1)]
    poses[4, 0, 3] = 1.5  # exactly max_dist away: not a loop (strict)
    gt = groundtruth.from_poses(poses, 1.5, 0.3, exclusion=2)
    assert (4, 0) not in set(zip(gt.query.tolist(), gt.match.tolist()))


def test_rotation_threshold_rejects_opposite_direction():
    poses = np.tile(np.eye(4), (4, 1, 1))
    poses[3, :3, :3] = np.diag([-1.0, 1.0, -1.0])  # turned around (pi about y)
    gt = groundtruth.from_poses(poses, 1.5, 0.3, exclusion=1)
    assert (3, 0) not in set(zip(gt.query.tolist(), gt.match.tolist()))
    assert (2, 0) in set(zip(gt.query.tolist(), gt.match.tolist()))


def test_exclusion_as_long_as_the_sequence_is_an_error():
    with pytest.raises(ConfigError, match="exclusion"):
        groundtruth.from_poses(np.tile(np.eye(4), (50, 1, 1)), 1.5, 0.3, exclusion=49)


def test_command_line_writes_pairs(tmp_path):
    path = need_shared("kitti_poses", "06.txt")
    out = tmp_path / "pairs.csv"
    run = subprocess.run(
        [sys.executable, "-m", "lcdzoo.groundtruth", str(path), "--format", "kitti", "--out", str(out)],
        capture_output=True, text=True, timeout=120,
    )
    assert run.returncode == 0, run.stderr
    poses, _ = read_poses(path)
    gt = groundtruth.from_poses(poses)
    assert f"ground-truth pairs: {gt.n_pairs}" in run.stdout
    assert "frames: 1101" in run.stdout
    lines = out.read_text().splitlines()
    assert lines[0] == "query,match" and len(lines) == gt.n_pairs + 1


def test_command_line_names_the_bad_line(tmp_path):
    bad = tmp_path / "poses.txt"
    bad.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n")
    run = subprocess.run([sys.executable, "-m", "lcdzoo.groundtruth", str(bad)], capture_output=True, text=True, timeout=60)
    assert run.returncode == 2
    assert f"{bad}:2" in run.stderr and "expected 12" in run.stderr
    assert "Traceback" not in run.stderr


def test_shared_root_resolves():
    assert shared_datasets().name == "datasets"
