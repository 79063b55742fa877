"""The four-network estimator: training, estimate, validation, save / load."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from endoservo import parallel
from endoservo.dataset import Database, DatabaseConfig, build_database
from endoservo.embedding import SiameseConfig, TrainConfig, embed_masks, load_model, save_model
from endoservo.errors import EndoservoError
from endoservo.estimation import (
    FourNetworkEstimator,
    PoseEstimate,
    saved_sha256,
    train_estimator,
    write_reference_distances,
)
from endoservo.estimation.estimator import (
    _GridLine,
    between_lines_deg,
    parabola_vertex_deg,
    training_jobs,
)
from endoservo.scene import EndoscopeRenderer
from endoservo.vision import SegmentationConfig, segment

torch.set_num_threads(1)

SIZE = 32
DB_CFG = DatabaseConfig(step_deg=10.0, backgrounds=("colon",), image_size=SIZE)
MODEL = SiameseConfig(
    input_size=SIZE,
    filters=(4, 8, 8, 16, 16),
    kernel_sizes=(3,) * 5,
    fc_sizes=(16,),
    feature_dim=16,
)
TRAIN = TrainConfig(lr=3e-3, l2_alpha=1e-3, epochs=2, batch_size=32, num_threads=1)


@pytest.fixture(scope="module")
def trained(
    tmp_path_factory: pytest.TempPathFactory,
) -> tuple[Database, FourNetworkEstimator, Path]:
    root = tmp_path_factory.mktemp("est")
    db = build_database(DB_CFG, root / "db", progress=False)
    est = train_estimator(db, MODEL, TRAIN, root / "train", progress=False)
    return db, est, root


def with_subgrid(est: FourNetworkEstimator, subgrid: bool) -> FourNetworkEstimator:
    """The same nets and features, with the sub-grid refinement on or off."""
    return FourNetworkEstimator(
        est.theta1_net,
        est.theta2_nets,
        None,
        None,
        theta1_splits=est.theta1_splits,
        margin=est.margin,
        segmentation=est.segmentation,
        index=est.index_backend,
        subgrid=subgrid,
        _features=est.features,
    )


@pytest.fixture(scope="module")
def frame() -> np.ndarray:
    return EndoscopeRenderer(DB_CFG.scene, background="colon", seed=3).render(25.0, 10.0).image


def test_estimate_on_grid(
    trained: tuple[Database, FourNetworkEstimator, Path], frame: np.ndarray
) -> None:
    _, est, root = trained
    for name in ("theta1", "theta2_1", "theta2_2", "theta2_3"):
        assert any((root / "train" / name).iterdir()), f"no checkpoint for {name}"
    out = with_subgrid(est, False).estimate(frame)
    assert isinstance(out, PoseEstimate)
    assert out.theta1_deg in DB_CFG.theta1_grid.tolist()
    assert out.theta2_deg in DB_CFG.theta2_grid.tolist()
    assert 0.0 < out.confidence <= 1.0 and out.ms > 0
    # the theta2 net is chosen by theta1_hat: split index matches the estimate's range
    k = est.split_of(out.theta1_deg)
    lo, hi = est.theta1_splits[k]
    assert lo <= out.theta1_deg <= hi
    # an empty frame (no instrument) has confidence 0
    assert est.estimate(np.zeros((480, 640, 3), np.uint8)).confidence == 0.0
    # the render the retrieval matched is the grid estimate, with sub-grid refinement too
    assert out.retrieved_deg == (out.theta1_deg, out.theta2_deg)
    refined = est.estimate(frame)
    assert refined.retrieved_deg == out.retrieved_deg
    assert (refined.theta1_deg, refined.theta2_deg) != refined.retrieved_deg  # off the grid


def test_subgrid_refines_each_angle_within_half_a_step(
    trained: tuple[Database, FourNetworkEstimator, Path],
) -> None:
    """θ1 moves within half a step along its line; θ2 along its line, then across θ1."""
    _, est, _ = trained
    assert est.subgrid  # the default
    grid = with_subgrid(est, False)
    renderer = EndoscopeRenderer(DB_CFG.scene, background="colon", seed=5)
    moved = across = 0
    half = DB_CFG.step_deg / 2 + 1e-9
    for theta in [(3.0, -27.0), (17.0, 12.0), (33.0, 41.0), (44.0, -6.0)]:
        image = renderer.render(*theta).image
        a, b = grid.estimate(image), est.estimate(image)
        assert abs(b.theta1_deg - a.theta1_deg) <= half
        assert b.confidence == a.confidence  # the retrieval is the same
        k, key = est.split_of(a.theta1_deg), round(a.theta1_deg, 6)
        mask = segment(image, est.segmentation, output_shape=(SIZE, SIZE))
        f2 = embed_masks(est.theta2_nets[k], mask[None])[0]
        along = est._theta2_lines[k][key].refine(f2, a.theta2_deg)
        assert abs(along - a.theta2_deg) <= half
        lines, keys = est._theta2_lines[k], est._theta2_keys[k]
        assert b.theta2_deg == between_lines_deg(lines, keys, key, b.theta1_deg, f2, along)
        moved += (b.theta1_deg, b.theta2_deg) != (a.theta1_deg, a.theta2_deg)
        across += b.theta2_deg != along
    assert moved > 0 and across > 0
    with pytest.raises(EndoservoError, match="subgrid"):
        with_subgrid(est, "yes")  # type: ignore[arg-type]


def test_every_render_whose_theta1_is_found_gets_its_own_theta2(
    trained: tuple[Database, FourNetworkEstimator, Path],
) -> None:
    """A CAD render is at feature distance 0 from itself. A render at theta2 = 0 is therefore
    found exactly by N_theta1. Once theta1_hat is its theta1, it is found exactly among the
    theta2 renders too, provided the theta2 net is the split's own; any other net's features
    would not match the split's index. Every split's net must be used."""
    db, est, _ = trained
    grid = with_subgrid(est, False)
    used, found = set(), 0
    for mask, (t1, t2) in zip(db.xr, db.xr_labels, strict=True):
        out = grid.estimate_mask(mask)
        if t2 == 0.0:
            assert out.theta1_deg == t1
        if out.theta1_deg == t1:
            found += 1
            assert out.theta2_deg == t2, (t1, t2)
            (net,) = [k for k in grid.last_stage_ms if k.startswith("embed_theta2_")]
            assert net == f"embed_theta2_{grid.split_of(t1) + 1}"
            used.add(net)
    assert used == {"embed_theta2_1", "embed_theta2_2", "embed_theta2_3"}
    assert found >= db.xr.shape[0] // 2


def test_splits_must_cover_every_theta1_render(
    trained: tuple[Database, FourNetworkEstimator, Path], tmp_path: Path
) -> None:
    """Splits with a gap would answer theta2 from another theta1's renders: refused at
    construction, before training, and in a saved record that no longer matches its
    features."""
    db, est, _ = trained
    gap = ((-5.0, 10.0), (11.0, 30.0), (31.0, 40.0))  # leaves theta1 = 45 (10° grid)
    with pytest.raises(EndoservoError, match=r"theta1 = 45 deg outside every split"):
        FourNetworkEstimator(est.theta1_net, est.theta2_nets, db.xr, db.xr_labels, gap)
    with pytest.raises(EndoservoError, match=r"theta1 = 45 deg outside every split"):
        train_estimator(db, MODEL, TRAIN, tmp_path / "ckpt", theta1_splits=gap, progress=False)
    with pytest.raises(EndoservoError, match="index backend 'kd-tree' is unknown"):
        train_estimator(db, MODEL, TRAIN, tmp_path / "ckpt", index="kd-tree", progress=False)
    assert not (tmp_path / "ckpt").exists()  # refused before any net was trained
    est.save(tmp_path / "est")
    for key, value, match in [
        ("theta1_splits_deg", [[-5, 20], [21, 35], [36, 50]], "theta2_1 features do not match"),
        ("image_size", 999, "image_size=999, but its nets take 32 px masks"),
    ]:
        record = json.loads((tmp_path / "est" / "estimator.json").read_text())
        record[key] = value
        (tmp_path / "bad").mkdir(exist_ok=True)
        shutil.copytree(tmp_path / "est", tmp_path / "bad", dirs_exist_ok=True)
        (tmp_path / "bad" / "estimator.json").write_text(json.dumps(record))
        with pytest.raises(EndoservoError, match=match):
            FourNetworkEstimator.load(tmp_path / "bad")


def test_save_onto_a_file_is_a_clear_error(
    trained: tuple[Database, FourNetworkEstimator, Path], tmp_path: Path
) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    for target in (blocker, blocker / "sub"):
        with pytest.raises(EndoservoError, match="path_dir="):
            trained[1].save(target)


def test_train_estimator_names_a_config_of_the_wrong_type(
    trained: tuple[Database, FourNetworkEstimator, Path], tmp_path: Path
) -> None:
    db = trained[0]
    with pytest.raises(EndoservoError, match=r"model_config is a dict; expected SiameseConfig"):
        train_estimator(db, {"input_size": SIZE}, TRAIN, tmp_path)  # type: ignore[arg-type]


def test_segmentation_is_checked_and_numpy_numbers_save(
    trained: tuple[Database, FourNetworkEstimator, Path], tmp_path: Path
) -> None:
    """A dict for ``segmentation`` failed in ``save``, after it had removed the previous
    record; so did a NumPy scalar in the config (not JSON). Now the first is refused at
    construction and the second saves as a number."""
    _, est, _ = trained
    fields = dict(theta1_splits=est.theta1_splits, _features=est.features)
    with pytest.raises(EndoservoError, match=r"provenance is not JSON-serialisable"):
        est.save(tmp_path / "bad", provenance={"grid": np.arange(3)})
    assert not (tmp_path / "bad").exists()  # refused before anything was written
    with pytest.raises(EndoservoError, match=r"segmentation=\{'work_width': 160\} is not a"):
        FourNetworkEstimator(est.theta1_net, est.theta2_nets, None, None,
                             segmentation={"work_width": 160}, **fields)  # fmt: skip
    cfg = SegmentationConfig(edge_threshold=np.float32(40.0))
    FourNetworkEstimator(est.theta1_net, est.theta2_nets, None, None,
                         segmentation=cfg, **fields).save(tmp_path / "np")  # fmt: skip
    assert FourNetworkEstimator.load(tmp_path / "np").segmentation.edge_threshold == 40.0


@pytest.mark.parametrize(
    "angles", [(0.0, 2.0, 4.0), (-2.0, 0.0, 2.0), (0.0, 1.0, 3.0), (10.0, 12.5, 13.0)]
)
@pytest.mark.parametrize("offset", [-0.4, 0.0, 0.3])
def test_parabola_vertex_is_exact_on_a_quadratic(angles: tuple[float, ...], offset: float) -> None:
    """d(θ) = a(θ − θ*)² + c through any three grid angles gives θ* back exactly, as long as
    θ* is nearer the middle one than the half-steps."""
    x = np.array(angles)
    lo, hi = 0.5 * (x[0] + x[1]), 0.5 * (x[1] + x[2])
    true = x[1] + offset * (hi - x[1] if offset > 0 else x[1] - lo)
    assert parabola_vertex_deg(x, 2.5 * (x - true) ** 2 + 0.7) == pytest.approx(true, abs=1e-12)


def test_parabola_vertex_degenerate_cases() -> None:
    x = np.array([0.0, 2.0, 4.0])
    assert parabola_vertex_deg(x, np.array([1.0, 1.0, 1.0])) == 2.0  # flat
    assert parabola_vertex_deg(x, np.array([1.0, 0.0, -1.0])) == 2.0  # collinear
    assert parabola_vertex_deg(x, np.array([0.0, 1.0, 0.0])) == 2.0  # opens downwards
    assert parabola_vertex_deg(x, np.array([np.nan, 0.0, 1.0])) == 2.0
    # one distance overflowed float32: den = -inf passes the convexity test, x = inf/inf
    assert parabola_vertex_deg(x, np.array([np.inf, 1.0, 2.0])) == 2.0
    assert parabola_vertex_deg(x, np.array([2.0, 1.0, np.inf])) == 2.0
    # the middle is not the nearest (an approximate search): clipped to the half-step
    assert parabola_vertex_deg(x, (x - 3.6) ** 2) == 3.0


def test_grid_line_recovers_the_angle_of_a_linear_embedding() -> None:
    """Features linear in the angle make the squared distance exactly quadratic."""
    angles = np.array([6.0, -4.0, 0.0, 4.0, 2.0, -2.0])  # unsorted on purpose
    u = np.array([0.6, -0.8, 0.0])
    line = _GridLine.of(angles, angles[:, None] * u + 1.0)
    for true in (-2.7, 0.4, 3.1):
        nearest = float(angles[np.argmin(np.abs(angles - true))])
        assert line.refine(true * u + 1.0, nearest) == pytest.approx(true, abs=1e-12)
    assert line.refine(6.4 * u + 1.0, 6.0) == 6.0  # the end of the line: kept
    assert line.refine(0.4 * u + 1.0, 1.0) == 1.0  # not a grid angle of this line: kept


def test_feature_indexes(trained: tuple[Database, FourNetworkEstimator, Path]) -> None:
    db, est, _ = trained
    t1 = est.features["theta1.labels"]
    assert np.all(t1[:, 1] == 0) and t1.shape[0] == DB_CFG.theta1_grid.size
    for k, (lo, hi) in enumerate(est.theta1_splits, start=1):
        lab = est.features[f"theta2_{k}.labels"]
        assert lab[:, 0].min() >= lo and lab[:, 0].max() <= hi
        assert est.features[f"theta2_{k}.features"].shape == (lab.shape[0], 16)
    assert sum(est.features[f"theta2_{k}.labels"].shape[0] for k in (1, 2, 3)) == db.xr.shape[0]


@pytest.mark.parametrize(
    ("bad", "match"),
    [
        ([[1, 2, 3]], "numpy"),
        (np.zeros((48, 64, 4), np.uint8), "3 channels"),
        (np.zeros((48, 64), np.uint8), "3 channels"),
        (np.zeros((0, 64, 3), np.uint8), "empty"),
        (np.zeros((48, 64, 3), np.float32), "uint8"),
    ],
)
def test_estimate_rejects_bad_input(
    trained: tuple[Database, FourNetworkEstimator, Path], bad: object, match: str
) -> None:
    with pytest.raises(EndoservoError, match=match):
        trained[1].estimate(bad)  # type: ignore[arg-type]


def test_save_load_roundtrip(
    trained: tuple[Database, FourNetworkEstimator, Path], frame: np.ndarray, tmp_path: Path
) -> None:
    _, est, _ = trained
    est.save(tmp_path / "est")
    meta = json.loads((tmp_path / "est" / "estimator.json").read_text())
    assert meta["nets"] == ["theta1", "theta2_1", "theta2_2", "theta2_3"]
    back = FourNetworkEstimator.load(tmp_path / "est")
    a, b = est.estimate(frame), back.estimate(frame)
    assert (a.theta1_deg, a.theta2_deg) == (b.theta1_deg, b.theta2_deg)
    assert a.confidence == pytest.approx(b.confidence, rel=1e-6)
    assert meta["subgrid"] is True and back.subgrid
    with_subgrid(est, False).save(tmp_path / "grid")
    assert not FourNetworkEstimator.load(tmp_path / "grid").subgrid
    del meta["subgrid"]  # a model saved before the refinement existed loads with it on
    (tmp_path / "est" / "estimator.json").write_text(json.dumps(meta))
    assert FourNetworkEstimator.load(tmp_path / "est").subgrid


def test_saved_sha256_names_each_net_and_the_features(
    trained: tuple[Database, FourNetworkEstimator, Path], tmp_path: Path
) -> None:
    d = tmp_path / "est"
    trained[1].save(d)
    names = ["theta1", "theta2_1", "theta2_2", "theta2_3"]
    want = {n: json.loads((d / n / "model.json").read_text())["weights_sha256"] for n in names}
    want["features"] = hashlib.sha256((d / "features.safetensors").read_bytes()).hexdigest()
    assert saved_sha256(d) == want
    assert len(set(want.values())) == 5  # four different nets
    # a changed net is a changed hash: the digest follows the weights, not the config
    net = trained[1].theta2_nets[0]
    changed = type(net)(net.config)
    changed.load_state_dict(net.state_dict())
    with torch.no_grad():
        next(changed.parameters()).add_(1e-6)
    other = FourNetworkEstimator(
        trained[1].theta1_net,
        [changed, *trained[1].theta2_nets[1:]],
        None,
        None,
        theta1_splits=trained[1].theta1_splits,
        margin=trained[1].margin,
        segmentation=trained[1].segmentation,
        index=trained[1].index_backend,
        _features=trained[1].features,
    )
    other.save(tmp_path / "other")
    moved = {k for k, v in saved_sha256(tmp_path / "other").items() if v != want[k]}
    assert moved == {"theta2_1"}
    record = json.loads((d / "estimator.json").read_text())
    del record["nets_sha256"]
    (d / "estimator.json").write_text(json.dumps(record))
    with pytest.raises(EndoservoError, match=r"no SHA-256 per net \(nets_sha256=None\)"):
        saved_sha256(d)
    with pytest.raises(EndoservoError, match="not a saved estimator"):
        saved_sha256(tmp_path / "nothing")


def test_load_missing_or_corrupt(
    trained: tuple[Database, FourNetworkEstimator, Path], tmp_path: Path
) -> None:
    with pytest.raises(EndoservoError, match="does not exist"):
        FourNetworkEstimator.load(tmp_path / "nothing")
    d = tmp_path / "est"
    trained[1].save(d)
    (d / "features.safetensors").write_bytes(b"garbage")
    with pytest.raises(EndoservoError, match="corrupted"):
        FourNetworkEstimator.load(d)
    trained[1].save(d)
    (d / "estimator.json").write_text("{not json")
    with pytest.raises(EndoservoError, match="corrupted"):
        FourNetworkEstimator.load(d)
    trained[1].save(d)
    shutil.rmtree(d / "theta2_2")
    with pytest.raises(EndoservoError, match="does not exist"):
        FourNetworkEstimator.load(d)


def test_load_names_the_file_for_bad_records_and_unreadable_files(
    trained: tuple[Database, FourNetworkEstimator, Path],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    d = tmp_path / "est"
    trained[1].save(d)
    record = json.loads((d / "estimator.json").read_text())
    for nets in ([], "theta1", [1, 2]):  # an empty list was an IndexError
        (d / "estimator.json").write_text(json.dumps({**record, "nets": nets}))
        with pytest.raises(EndoservoError, match=r"estimator\.json is corrupted: nets=.*valid"):
            FourNetworkEstimator.load(d)
    (d / "estimator.json").write_text(json.dumps({**record, "margin": -5.0}))
    with pytest.raises(EndoservoError, match=r"estimator\.json is corrupted: margin=-5"):
        FourNetworkEstimator.load(d)
    (d / "estimator.json").write_text(json.dumps(record))
    with pytest.raises(EndoservoError, match=r"is a file; valid: a directory"):
        FourNetworkEstimator.load(d / "estimator.json")
    real = Path.read_bytes

    def refuse(self: Path) -> bytes:
        if self.suffix == ".safetensors":
            raise PermissionError(13, "Permission denied")
        return real(self)

    monkeypatch.setattr(Path, "read_bytes", refuse)
    with pytest.raises(EndoservoError, match=r"safetensors cannot be read \(Permission denied\)"):
        FourNetworkEstimator.load(d)


def test_a_directory_mixing_two_saves_is_refused(
    trained: tuple[Database, FourNetworkEstimator, Path],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    est = trained[1]
    d = tmp_path / "est"
    est.save(d)
    # Another estimator's θ2 net, consistent with its own model.json, put in its place.
    other = est.theta2_nets[1]
    with torch.no_grad():
        other_copy = type(other)(other.config)
        other_copy.load_state_dict(other.state_dict())
        next(other_copy.parameters()).add_(0.01)
    save_model(d / "theta2_2", other_copy)
    load_model(d / "theta2_2")  # the net alone is valid
    with pytest.raises(EndoservoError, match=r"theta2_2 is not the net .* mixes two saves"):
        FourNetworkEstimator.load(d)
    # A record whose list of hashes does not name one per net is corrupt, not trusted.
    est.save(d)
    record = json.loads((d / "estimator.json").read_text())
    record["nets_sha256"] = record["nets_sha256"][:-1]
    (d / "estimator.json").write_text(json.dumps(record))
    with pytest.raises(EndoservoError, match=r"nets_sha256=.* one hash per net"):
        FourNetworkEstimator.load(d)
    # A save over an existing estimator that dies after the nets leaves no record to trust.
    est.save(d)
    import endoservo.estimation.estimator as estmod

    def die(*args: object, **kwargs: object) -> None:
        raise RuntimeError("killed while writing the features")

    monkeypatch.setattr(estmod, "write_bytes_atomic", die)
    with pytest.raises(RuntimeError, match="killed"):
        est.save(d)
    with pytest.raises(EndoservoError, match=r"estimator\.json"):
        FourNetworkEstimator.load(d)


def test_train_rejects_size_mismatch(trained: tuple[Database, FourNetworkEstimator, Path]) -> None:
    db = trained[0]
    model = SiameseConfig(input_size=48, filters=(4, 8), kernel_sizes=(3, 3), feature_dim=8)
    with pytest.raises(EndoservoError, match="input_size"):
        train_estimator(db, model, TRAIN, None, progress=False)


def test_parallel_training_gives_the_same_weights(
    trained: tuple[Database, FourNetworkEstimator, Path],
) -> None:
    """Two worker processes train each net exactly as the serial loop does (same pairs,
    seeds and thread count), so every weight is bit-identical, and checkpoints are kept."""
    db, serial, root = trained
    parallel = train_estimator(db, MODEL, TRAIN, root / "train_parallel", progress=False, jobs=2)
    pairs = zip(
        [serial.theta1_net, *serial.theta2_nets],
        [parallel.theta1_net, *parallel.theta2_nets],
        strict=True,
    )
    for a, b in pairs:
        sa, sb = a.state_dict(), b.state_dict()
        assert sa.keys() == sb.keys()
        assert all(torch.equal(sa[k], sb[k]) for k in sa)
    for name in ("theta1", "theta2_1", "theta2_2", "theta2_3"):
        assert any((root / "train_parallel" / name).iterdir()), f"no checkpoint for {name}"
    for key, value in serial.features.items():
        assert np.array_equal(value, parallel.features[key]), key


def test_training_jobs_count_each_nets_threads(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("ENDOSERVO_JOBS", raising=False)
    monkeypatch.setattr(parallel.os, "sched_getaffinity", lambda pid: set(range(8)))
    assert training_jobs(TrainConfig(num_threads=1), 4) == 4  # one per net
    assert training_jobs(TrainConfig(num_threads=3), 4) == 2
    assert training_jobs(TrainConfig(num_threads=0), 4) == 1  # each net uses every core


def test_train_rejects_bad_jobs(trained: tuple[Database, FourNetworkEstimator, Path]) -> None:
    db = trained[0]
    with pytest.raises(EndoservoError, match="jobs=0 is out of range"):
        train_estimator(db, MODEL, TRAIN, progress=False, jobs=0)


def test_pose_benchmark_times_the_estimator_it_is_given(
    trained: tuple[Database, FourNetworkEstimator, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    from endoservo.estimation import bench

    timed: list[FourNetworkEstimator] = []
    copy = bench._with_backend
    monkeypatch.setattr(bench, "_with_backend", lambda e, b: timed.append(copy(e, b)) or timed[-1])
    out = bench.run_pose_benchmark(with_subgrid(trained[1], False), repeats=2, frames=1)
    assert [e.index_backend for e in timed] == ["kdtree", "brute"]
    assert not any(e.subgrid for e in timed)  # the refinement setting is kept
    assert set(out["stages_ms_p50"]) == {
        "segmentation", "embed_theta1", "search_theta1", "embed_theta2", "search_theta2", "subgrid"
    }  # fmt: skip
    assert out["backends_agree"] and out["repeats"] == 2


def _linear_lines(theta1_keys: tuple[float, ...]) -> tuple[dict[float, _GridLine], np.ndarray]:
    """θ2 lines of an embedding linear in both angles, f = θ2·u + θ1·v + 1, u·v ≠ 0."""
    u, v = np.array([1.0, 0.0, 0.0]), np.array([0.3, 1.0, 0.0])
    theta2 = np.arange(-6.0, 6.1, 2.0)
    lines = {t1: _GridLine.of(theta2, theta2[:, None] * u + t1 * v + 1.0) for t1 in theta1_keys}
    return lines, np.array(sorted(lines))


def test_between_lines_is_exact_for_a_linear_embedding() -> None:
    """Read on the line at θ1 = a alone, θ2 takes the bias (θ1 − a)·u·v/|u|²; it is linear
    in θ1, so interpolating the two bracketing lines' readings cancels it exactly."""
    lines, keys = _linear_lines((0.0, 2.0, 4.0))
    feature = 1.3 * np.array([1.0, 0.0, 0.0]) + 0.7 * np.array([0.3, 1.0, 0.0]) + 1.0
    on_key = lines[0.0].nearest_deg(feature)
    assert on_key == pytest.approx(1.3 + 0.7 * 0.3, abs=1e-12)  # the single line's bias
    assert lines[2.0].nearest_deg(feature) == pytest.approx(1.3 - 1.3 * 0.3, abs=1e-12)
    between = between_lines_deg(lines, keys, 0.0, 0.7, feature, on_key)
    assert between == pytest.approx(1.3, abs=1e-12)
    # from the other side (the refined θ1 below the line at 2) the same answer
    feature = 1.3 * np.array([1.0, 0.0, 0.0]) + 1.6 * np.array([0.3, 1.0, 0.0]) + 1.0
    on_key = lines[2.0].nearest_deg(feature)
    assert between_lines_deg(lines, keys, 2.0, 1.6, feature, on_key) == pytest.approx(1.3)


