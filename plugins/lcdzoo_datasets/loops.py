"""Explicit loop-closure ground truth: a square matrix (.npy, .csv, .png/.bmp, .mat) or index pairs.

A matrix entry ``M[q, j] != 0`` says frame ``j`` revisits frame ``q`` (either triangle may be
filled; both are read). A pairs file has two integer columns, ``query match``, one pair a line.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lcdzoo.api import GroundTruthPairs
from lcdzoo.errors import DatasetError


def _load_matrix(path: Path) -> np.ndarray:
    suffix = path.suffix.lower()
    try:
        if suffix == ".npy":
            return np.load(path, allow_pickle=False)
        if suffix in (".csv", ".txt"):
            return np.loadtxt(path, delimiter="," if suffix == ".csv" else None, ndmin=2)
        if suffix in (".png", ".bmp", ".tif", ".tiff"):
            import cv2

            image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
            if image is None:
                raise DatasetError(f"cannot decode loop matrix image {path}")
            return image
        if suffix == ".mat":
            from scipy.io import loadmat

            arrays = {k: v for k, v in loadmat(path).items() if not k.startswith("__") and getattr(v, "ndim", 0) == 2}
            if len(arrays) != 1:
                raise DatasetError(
                    f"{path}: expected one 2-D matrix in the .mat file, found {sorted(arrays) or 'none'}"
                )
            return next(iter(arrays.values()))
    except DatasetError:
        raise
    except Exception as exc:  # numpy/scipy parse errors
        raise DatasetError(f"cannot read loop matrix {path}: {exc}") from None
    raise DatasetError(f"loop matrix {path}: unsupported suffix '{suffix}' (use .npy, .csv, .png, .bmp or .mat)")


def read_loop_matrix(path: str | Path, n_frames: int) -> GroundTruthPairs:
    """Pairs from an ``n_frames x n_frames`` matrix; a wrong shape is an error naming both sizes."""
    path = Path(path).expanduser()
    if not path.is_file():
        raise DatasetError(f"loop matrix file not found: {path}")
    matrix = np.asarray(_load_matrix(path))
    if matrix.ndim != 2 or matrix.shape != (n_frames, n_frames):
        raise DatasetError(
            f"loop matrix {path} has shape {matrix.shape}, but the sequence has {n_frames} images: "
            f"it must be {n_frames}x{n_frames}"
        )
    if not np.all(np.isfinite(matrix.astype(np.float64))):
        raise DatasetError(f"loop matrix {path} holds NaN or infinite values")
    q, j = np.nonzero(matrix)
    return GroundTruthPairs(np.maximum(q, j), np.minimum(q, j))


def read_loop_pairs(path: str | Path, n_frames: int) -> GroundTruthPairs:
    """Pairs from a two-column text/CSV file of frame indices (a header line is allowed)."""
    path = Path(path).expanduser()
    if not path.is_file():
        raise DatasetError(f"loop pairs file not found: {path}")
    queries, matches = [], []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        fields = line.replace(",", " ").split()
        if not fields or line.lstrip().startswith("#"):
            continue
        if len(fields) != 2:
            raise DatasetError(f"{path}:{number}: expected two frame indices, found {len(fields)} fields")
        try:
            a, b = int(fields[0]), int(fields[1])
        except ValueError:
            if number == 1:
                continue  # header
            raise DatasetError(f"{path}:{number}: frame indices must be integers, got '{line.strip()}'") from None
        if not (0 <= a < n_frames and 0 <= b < n_frames):
            raise DatasetError(f"{path}:{number}: frame index out of range 0..{n_frames - 1}: '{line.strip()}'")
        queries.append(max(a, b))
        matches.append(min(a, b))
    return GroundTruthPairs(np.asarray(queries, np.int64), np.asarray(matches, np.int64))
