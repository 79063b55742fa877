"""Contrastive loss (paper Eq. 13-14) and the L2 weight penalty (Eq. 15).

L = 1/(2N) Σ_n [ y_n d_n² + (1 - y_n) max(margin - d_n, 0)² ],   d_n = ||f1_n - f2_n||₂

with y = 1 for a true pair (same joint angles) and y = 0 for a false pair. The paper
writes the margin as 1; it is a parameter here (default 1.0, as in the authors' code).

Eq. 15 adds α Σ_i W_i² over the network's weights. α defaults to 0.01, the scale in the
authors' public code. We apply Eq. 15 as written, α Σ W², to the conv and linear kernels
only (parameters with two or more dimensions): biases and batch-norm scales are not
penalised. Note that TensorFlow's ``l2_loss`` is Σ W² / 2, so an α taken from TF code
corresponds to α/2 here if that code used ``l2_loss``.
"""

from __future__ import annotations

import torch
from torch import nn

from endoservo.errors import EndoservoError, check_positive

__all__ = ["ContrastiveLoss", "contrastive_loss", "l2_penalty", "pair_distance"]

_EPS = 1e-12  # keeps sqrt differentiable at d = 0 (gradient 0 there)


def pair_distance(f1: torch.Tensor, f2: torch.Tensor) -> torch.Tensor:
    """Euclidean distance d of each pair (Eq. 14): (N, D), (N, D) -> (N,)."""
    _check_features(f1, f2)
    d2 = (f1 - f2).pow(2).sum(dim=1)
    return torch.sqrt(torch.clamp(d2, min=_EPS))


def _check_features(f1: torch.Tensor, f2: torch.Tensor) -> None:
    for name, t in (("f1", f1), ("f2", f2)):
        if not isinstance(t, torch.Tensor):
            raise EndoservoError(f"{name} is a {type(t).__name__}; expected a torch tensor")
    if f1.ndim != 2 or f1.shape != f2.shape or f1.shape[0] == 0:
        raise EndoservoError(
            f"f1 has shape {tuple(f1.shape)} and f2 {tuple(f2.shape)}; expected two equal "
            "shapes (N, D) with N >= 1"
        )


def _check(f1: torch.Tensor, f2: torch.Tensor, y: torch.Tensor) -> None:
    _check_features(f1, f2)
    if not isinstance(y, torch.Tensor):
        raise EndoservoError(f"y is a {type(y).__name__}; expected a torch tensor")
    if y.shape != (f1.shape[0],):
        raise EndoservoError(
            f"y has shape {tuple(y.shape)}; expected ({f1.shape[0]},), one label per pair"
        )
    # one reduction each: the loss runs on every training batch
    if not bool(((y == 0) | (y == 1)).all()):
        bad = y[~((y == 0) | (y == 1))][0].item()
        raise EndoservoError(
            f"y holds the label {bad!r}; valid: 0 (false pair) or 1 (true pair), not ±1"
        )
    for name, t in (("f1", f1), ("f2", f2)):
        if not bool(torch.isfinite(t).all()):
            raise EndoservoError(f"{name} holds NaN or infinity; features must be finite")


def contrastive_loss(
    f1: torch.Tensor, f2: torch.Tensor, y: torch.Tensor, margin: float = 1.0
) -> torch.Tensor:
    """Contrastive loss of a batch of feature pairs (Eq. 13-14).

    Parameters
    ----------
    f1, f2
        (N, D) features of the two sides of N pairs.
    y
        (N,) labels: 1 for a true pair (same angles), 0 for a false pair.
    margin
        Distance beyond which a false pair costs nothing (> 0).

    Returns
    -------
    torch.Tensor
        Scalar: 1/(2N) Σ [y d² + (1 - y) max(margin - d, 0)²].
    """
    _check(f1, f2, y)
    check_positive("margin", margin)
    y = y.to(f1.dtype)
    d2 = (f1 - f2).pow(2).sum(dim=1)
    d = torch.sqrt(torch.clamp(d2, min=_EPS))
    per_pair = y * d2 + (1.0 - y) * torch.clamp(margin - d, min=0.0).pow(2)
    return per_pair.sum() / (2.0 * f1.shape[0])


class ContrastiveLoss(nn.Module):
    """Thin module around :func:`contrastive_loss`."""

    def __init__(self, margin: float = 1.0) -> None:
        super().__init__()
        self.margin = check_positive("margin", margin)

    def forward(self, f1: torch.Tensor, f2: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """See :func:`contrastive_loss`."""
        return contrastive_loss(f1, f2, y, self.margin)

    def extra_repr(self) -> str:
        return f"margin={self.margin}"


def l2_penalty(model: nn.Module, alpha: float = 0.01) -> torch.Tensor:
    """α Σ W² over the conv and linear weights of ``model`` (Eq. 15), biases excluded.

    Parameters
    ----------
    model
        Any module; every parameter with ``ndim >= 2`` counts as a weight.
    alpha
        Regularisation scale (>= 0).

    Returns
    -------
    torch.Tensor
        Scalar penalty (0 when ``alpha`` is 0 or the model has no weights).
    """
    if not isinstance(model, nn.Module):
        raise EndoservoError(f"model is a {type(model).__name__}; expected a torch nn.Module")
    check_positive("alpha", alpha, allow_zero=True)
    total = torch.zeros(())
    for p in model.parameters():
        if p.ndim >= 2:
            total = total + p.pow(2).sum()
    return alpha * total