def test_between_lines_keeps_the_reading_without_a_bracketing_line() -> None:
    lines, keys = _linear_lines((0.0, 2.0))
    f = np.array([1.0, 0.0, 0.0]) + 1.0
    assert between_lines_deg(lines, keys, 0.0, 0.0, f, 0.25) == 0.25  # on the line
    assert between_lines_deg(lines, keys, 0.0, -0.4, f, 0.25) == 0.25  # no line below 0
    assert between_lines_deg(lines, keys, 2.0, 2.5, f, 0.25) == 0.25  # none above 2
    assert between_lines_deg(lines, keys, 0.0, 2.5, f, 0.25) == 0.25  # past the neighbour
    assert between_lines_deg(lines, keys, 1.0, 0.5, f, 0.25) == 0.25  # 1 is not a line
    assert between_lines_deg(lines, keys, 3.0, 2.5, f, 0.25) == 0.25  # nor is 3


def test_each_estimate_carries_its_match_distances_and_their_ratios(
    trained: tuple[Database, FourNetworkEstimator, Path], frame: np.ndarray
) -> None:
    _, est, _ = trained
    out = est.estimate(frame)
    d1, d2 = out.distances
    assert 0.0 < d1 and 0.0 < d2
    # the confidence is exp(-max(d1, d2) / margin) of these very distances
    assert out.confidence == np.exp(-max(d1, d2) / est.margin)
    ref = est.reference_distances
    assert out.distance_ratios == (d1 / ref[0], d2 / ref[1])
    unscaled = with_subgrid(est, True)  # the same nets, built without a reference
    assert unscaled.reference_distances is None
    assert unscaled.estimate(frame).distance_ratios is None
    assert unscaled.estimate(frame).distances == out.distances


