"""Training of the siamese CNN (paper §II-C-c): Adam, batch 200, lr 1e-5 × 0.96 per epoch.

:func:`train_siamese` is deterministic under ``TrainConfig.seed`` on the CPU: the initial
weights come from ``torch.manual_seed(seed)``, and epoch ``e`` shuffles (and draws
dropout masks) from a generator seeded by ``(seed, e)``. Global RNG state and torch's
thread count are restored afterwards.

With a ``checkpoint_dir`` it is resumable: after every epoch it writes the model,
optimizer and scheduler state (safetensors tensors + JSON; no pickle) atomically. A
later call with the same directory, configuration and data resumes after the last
finished epoch and ends with the same weights as an uninterrupted run with the same
thread count. A checkpoint made with another configuration, architecture or data set is
refused. ``epochs`` and ``num_threads`` may change between calls (train longer by
raising ``epochs``); but torch's CPU kernels may sum in another order on another number
of threads, so weights trained (or resumed) on another thread count differ by rounding
(about 1e-7 here), and ``num_threads=0`` (torch's default) ties the weights to the host.

Two practical notes. With α = 0.01 (from the authors' code; the paper gives no value) the
L2 term of the default network is about 12.8 at initialisation, against at most
margin²/2 = 0.5 for the contrastive term, so early training mostly shrinks the weights;
watch ``TrainResult.contrastive_losses``.
And on a small shared CPU, ``num_threads=2`` can be many times slower than 1 when
another process competes for the cores (OpenMP threads spin-wait).
"""

from __future__ import annotations

import hashlib
import re
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from endoservo import __version__
from endoservo.embedding.checkpoint import (
    load_tensors,
    pack_state,
    save_tensors,
    unpack_state,
)
from endoservo.embedding.loss import contrastive_loss, l2_penalty
from endoservo.embedding.model import SiameseConfig, SiameseNet, architecture_hash
from endoservo.errors import (
    EndoservoError,
    check_choice,
    check_int,
    check_positive,
    check_range,
    plain_numbers,
)
from endoservo.io import ensure_output_dir, read_json, write_json_atomic
from endoservo.parallel import torch_threads

__all__ = ["EpochInfo", "TrainConfig", "TrainResult", "train_siamese"]

_STATE_JSON = "train_state.json"
_STATE_FORMAT = "endoservo.siamese-train"
_STATE_FORMAT_VERSION = 1
_OPTIMIZERS = ("adam",)
_NOT_COMPAT = ("epochs", "num_threads")  # may change between a run and its resumption


@dataclass(frozen=True, kw_only=True)
class TrainConfig:
    """Training hyper-parameters (paper defaults where the paper gives them).

    Attributes
    ----------
    optimizer
        Only ``"adam"`` (the paper).
    batch_size
        Pairs per step (the paper: 200).
    lr
        Initial learning rate (the paper: 1e-5).
    lr_decay
        Multiplicative learning-rate decay per epoch, ``ExponentialLR`` (the paper: 0.96).
    epochs
        Epochs to train in total (not given by the paper).
    margin
        Contrastive-loss margin (Eq. 13; 1.0).
    l2_alpha
        Weight of the L2 term α Σ W² (Eq. 15; 0.01 as in the authors' code). Weight
        decay is done by this term, not by the optimizer.
    seed
        Seed of the initial weights, the shuffling and dropout.
    num_threads
        torch CPU threads while training; 0 leaves torch's setting alone.
    shuffle
        Shuffle the pairs every epoch.
    """

    optimizer: str = "adam"
    batch_size: int = 200
    lr: float = 1e-5
    lr_decay: float = 0.96
    epochs: int = 20
    margin: float = 1.0
    l2_alpha: float = 0.01
    seed: int = 0
    num_threads: int = 0
    shuffle: bool = True

    def __post_init__(self) -> None:
        check_choice("optimizer", self.optimizer, _OPTIMIZERS)
        check_int("batch_size", self.batch_size, 1)
        check_range("lr", self.lr, 1e-12, 10.0)
        check_range("lr_decay", self.lr_decay, 1e-6, 1.0)
        check_int("epochs", self.epochs, 0)
        check_positive("margin", self.margin)
        check_positive("l2_alpha", self.l2_alpha, allow_zero=True)
        check_int("seed", self.seed, 0, 2**63 - 1)
        check_int("num_threads", self.num_threads, 0, 1024)
        if not isinstance(self.shuffle, bool):
            raise EndoservoError(f"shuffle={self.shuffle!r} is not a bool")
        plain_numbers(self)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        return asdict(self)


