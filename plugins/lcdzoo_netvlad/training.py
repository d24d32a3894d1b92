"""Training NetVLAD's aggregation layer with a weakly supervised triplet loss (Arandjelović et al. 2016).

The backbone stays frozen, so its L2-normalised local features of the training frames are computed
once and cached on disk (``cache_dir("netvlad", "train", key)``); each epoch then only runs the
head, which is cheap on a CPU. The head is the NetVLAD layer, started from k-means centres as the
untrained descriptor fits them (same frames, sampling and seed when ``train.max_frames`` equals
``descriptor.fit_images`` and ``train.seed`` ``descriptor.seed``; the maps are float16 here), and its centres, assignment weights and biases are trained with
Adam on ``sum_n max(0, m + d(a, p)^2 - d(a, n)^2)``, where ``p`` is the anchor's best-matching
positive (within the ground-truth radius) and ``n`` its hardest negatives (beyond 25 m), both
re-mined with the current head before every epoch. The descriptor then refits its PCA-whitening on
the trained layer's vectors of the training split. With ``train.projection=true`` the whitening is
also a linear layer of the head, initialised from the PCA of the initial layer's vectors, trained
with it and kept in the checkpoint; on world_day_night that overfits (a whitening to n - 1
dimensions makes the n training frames equidistant, and the head then separates them perfectly)
and loses to the refitted whitening, so it is not the default (measurements: README, Training).
The checkpoint holds the layer (and
the trained projection) in the ``lcdzoo-netvlad`` layout (read by
:func:`lcdzoo_netvlad.checkpoints.load_trained_layer`); a JSON record beside it holds the training
data, config hash, loss curve and seed.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from lcdzoo.api import Sequence
from lcdzoo.atomic import write_atomic, write_json_atomic, write_npy_atomic
from lcdzoo.cache import cache_dir, content_key, entry_ok, write_digest
from lcdzoo.errors import DatasetError
from lcdzoo.mining import PoseMining, mine
from lcdzoo_netvlad import fitting
from lcdzoo_netvlad.checkpoints import TRAINED_FORMAT, TRAINED_VERSION
from lcdzoo_netvlad.config import NetVLADConfig
from lcdzoo_netvlad.layer import NetVLAD, estimate_alpha
from lcdzoo_netvlad.pca import fit_whitening, max_pca_dim

log = logging.getLogger("lcdzoo.netvlad")

#: bumped when the cached feature maps change meaning
FEATURES_VERSION = 1


def feature_maps(desc: Any, training: Sequence, indices: np.ndarray) -> np.ndarray:
    """``(n, P, C)`` float16 local features of the chosen frames, computed once and cached."""
    c = desc.config
    key = content_key({
        "version": FEATURES_VERSION, "weights": fitting.file_identity(desc.weights_path), "layer": desc.layer,
        "long_side": c.long_side, "size": list(c.size), "training": fitting.training_identity(training, indices),
    })
    path = cache_dir("netvlad", "train", key) / "maps.npy"
    if entry_ok([path], "the cached training feature maps"):
        return np.load(path, mmap_mode="r")
    maps: list[np.ndarray] = []
    for frame, fmap in fitting.iterate_training(training, indices, c.batch_size, desc.local_features):
        if maps and fmap.shape != maps[0].shape:
            raise DatasetError(
                f"{training.name}: frame {frame} gives a {fmap.shape[0]}-location feature map, frame "
                f"{int(indices[0])} {maps[0].shape[0]}; training needs frames of one size: set "
                "descriptor.size=[width,height]"
            )
        maps.append(fmap.astype(np.float16))
    stacked = np.stack(maps)
    write_npy_atomic(path, stacked)
    write_digest(path)
    return stacked


def init_layer(maps: np.ndarray, clusters: int, per_image: int, iters: int, alpha: float, seed: int) -> NetVLAD:
    """A NetVLAD layer initialised from k-means on sampled local features (the untrained descriptor's way)."""
    rng = np.random.default_rng(seed)
    samples = np.concatenate([fitting.sample_locations(np.asarray(m, np.float32), per_image, rng) for m in maps])
    centres = fitting.kmeans_centres(samples, clusters, iters, seed)
    layer = NetVLAD(clusters, maps.shape[2], layout="kc")
    layer.init_from_centres(centres, alpha if alpha > 0 else estimate_alpha(samples, centres))
    return layer


class Head(nn.Module):
    """What is trained: the NetVLAD layer, then optionally a linear projection (PCA-whitening), L2-normalised."""

    def __init__(self, pool: NetVLAD, projection: nn.Linear | None = None):
        super().__init__()
        self.pool = pool
        self.projection = projection

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        v = self.pool(x)
        return v if self.projection is None else F.normalize(self.projection(v), p=2, dim=1)


def init_projection(pool: NetVLAD, x: torch.Tensor, pca_dim: int, whiten: bool) -> tuple[nn.Linear, dict[str, Any]]:
    """A linear layer that is the PCA(-whitening) of ``pool``'s vectors of the training maps ``x``."""
    vlad = describe_all(pool, x).cpu().numpy()
    dim = min(pca_dim, max_pca_dim(*vlad.shape))
    if dim < 1:
        raise DatasetError(f"the projection needs at least 2 training frames, got {len(vlad)}; "
                           "set descriptor.pca_dim=0 or train.projection=false")
    w = fit_whitening(vlad, dim, whiten=whiten)
    linear = nn.Linear(vlad.shape[1], w.dim)
    with torch.no_grad():
        linear.weight.copy_(torch.from_numpy(w.weight))
        linear.bias.copy_(torch.from_numpy(w.bias))
    if w.dim < pca_dim:
        log.info("netvlad train: projection of %d dims (descriptor.pca_dim=%d; %d training frames)",
                 w.dim, pca_dim, len(vlad))
    return linear.to(x.device), {"dim": w.dim, "requested": pca_dim, "whiten": whiten, "init": "pca",
                                 "fitted_on_frames": int(len(vlad))}


def describe_all(layer: nn.Module, x: torch.Tensor, chunk: int = 256) -> torch.Tensor:
    """Unit descriptors of every ``(n, C, P)`` map, without gradients."""
    with torch.no_grad():
        return torch.cat([layer(x[i : i + chunk]) for i in range(0, len(x), chunk)])


def hardest(sim: torch.Tensor, mining: PoseMining, anchors: np.ndarray, k: int) -> tuple[torch.Tensor, ...]:
    """Best positive and ``k`` hardest negatives of each anchor (``valid`` marks real negatives)."""
    device = sim.device
    pos_mask = torch.from_numpy(mining.positive[anchors]).to(device)
    neg_mask = torch.from_numpy(mining.negative[anchors]).to(device)
    s = sim[torch.from_numpy(anchors).to(device)]
    positive = s.masked_fill(~pos_mask, -torch.inf).argmax(1)
    k = min(k, s.shape[1])
    neg_sim, negative = s.masked_fill(~neg_mask, -torch.inf).topk(k, dim=1)
    return positive, negative, torch.isfinite(neg_sim)


def triplet_loss(d: torch.Tensor, a: torch.Tensor, p: torch.Tensor, n: torch.Tensor, valid: torch.Tensor,
                 margin: float) -> torch.Tensor:
    """Mean of ``max(0, m + |a-p|^2 - |a-n|^2)`` over the valid (anchor, negative) pairs of unit rows ``d``."""
    d_ap = 2.0 - 2.0 * (d[a] * d[p]).sum(1)
    d_an = 2.0 - 2.0 * (d[a][:, None, :] * d[n]).sum(2)
    hinge = torch.relu(margin + d_ap[:, None] - d_an) * valid
    return hinge.sum() / valid.sum().clamp(min=1)


def evaluate(layer: nn.Module, x: torch.Tensor, mining: PoseMining, anchors: np.ndarray, k: int,
             margin: float) -> tuple[float, float, tuple[torch.Tensor, ...]]:
    """(mined triplet loss over all anchors, Recall@1 of the anchors among their labelled frames,
    the mined (positive, negatives, valid) the next epoch trains on)."""
    d = describe_all(layer, x)
    sim = d @ d.T
    mined = hardest(sim, mining, anchors, k)
    a = torch.from_numpy(anchors).to(d.device)
    loss = float(triplet_loss(d, a, *mined, margin))
    labelled = torch.from_numpy(mining.positive[anchors] | mining.negative[anchors]).to(d.device)
    top = sim[a].masked_fill(~labelled, -torch.inf).argmax(1).cpu().numpy()
    recall = float(mining.positive[anchors, top].mean())
    return loss, recall, mined


def _device(name: str) -> torch.device:
    from lcdzoo_netvlad.descriptor import resolve_device

    return resolve_device(name)


def train(config: NetVLADConfig, training: Sequence, tc: Any, *, out: Path, provenance: dict[str, Any]) -> dict[str, Any]:
    """Train the layer on ``training`` with the settings ``tc`` (:class:`lcdzoo.train.TrainConfig`)."""
    from lcdzoo_netvlad.descriptor import NetVLADDescriptor

    started = time.perf_counter()
    device = _device(tc.device)
    if config.backbone != "efficientnet_lite0":
        from lcdzoo.errors import ConfigError

        raise ConfigError("lcdzoo.train trains netvlad on the efficientnet_lite0 backbone only; "
                          f"descriptor.backbone={config.backbone} is not supported")
    desc = NetVLADDescriptor(dataclasses.replace(config, device=str(device)))
    timings = {"backbone_s": time.perf_counter() - started}
    indices = fitting.frame_indices(len(training), tc.max_frames)
    poses = np.asarray(training.poses)[indices]
    mining = mine(poses, tc.max_dist, tc.max_angle, tc.exclusion, tc.negative_dist, where=training.name)
    anchors = mining.anchors
    t0 = time.perf_counter()
    maps = feature_maps(desc, training, indices)
    timings["features_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    torch.manual_seed(tc.seed)
    rng = np.random.default_rng(tc.seed)
    if desc.pool is not None:  # fine-tuning a trained checkpoint
        layer = desc.pool.to("cpu")
    else:
        layer = init_layer(maps, config.clusters, config.features_per_image, config.kmeans_iters,
                           config.alpha, tc.seed)
    alpha = layer.alpha
    timings["kmeans_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    x = torch.from_numpy(np.asarray(maps, np.float32)).transpose(1, 2).contiguous().to(device)  # (n, C, P)
    layer = layer.to(device)
    projection, projection_info = None, None
    if tc.projection and config.pca_dim > 0:
        projection, projection_info = init_projection(layer, x, config.pca_dim, config.whiten)
    head = Head(layer, projection).train()
    timings["projection_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    groups = [{"params": list(layer.parameters()), "lr": tc.lr}]
    if projection is not None:
        groups.append({"params": list(projection.parameters()), "lr": tc.projection_lr or tc.lr})
    optimiser = torch.optim.Adam(groups)
    loss, recall, (p_all, n_all, v_all) = evaluate(head, x, mining, anchors, tc.negatives, tc.margin)
    curve, recalls, steps = [loss], [recall], []
    log.info("netvlad train: epoch 0 loss %.4f recall@1 %.3f", loss, recall)
    for epoch in range(1, tc.epochs + 1):
        order = rng.permutation(len(anchors))
        for start in range(0, len(order), tc.batch):
            rows = order[start : start + tc.batch]
            a_idx = torch.from_numpy(anchors[rows]).to(device)
            rows_t = torch.from_numpy(rows).to(device)
            p, n, valid = p_all[rows_t], n_all[rows_t], v_all[rows_t]
            frames, inverse = torch.unique(torch.cat([a_idx, p, n.flatten()]), return_inverse=True)
            d = head(x[frames])
            b = len(rows)
            a_l, p_l, n_l = inverse[:b], inverse[b : 2 * b], inverse[2 * b :].reshape(n.shape)
            batch_loss = triplet_loss(d, a_l, p_l, n_l, valid, tc.margin)
            optimiser.zero_grad()
            batch_loss.backward()
            optimiser.step()
            steps.append(float(batch_loss.detach()))
        loss, recall, (p_all, n_all, v_all) = evaluate(head, x, mining, anchors, tc.negatives, tc.margin)
        curve.append(loss)
        recalls.append(recall)
        log.info("netvlad train: epoch %d loss %.4f recall@1 %.3f", epoch, loss, recall)
    timings["train_s"] = time.perf_counter() - t0
    head = head.cpu().eval()
    record = {
        "format": TRAINED_FORMAT,
        "version": TRAINED_VERSION,
        "checkpoint": str(out),
        "descriptor": "netvlad",
        "backbone": config.backbone,
        "layer": desc.layer,
        "weights": fitting.file_identity(desc.weights_path),
        "clusters": layer.clusters,
        "channels": layer.dim,
        "alpha_init": alpha,
        "projection": projection_info,
        "long_side": config.long_side,
        "size": list(config.size),
        "training": {
            "name": training.name,
            "frames_total": len(training),
            "frames_used": [int(i) for i in indices],
            "identity": fitting.training_identity(training, indices),
            "mining": {**mining.summary(), "max_dist": tc.max_dist, "max_angle": tc.max_angle,
                       "exclusion": tc.exclusion, "negative_dist": tc.negative_dist},
        },
        **provenance,
        "train": dataclasses.asdict(tc),
        "seed": tc.seed,
        "loss": "triplet (best positive, hardest negatives, squared distances)",
        "loss_curve": curve,
        "step_losses": steps,
        "train_recall@1": recalls,
        "device": str(device),
        **{k: round(v, 3) for k, v in timings.items()},
        "total_s": round(time.perf_counter() - started, 3),
    }
    save(out, head, record)
    return record


def save(out: Path, head: Head, record: dict[str, Any]) -> None:
    """The checkpoint (tensors + plain metadata; ``torch.load(weights_only=True)`` reads it) and its JSON."""
    import json

    out.parent.mkdir(parents=True, exist_ok=True)
    layer = head.pool
    state = {
        "pool.centroids": layer.centroids.detach().clone(),
        "pool.conv.weight": layer.conv.weight.detach().reshape(layer.clusters, layer.dim).clone(),
        "pool.conv.bias": layer.conv.bias.detach().clone(),
    }
    if head.projection is not None:
        state["whiten.weight"] = head.projection.weight.detach().clone()
        state["whiten.bias"] = head.projection.bias.detach().clone()
    payload = {
        "format": TRAINED_FORMAT,
        "version": TRAINED_VERSION,
        "backbone": record["backbone"],
        "layer": record["layer"],
        "weights": record["weights"],
        "alpha": float(record["alpha_init"]),
        "state_dict": state,
        "record": json.dumps({k: v for k, v in record.items() if k not in ("step_losses", "config")}, default=str),
    }
    write_atomic(out, lambda tmp: torch.save(payload, tmp))
    write_json_atomic(out.with_suffix(".json"), record)
