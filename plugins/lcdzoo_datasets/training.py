"""A dataset's training split: image folders (``train_folders``) or another registered dataset (``train_dataset``).

``train_dataset`` is a dataset node, ``{name: world, width: 960, height: 540, ...}``: its frames (the
dataset as it would be evaluated, not its own training split) are what fitted descriptors learn on.
That lets a real preset fit on data chosen for what it is, e.g. a generated town at the evaluated
resolution, when no other real traverse exists. The split is made only when a descriptor or an
index asks for it, so a run that fits nothing never generates the training world.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from lcdzoo.api import Sequence
from lcdzoo.errors import DatasetError
from lcdzoo_datasets.images import training_from_folders


class NamedSplit(Sequence):
    """Another dataset's frames as a training split, named ``label (its own name)``."""

    def __init__(self, inner: Sequence, label: str, values: dict[str, Any]):
        self.inner = inner
        self.name = f"{label} ({inner.name})" if label else inner.name
        self.values = values

    def __len__(self) -> int:
        return len(self.inner)

    def load(self, index: int) -> np.ndarray:
        return self.inner.load(index)

    def frame_label(self, index: int) -> str:
        return self.inner.frame_label(index)

    @property
    def poses(self) -> np.ndarray | None:
        return self.inner.poses

    @property
    def timestamps(self) -> np.ndarray | None:
        return self.inner.timestamps

    def info(self) -> dict[str, Any]:
        return {"train_dataset": self.values, **self.inner.info()}


def from_dataset(values: Mapping[str, Any]) -> Sequence:
    """The frames of the dataset ``values`` describes (``name`` + its fields), checked like any dataset node."""
    from lcdzoo.registry import build_registry

    values = dict(values)
    name = values.get("name")
    if not name:
        raise DatasetError(
            "dataset.train_dataset needs the name of a registered dataset, e.g. "
            "dataset.train_dataset={name: world, width: 960, height: 540}"
        )
    spec = build_registry().get("dataset", str(name))
    inner = spec.create({k: v for k, v in values.items() if k != "name"})
    if len(inner) == 0:
        raise DatasetError(f"dataset.train_dataset ({name}) has no frames")
    return NamedSplit(inner, str(values.get("label") or ""), values)


def training_split(folders: list[str], stride: int, grey: bool,
                   dataset: Mapping[str, Any] | None) -> Sequence | Callable[[], Sequence] | None:
    """The training split: folders (made now: cheap), a dataset (made when first asked for), or None."""
    if folders and dataset:
        raise DatasetError(
            "give the training split as dataset.train_folders or as dataset.train_dataset, not both "
            f"(train_folders={list(folders)}, train_dataset.name={dict(dataset).get('name')})"
        )
    if dataset:
        values = dict(dataset)
        if stride != 1:
            raise DatasetError(f"dataset.train_stride={stride} applies to train_folders; "
                               "choose the frames of train_dataset with its own fields (e.g. n_frames)")
        return lambda: from_dataset(values)
    return training_from_folders(list(folders), stride, grey)