@dataclass(frozen=True)
class EpochInfo:
    """What the per-epoch callback receives (``epoch`` counts from 1)."""

    epoch: int
    epochs: int
    loss: float
    contrastive_loss: float
    lr: float
    seconds: float


@dataclass(frozen=True)
class TrainResult:
    """The outcome of :func:`train_siamese`.

    Attributes
    ----------
    model
        The trained network (train mode off: ``eval()``).
    losses
        (E,) mean total loss (contrastive + L2) of every finished epoch, resumed ones
        included.
    contrastive_losses
        (E,) mean contrastive part of the same.
    lrs
        (E,) learning rate used in each epoch.
    resumed_from_epoch
        Finished epochs found in the checkpoint (0 for a fresh run).
    epochs_run
        Epochs trained by this call.
    seconds
        Wall time of this call.
    model_config, train_config
        The configuration used.
    """

    model: SiameseNet
    losses: np.ndarray
    contrastive_losses: np.ndarray
    lrs: np.ndarray
    resumed_from_epoch: int
    epochs_run: int
    seconds: float
    model_config: SiameseConfig = field(repr=False)
    train_config: TrainConfig = field(repr=False)


def _check_pairs(x1: object, x2: object, labels: object, size: int) -> np.ndarray:
    for name, x in (("pairs_x1", x1), ("pairs_x2", x2)):
        if not isinstance(x, np.ndarray) or x.dtype != np.bool_:
            got = f"dtype {x.dtype}" if isinstance(x, np.ndarray) else type(x).__name__
            raise EndoservoError(f"{name} is {got}; expected a numpy bool array (N, H, W)")
        if x.ndim != 3 or x.shape[1:] != (size, size):
            raise EndoservoError(
                f"{name} has shape {x.shape}; expected (N, {size}, {size}) to match "
                f"SiameseConfig.input_size={size}"
            )
    assert isinstance(x1, np.ndarray) and isinstance(x2, np.ndarray)
    if x1.shape != x2.shape or x1.shape[0] == 0:
        raise EndoservoError(
            f"pairs_x1 has shape {x1.shape} and pairs_x2 {x2.shape}; expected the same "
            "shape with at least one pair"
        )
    if not isinstance(labels, np.ndarray) or labels.shape != (x1.shape[0],):
        got = labels.shape if isinstance(labels, np.ndarray) else type(labels).__name__
        raise EndoservoError(f"labels has shape {got}; expected a numpy array ({x1.shape[0]},)")
    y = labels.astype(np.float32)
    if not np.all((y == 0.0) | (y == 1.0)):
        raise EndoservoError("labels contains values other than 0 and 1; expected 1 = true pair")
    return y


def _fingerprint(x1: np.ndarray, x2: np.ndarray, y: np.ndarray) -> str:
    h = hashlib.sha256(repr((x1.shape, x2.shape)).encode())
    for a in (x1, x2):
        h.update(np.packbits(np.ascontiguousarray(a)).tobytes())
    h.update(y.astype(np.uint8).tobytes())
    return h.hexdigest()


def _compat(model_config: SiameseConfig, train_config: TrainConfig, data: str) -> dict[str, Any]:
    train = {k: v for k, v in train_config.to_dict().items() if k not in _NOT_COMPAT}
    return {
        "model": model_config.to_dict(),
        "architecture_hash": architecture_hash(model_config),
        "train": train,
        "data_sha256": data,
    }


