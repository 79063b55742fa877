"""The siamese CNN of the paper (§II-C-c, Fig. 5): one shared branch, two inputs.

The branch is five blocks of convolution + ReLU + max-pooling, then flatten and fully
connected layers that end in the feature vector f_x. Both inputs of a pair go through
the *same* :class:`Branch` object, so the weights are shared by construction.

Fig. 5's filter counts did not survive in the paper's text. The defaults follow the
authors' public code: 32-64-128-256-256 filters (3 x 3, stride 1, "same" padding, each
followed by a 2 x 2 max-pool), then FC 256 -> 256. On a 100 x 100 input the five pools
leave 3 x 3 x 256 = 2304 values, so the head is Linear(2304, 256) -> ReLU ->
Linear(256, 256). Weights are Xavier/Glorot-uniform initialised, biases zero.

Inputs are float tensors (B, 1, H, W) in [0, 1], made from bool masks by
:func:`masks_to_tensor`; :func:`embed_masks` is the inference helper.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from endoservo.errors import EndoservoError, check_fields, check_int, check_range, plain_numbers

__all__ = [
    "Branch",
    "SiameseConfig",
    "SiameseNet",
    "architecture_hash",
    "embed_masks",
    "layer_specs",
    "masks_to_tensor",
]

_ARCH_FORMAT = 1  # bump when the meaning of a layer spec changes


def _int_tuple(name: str, value: object, low: int, high: int) -> tuple[int, ...]:
    if isinstance(value, str) or not isinstance(value, tuple | list):
        raise EndoservoError(f"{name}={value!r} is not a tuple of integers")
    return tuple(check_int(f"{name}[{i}]", v, low, high) for i, v in enumerate(value))


@dataclass(frozen=True, kw_only=True)
class SiameseConfig:
    """Architecture of the siamese CNN (one branch; the pair shares it).

    Attributes
    ----------
    input_size
        Side of the square input mask, in pixels (the paper: 100).
    filters
        Output channels of each conv block (the paper: five blocks; defaults from the
        authors' public code, since Fig. 5's numbers are lost).
    kernel_sizes
        Odd square kernel side of each conv block ("same" padding, stride 1).
    pool_size
        Side and stride of the max-pool closing each block.
    fc_sizes
        Hidden fully connected layers (each + ReLU) between flatten and the feature.
    feature_dim
        Length D of the feature vector f_x.
    batch_norm
        Insert BatchNorm2d after each convolution (an addition; the paper has none).
    dropout
        Dropout probability before each fully connected layer (0 = none, the paper).
    """

    input_size: int = 100
    filters: tuple[int, ...] = (32, 64, 128, 256, 256)
    kernel_sizes: tuple[int, ...] = (3, 3, 3, 3, 3)
    pool_size: int = 2
    fc_sizes: tuple[int, ...] = (256,)
    feature_dim: int = 256
    batch_norm: bool = False
    dropout: float = 0.0

    def __post_init__(self) -> None:
        check_int("input_size", self.input_size, 4, 2048)
        filters = _int_tuple("filters", self.filters, 1, 4096)
        kernels = _int_tuple("kernel_sizes", self.kernel_sizes, 1, 31)
        fc = _int_tuple("fc_sizes", self.fc_sizes, 1, 65536)
        object.__setattr__(self, "filters", filters)
        object.__setattr__(self, "kernel_sizes", kernels)
        object.__setattr__(self, "fc_sizes", fc)
        if not filters:
            raise EndoservoError("filters=() is empty; valid: at least one conv block")
        if len(kernels) != len(filters):
            raise EndoservoError(
                f"kernel_sizes={kernels!r} has {len(kernels)} entries but filters has "
                f"{len(filters)}; valid: one kernel size per conv block"
            )
        for i, k in enumerate(kernels):
            if k % 2 == 0:
                raise EndoservoError(f"kernel_sizes[{i}]={k} is even; valid: an odd integer")
        check_int("pool_size", self.pool_size, 1, 16)
        check_int("feature_dim", self.feature_dim, 1, 65536)
        if not isinstance(self.batch_norm, bool):
            raise EndoservoError(f"batch_norm={self.batch_norm!r} is not a bool")
        check_range("dropout", self.dropout, 0.0, 0.95)
        if self.final_spatial_size < 1:
            need = self.pool_size ** len(filters)
            raise EndoservoError(
                f"input_size={self.input_size} is too small for {len(filters)} pooling "
                f"blocks of {self.pool_size}; valid: input_size >= {need}"
            )
        plain_numbers(self)

    @property
    def final_spatial_size(self) -> int:
        """Side of the feature map after the last pool (floor division per block)."""
        s = self.input_size
        for _ in self.filters:
            s //= self.pool_size
        return s

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (tuples as lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SiameseConfig:
        """Inverse of :meth:`to_dict`; unknown keys are refused."""
        return cls(**check_fields("model config", data, cls))


def layer_specs(config: SiameseConfig) -> list[dict[str, Any]]:
    """The canonical, ordered list of layers of one branch.

    This list is the single source of truth: :class:`Branch` is built from it and
    :func:`architecture_hash` hashes it. Dropout appears without its probability (it
    changes no shape, and a model trained with dropout loads into one without).
    """
    specs: list[dict[str, Any]] = []
    c_in = 1
    for n, k in zip(config.filters, config.kernel_sizes, strict=True):
        specs.append({"type": "conv2d", "in": c_in, "out": n, "kernel": k, "pad": k // 2})
        if config.batch_norm:
            specs.append({"type": "batchnorm2d", "features": n})
        specs.append({"type": "relu"})
        specs.append({"type": "maxpool2d", "kernel": config.pool_size})
        c_in = n
    specs.append({"type": "flatten"})
    width = c_in * config.final_spatial_size**2
    for h in config.fc_sizes:
        specs += [{"type": "dropout"}, {"type": "linear", "in": width, "out": h}]
        specs.append({"type": "relu"})
        width = h
    specs += [{"type": "dropout"}, {"type": "linear", "in": width, "out": config.feature_dim}]
    return specs


def architecture_hash(config: SiameseConfig) -> str:
    """SHA-256 (hex) of the canonical description of the branch's layers and input."""
    desc = {
        "format": _ARCH_FORMAT,
        "input": [1, config.input_size, config.input_size],
        "layers": layer_specs(config),
    }
    blob = json.dumps(desc, sort_keys=True, separators=(",", ":")).encode()
    return hashlib.sha256(blob).hexdigest()


