"""The NetVLAD pooling layer (Arandjelović et al., CVPR 2016) and its initialisation from k-means.

For local features ``x_i`` (L2-normalised, one per feature-map location) and cluster centres
``c_k``, the soft assignment is ``a_k(x) = softmax_k(w_k·x + b_k)``, a 1x1 convolution. Initialised
as in the paper with ``w_k = 2 alpha c_k`` and ``b_k = -alpha |c_k|^2``, it equals
``softmax_k(-alpha |x - c_k|^2)``: large ``alpha`` tends to the hard assignment of classic VLAD.
The descriptor is ``V_k = sum_i a_k(x_i) (x_i - c_k)``, intra-normalised (each ``V_k`` to unit L2
norm), flattened and L2-normalised.

Trained checkpoints flatten ``V`` in one of two orders: ``"kc"`` (cluster-major, pytorch-NetVlad)
or ``"ck"`` (feature-major, the MATLAB original as converted by hloc); whitening matrices that come
with a checkpoint expect its own order.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

#: the paper's choice for alpha: the nearest centre gets about 100x the weight of the second one
ASSIGNMENT_RATIO = 100.0


class NetVLAD(nn.Module):
    """NetVLAD pooling of a ``(N, C, H, W)`` feature map into ``(N, K*C)`` unit-norm rows."""

    def __init__(self, clusters: int, dim: int, layout: str = "kc", normalize_input: bool = True):
        super().__init__()
        if layout not in ("kc", "ck"):
            raise ValueError(f"layout must be 'kc' or 'ck', got {layout!r}")
        self.clusters, self.dim, self.layout = int(clusters), int(dim), layout
        self.normalize_input = normalize_input
        self.conv = nn.Conv2d(dim, clusters, kernel_size=1, bias=True)
        self.centroids = nn.Parameter(torch.zeros(clusters, dim))
        self.alpha = float("nan")  # set by init_from_centres; informative for checkpoints

    @property
    def output_dim(self) -> int:
        return self.clusters * self.dim

    @torch.no_grad()
    def init_from_centres(self, centres: np.ndarray | torch.Tensor, alpha: float) -> None:
        """Set ``w_k = 2 alpha c_k``, ``b_k = -alpha |c_k|^2`` and the residual centres ``c_k``."""
        c = torch.as_tensor(np.asarray(centres, dtype=np.float32))
        if c.shape != (self.clusters, self.dim):
            raise ValueError(f"centres of shape {tuple(c.shape)} for a layer of {self.clusters}x{self.dim}")
        self.centroids.copy_(c)
        self.conv.weight.copy_((2.0 * alpha * c)[:, :, None, None])
        self.conv.bias.copy_(-alpha * (c * c).sum(1))
        self.alpha = float(alpha)

    @torch.no_grad()
    def load_trained(
        self, centroids: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None = None
    ) -> None:
        """Load a trained layer: centres ``(K, C)``, assignment weights ``(K, C)`` and biases ``(K,)``."""
        self.centroids.copy_(centroids.reshape(self.clusters, self.dim))
        self.conv.weight.copy_(weight.reshape(self.clusters, self.dim, 1, 1))
        self.conv.bias.copy_(torch.zeros(self.clusters) if bias is None else bias.reshape(self.clusters))

    def soft_assign(self, x: torch.Tensor) -> torch.Tensor:
        """``(N, K, P)`` assignment of the ``P`` locations of (normalised) ``(N, C, P)`` features."""
        w = self.conv.weight.reshape(self.clusters, self.dim)
        logits = torch.matmul(w, x) + self.conv.bias[None, :, None]
        return F.softmax(logits, dim=1)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        x = features.float().flatten(2)  # (N, C, P)
        if self.normalize_input:
            x = F.normalize(x, p=2, dim=1)
        a = self.soft_assign(x)  # (N, K, P)
        vlad = torch.matmul(a, x.transpose(1, 2)) - a.sum(2).unsqueeze(2) * self.centroids  # (N, K, C)
        vlad = F.normalize(vlad, p=2, dim=2)  # intra-normalisation
        if self.layout == "ck":
            vlad = vlad.transpose(1, 2)
        return F.normalize(vlad.reshape(vlad.shape[0], -1), p=2, dim=1)


def estimate_alpha(features: np.ndarray, centres: np.ndarray, ratio: float = ASSIGNMENT_RATIO) -> float:
    """Alpha such that, on average, the nearest centre gets ``ratio`` times the second one's weight.

    With ``a_k ∝ exp(-alpha d_k^2)``, that is ``alpha = ln(ratio) / mean(d_2^2 - d_1^2)`` over the
    (normalised) training features, ``d_1 <= d_2`` their distances to the two nearest centres.
    """
    x = np.asarray(features, dtype=np.float32)
    c = np.asarray(centres, dtype=np.float32)
    d2 = (x * x).sum(1)[:, None] - 2.0 * x @ c.T + (c * c).sum(1)[None, :]
    two = np.partition(d2, 1, axis=1)[:, :2]
    gap = float(np.mean(np.abs(two[:, 1] - two[:, 0])))
    if not math.isfinite(gap) or gap <= 0:
        raise ValueError("cannot estimate alpha: the training features are (nearly) all equal")
    return math.log(ratio) / gap