def _epoch_seed(seed: int, epoch: int) -> int:
    digest = hashlib.sha256(f"{seed}:{epoch}".encode()).digest()
    return int.from_bytes(digest[:8], "little") & (2**63 - 1)


def _differences(saved: dict[str, Any], now: dict[str, Any]) -> list[str]:
    diffs: list[str] = []
    for section in ("model", "train"):
        a, b = saved.get(section, {}), now[section]
        for key in sorted(set(a) | set(b)):
            if a.get(key) != b.get(key):
                diffs.append(f"{section}.{key}: checkpoint {a.get(key)!r}, now {b.get(key)!r}")
    if saved.get("architecture_hash") != now["architecture_hash"] and not diffs:
        diffs.append("architecture hash (the network definition changed)")
    if saved.get("data_sha256") != now["data_sha256"]:
        diffs.append("training data (pairs or labels differ)")
    return diffs


def _save_state(
    directory: Path,
    epoch: int,
    model: SiameseNet,
    optimizer: torch.optim.Optimizer,
    scheduler: torch.optim.lr_scheduler.LRScheduler,
    compat: dict[str, Any],
    history: dict[str, list[float]],
) -> None:
    optim_json, optim_tensors = pack_state(optimizer.state_dict(), "optim")
    sched_json, sched_tensors = pack_state(scheduler.state_dict(), "sched")
    tensors = {f"model.{k}": v for k, v in model.state_dict().items()}
    tensors.update(optim_tensors)
    tensors.update(sched_tensors)
    name = f"train_state-e{epoch:05d}.safetensors"
    sha = save_tensors(directory / name, tensors, {"format": _STATE_FORMAT})
    write_json_atomic(
        directory / _STATE_JSON,
        {
            "format": _STATE_FORMAT,
            "format_version": _STATE_FORMAT_VERSION,
            "endoservo_version": __version__,
            "epoch": epoch,
            "compat": compat,
            "tensors_file": name,
            "tensors_sha256": sha,
            "optimizer": optim_json,
            "scheduler": sched_json,
            "history": history,
        },
    )
    for old in directory.glob("train_state-e*.safetensors"):
        if old.name != name:
            old.unlink(missing_ok=True)


