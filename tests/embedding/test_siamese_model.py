"""Tests of the siamese CNN's architecture, weight sharing, init and inference helper."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
from torch import nn

from endoservo.embedding import (
    SiameseConfig,
    SiameseNet,
    architecture_hash,
    embed_masks,
    masks_to_tensor,
)
from endoservo.errors import EndoservoError

torch.set_num_threads(1)  # tiny nets gain nothing from threads; 2 threads stall under load

# Tolerances, in one place.
BATCH_INVARIANCE_ATOL = 1e-5  # features of a mask alone vs inside a larger batch
XAVIER_STD_RTOL = 0.02  # empirical std of a large layer vs theory (sampling: <= 0.5 %; 0.43 % seen)

SMALL = SiameseConfig(input_size=32, filters=(4, 8, 8, 16, 16), fc_sizes=(32,), feature_dim=16)
# The architecture hash of the paper's default network is part of the model-file
# contract: a change here makes every saved model unloadable, so it must be deliberate.
DEFAULT_ARCH_HASH = "8145d656edbed7ae7063ab6d9ae3a86dfe9e9ccec1345767eb41ce883c9a3307"


def _masks(n: int, size: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).random((n, size, size)) < 0.3


def test_default_config_is_the_documented_network() -> None:
    cfg = SiameseConfig()
    assert cfg.input_size == 100
    assert cfg.filters == (32, 64, 128, 256, 256)
    assert cfg.feature_dim == 256 and cfg.fc_sizes == (256,)
    assert not cfg.batch_norm and cfg.dropout == 0.0
    net = SiameseNet(cfg)
    convs = [m for m in net.modules() if isinstance(m, nn.Conv2d)]
    linears = [m for m in net.modules() if isinstance(m, nn.Linear)]
    pools = [m for m in net.modules() if isinstance(m, nn.MaxPool2d)]
    assert [c.out_channels for c in convs] == [32, 64, 128, 256, 256]
    assert len(pools) == 5
    # 100 -> 50 -> 25 -> 12 -> 6 -> 3 after five 2x2 pools: 3 * 3 * 256 = 2304
    assert [(lin.in_features, lin.out_features) for lin in linears] == [(2304, 256), (256, 256)]
    assert architecture_hash(cfg) == DEFAULT_ARCH_HASH


def test_output_shapes() -> None:
    net = SiameseNet(SMALL)
    x = masks_to_tensor(_masks(5, 32, 0))
    f1, f2 = net(x, x)
    assert f1.shape == (5, 16) and f2.shape == (5, 16)
    assert net.embed(x).shape == (5, 16)


def test_one_branch_shares_the_weights() -> None:
    net = SiameseNet(SMALL)
    branches = [m for m in net.modules() if m.__class__.__name__ == "Branch"]
    assert len(branches) == 1
    assert sum(p.numel() for p in net.parameters()) == sum(
        p.numel() for p in net.branch.parameters()
    )
    a = masks_to_tensor(_masks(3, 32, 1))
    b = masks_to_tensor(_masks(3, 32, 2))
    fa_left, fb_right = net(a, b)
    fb_left, fa_right = net(b, a)
    assert torch.equal(fa_left, fa_right)
    assert torch.equal(fb_left, fb_right)


def test_gradients_of_both_sides_reach_the_same_parameters() -> None:
    net = SiameseNet(SMALL)
    a = masks_to_tensor(_masks(2, 32, 3))
    w = net.branch.layers[0].weight
    f1, _ = net(a, a)
    g1 = torch.autograd.grad(f1.sum(), w)[0]
    _, f2 = net(a, a)
    g2 = torch.autograd.grad(f2.sum(), w)[0]
    assert torch.equal(g1, g2) and g1.abs().sum() > 0


def test_xavier_init_and_zero_biases() -> None:
    torch.manual_seed(0)
    net = SiameseNet(SiameseConfig())
    for m in net.modules():
        if isinstance(m, nn.Conv2d | nn.Linear):
            assert torch.count_nonzero(m.bias) == 0
            fan_out, fan_in = m.weight.shape[0], m.weight[0].numel()
            if isinstance(m, nn.Conv2d):
                fan_out *= m.weight[0, 0].numel()
            bound = math.sqrt(6.0 / (fan_in + fan_out))
            w = m.weight.detach()
            assert float(w.abs().max()) <= bound
            if m.weight.numel() > 10_000:
                std = bound / math.sqrt(3.0)
                assert float(w.std()) == pytest.approx(std, rel=XAVIER_STD_RTOL)


def test_numpy_sizes_become_python_ints() -> None:
    """SiameseConfig(input_size=np.int64(32)) failed inside architecture_hash."""
    cfg = SiameseConfig(**{**SMALL.to_dict(), "input_size": np.int64(32), "dropout": np.float32(0)})
    assert type(cfg.input_size) is int and type(cfg.dropout) is float
    assert architecture_hash(cfg) == architecture_hash(SMALL)


def test_architecture_hash_tracks_shapes_only() -> None:
    h = architecture_hash(SMALL)
    assert h == architecture_hash(SiameseConfig(**{**SMALL.to_dict()}))
    changed = [
        {"filters": (4, 8, 8, 16, 32)},
        {"kernel_sizes": (3, 3, 3, 3, 5)},
        {"input_size": 64},
        {"feature_dim": 8},
        {"fc_sizes": ()},
        {"batch_norm": True},
    ]
    for change in changed:
        assert architecture_hash(SiameseConfig(**{**SMALL.to_dict(), **change})) != h, change
    assert architecture_hash(SiameseConfig(**{**SMALL.to_dict(), "dropout": 0.5})) == h


def test_lists_become_tuples_and_round_trip() -> None:
    cfg = SiameseConfig(filters=[4, 8], kernel_sizes=[3, 5], fc_sizes=[], input_size=16)
    assert cfg.filters == (4, 8) and cfg.kernel_sizes == (3, 5) and cfg.fc_sizes == ()
    assert SiameseConfig.from_dict(cfg.to_dict()) == cfg


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"filters": ()}, r"filters=\(\) is empty"),
        ({"filters": (8, 0)}, r"filters\[1\]=0 is out of range"),
        ({"kernel_sizes": (3, 3)}, r"kernel_sizes=\(3, 3\) has 2 entries but filters has 5"),
        ({"kernel_sizes": (3, 3, 4, 3, 3)}, r"kernel_sizes\[2\]=4 is even"),
        ({"input_size": 16}, r"input_size=16 is too small for 5 pooling blocks .* >= 32"),
        ({"dropout": 1.0}, r"dropout=1.0 is out of range"),
        ({"batch_norm": 1}, r"batch_norm=1 is not a bool"),
        ({"filters": "32"}, r"filters='32' is not a tuple of integers"),
    ],
)
def test_bad_config_is_refused(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(EndoservoError, match=match):
        SiameseConfig(**kwargs)  # type: ignore[arg-type]


def test_from_dict_refuses_unknown_keys() -> None:
    with pytest.raises(EndoservoError, match=r"unknown keys \['depth'\]"):
        SiameseConfig.from_dict({"depth": 5})


def test_forward_checks_its_inputs() -> None:
    net = SiameseNet(SMALL)
    good = torch.zeros(2, 1, 32, 32)
    with pytest.raises(EndoservoError, match=r"x2 has shape \(2, 1, 30, 30\); expected"):
        net(good, torch.zeros(2, 1, 30, 30))
    with pytest.raises(EndoservoError, match=r"x has dtype torch\.int64; expected torch\.float32"):
        net.embed(torch.zeros(2, 1, 32, 32, dtype=torch.int64))
    # a float64 batch failed inside torch's conv ("Input type (double) and bias type ...")
    with pytest.raises(EndoservoError, match=r"x1 has dtype torch\.float64; expected torch\.fl"):
        net(good.double(), good)
    assert net.double().embed(good.double()).dtype == torch.float64  # the weights' dtype


def test_masks_to_tensor() -> None:
    m = np.zeros((1, 3, 3), bool)
    m[0, 1, 2] = True
    t = masks_to_tensor(m)
    assert t.shape == (1, 1, 3, 3) and t.dtype == torch.float32
    assert float(t.sum()) == 1.0 and float(t[0, 0, 1, 2]) == 1.0


@pytest.mark.parametrize("regularised", [False, True])
def test_embed_masks_matches_the_branch_and_is_batch_invariant(regularised: bool) -> None:
    # With dropout and batch norm, train mode would drop units and use the batch's
    # statistics: embedding must switch to eval mode for the features to be those of eval.
    cfg = dataclasses.replace(SMALL, dropout=0.5, batch_norm=True) if regularised else SMALL
    net = SiameseNet(cfg)
    net.train()
    masks = _masks(10, 32, 4)
    feats = embed_masks(net, masks, batch_size=3)
    assert feats.shape == (10, 16) and feats.dtype == np.float32
    assert net.training  # the mode is restored
    with torch.no_grad():
        ref = net.eval().embed(masks_to_tensor(masks)).numpy()
    np.testing.assert_allclose(feats, ref, atol=BATCH_INVARIANCE_ATOL)
    one = embed_masks(net, masks[4:5])
    np.testing.assert_allclose(one[0], feats[4], atol=BATCH_INVARIANCE_ATOL)
    assert embed_masks(net, masks[:0]).shape == (0, 16)


def test_embed_masks_checks_its_inputs() -> None:
    net = SiameseNet(SMALL)
    with pytest.raises(EndoservoError, match="masks is dtype uint8; expected a numpy bool"):
        embed_masks(net, np.zeros((2, 32, 32), np.uint8))
    with pytest.raises(EndoservoError, match=r"the model expects masks \(N, 32, 32\)"):
        embed_masks(net, np.zeros((2, 28, 28), bool))
    with pytest.raises(EndoservoError, match=r"has shape \(32, 32\); expected \(N, H, W\)"):
        embed_masks(net, np.zeros((32, 32), bool))
    with pytest.raises(EndoservoError, match="batch_size=0 is out of range"):
        embed_masks(net, np.zeros((2, 32, 32), bool), batch_size=0)