def _build(spec: dict[str, Any], dropout: float) -> nn.Module:
    kind = spec["type"]
    if kind == "conv2d":
        return nn.Conv2d(spec["in"], spec["out"], spec["kernel"], padding=spec["pad"])
    if kind == "batchnorm2d":
        return nn.BatchNorm2d(spec["features"])
    if kind == "relu":
        return nn.ReLU(inplace=True)
    if kind == "maxpool2d":
        return nn.MaxPool2d(spec["kernel"])
    if kind == "flatten":
        return nn.Flatten()
    if kind == "dropout":
        return nn.Dropout(dropout)
    if kind == "linear":
        return nn.Linear(spec["in"], spec["out"])
    raise AssertionError(f"unknown layer type {kind!r}")  # pragma: no cover


class Branch(nn.Module):
    """One branch: conv blocks, flatten, FC layers; (B, 1, S, S) -> (B, D).

    Parameters
    ----------
    config
        The architecture.
    """

    def __init__(self, config: SiameseConfig) -> None:
        super().__init__()
        self.config = config
        self.layers = nn.Sequential(*(_build(s, config.dropout) for s in layer_specs(config)))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Xavier (Glorot) uniform weights for conv and linear layers, zero biases."""
        for m in self.modules():
            if isinstance(m, nn.Conv2d | nn.Linear):
                nn.init.xavier_uniform_(m.weight)
                nn.init.zeros_(m.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Map masks (B, 1, S, S) float in [0, 1] to features (B, D)."""
        return self.layers(x)