def _load_state(
    directory: Path,
    model: SiameseNet,
    optimizer: torch.optim.Optimizer,
    scheduler: torch.optim.lr_scheduler.LRScheduler,
    compat: dict[str, Any],
) -> tuple[int, dict[str, list[float]]]:
    path = directory / _STATE_JSON
    record = read_json(path, "training checkpoint")
    if (
        record.get("format") != _STATE_FORMAT
        or record.get("format_version") != _STATE_FORMAT_VERSION
    ):
        raise EndoservoError(
            f"{path} is not a version-{_STATE_FORMAT_VERSION} {_STATE_FORMAT} checkpoint"
        )
    saved = record.get("compat", {})
    if not isinstance(saved, dict) or not all(
        isinstance(saved.get(section, {}), dict) for section in ("model", "train")
    ):
        raise EndoservoError(f"{path} is corrupted: compat={saved!r} is not a record of configs")
    diffs = _differences(saved, compat)
    if diffs:
        raise EndoservoError(
            f"cannot resume from the checkpoint in {directory}: it was made with a different "
            f"configuration ({'; '.join(diffs)}); use another checkpoint_dir or delete it"
        )
    epoch, history = record.get("epoch"), record.get("history")
    if (
        not isinstance(history, dict)
        or set(history) != {"loss", "contrastive", "lr"}
        or not all(isinstance(v, list) for v in history.values())
    ):
        raise EndoservoError(f"{path} is corrupted: history={history!r}; valid: the three lists")
    # one loss per finished epoch: an epoch the history does not account for is not one
    if (
        isinstance(epoch, bool)
        or not isinstance(epoch, int)
        or epoch < 0
        or any(len(v) != epoch for v in history.values())
    ):
        raise EndoservoError(
            f"{path} is corrupted: epoch={epoch!r} with {len(history['loss'])} epochs of "
            "history; valid: the number of finished epochs"
        )
    name, sha = record.get("tensors_file"), record.get("tensors_sha256")
    if not isinstance(name, str) or not name or Path(name).name != name or name in (".", ".."):
        raise EndoservoError(
            f"{path} is corrupted: tensors_file={name!r}; valid: a file name in its directory"
        )
    # the checksum is what makes the tensors this record's: without it they are not trusted
    if not isinstance(sha, str) or re.fullmatch(r"[0-9a-f]{64}", sha) is None:
        raise EndoservoError(
            f"{path} is corrupted: tensors_sha256={sha!r}; valid: 64 lowercase hex digits"
        )
    tensors = load_tensors(directory / name, sha)
    model_state = {k[len("model.") :]: v for k, v in tensors.items() if k.startswith("model.")}
    try:
        model.load_state_dict(model_state, strict=True)
        optimizer.load_state_dict(unpack_state(record["optimizer"], tensors))
        scheduler.load_state_dict(unpack_state(record["scheduler"], tensors))
    except (KeyError, RuntimeError, ValueError, TypeError) as exc:
        raise EndoservoError(f"{path} is corrupted: {exc}") from None
    try:
        return epoch, {k: [float(x) for x in v] for k, v in history.items()}
    except (TypeError, ValueError) as exc:
        raise EndoservoError(f"{path} is corrupted: history holds a non-number ({exc})") from None


