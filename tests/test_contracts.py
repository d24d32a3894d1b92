"""Contract tests: every registered descriptor and index goes through the same checks, tiny settings.

A new built-in or third-party part is covered as soon as it is registered; give it tiny settings
in TINY when its defaults are too slow for a unit test.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from lcdzoo.api import DENSE
from lcdzoo.registry import build_registry
from lcdzoo.runner import check_descriptor_output, check_search_output

TINY = {
    "netvlad": {"clusters": 8, "pca_dim": 0, "long_side": 128, "fit_images": 16, "features_per_image": 50,
                "kmeans_iters": 5, "threads": 1},
    "dbow": {"k": 5, "depth": 3, "max_training_images": 20, "n_features": 300},
    "faiss_ivfpq": {"m": 8, "train_size": 300},
    "faiss_factory": {"factory": "IVF8,Flat"},
}
REGISTRY = build_registry()


@pytest.fixture(scope="module")
def world():
    """The tiny generated world: its frames and its training split (another town)."""
    return REGISTRY.get("dataset", "world").create({"preset": "tiny", "progress": False})


@pytest.mark.parametrize("name", REGISTRY.names("descriptor"))
def test_every_descriptor_honours_the_contract(name, world, tmp_path, monkeypatch):
    monkeypatch.setenv("LCDZOO_CACHE", str(tmp_path))
    spec = REGISTRY.get("descriptor", name)
    descriptor = spec.create(TINY.get(name, {}))
    if descriptor.needs_fit:
        descriptor.fit(world.training_split())
    images = [world.load(i) for i in (0, 1, 200, 201)]
    batch = descriptor.encode(images)
    dim = check_descriptor_output(batch, 4, spec, "frames 0, 1, 200, 201", None)
    one = descriptor.encode(images[2:3])
    check_descriptor_output(one, 1, spec, "frame 200", dim)
    again = descriptor.encode(images)
    if spec.vectors == DENSE:
        np.testing.assert_allclose(np.linalg.norm(batch, axis=1), 1.0, atol=1e-4)  # L2-normalised
        np.testing.assert_allclose(one[0], batch[2], atol=1e-5)  # a frame's vector does not depend on its batch
        np.testing.assert_array_equal(again, batch)  # deterministic
    else:
        assert sp.isspmatrix_csr(batch) or isinstance(batch, sp.csr_array)
        assert (batch != again).nnz == 0
        sums = np.asarray(abs(batch).sum(axis=1)).ravel()
        assert np.count_nonzero(sums) >= 3  # textured frames share words with the vocabulary
        np.testing.assert_allclose(sums[sums > 0], 1.0, atol=1e-5)  # L1-normalised
    grey = descriptor.encode([images[0] if images[0].ndim == 2 else images[0].mean(axis=2).astype(np.uint8)])
    check_descriptor_output(grey, 1, spec, "a grey frame", dim)
    blank = descriptor.encode([np.zeros_like(images[0])])  # no texture at all: no crash, no NaN
    check_descriptor_output(blank, 1, spec, "a blank frame", dim)
    assert isinstance(descriptor.info(), dict)


def _vectors(kind: str, n: int, seed: int):
    rng = np.random.default_rng(seed)
    if kind == DENSE:
        x = rng.standard_normal((n, 32)).astype(np.float32)
        return x / np.linalg.norm(x, axis=1, keepdims=True)
    m = sp.random(n, 500, density=0.02, random_state=seed, format="csr", dtype=np.float32)
    m.data[:] = rng.random(m.nnz).astype(np.float32) + 0.01
    m = sp.csr_matrix(m.multiply(1.0 / np.maximum(np.asarray(m.sum(axis=1)), 1e-9)), dtype=np.float32)
    return m


@pytest.mark.parametrize("name", REGISTRY.names("index"))
def test_every_index_honours_the_contract(name):
    spec = REGISTRY.get("index", name)
    index = spec.create(TINY.get(name, {}))
    if index.needs_training:
        index.train(_vectors(spec.vectors, 300, seed=1))
    data = _vectors(spec.vectors, 160, seed=2)
    k, exclusion = 10, 5
    for t in range(data.shape[0]):
        max_id = t - exclusion
        if max_id > 0:
            scores, ids = index.search(data[t : t + 1], k, max_id)
            check_search_output(scores, ids, 1, k, max_id, spec, f"query {t}")
            filled = ids[0][ids[0] >= 0]
            assert len(set(filled.tolist())) == len(filled)
            assert np.all(np.diff(scores[0][: len(filled)]) <= 1e-6)  # best first
            assert np.all(ids[0][len(filled):] == -1) and np.all(np.isneginf(scores[0][len(filled):]))
            if spec.vectors == DENSE:
                assert len(filled) == min(k, max_id)  # the K slots are never wasted
        index.add(data[t : t + 1])
    assert len(index) == data.shape[0]
    assert index.memory_bytes() >= 0
    info = index.info()
    assert isinstance(info, dict)
    if spec.vectors == DENSE:
        assert "exact" in info  # when False, the runner measures the index's recall against exact search
