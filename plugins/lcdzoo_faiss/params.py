"""Search parameters that carry the exclusion (``IDSelectorRange(0, max_id)``) into any Faiss index.

Faiss takes per-call parameters whose type must match the index: ``SearchParametersIVF`` (with
``nprobe``) for inverted files, ``SearchParametersHNSW`` (with ``efSearch``) for HNSW graphs,
``SearchParametersPreTransform`` around the inner index's for PCA/OPQ chains, and
``IndexRefineSearchParameters`` for refinement. :func:`build` walks the index and nests them.
``widen=True`` asks for an exhaustive search of the prefix in the index's own (compressed) domain
(``nprobe = nlist``), used when a selective search returned fewer than K ids.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import faiss


@dataclass
class Layers:
    """The index seen through its wrappers: the vector transforms, refinement, and the core index."""

    transforms: list[Any]
    refine: Any | None
    core: Any


def layers(index: faiss.Index) -> Layers:
    """Unwrap ``IndexPreTransform`` and ``IndexRefine`` down to the core index."""
    index = faiss.downcast_index(index)
    transforms: list[Any] = []
    refine = None
    while True:
        if isinstance(index, faiss.IndexPreTransform):
            transforms += [faiss.downcast_VectorTransform(index.chain.at(i)) for i in range(index.chain.size())]
            index = faiss.downcast_index(index.index)
        elif isinstance(index, faiss.IndexRefine):
            refine = index
            index = faiss.downcast_index(index.base_index)
        else:
            return Layers(transforms, refine, index)


def kind_of(core: Any) -> str:
    """``ivf``, ``hnsw`` or ``other`` (an exhaustive scan that honours selectors as is)."""
    if isinstance(core, faiss.IndexIVF):
        return "ivf"
    if isinstance(core, faiss.IndexHNSW):
        return "hnsw"
    return "other"


def build(
    index: faiss.Index, max_id: int, k: int, nprobe: int, ef_search: int, widen: bool = False
) -> tuple[faiss.SearchParameters, list[Any]]:
    """Parameters for ``index.search`` restricted to ids ``[0, max_id)``, and objects to keep alive."""
    sel = faiss.IDSelectorRange(0, int(max_id))
    keep: list[Any] = [sel]

    def for_index(idx: Any) -> faiss.SearchParameters:
        idx = faiss.downcast_index(idx)
        if isinstance(idx, faiss.IndexPreTransform):
            p = faiss.SearchParametersPreTransform()
            inner = for_index(idx.index)
            p.index_params = inner
            p.sel = sel
            keep.append(inner)
            return p
        if isinstance(idx, faiss.IndexRefine):
            p = faiss.IndexRefineSearchParameters()
            inner = for_index(idx.base_index)
            p.base_index_params = inner
            p.k_factor = float(idx.k_factor)
            p.sel = sel
            keep.append(inner)
            return p
        if isinstance(idx, faiss.IndexIVF):
            probes = int(idx.nlist) if widen else max(1, min(int(nprobe), int(idx.nlist)))
            return faiss.SearchParametersIVF(sel=sel, nprobe=probes)
        if isinstance(idx, faiss.IndexHNSW):
            return faiss.SearchParametersHNSW(sel=sel, efSearch=max(int(ef_search), int(k)))
        return faiss.SearchParameters(sel=sel)

    params = for_index(index)
    keep.append(params)
    return params, keep


def transform(lay: Layers, x: Any) -> Any:
    """Apply the index's vector transforms (PCA, OPQ) to query rows."""
    for vt in lay.transforms:
        x = vt.apply(x)
    return x
