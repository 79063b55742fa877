"""Tests of the contrastive loss (Eq. 13-14) and the L2 penalty (Eq. 15)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from endoservo.embedding import ContrastiveLoss, contrastive_loss, l2_penalty, pair_distance
from endoservo.errors import EndoservoError

# Tolerances, in one place.
EXACT_ATOL = 1e-6  # float32 arithmetic on small hand-made numbers
NAIVE_RTOL = 1e-5  # vectorised vs a per-pair Python loop

# Four pairs, worked out by hand (margin 1):
#   1. y=1, f1=(0,0), f2=(3,4):  d = 5,   y d² = 25
#   2. y=0, f1=(0,0), f2=(0.6,0): d = 0.6, (1 - 0.6)² = 0.16
#   3. y=0, f1=(1,1), f2=(1,3):  d = 2,   max(1 - 2, 0)² = 0
#   4. y=1, f1=(1,2), f2=(1,2):  d = 0,   0
# L = (25 + 0.16 + 0 + 0) / (2 * 4) = 3.145.
# With margin 2.5, pairs 2 and 3 cost (2.5 - 0.6)² = 3.61 and (2.5 - 2)² = 0.25:
# L = (25 + 3.61 + 0.25) / 8 = 3.6075.
F1 = torch.tensor([[0.0, 0.0], [0.0, 0.0], [1.0, 1.0], [1.0, 2.0]])
F2 = torch.tensor([[3.0, 4.0], [0.6, 0.0], [1.0, 3.0], [1.0, 2.0]])
Y = torch.tensor([1.0, 0.0, 0.0, 1.0])


def test_hand_computed_example() -> None:
    assert float(contrastive_loss(F1, F2, Y)) == pytest.approx(3.145, abs=EXACT_ATOL)
    assert float(contrastive_loss(F1, F2, Y, margin=2.5)) == pytest.approx(3.6075, abs=EXACT_ATOL)
    np.testing.assert_allclose(pair_distance(F1, F2).numpy(), [5.0, 0.6, 2.0, 0.0], atol=1e-5)


def test_module_equals_function() -> None:
    loss = ContrastiveLoss(margin=2.5)
    assert float(loss(F1, F2, Y)) == float(contrastive_loss(F1, F2, Y, 2.5))
    assert "margin=2.5" in repr(loss)


def test_integer_and_bool_labels_work() -> None:
    ref = float(contrastive_loss(F1, F2, Y))
    assert float(contrastive_loss(F1, F2, Y.to(torch.int64))) == ref
    assert float(contrastive_loss(F1, F2, Y.to(torch.bool))) == ref


def test_hand_computed_gradient_is_finite_at_zero_distance() -> None:
    # dL/df1 per pair, N = 4:
    #   1. true:  2 (f1 - f2) / 8 = (-3, -4) / 4 = (-0.75, -1)
    #   2. false: -2 (1 - d) (f1 - f2) / d / 8 = -2 * 0.4 * (-1, 0) / 8 = (0.1, 0)
    #   3. false beyond the margin: 0;  4. true at d = 0: 0 (and not NaN)
    f1 = F1.clone().requires_grad_(True)
    contrastive_loss(f1, F2, Y).backward()
    assert f1.grad is not None
    expected = torch.tensor([[-0.75, -1.0], [0.1, 0.0], [0.0, 0.0], [0.0, 0.0]])
    torch.testing.assert_close(f1.grad, expected, atol=EXACT_ATOL, rtol=0.0)


def test_vectorised_matches_a_naive_loop() -> None:
    rng = np.random.default_rng(0)
    f1 = rng.normal(size=(50, 7)) * 0.5
    f2 = rng.normal(size=(50, 7)) * 0.5
    y = rng.integers(0, 2, 50)
    margin = 1.3
    total = 0.0
    for a, b, t in zip(f1, f2, y, strict=True):
        d = float(np.sqrt(np.sum((a - b) ** 2)))
        total += t * d**2 + (1 - t) * max(margin - d, 0.0) ** 2
    naive = total / (2 * len(y))
    got = contrastive_loss(torch.tensor(f1), torch.tensor(f2), torch.tensor(y), margin)
    assert float(got) == pytest.approx(naive, rel=NAIVE_RTOL)


def test_loss_input_checks() -> None:
    with pytest.raises(EndoservoError, match=r"f1 has shape \(4, 2\) and f2 \(4, 3\)"):
        contrastive_loss(F1, torch.zeros(4, 3), Y)
    with pytest.raises(EndoservoError, match=r"y has shape \(3,\); expected \(4,\)"):
        contrastive_loss(F1, F2, Y[:3])
    with pytest.raises(EndoservoError, match=r"margin=0.0 is out of range"):
        contrastive_loss(F1, F2, Y, margin=0.0)
    with pytest.raises(EndoservoError, match=r"with N >= 1"):
        contrastive_loss(F1[:0], F2[:0], Y[:0])
    with pytest.raises(EndoservoError, match="y is a list; expected a torch tensor"):
        contrastive_loss(F1, F2, [1, 0, 0, 1])  # type: ignore[arg-type]
    with pytest.raises(EndoservoError, match=r"margin=-1 is out of range"):
        ContrastiveLoss(margin=-1)


def test_l2_penalty_of_a_tiny_model_with_known_weights() -> None:
    model = nn.Sequential(nn.Linear(2, 2), nn.ReLU(), nn.Linear(2, 1), nn.BatchNorm1d(1))
    with torch.no_grad():
        model[0].weight.copy_(torch.tensor([[1.0, 2.0], [3.0, 4.0]]))  # Σ W² = 30
        model[0].bias.copy_(torch.tensor([5.0, 6.0]))  # biases are not penalised
        model[2].weight.copy_(torch.tensor([[0.5, -1.0]]))  # Σ W² = 1.25
        model[2].bias.fill_(7.0)
        model[3].weight.fill_(9.0)  # batch-norm scale: 1-D, not penalised
    # α Σ W² = 0.01 * (30 + 1.25) = 0.3125
    assert float(l2_penalty(model, 0.01).detach()) == pytest.approx(0.3125, abs=EXACT_ATOL)
    assert float(l2_penalty(model, 0.0).detach()) == 0.0
    assert float(l2_penalty(nn.ReLU(), 0.01)) == 0.0


def test_l2_penalty_counts_conv_kernels_and_has_a_gradient() -> None:
    conv = nn.Conv2d(1, 1, 2)
    with torch.no_grad():
        conv.weight.fill_(2.0)  # 4 entries of 2: Σ W² = 16
    pen = l2_penalty(conv, 0.5)
    assert float(pen.detach()) == pytest.approx(8.0, abs=EXACT_ATOL)
    pen.backward()
    # d(α Σ W²)/dW = 2 α W = 2 * 0.5 * 2 = 2
    assert conv.weight.grad is not None
    assert torch.allclose(conv.weight.grad, torch.full_like(conv.weight, 2.0))
    assert conv.bias.grad is None


def test_l2_penalty_refuses_negative_alpha() -> None:
    with pytest.raises(EndoservoError, match=r"alpha=-0.1 is out of range; valid: a finite"):
        l2_penalty(nn.Linear(1, 1), -0.1)
    # these two failed inside torch (a shape RuntimeError, an AttributeError)
    with pytest.raises(EndoservoError, match=r"model is a str; expected a torch nn.Module"):
        l2_penalty("x", 0.1)  # type: ignore[arg-type]


def test_pair_distance_is_eq_14_and_checks_its_inputs() -> None:
    assert pair_distance(F1, F2).tolist() == pytest.approx([5.0, 0.6, 2.0, 1e-6], abs=1e-6)
    with pytest.raises(EndoservoError, match=r"f1 has shape \(4, 2\) and f2 \(3, 2\)"):
        pair_distance(F1, F2[:3])
    with pytest.raises(EndoservoError, match="f2 is a list; expected a torch tensor"):
        pair_distance(F1, [[0.0, 0.0]])  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("y", "f2_bad", "match"),
    [
        ([1.0, -1.0], None, r"y holds the label -1.0; valid: 0 \(false pair\) or 1"),
        ([1.0, float("nan")], None, r"y holds the label nan"),
        ([1.0, 0.0], float("inf"), r"f2 holds NaN or infinity"),
    ],
)
def test_labels_other_than_0_or_1_and_non_finite_features_are_refused(y, f2_bad, match) -> None:
    # with ±1 labels the formula would return a negative "loss" (-0.9375 here)
    f1 = torch.zeros(2, 2)
    f2 = torch.tensor([[0.3, 0.4], [1.2, 1.6]])
    if f2_bad is not None:
        f2[1, 0] = f2_bad
    for loss in (lambda a, b, t: contrastive_loss(a, b, t), ContrastiveLoss()):
        with pytest.raises(EndoservoError, match=match):
            loss(f1, f2, torch.tensor(y))