class SiameseNet(nn.Module):
    """The siamese pair: ONE :class:`Branch` applied to both inputs.

    Parameters
    ----------
    config
        The architecture of the (single, shared) branch.
    """

    def __init__(self, config: SiameseConfig = SiameseConfig()) -> None:
        super().__init__()
        if not isinstance(config, SiameseConfig):
            raise EndoservoError(f"config is a {type(config).__name__}; expected SiameseConfig")
        self.config = config
        self.branch = Branch(config)

    def _check(self, name: str, x: torch.Tensor) -> None:
        s = self.config.input_size
        if not isinstance(x, torch.Tensor) or x.ndim != 4 or tuple(x.shape[1:]) != (1, s, s):
            got = tuple(x.shape) if isinstance(x, torch.Tensor) else type(x).__name__
            raise EndoservoError(f"{name} has shape {got}; expected a tensor (B, 1, {s}, {s})")
        weights = next(self.parameters()).dtype
        if x.dtype != weights:  # torch's own error names neither the input nor the fix
            raise EndoservoError(
                f"{name} has dtype {x.dtype}; expected {weights}, the dtype of the weights"
            )

    def embed(self, x: torch.Tensor) -> torch.Tensor:
        """Features of one batch: (B, 1, S, S) -> (B, D)."""
        self._check("x", x)
        return self.branch(x)

    def forward(self, x1: torch.Tensor, x2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Features of both sides of a batch of pairs: ((B, D), (B, D))."""
        self._check("x1", x1)
        self._check("x2", x2)
        return self.branch(x1), self.branch(x2)


def _check_masks(name: str, masks: object, size: int | None = None) -> np.ndarray:
    if not isinstance(masks, np.ndarray) or masks.dtype != np.bool_:
        got = f"dtype {masks.dtype}" if isinstance(masks, np.ndarray) else type(masks).__name__
        raise EndoservoError(f"{name} is {got}; expected a numpy bool array (N, H, W)")
    if masks.ndim != 3:
        raise EndoservoError(f"{name} has shape {masks.shape}; expected (N, H, W)")
    if size is not None and masks.shape[1:] != (size, size):
        raise EndoservoError(
            f"{name} has shape {masks.shape}; the model expects masks (N, {size}, {size})"
        )
    return masks


def masks_to_tensor(masks: np.ndarray) -> torch.Tensor:
    """Bool masks (N, H, W) -> float32 tensor (N, 1, H, W) with 1.0 on the instrument."""
    masks = _check_masks("masks", masks)
    return torch.from_numpy(np.ascontiguousarray(masks)).unsqueeze(1).to(torch.float32)


def embed_masks(model: SiameseNet, masks: np.ndarray, batch_size: int = 256) -> np.ndarray:
    """Features of many masks, in eval mode and without autograd.

    Parameters
    ----------
    model
        A trained :class:`SiameseNet`.
    masks
        (N, S, S) bool masks, S = ``model.config.input_size``; N may be 0.
    batch_size
        Masks per forward pass.

    Returns
    -------
    numpy.ndarray
        (N, D) float32 features.
    """
    if not isinstance(model, SiameseNet):
        raise EndoservoError(f"model is a {type(model).__name__}; expected SiameseNet")
    masks = _check_masks("masks", masks, model.config.input_size)
    check_int("batch_size", batch_size, 1)
    out = np.empty((masks.shape[0], model.config.feature_dim), np.float32)
    was_training = model.training
    model.eval()
    try:
        with torch.inference_mode():
            for i in range(0, masks.shape[0], batch_size):
                x = masks_to_tensor(masks[i : i + batch_size])
                out[i : i + x.shape[0]] = model.branch(x).numpy()
    finally:
        model.train(was_training)
    return out
