"""Tests of model files: safetensors + JSON round trip and refusal of bad files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from endoservo import __version__
from endoservo.embedding import (
    SiameseConfig,
    SiameseNet,
    WeightsMismatchError,
    embed_masks,
    load_model,
    save_model,
    saved_weights_sha256,
)
from endoservo.embedding.checkpoint import pack_state, save_tensors, unpack_state
from endoservo.embedding.model import architecture_hash
from endoservo.errors import EndoservoError

torch.set_num_threads(1)  # tiny nets gain nothing from threads; 2 threads stall under load

SMALL = SiameseConfig(input_size=32, filters=(4, 8, 8, 16, 16), fc_sizes=(32,), feature_dim=16)
OTHER = SiameseConfig(input_size=32, filters=(4, 8, 8, 16, 32), fc_sizes=(32,), feature_dim=16)
META = {"grid": {"theta1_deg": [-5, 50, 1], "theta2_deg": [-50, 50, 1]}, "dataset": "D_theta1"}


def _masks(n: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).random((n, 32, 32)) < 0.3


@pytest.fixture
def saved(tmp_path: Path) -> tuple[Path, SiameseNet]:
    torch.manual_seed(3)
    model = SiameseNet(SMALL)
    save_model(tmp_path / "m", model, SMALL, META)
    return tmp_path / "m", model


def test_round_trip_gives_identical_outputs(saved) -> None:
    path, model = saved
    loaded, meta = load_model(path)
    assert meta == META
    assert loaded.config == SMALL and not loaded.training
    masks = _masks(7, 0)
    np.testing.assert_array_equal(embed_masks(model, masks), embed_masks(loaded, masks))
    for k, v in model.state_dict().items():
        assert torch.equal(v, loaded.state_dict()[k]), k


def test_model_json_records_config_hash_and_version(saved) -> None:
    path, _ = saved
    record = json.loads((path / "model.json").read_text())
    assert record["architecture_hash"] == architecture_hash(SMALL)
    assert record["endoservo_version"] == __version__
    assert SiameseConfig.from_dict(record["config"]) == SMALL
    assert sorted(p.name for p in path.iterdir()) == ["model.json", "model.safetensors"]
    assert not (path / "model.safetensors").read_bytes().startswith((b"PK", b"\x80"))


def test_batch_norm_buffers_round_trip(tmp_path: Path) -> None:
    cfg = SiameseConfig(**{**SMALL.to_dict(), "batch_norm": True})
    model = SiameseNet(cfg)
    model.train()
    with torch.no_grad():
        model.embed(torch.rand(4, 1, 32, 32))  # moves the running statistics
    save_model(tmp_path, model, cfg)
    loaded, meta = load_model(tmp_path, expected_config=cfg)
    assert meta == {}
    for k, v in model.state_dict().items():
        assert torch.equal(v, loaded.state_dict()[k]), k


def test_expected_architecture_mismatch_is_refused(saved) -> None:
    path, _ = saved
    with pytest.raises(EndoservoError, match="architecture mismatch: the model in"):
        load_model(path, expected_config=OTHER)


def test_expected_weights_hash_is_checked(saved) -> None:
    path, _ = saved
    own = saved_weights_sha256(path)
    load_model(path, expected_weights_sha256=own)  # its own hash: loads
    with pytest.raises(WeightsMismatchError, match=r"not the expected 000000000000"):
        load_model(path, expected_weights_sha256="0" * 64)


def test_edited_config_is_refused_by_the_hash(saved) -> None:
    path, _ = saved
    record = json.loads((path / "model.json").read_text())
    record["config"]["filters"] = [4, 8, 8, 16, 32]
    (path / "model.json").write_text(json.dumps(record))
    with pytest.raises(EndoservoError, match=r"architecture hash mismatch in .*model\.json"):
        load_model(path)


def test_weights_of_another_architecture_are_refused(saved) -> None:
    path, _ = saved
    # A consistent JSON (config, hash, SHA-256) over weights of the wrong architecture.
    other = SiameseNet(OTHER)
    sha = save_tensors(
        path / "model.safetensors",
        dict(other.state_dict()),
        {"architecture_hash": architecture_hash(SMALL)},
    )
    record = json.loads((path / "model.json").read_text())
    record["weights_sha256"] = sha
    (path / "model.json").write_text(json.dumps(record))
    with pytest.raises(EndoservoError, match=r"tensor 'branch\.layers\.12\.weight' has shape"):
        load_model(path)


def test_weights_header_of_another_architecture_is_refused(saved) -> None:
    path, model = saved
    sha = save_tensors(path / "model.safetensors", dict(model.state_dict()), {})
    record = json.loads((path / "model.json").read_text())
    record["weights_sha256"] = sha
    (path / "model.json").write_text(json.dumps(record))
    with pytest.raises(EndoservoError, match="was written for None"):
        load_model(path)


def test_flipped_byte_is_refused(saved) -> None:
    path, _ = saved
    blob = bytearray((path / "model.safetensors").read_bytes())
    blob[len(blob) // 2] ^= 0x01
    (path / "model.safetensors").write_bytes(bytes(blob))
    with pytest.raises(EndoservoError, match="corrupted or does not belong to its JSON"):
        load_model(path)


def test_truncated_file_is_refused(saved) -> None:
    path, _ = saved
    blob = (path / "model.safetensors").read_bytes()
    (path / "model.safetensors").write_bytes(blob[:100])
    with pytest.raises(EndoservoError, match="corrupted"):
        load_model(path)


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("weights_sha256", None, r"weights_sha256=None; valid: 64 lowercase hex digits"),
        ("weights_sha256", "abc", r"weights_sha256='abc'; valid: 64 lowercase hex digits"),
        ("weights_file", "../model.safetensors", r"weights_file='\.\./model\.safetensors'"),
        ("weights_file", "/etc/passwd", r"weights_file='/etc/passwd'; valid: a file name"),
    ],
)
def test_a_record_must_vouch_for_its_weights_inside_its_directory(
    saved, field: str, value: object, match: str
) -> None:
    """An intact weights file is still refused when its JSON drops the checksum or points
    outside the model's directory."""
    path, _ = saved
    record = json.loads((path / "model.json").read_text())
    if value is None:
        del record[field]
    else:
        record[field] = value
    (path / "model.json").write_text(json.dumps(record))
    with pytest.raises(EndoservoError, match=match):
        load_model(path)


