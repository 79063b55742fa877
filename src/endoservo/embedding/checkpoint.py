"""Model files: safetensors weights plus JSON metadata; no pickle anywhere.

A saved model is a directory holding

``model.safetensors``
    The ``state_dict`` of a :class:`~endoservo.embedding.model.SiameseNet`.
``model.json``
    The architecture config, its :func:`~endoservo.embedding.model.architecture_hash`,
    the endoservo version, the SHA-256 of the weights file, and the caller's metadata
    (for example the angle grid the model was trained for).

Both files are written atomically, weights first; the JSON records the weights' SHA-256,
so a weights file that does not belong to its JSON (a write interrupted between the two,
a truncated copy, a flipped byte) is refused instead of trusted.

The generic helpers here (:func:`save_tensors`, :func:`load_tensors`, :func:`pack_state`,
:func:`unpack_state`) also store training checkpoints, optimizer state included.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save

from endoservo import __version__
from endoservo.embedding.model import SiameseConfig, SiameseNet, architecture_hash
from endoservo.errors import EndoservoError
from endoservo.io import read_bytes, read_json, write_bytes_atomic, write_json_atomic

__all__ = [
    "MODEL_FORMAT",
    "WeightsMismatchError",
    "load_model",
    "load_tensors",
    "pack_state",
    "save_model",
    "save_tensors",
    "saved_weights_sha256",
    "unpack_state",
]

MODEL_FORMAT = "endoservo.siamese"
_MODEL_FORMAT_VERSION = 1
_WEIGHTS = "model.safetensors"
_META = "model.json"


# ----------------------------------------------------------------------- generic helpers


def save_tensors(path: Path, tensors: dict[str, torch.Tensor], header: dict[str, str]) -> str:
    """Write ``tensors`` as one safetensors file, atomically; return its SHA-256 (hex).

    Parameters
    ----------
    path
        Destination file.
    tensors
        Name -> tensor; tensors are made contiguous and moved to the CPU.
    header
        String metadata stored in the safetensors header.
    """
    data = _canonical_header(
        st_save({k: v.detach().to("cpu").contiguous() for k, v in tensors.items()}, metadata=header)
    )
    write_bytes_atomic(path, data)
    return hashlib.sha256(data).hexdigest()


def _canonical_header(data: bytes) -> bytes:
    """The same safetensors file with its ``__metadata__`` keys in sorted order.

    safetensors writes the metadata from a hash map, so the key order, and with it the
    file's bytes and SHA-256, vary between saves of identical tensors and metadata. The
    header is re-serialised compactly (as safetensors writes it) and padded with spaces to
    a multiple of 8 bytes; the tensor data and its offsets are untouched.
    """
    n = int.from_bytes(data[:8], "little")
    header = json.loads(data[8 : 8 + n])
    meta = header.pop("__metadata__", None)
    ordered = {} if meta is None else {"__metadata__": dict(sorted(meta.items()))}
    ordered.update(header)
    text = json.dumps(ordered, separators=(",", ":"), ensure_ascii=False).encode("utf-8")
    text += b" " * (-len(text) % 8)
    return len(text).to_bytes(8, "little") + text + data[8 + n :]


def load_tensors(path: Path, sha256: str | None = None) -> dict[str, torch.Tensor]:
    """Read a safetensors file, verifying its SHA-256 when given.

    Raises
    ------
    EndoservoError
        If the file is missing, does not match ``sha256``, or is not valid safetensors.
    """
    if not path.is_file():
        raise EndoservoError(f"{path} does not exist; expected a safetensors file")
    data = read_bytes(path)
    if sha256 is not None and hashlib.sha256(data).hexdigest() != sha256:
        raise EndoservoError(
            f"{path} is corrupted or does not belong to its JSON file (SHA-256 mismatch); "
            "re-create it"
        )
    try:
        return st_load(data)
    except (SafetensorError, ValueError, OSError) as exc:
        raise EndoservoError(f"{path} is corrupted: not a valid safetensors file ({exc})") from None


def _header(path: Path) -> dict[str, str]:
    try:
        with safe_open(str(path), framework="pt") as f:
            return dict(f.metadata() or {})
    except (SafetensorError, ValueError, OSError) as exc:
        raise EndoservoError(f"{path} is corrupted: not a valid safetensors file ({exc})") from None


def pack_state(obj: Any, prefix: str) -> tuple[Any, dict[str, torch.Tensor]]:
    """Split a nested state (an optimizer's ``state_dict``) into JSON and tensors.

    Tensors are replaced by ``{"__tensor__": name}`` and returned by name; tuples and
    dicts with non-string keys are tagged so that :func:`unpack_state` restores them
    exactly. Other leaves must be JSON scalars.
    """
    tensors: dict[str, torch.Tensor] = {}

    def walk(x: Any, path: str) -> Any:
        if isinstance(x, torch.Tensor):
            tensors[path] = x
            return {"__tensor__": path}
        if isinstance(x, dict):
            return {
                "__dict__": [[walk(k, f"{path}.k"), walk(v, f"{path}.{k}")] for k, v in x.items()]
            }
        if isinstance(x, tuple):
            return {"__tuple__": [walk(v, f"{path}.{i}") for i, v in enumerate(x)]}
        if isinstance(x, list):
            return [walk(v, f"{path}.{i}") for i, v in enumerate(x)]
        if x is None or isinstance(x, bool | int | str):
            return x
        if isinstance(x, float):
            return x if math.isfinite(x) else {"__float__": repr(x)}
        raise EndoservoError(f"cannot store {type(x).__name__} at {path!r} in a checkpoint")

    return walk(obj, prefix), tensors


def unpack_state(packed: Any, tensors: dict[str, torch.Tensor]) -> Any:
    """Inverse of :func:`pack_state`."""
    if isinstance(packed, list):
        return [unpack_state(v, tensors) for v in packed]
    if isinstance(packed, dict):
        if "__tensor__" in packed:
            name = packed["__tensor__"]
            if name not in tensors:
                raise EndoservoError(f"checkpoint is corrupted: tensor {name!r} is missing")
            return tensors[name]
        if "__tuple__" in packed:
            return tuple(unpack_state(v, tensors) for v in packed["__tuple__"])
        if "__dict__" in packed:
            return {
                unpack_state(k, tensors): unpack_state(v, tensors) for k, v in packed["__dict__"]
            }
        if "__float__" in packed:
            return float(packed["__float__"])
        raise EndoservoError(f"checkpoint is corrupted: unknown entry {sorted(packed)}")
    return packed


# --------------------------------------------------------------------------- model files


def save_model(
    path_dir: str | Path,
    model: SiameseNet,
    config: SiameseConfig | None = None,
    metadata: dict[str, Any] | None = None,
) -> Path:
    """Save a model as ``model.safetensors`` + ``model.json`` in ``path_dir``.

    Parameters
    ----------
    path_dir
        Directory to write (created if needed; existing model files are replaced).
    model
        The network.
    config
        Its architecture; must equal ``model.config`` (defaults to it).
    metadata
        JSON-serialisable extras stored verbatim (grid, dataset, training history...).

    Returns
    -------
    Path
        The directory.
    """
    if not isinstance(model, SiameseNet):
        raise EndoservoError(f"model is a {type(model).__name__}; expected SiameseNet")
    config = model.config if config is None else config
    if config != model.config:
        raise EndoservoError(
            f"config {config} does not match the model's own config {model.config}"
        )
    metadata = {} if metadata is None else metadata
    if not isinstance(metadata, dict):
        raise EndoservoError(f"metadata is a {type(metadata).__name__}; expected a dict")
    try:
        json.dumps(metadata)
    except (TypeError, ValueError) as exc:
        raise EndoservoError(f"metadata is not JSON-serialisable: {exc}") from None
    state = model.state_dict()  # batch norm's counters are int64: only floats must match
    odd = {
        str(t.dtype) for t in state.values() if t.is_floating_point() and t.dtype != torch.float32
    }
    if odd:  # load_model builds float32 nets and refuses any other dtype
        raise EndoservoError(
            f"model holds {sorted(odd)} tensors; valid: float32 (call model.float() first)"
        )
    directory = Path(path_dir)
    arch = architecture_hash(config)
    sha = save_tensors(
        directory / _WEIGHTS,
        dict(state),
        {"format": MODEL_FORMAT, "architecture_hash": arch},
    )
    record = {
        "format": MODEL_FORMAT,
        "format_version": _MODEL_FORMAT_VERSION,
        "endoservo_version": __version__,
        "architecture_hash": arch,
        "config": config.to_dict(),
        "weights_file": _WEIGHTS,
        "weights_sha256": sha,
        "metadata": metadata,
    }
    write_json_atomic(directory / _META, record)
    return directory


class WeightsMismatchError(EndoservoError):
    """A saved model is intact but holds other weights than the ones asked for."""


def load_model(
    path_dir: str | Path,
    expected_config: SiameseConfig | None = None,
    *,
    expected_weights_sha256: str | None = None,
) -> tuple[SiameseNet, dict[str, Any]]:
    """Load a model saved by :func:`save_model`, refusing anything that does not fit.

    Parameters
    ----------
    path_dir
        The model directory.
    expected_config
        When given, the saved architecture must be this one (same architecture hash).
    expected_weights_sha256
        When given, ``model.json`` must vouch for exactly these weights (the hash another
        record, such as an estimator's, was saved with).

    Returns
    -------
    (SiameseNet, dict)
        The model, in eval mode, and the metadata given to :func:`save_model`.

    Raises
    ------
    EndoservoError
        If the directory or a file is missing or corrupted, the architecture hash does
        not match the config (or ``expected_config``), the weights are not those of
        ``expected_weights_sha256``, or a tensor's shape differs.
    """
    directory = Path(path_dir)
    if not directory.is_dir():
        raise EndoservoError(f"model directory {directory} does not exist")
    record = read_json(directory / _META, "model metadata (model.json)")
    if record.get("format") != MODEL_FORMAT:
        raise EndoservoError(
            f"{directory / _META} has format {record.get('format')!r}; expected {MODEL_FORMAT!r}"
        )
    if record.get("format_version") != _MODEL_FORMAT_VERSION:
        raise EndoservoError(
            f"{directory / _META} has format_version {record.get('format_version')!r}; "
            f"this endoservo reads version {_MODEL_FORMAT_VERSION}"
        )
    try:
        config = SiameseConfig.from_dict(record["config"])
    except (KeyError, TypeError) as exc:
        raise EndoservoError(f"{directory / _META} is corrupted: bad config ({exc})") from None
    arch = architecture_hash(config)
    if record.get("architecture_hash") != arch:
        raise EndoservoError(
            f"architecture hash mismatch in {directory / _META}: the file says "
            f"{record.get('architecture_hash')!r} but its config gives {arch!r}; the file was "
            "edited or written by an incompatible version"
        )
    if expected_config is not None and architecture_hash(expected_config) != arch:
        raise EndoservoError(
            f"architecture mismatch: the model in {directory} has config {config}, "
            f"expected {expected_config}"
        )
    weights_sha256 = saved_weights_sha256(directory, record)
    if expected_weights_sha256 is not None and weights_sha256 != expected_weights_sha256:
        raise WeightsMismatchError(
            f"{directory} holds weights {weights_sha256[:12]}…, not the expected "
            f"{expected_weights_sha256[:12]}… (SHA-256 mismatch)"
        )
    weights_path = directory / _weights_file(record, directory / _META)
    tensors = load_tensors(weights_path, weights_sha256)
    header_arch = _header(weights_path).get("architecture_hash")
    if header_arch != arch:
        raise EndoservoError(
            f"architecture hash mismatch: {weights_path} was written for {header_arch!r}, "
            f"its JSON says {arch!r}"
        )
    with torch.random.fork_rng(devices=[]):
        model = SiameseNet(config)
    _load_state_strict(model, tensors, str(weights_path))
    model.eval()
    metadata = record.get("metadata", {})
    return model, metadata if isinstance(metadata, dict) else {}


def _weights_file(record: dict[str, Any], where: Path) -> str:
    """The weights file named by a model record: a plain file name inside its directory."""
    name = record.get("weights_file", _WEIGHTS)
    if not isinstance(name, str) or not name or Path(name).name != name or name in (".", ".."):
        raise EndoservoError(
            f"{where} is corrupted: weights_file={name!r}; valid: a file name in its directory"
        )
    return name


def saved_weights_sha256(path_dir: str | Path, record: dict[str, Any] | None = None) -> str:
    """The SHA-256 of the weights that a saved model's ``model.json`` vouches for.

    Parameters
    ----------
    path_dir
        A directory written by :func:`save_model`.
    record
        Its ``model.json``, if already read.

    Raises
    ------
    EndoservoError
        If ``model.json`` is missing or has no valid ``weights_sha256``.
    """
    meta = Path(path_dir) / _META
    record = read_json(meta, "model metadata (model.json)") if record is None else record
    sha = record.get("weights_sha256")
    if not isinstance(sha, str) or re.fullmatch(r"[0-9a-f]{64}", sha) is None:
        raise EndoservoError(
            f"{meta} is corrupted: weights_sha256={sha!r}; valid: 64 lowercase hex digits"
        )
    return sha


def _load_state_strict(
    model: torch.nn.Module, tensors: dict[str, torch.Tensor], where: str
) -> None:
    """``load_state_dict`` that explains missing keys and shape mismatches."""
    expected = model.state_dict()
    missing = sorted(set(expected) - set(tensors))
    unexpected = sorted(set(tensors) - set(expected))
    if missing or unexpected:
        raise EndoservoError(
            f"architecture mismatch in {where}: missing tensors {missing[:5]}, "
            f"unexpected tensors {unexpected[:5]}"
        )
    for name, ref in expected.items():
        got = tensors[name]
        if tuple(got.shape) != tuple(ref.shape) or got.dtype != ref.dtype:
            raise EndoservoError(
                f"architecture mismatch in {where}: tensor {name!r} has shape "
                f"{tuple(got.shape)} {got.dtype}, the model expects {tuple(ref.shape)} {ref.dtype}"
            )
    model.load_state_dict(tensors, strict=True)
