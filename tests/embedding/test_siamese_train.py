"""Tests of siamese training: learning, determinism, resumable checkpoints."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from pair_synth import make_pairs, roc_auc

from endoservo.embedding import (
    EpochInfo,
    SiameseConfig,
    SiameseNet,
    TrainConfig,
    embed_masks,
    train_siamese,
)
from endoservo.errors import EndoservoError

torch.set_num_threads(1)  # tiny nets gain nothing from threads; 2 threads stall under load

# Tolerances and sizes, in one place.
MIN_AUC = 0.9  # held-out true vs false pairs by feature distance; chance is 0.5
MAX_LOSS_RATIO = 0.7  # last epoch's loss / first epoch's loss
LR_RTOL = 1e-12

SIZE = 32
MODEL = SiameseConfig(input_size=SIZE, filters=(4, 8, 8, 16, 16), fc_sizes=(32,), feature_dim=16)
# a higher learning rate and a lighter L2 than the paper's so that a few epochs suffice
FAST = TrainConfig(lr=3e-3, batch_size=32, epochs=8, l2_alpha=1e-3, seed=0, num_threads=1)
SHORT = TrainConfig(lr=3e-3, batch_size=32, epochs=4, l2_alpha=1e-3, seed=1, num_threads=1)


@pytest.fixture(scope="module")
def train_pairs() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return make_pairs(400, SIZE, seed=0)


@pytest.fixture(scope="module")
def small_pairs() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return make_pairs(96, SIZE, seed=2)


def _weights(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in model.state_dict().items()}


def _assert_same_weights(a: torch.nn.Module, b: torch.nn.Module) -> None:
    wa, wb = _weights(a), _weights(b)
    assert wa.keys() == wb.keys()
    for k in wa:
        assert torch.equal(wa[k], wb[k]), k


def test_training_lowers_the_loss_and_separates_pairs(train_pairs) -> None:
    result = train_siamese(*train_pairs, MODEL, FAST, progress=False)
    assert result.losses.shape == (FAST.epochs,)
    assert result.losses[-1] < MAX_LOSS_RATIO * result.losses[0]
    assert np.all(result.contrastive_losses <= result.losses)
    t1, t2, ty = make_pairs(400, SIZE, seed=1)  # held out
    d = np.linalg.norm(embed_masks(result.model, t1) - embed_masks(result.model, t2), axis=1)
    assert roc_auc(d, ty) > MIN_AUC
    assert not result.model.training


def test_one_batch_epoch_reports_eq_13_plus_eq_15_at_the_initial_weights(small_pairs) -> None:
    """One epoch of one batch: its reported losses are those of the initial net (the loss
    is taken before the step), by hand: Eq. 13 with the configured margin, plus Eq. 15,
    α·ΣW² over the conv and linear weights."""
    x1, x2, y = small_pairs
    cfg = TrainConfig(lr=3e-3, batch_size=len(y), epochs=1, l2_alpha=2e-3, margin=2.5, seed=4,
                      num_threads=1)  # fmt: skip
    result = train_siamese(x1, x2, y, MODEL, cfg, progress=False)
    torch.manual_seed(cfg.seed)
    init = SiameseNet(MODEL)  # the initial weights training starts from
    with torch.no_grad():
        f1, f2 = init(torch.from_numpy(x1[:, None]).float(), torch.from_numpy(x2[:, None]).float())
        d = torch.linalg.norm(f1 - f2, dim=1).double().numpy()
        w2 = sum(float((p.double() ** 2).sum()) for p in init.parameters() if p.ndim >= 2)
    yy = y.astype(np.float64)
    eq13 = np.mean(yy * d**2 + (1 - yy) * np.maximum(cfg.margin - d, 0.0) ** 2) / 2
    assert result.contrastive_losses[0] == pytest.approx(eq13, rel=1e-5)
    assert result.losses[0] - result.contrastive_losses[0] == pytest.approx(
        cfg.l2_alpha * w2, rel=1e-5
    )
    assert cfg.l2_alpha * w2 > 0.01  # the penalty is not negligible here


def test_shuffling_changes_the_batches(small_pairs) -> None:
    base = {**SHORT.to_dict(), "epochs": 1}
    on = train_siamese(*small_pairs, MODEL, TrainConfig(**base), progress=False)
    off = train_siamese(*small_pairs, MODEL, TrainConfig(**{**base, "shuffle": False}),
                        progress=False)  # fmt: skip
    assert len(small_pairs[2]) > SHORT.batch_size  # several batches, so the order matters
    assert not torch.equal(on.model.branch.layers[0].weight, off.model.branch.layers[0].weight)


def test_learning_rate_decays_per_epoch(small_pairs) -> None:
    result = train_siamese(*small_pairs, MODEL, SHORT, progress=False)
    expected = SHORT.lr * SHORT.lr_decay ** np.arange(SHORT.epochs)
    np.testing.assert_allclose(result.lrs, expected, rtol=LR_RTOL)


def test_training_is_deterministic_under_the_seed(small_pairs) -> None:
    a = train_siamese(*small_pairs, MODEL, SHORT, progress=False)
    b = train_siamese(*small_pairs, MODEL, SHORT, progress=False)
    _assert_same_weights(a.model, b.model)
    np.testing.assert_array_equal(a.losses, b.losses)
    c = train_siamese(
        *small_pairs, MODEL, TrainConfig(**{**SHORT.to_dict(), "seed": 2}), progress=False
    )
    assert not torch.equal(a.model.branch.layers[0].weight, c.model.branch.layers[0].weight)


def test_global_rng_and_threads_are_left_alone(small_pairs) -> None:
    threads = torch.get_num_threads()
    state = torch.get_rng_state()
    cfg = TrainConfig(**{**SHORT.to_dict(), "epochs": 1, "num_threads": 2})
    train_siamese(*small_pairs, MODEL, cfg, progress=False)
    assert torch.equal(state, torch.get_rng_state())
    assert torch.get_num_threads() == threads


class _Stop(Exception):
    pass


def test_resume_after_interruption_reaches_the_same_weights(small_pairs, tmp_path: Path) -> None:
    straight = train_siamese(*small_pairs, MODEL, SHORT, progress=False)

    def stop_after_two(info: EpochInfo) -> None:
        if info.epoch == 2:
            raise _Stop

    ckpt = tmp_path / "ckpt"
    with pytest.raises(_Stop):
        train_siamese(*small_pairs, MODEL, SHORT, ckpt, progress=False, callback=stop_after_two)
    state = json.loads((ckpt / "train_state.json").read_text())
    assert state["epoch"] == 2

    resumed = train_siamese(*small_pairs, MODEL, SHORT, ckpt, progress=False)
    assert resumed.resumed_from_epoch == 2 and resumed.epochs_run == 2
    _assert_same_weights(straight.model, resumed.model)
    np.testing.assert_array_equal(straight.losses, resumed.losses)

    again = train_siamese(*small_pairs, MODEL, SHORT, ckpt, progress=False)  # nothing to do
    assert again.epochs_run == 0 and again.resumed_from_epoch == SHORT.epochs
    _assert_same_weights(straight.model, again.model)


def test_raising_epochs_continues_training(small_pairs, tmp_path: Path) -> None:
    two = TrainConfig(**{**SHORT.to_dict(), "epochs": 2})
    train_siamese(*small_pairs, MODEL, two, tmp_path, progress=False)
    more = train_siamese(*small_pairs, MODEL, SHORT, tmp_path, progress=False)
    assert more.resumed_from_epoch == 2 and more.epochs_run == SHORT.epochs - 2
    # The learning rate decays per epoch whatever the total, and every epoch has its own
    # seed: 2 epochs, then 2 more, is exactly 4 epochs in one go.
    straight = train_siamese(*small_pairs, MODEL, SHORT, progress=False)
    _assert_same_weights(straight.model, more.model)
    np.testing.assert_array_equal(straight.losses, more.losses)
    np.testing.assert_array_equal(straight.lrs, more.lrs)


def test_checkpoint_holds_only_safetensors_and_json(small_pairs, tmp_path: Path) -> None:
    train_siamese(*small_pairs, MODEL, SHORT, tmp_path, progress=False)
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["train_state-e00004.safetensors", "train_state.json"]
    blob = (tmp_path / names[0]).read_bytes()
    assert not blob.startswith((b"PK", b"\x80"))  # neither a torch zip nor a pickle


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"train": {"lr": 1e-3}}, r"train\.lr: checkpoint 0\.003, now 0\.001"),
        ({"model": {"filters": (4, 8, 8, 16, 32)}}, r"model\.filters"),
        ({"data": True}, r"training data \(pairs or labels differ\)"),
    ],
)
def test_resume_refuses_a_different_configuration(
    small_pairs, tmp_path: Path, change: dict, match: str
) -> None:
    one = TrainConfig(**{**SHORT.to_dict(), "epochs": 1})
    train_siamese(*small_pairs, MODEL, one, tmp_path, progress=False)
    x1, x2, y = small_pairs
    model, train = MODEL, one
    if "train" in change:
        train = TrainConfig(**{**one.to_dict(), **change["train"]})
    if "model" in change:
        model = SiameseConfig(**{**MODEL.to_dict(), **change["model"]})
    if "data" in change:
        y = 1 - y
    with pytest.raises(EndoservoError, match=rf"cannot resume .*{match}"):
        train_siamese(x1, x2, y, model, train, tmp_path, progress=False)


def test_resume_refuses_fewer_epochs_than_done(small_pairs, tmp_path: Path) -> None:
    train_siamese(*small_pairs, MODEL, SHORT, tmp_path, progress=False)
    fewer = TrainConfig(**{**SHORT.to_dict(), "epochs": 2})
    with pytest.raises(EndoservoError, match="has 4 finished epochs, more than epochs=2"):
        train_siamese(*small_pairs, MODEL, fewer, tmp_path, progress=False)


def test_corrupted_checkpoint_is_refused(small_pairs, tmp_path: Path) -> None:
    one = TrainConfig(**{**SHORT.to_dict(), "epochs": 1})
    train_siamese(*small_pairs, MODEL, one, tmp_path, progress=False)
    tensors = tmp_path / "train_state-e00001.safetensors"
    blob = bytearray(tensors.read_bytes())
    blob[-10] ^= 0xFF
    tensors.write_bytes(bytes(blob))
    with pytest.raises(EndoservoError, match="corrupted"):
        train_siamese(*small_pairs, MODEL, SHORT, tmp_path, progress=False)
    (tmp_path / "train_state.json").write_text("{ not json")
    with pytest.raises(EndoservoError, match="not valid JSON"):
        train_siamese(*small_pairs, MODEL, SHORT, tmp_path, progress=False)


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda r: r.pop("tensors_sha256"), r"tensors_sha256=None; valid: 64 lowercase hex"),
        (lambda r: r.update(epoch=-1), r"epoch=-1 with 1 epochs of history"),
        (lambda r: r.update(epoch=2), r"epoch=2 with 1 epochs of history"),
        (lambda r: r.update(epoch=True), r"epoch=True"),
        (lambda r: r.update(tensors_file="../x.safetensors"), r"tensors_file='../x.safetensors'"),
        (lambda r: r.update(history={"loss": [1.0]}), r"history=\{'loss': \[1.0\]\}"),
        (lambda r: r["history"].update(loss=["x"]), r"history holds a non-number"),
        # these two failed with an AttributeError and a TypeError
        (lambda r: r.update(compat=[]), r"compat=\[\] is not a record of configs"),
        (lambda r: r["compat"].update(train=None), r"compat=.* is not a record of configs"),
    ],
)
def test_a_checkpoint_record_that_does_not_vouch_for_its_state_is_refused(
    small_pairs, tmp_path: Path, edit, match: str
) -> None:
    """Without its checksum the tensors are not this record's; an epoch count the history
    does not match, or a tensors file outside the directory, is not a finished epoch."""
    one = TrainConfig(**{**SHORT.to_dict(), "epochs": 1})
    train_siamese(*small_pairs, MODEL, one, tmp_path, progress=False)
    record = json.loads((tmp_path / "train_state.json").read_text())
    edit(record)
    (tmp_path / "train_state.json").write_text(json.dumps(record))
    with pytest.raises(EndoservoError, match=rf"train_state\.json is corrupted: {match}"):
        train_siamese(*small_pairs, MODEL, SHORT, tmp_path, progress=False)


def test_progress_bar_shows_epoch_and_loss(small_pairs, capsys) -> None:
    cfg = TrainConfig(**{**SHORT.to_dict(), "epochs": 1})
    train_siamese(*small_pairs, MODEL, cfg, progress=True)
    out = capsys.readouterr().out
    assert "epoch 1/1" in out and "loss" in out


def test_input_checks(small_pairs) -> None:
    x1, x2, y = small_pairs
    with pytest.raises(EndoservoError, match="pairs_x1 is dtype uint8; expected a numpy bool"):
        train_siamese(x1.astype(np.uint8), x2, y, MODEL, SHORT, progress=False)
    with pytest.raises(EndoservoError, match=r"pairs_x2 has shape \(96, 16, 16\); expected"):
        train_siamese(x1, x2[:, :16, :16], y, MODEL, SHORT, progress=False)
    with pytest.raises(EndoservoError, match=r"pairs_x1 has shape .* and pairs_x2"):
        train_siamese(x1, x2[:10], y, MODEL, SHORT, progress=False)
    with pytest.raises(EndoservoError, match=r"labels has shape \(95,\); expected"):
        train_siamese(x1, x2, y[:95], MODEL, SHORT, progress=False)
    with pytest.raises(EndoservoError, match="labels contains values other than 0 and 1"):
        train_siamese(x1, x2, y * 2, MODEL, SHORT, progress=False)
    with pytest.raises(EndoservoError, match="expected TrainConfig"):
        train_siamese(x1, x2, y, MODEL, {"lr": 1e-3}, progress=False)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"optimizer": "sgd"}, r"optimizer='sgd' is unknown; valid: adam"),
        ({"batch_size": 0}, r"batch_size=0 is out of range"),
        ({"lr": 0.0}, r"lr=0.0 is out of range"),
        ({"lr_decay": 1.5}, r"lr_decay=1.5 is out of range"),
        ({"epochs": -1}, r"epochs=-1 is out of range"),
        ({"l2_alpha": -1.0}, r"l2_alpha=-1.0 is out of range"),
    ],
)
def test_bad_train_config_is_refused(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(EndoservoError, match=match):
        TrainConfig(**kwargs)  # type: ignore[arg-type]


def test_numpy_numbers_become_python_numbers() -> None:
    """np.int64(7) passed the checks and then failed in the first epoch's checkpoint
    (json.dumps), after a whole epoch of training."""
    cfg = TrainConfig(batch_size=np.int64(7), seed=np.int64(3), lr=np.float32(0.5))
    assert type(cfg.batch_size) is int and type(cfg.seed) is int and type(cfg.lr) is float
    assert json.loads(json.dumps(cfg.to_dict()))["batch_size"] == 7
    assert cfg == TrainConfig(batch_size=7, seed=3, lr=float(np.float32(0.5)))


def test_paper_defaults() -> None:
    cfg = TrainConfig()
    assert (cfg.optimizer, cfg.batch_size, cfg.lr, cfg.lr_decay) == ("adam", 200, 1e-5, 0.96)
    assert (cfg.margin, cfg.l2_alpha) == (1.0, 0.01)


def test_on_batch_counts_the_batches_this_call_runs(small_pairs, tmp_path: Path) -> None:
    per_epoch = -(-len(small_pairs[2]) // SHORT.batch_size)  # ceil
    two = TrainConfig(**{**SHORT.to_dict(), "epochs": 2})
    calls: list[tuple[int, int, str]] = []
    train_siamese(*small_pairs, MODEL, two, tmp_path, progress=False,
                  on_batch=lambda *c: calls.append(c))  # fmt: skip
    assert [c[:2] for c in calls] == [(i, 2 * per_epoch) for i in range(1, 2 * per_epoch + 1)]
    assert calls[0][2].startswith("epoch 1/2 loss ") and calls[-1][2].startswith("epoch 2/2")
    calls.clear()  # resumed at epoch 2 of 4: this call runs epochs 3 and 4
    train_siamese(*small_pairs, MODEL, SHORT, tmp_path, progress=False,
                  on_batch=lambda *c: calls.append(c))  # fmt: skip
    assert [c[:2] for c in calls] == [(i, 2 * per_epoch) for i in range(1, 2 * per_epoch + 1)]
    assert calls[0][2].startswith("epoch 3/4 loss ")


def test_an_unusable_checkpoint_dir_fails_before_training(small_pairs, tmp_path: Path) -> None:
    (tmp_path / "afile").write_text("not a directory")
    calls = []
    with pytest.raises(EndoservoError, match=r"checkpoint_dir=.*afile"):
        train_siamese(*small_pairs, MODEL, SHORT, tmp_path / "afile", progress=False,
                      callback=calls.append)  # fmt: skip
    assert calls == []  # no epoch ran