def test_missing_and_broken_files_are_refused(saved, tmp_path: Path) -> None:
    path, _ = saved
    with pytest.raises(EndoservoError, match=r"model directory .* does not exist"):
        load_model(tmp_path / "nowhere")
    (path / "model.safetensors").unlink()
    with pytest.raises(EndoservoError, match=r"model\.safetensors does not exist"):
        load_model(path)
    (path / "model.json").write_text("{ broken")
    with pytest.raises(EndoservoError, match=r"model\.json is corrupted: .* not valid JSON"):
        load_model(path)
    (path / "model.json").unlink()
    with pytest.raises(EndoservoError, match=r"model\.json does not exist"):
        load_model(path)


def test_wrong_format_is_refused(saved) -> None:
    path, _ = saved
    record = json.loads((path / "model.json").read_text())
    record["format"] = "something.else"
    (path / "model.json").write_text(json.dumps(record))
    with pytest.raises(EndoservoError, match=r"has format \'something\.else\'"):
        load_model(path)


def test_save_checks_its_inputs(tmp_path: Path) -> None:
    model = SiameseNet(SMALL)
    with pytest.raises(EndoservoError, match="does not match the model's own config"):
        save_model(tmp_path, model, OTHER)
    with pytest.raises(EndoservoError, match="metadata is not JSON-serialisable"):
        save_model(tmp_path, model, SMALL, {"grid": np.arange(3)})
    with pytest.raises(EndoservoError, match="model is a Linear; expected SiameseNet"):
        save_model(tmp_path, torch.nn.Linear(1, 1), SMALL)  # type: ignore[arg-type]
    # a float64 model saved, and load_model then refused it as an "architecture mismatch"
    with pytest.raises(EndoservoError, match=r"model holds \['torch.float64'\] tensors; valid"):
        save_model(tmp_path, SiameseNet(SMALL).double())
    assert not (tmp_path / "model.json").exists()


def test_optimizer_state_packs_and_unpacks_exactly() -> None:
    model = SiameseNet(SMALL)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    model.embed(torch.rand(2, 1, 32, 32)).sum().backward()
    opt.step()
    state = opt.state_dict()
    packed, tensors = pack_state(state, "optim")
    json.dumps(packed)  # the non-tensor part is plain JSON
    restored = unpack_state(json.loads(json.dumps(packed)), tensors)
    assert restored["param_groups"][0]["betas"] == state["param_groups"][0]["betas"]
    assert isinstance(restored["param_groups"][0]["betas"], tuple)
    assert restored["state"].keys() == state["state"].keys()
    for pid, entry in state["state"].items():
        for key, value in entry.items():
            assert torch.equal(restored["state"][pid][key], value), (pid, key)


def test_saving_identical_tensors_gives_identical_bytes(tmp_path: Path) -> None:
    # safetensors orders its metadata from a hash map; save_tensors sorts it, so the
    # file (and the weights_sha256 in model.json) depend on the content alone.
    from safetensors import safe_open

    tensors = {"b": torch.arange(5.0), "a": torch.ones(2, 3), "c": torch.zeros(1)}
    header = {k: str(i) for i, k in enumerate("zyxwvutsrq")}
    shas, blobs = set(), set()
    for i in range(6):
        path = tmp_path / f"t{i}.safetensors"
        shas.add(save_tensors(path, tensors, header))
        blobs.add(path.read_bytes())
    assert len(shas) == 1 and len(blobs) == 1
    data = blobs.pop()
    n = int.from_bytes(data[:8], "little")
    assert n % 8 == 0
    assert list(json.loads(data[8 : 8 + n])["__metadata__"]) == sorted(header)
    with safe_open(str(tmp_path / "t0.safetensors"), framework="pt") as f:
        assert f.metadata() == header
        for name, value in tensors.items():
            assert torch.equal(f.get_tensor(name), value)


def test_saving_one_model_twice_gives_one_weights_hash(tmp_path: Path) -> None:
    torch.manual_seed(4)
    model = SiameseNet(SMALL)
    shas = set()
    for i in range(4):
        save_model(tmp_path / f"m{i}", model, SMALL, META)
        shas.add(json.loads((tmp_path / f"m{i}" / "model.json").read_text())["weights_sha256"])
    assert len(shas) == 1