def test_the_reference_is_the_median_match_distance_of_the_training_masks(
    trained: tuple[Database, FourNetworkEstimator, Path],
) -> None:
    db, est, _ = trained
    rows = [i for i in range(len(db.xb)) if db.xb[i].any()]
    assert 20 < len(rows) < 2000  # train_estimator's calibration saw every mask
    dist = np.array([est.estimate_mask(db.xb[i]).distances for i in rows])
    assert est.reference_distances == tuple(np.median(dist, axis=0))
    probe = with_subgrid(est, True)
    ref = probe.calibrate_distances(db.xb, max_frames=10)
    stride = -(-len(rows) // 10)  # every stride-th non-empty mask, at most 10 of them
    assert len(dist[::stride]) <= 10
    assert ref == tuple(np.median(dist[::stride], axis=0)) == probe.reference_distances
    empty = np.zeros((3, SIZE, SIZE), bool)
    with pytest.raises(EndoservoError, match="masks holds no non-empty mask among its 3"):
        probe.calibrate_distances(empty)
    with pytest.raises(EndoservoError, match=r"masks has shape \(3, 8, 8\)"):
        probe.calibrate_distances(np.ones((3, 8, 8), bool))
    with pytest.raises(EndoservoError, match="max_frames=0 is out of range"):
        probe.calibrate_distances(db.xb, max_frames=0)


def test_the_reference_is_saved_and_an_older_record_gets_it_written(
    trained: tuple[Database, FourNetworkEstimator, Path], tmp_path: Path
) -> None:
    _, est, _ = trained
    est.save(tmp_path / "est")
    assert FourNetworkEstimator.load(tmp_path / "est").reference_distances == (
        est.reference_distances
    )
    path = tmp_path / "est" / "estimator.json"
    meta = json.loads(path.read_text())
    del meta["reference_distances"]  # as records were written before it existed
    path.write_text(json.dumps(meta))
    assert FourNetworkEstimator.load(tmp_path / "est").reference_distances is None
    write_reference_distances(tmp_path / "est", (0.5, 0.25))
    assert FourNetworkEstimator.load(tmp_path / "est").reference_distances == (0.5, 0.25)
    rewritten = json.loads(path.read_text())
    assert rewritten.pop("reference_distances") == [0.5, 0.25] and rewritten == meta
    with pytest.raises(EndoservoError, match=r"reference_distances=\(0.0, 1.0\) is not two"):
        write_reference_distances(tmp_path / "est", (0.0, 1.0))
    with pytest.raises(EndoservoError, match="not a saved estimator"):
        write_reference_distances(tmp_path, (1.0, 1.0))
    rewritten["reference_distances"] = [1.0]
    path.write_text(json.dumps(rewritten))
    with pytest.raises(EndoservoError, match=r"estimator.json is corrupted: reference_distances"):
        FourNetworkEstimator.load(tmp_path / "est")