def train_siamese(
    pairs_x1: np.ndarray,
    pairs_x2: np.ndarray,
    labels: np.ndarray,
    model_config: SiameseConfig | None = None,
    train_config: TrainConfig | None = None,
    checkpoint_dir: str | Path | None = None,
    progress: bool = True,
    callback: Callable[[EpochInfo], None] | None = None,
    on_batch: Callable[[int, int, str], None] | None = None,
) -> TrainResult:
    """Train a siamese CNN on labelled pairs of masks.

    Parameters
    ----------
    pairs_x1, pairs_x2
        (N, S, S) bool masks, the two sides of N pairs (S = ``model_config.input_size``).
        In the paper, x1 is a segmented endoscope frame and x2 a CAD render.
    labels
        (N,) 1 for a true pair (same angles), 0 for a false one (bool, int or float).
    model_config, train_config
        Architecture and hyper-parameters; None means the defaults (the paper's).
    checkpoint_dir
        Where to write the per-epoch checkpoint and resume from; None: no checkpoint.
    progress
        Show a Rich progress bar with the epoch and the loss.
    callback
        Called after every epoch (after its checkpoint is written) with an
        :class:`EpochInfo`; an exception raised there stops training, resumably.
    on_batch
        Called after every batch with ``(done, total, text)``: the batches done and to
        do in this call, and the progress bar's text (epoch and loss), for a caller that
        draws its own progress (another process does not see this one's bar).

    Returns
    -------
    TrainResult
        The model and the per-epoch losses.
    """
    t_start = time.perf_counter()
    model_config = SiameseConfig() if model_config is None else model_config
    train_config = TrainConfig() if train_config is None else train_config
    if not isinstance(model_config, SiameseConfig):
        raise EndoservoError(
            f"model_config is a {type(model_config).__name__}; expected SiameseConfig"
        )
    if not isinstance(train_config, TrainConfig):
        raise EndoservoError(
            f"train_config is a {type(train_config).__name__}; expected TrainConfig"
        )
    y_np = _check_pairs(pairs_x1, pairs_x2, labels, model_config.input_size)
    tc = train_config
    directory = None if checkpoint_dir is None else Path(checkpoint_dir)
    if directory is not None:  # fail now, not after the first epoch
        ensure_output_dir(directory, "checkpoint_dir")
    compat = _compat(model_config, tc, _fingerprint(pairs_x1, pairs_x2, y_np))
    n = pairs_x1.shape[0]
    y_all = torch.from_numpy(y_np)

    with torch.random.fork_rng(devices=[]), torch_threads(tc.num_threads):
        torch.manual_seed(tc.seed)
        model = SiameseNet(model_config)
        optimizer = torch.optim.Adam(model.parameters(), lr=tc.lr)
        scheduler = torch.optim.lr_scheduler.ExponentialLR(optimizer, gamma=tc.lr_decay)
        start = 0
        history: dict[str, list[float]] = {"loss": [], "contrastive": [], "lr": []}
        if directory is not None and (directory / _STATE_JSON).exists():
            start, history = _load_state(directory, model, optimizer, scheduler, compat)
            if start > tc.epochs:
                raise EndoservoError(
                    f"the checkpoint in {directory} has {start} finished epochs, more than "
                    f"epochs={tc.epochs}; raise epochs or use another checkpoint_dir"
                )
        columns = (
            TextColumn("[bold]SCNN[/] {task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
        )
        n_batches = (n + tc.batch_size - 1) // tc.batch_size
        with Progress(*columns, disable=not progress, transient=False) as bar:
            task = bar.add_task(f"epoch {start}/{tc.epochs}", total=(tc.epochs - start) * n_batches)
            for epoch in range(start, tc.epochs):
                t_epoch = time.perf_counter()
                seed_e = _epoch_seed(tc.seed, epoch)
                torch.manual_seed(seed_e)  # dropout masks
                gen = torch.Generator().manual_seed(seed_e)
                order = torch.randperm(n, generator=gen) if tc.shuffle else torch.arange(n)
                lr = float(optimizer.param_groups[0]["lr"])
                model.train()
                total = contrastive = 0.0
                for b in range(n_batches):
                    idx = np.sort(order[b * tc.batch_size : (b + 1) * tc.batch_size].numpy())
                    x1 = torch.from_numpy(pairs_x1[idx]).unsqueeze(1).to(torch.float32)
                    x2 = torch.from_numpy(pairs_x2[idx]).unsqueeze(1).to(torch.float32)
                    f1, f2 = model(x1, x2)
                    c_loss = contrastive_loss(f1, f2, y_all[idx], tc.margin)
                    loss = c_loss + l2_penalty(model, tc.l2_alpha)
                    optimizer.zero_grad(set_to_none=True)
                    loss.backward()
                    optimizer.step()
                    total += float(loss.detach()) * len(idx)
                    contrastive += float(c_loss.detach()) * len(idx)
                    text = f"epoch {epoch + 1}/{tc.epochs} loss {float(loss.detach()):.4f}"
                    bar.update(task, advance=1, description=text)
                    if on_batch is not None:
                        done = (epoch - start) * n_batches + b + 1
                        on_batch(done, (tc.epochs - start) * n_batches, text)
                scheduler.step()
                history["loss"].append(total / n)
                history["contrastive"].append(contrastive / n)
                history["lr"].append(lr)
                if directory is not None:
                    _save_state(directory, epoch + 1, model, optimizer, scheduler, compat, history)
                if callback is not None:
                    callback(
                        EpochInfo(
                            epoch=epoch + 1,
                            epochs=tc.epochs,
                            loss=total / n,
                            contrastive_loss=contrastive / n,
                            lr=lr,
                            seconds=time.perf_counter() - t_epoch,
                        )
                    )
    model.eval()
    return TrainResult(
        model=model,
        losses=np.asarray(history["loss"], np.float64),
        contrastive_losses=np.asarray(history["contrastive"], np.float64),
        lrs=np.asarray(history["lr"], np.float64),
        resumed_from_epoch=start,
        epochs_run=tc.epochs - start,
        seconds=time.perf_counter() - t_start,
        model_config=model_config,
        train_config=tc,
    )
