"""The X^b / X^r database and the Table I pair datasets."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

import endoservo.dataset.database as dbmod
from endoservo.dataset import DatabaseConfig, build_database, load_database, paper_datasets
from endoservo.errors import EndoservoError
from endoservo.plant.config import EncoderConfig

torch.set_num_threads(1)

CFG = DatabaseConfig(step_deg=10.0, backgrounds=("colon",), image_size=32)


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dbmod.Database]:
    root = tmp_path_factory.mktemp("db")
    return root, build_database(CFG, root, progress=False)


def test_shapes_and_labels(built: tuple[Path, dbmod.Database]) -> None:
    _, db = built
    g1, g2 = CFG.theta1_grid, CFG.theta2_grid
    np.testing.assert_allclose(g1, [-5, 5, 15, 25, 35, 45])
    assert g2[0] == -50 and g2[-1] == 50 and g2.size == 11
    m = g1.size * g2.size
    assert db.xr.shape == (m, 32, 32) and db.xr.dtype == bool
    assert db.xb.shape == (m, 32, 32) and db.xb.dtype == bool
    assert db.xr_labels.shape == (m, 2) and db.xb_labels.shape == (m, 2)
    assert set(db.xb_background.tolist()) == {0}
    nominal = np.array([(a, b) for a in g1 for b in g2])
    np.testing.assert_allclose(db.xr_labels, nominal)
    # X^b labels are the encoder reading of the true angle, the count nearest the grid
    # angle (multiples of 0.9 deg), and snap back to the grid angle for pairing
    enc = EncoderConfig()
    np.testing.assert_allclose(db.xb_labels, enc.quantise_deg(nominal))
    np.testing.assert_allclose(enc.quantise_deg(db.xb_true_deg), db.xb_labels)
    assert not np.allclose(db.xb_labels, nominal)
    np.testing.assert_allclose(db.xb_grid_labels, nominal)
    # the true poses scatter uniformly inside that count: within half a count of the
    # reading, and spread over it (a uniform draw of 2 x 66 has a spread near 1 count)
    off = db.xb_true_deg - db.xb_labels
    assert np.abs(off).max() <= enc.resolution_deg / 2 + 1e-9
    assert off.std() > 0.2 * enc.resolution_deg and np.ptp(off) > 0.8 * enc.resolution_deg
    # masks are non-trivial: the instrument is visible in most renders / frames
    assert (db.xr.reshape(m, -1).any(axis=1)).mean() > 0.9
    assert (db.xb.reshape(m, -1).any(axis=1)).mean() > 0.5


def _centroid_col(mask: np.ndarray) -> float:
    return float(np.nonzero(mask)[1].mean())


def test_pose_scatter_is_seeded_per_background_and_can_be_turned_off() -> None:
    """The X^b poses: the same seed and background give the same scatter, another seed or
    background another; ``"none"`` puts every frame on its grid angle."""
    enc = EncoderConfig()
    grid = np.array([(a, b) for a in CFG.theta1_grid for b in CFG.theta2_grid])
    poses = dbmod._xb_poses(CFG, enc, 0)
    np.testing.assert_array_equal(poses, dbmod._xb_poses(CFG, enc, 0))
    assert np.abs(poses - dbmod._xb_poses(CFG, enc, 1)).max() > 0.1
    other_seed = DatabaseConfig(step_deg=10.0, backgrounds=("colon",), image_size=32, seed=1)
    assert np.abs(poses - dbmod._xb_poses(other_seed, enc, 0)).max() > 0.1
    # at most one count (0.9 deg) off the grid angle, and not on it
    assert np.abs(poses - grid).max() <= enc.resolution_deg + 1e-9
    assert np.abs(poses - grid).min() > 0.0
    exact = DatabaseConfig(step_deg=10.0, backgrounds=("colon",), image_size=32,
                           pose_scatter="none")  # fmt: skip
    assert exact.config_hash() != CFG.config_hash()
    np.testing.assert_array_equal(dbmod._xb_poses(exact, enc, 0), grid)
    np.testing.assert_array_equal(dbmod._xb_poses(CFG, EncoderConfig(counts_per_rev=0), 0), grid)


def test_rows_are_the_renders_of_their_labels(built: tuple[Path, dbmod.Database]) -> None:
    """Each X^r row is the CAD render of its own label, and both X^r and X^b move right
    with +θ2 (the README's image convention), so a mirrored or shifted grid fails."""
    from endoservo.scene import CadRenderer

    _, db = built
    cad = CadRenderer(CFG.scene)
    try:
        for i in (0, 17, 40, db.xr.shape[0] - 1):
            want = cad.render(*db.xr_labels[i], size=(32, 32))
            np.testing.assert_array_equal(db.xr[i], want, err_msg=str(db.xr_labels[i]))
    finally:
        cad.close()
    # each X^b row is the segmented endoscope frame of its own true (scattered) pose
    from endoservo.scene import EndoscopeRenderer
    from endoservo.vision import segment

    m = db.xr.shape[0]
    endo = EndoscopeRenderer(CFG.scene, background="colon", seed=CFG.seed,
                             background_seed=CFG.seed)  # fmt: skip
    try:
        for i in (3, m - 2):
            frame = endo.render(*db.xb_true_deg[i], frame_index=i)
            want = segment(frame.image, CFG.segmentation, output_shape=(32, 32))
            np.testing.assert_array_equal(db.xb[i], want, err_msg=str(db.xb_true_deg[i]))
    finally:
        endo.close()
    for masks, labels in ((db.xr, db.xr_labels), (db.xb, db.xb_grid_labels)):
        rows = [int(np.flatnonzero((labels[:, 0] == 25.0) & (labels[:, 1] == t2))[0])
                for t2 in (-40.0, 0.0, 40.0)]  # fmt: skip
        cols = [_centroid_col(masks[r]) for r in rows]
        assert cols[0] < cols[1] - 0.5 and cols[1] < cols[2] - 0.5, cols  # 32 px masks


def test_each_background_has_its_own_rows(tmp_path: Path) -> None:
    cfg = DatabaseConfig(step_deg=25.0, backgrounds=("colon", "larynx"), image_size=32)
    db = build_database(cfg, tmp_path, progress=False)
    m = cfg.theta1_grid.size * cfg.theta2_grid.size
    assert db.xb.shape[0] == 2 * m
    np.testing.assert_array_equal(db.xb_background, [0] * m + [1] * m)
    np.testing.assert_array_equal(db.xb_grid_labels[:m], db.xb_grid_labels[m:])
    # the larynx's pale folds segment with the instrument: its masks differ from colon's
    assert (db.xb[:m] != db.xb[m:]).any(axis=(1, 2)).mean() > 0.5


def test_cache_reuse_does_not_render(
    built: tuple[Path, dbmod.Database], monkeypatch: pytest.MonkeyPatch
) -> None:
    root, db = built

    def boom(*a: object, **k: object) -> None:
        raise AssertionError("rendered on a cached build")

    monkeypatch.setattr(dbmod, "_render_all", boom)
    again = build_database(CFG, root, progress=False)
    np.testing.assert_array_equal(again.xb, db.xb)
    np.testing.assert_array_equal(again.xr, db.xr)
    np.testing.assert_array_equal(again.xb_labels, db.xb_labels)
    assert again.path == root / CFG.config_hash()
    index = json.loads((again.path / "index.json").read_text())
    assert index["config_hash"] == CFG.config_hash() and index["xr_count"] == db.xr.shape[0]
    # a different config does not hit the cache
    with pytest.raises(AssertionError, match="rendered"):
        build_database(DatabaseConfig(step_deg=10.0, backgrounds=("colon",), image_size=24), root)


def test_a_build_finished_meanwhile_by_another_process_is_kept(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """While this build renders, another finishes the same one: this build returns
    theirs, untouched (a reader may have it open), and leaves no staging directory."""
    cfg = DatabaseConfig(step_deg=25.0, theta1_range_deg=(0, 25), theta2_range_deg=(-25, 25),
                         backgrounds=("colon",), image_size=8)  # fmt: skip
    grid = np.array([(a, b) for a in cfg.theta1_grid for b in cfg.theta2_grid])
    m = len(grid)

    def arrays(fill: bool) -> dict[str, np.ndarray]:
        masks = np.full((m, 8, 8), fill)
        return {"xb": masks, "xb_labels": grid, "xb_true": grid, "xb_bg": np.zeros(m, np.int64),
                "xr": masks.copy(), "xr_labels": grid}  # fmt: skip

    theirs: dict[str, object] = {}

    def render_while_another_finishes(config: object, progress: bool) -> dict:
        monkeypatch.setattr(dbmod, "_render_all", lambda c, p: arrays(True))
        other = build_database(cfg, tmp_path, progress=False)  # the other process
        theirs["inode"] = (other.path / "index.json").stat().st_ino
        return arrays(False)

    monkeypatch.setattr(dbmod, "_render_all", render_while_another_finishes)
    db = build_database(cfg, tmp_path, progress=False)
    assert (db.path / "index.json").stat().st_ino == theirs["inode"]
    assert db.xr.all()  # their masks, not this build's
    assert sorted(p.name for p in tmp_path.iterdir()) == [cfg.config_hash()]


def test_killed_build_leaves_nothing_trusted(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cfg = DatabaseConfig(
        step_deg=25.0,
        theta1_range_deg=(0, 25),
        theta2_range_deg=(-25, 25),
        backgrounds=("colon",),
        image_size=16,
    )
    real = dbmod._write_tensors
    calls = []

    def fail_second(path: Path, arrays: dict[str, np.ndarray]) -> str:
        calls.append(path)
        if len(calls) == 2:
            raise KeyboardInterrupt("killed mid-build")
        return real(path, arrays)

    monkeypatch.setattr(dbmod, "_write_tensors", fail_second)
    with pytest.raises(KeyboardInterrupt):
        build_database(cfg, tmp_path, progress=False)
    assert not (tmp_path / cfg.config_hash()).exists()
    assert list(tmp_path.iterdir()) == []
    # a half-written cache dir (no index) is not trusted: it is rebuilt
    monkeypatch.setattr(dbmod, "_write_tensors", real)
    bad = tmp_path / cfg.config_hash()
    bad.mkdir()
    (bad / "xb.safetensors").write_bytes(b"garbage")
    db = build_database(cfg, tmp_path, progress=False)
    assert db.xr.shape == (6, 16, 16)
    # a corrupted file is detected on load
    (bad / "xr.safetensors").write_bytes(b"garbage")
    with pytest.raises(EndoservoError, match="corrupted"):
        load_database(bad, cfg)


def test_paper_datasets_ranges_and_balance(built: tuple[Path, dbmod.Database]) -> None:
    _, db = built
    sets = paper_datasets(db)
    assert sorted(sets) == ["theta1", "theta2_1", "theta2_2", "theta2_3"]
    d1 = sets["theta1"]
    assert d1.labels.size == 2 * db.xb.shape[0] and d1.labels.mean() == 0.5
    assert np.all(d1.x2_labels[:, 1] == 0)
    same = d1.x1_labels[:, 0] == d1.x2_labels[:, 0]
    np.testing.assert_array_equal(same, d1.labels == 1)
    np.testing.assert_array_equal(d1.x1, db.xb[d1.xb_index])
    np.testing.assert_array_equal(d1.x2, db.xr[d1.xr_index])
    # the sets hold indices, not copies: what a set owns (besides views of the database)
    # is smaller than one side of its masks would be
    for d in sets.values():
        arrays = [v for v in vars(d).values() if isinstance(v, np.ndarray)]
        owned = [a for a in arrays if not np.shares_memory(a, db.xb)]
        owned = [a for a in owned if not np.shares_memory(a, db.xr)]
        assert sum(a.nbytes for a in owned) < d.labels.size * db.xb[0].nbytes
    for k, (lo, hi) in enumerate(((-5, 10), (11, 30), (31, 50)), start=1):
        d = sets[f"theta2_{k}"]
        assert d.labels.mean() == 0.5
        # every X^b row of the split, both ends included, and no other: a true and a false
        # pair each
        grid_t1 = db.xb_grid_labels[:, 0]
        rows = np.flatnonzero((grid_t1 >= lo) & (grid_t1 <= hi))
        assert set(d.xb_index.tolist()) == set(rows.tolist())
        assert d.labels.size == 2 * rows.size
        assert d.x1_labels[:, 0].min() >= lo and d.x1_labels[:, 0].max() <= hi
        np.testing.assert_array_equal(d.x1_labels[:, 0], d.x2_labels[:, 0])
        same = d.x1_labels[:, 1] == d.x2_labels[:, 1]
        np.testing.assert_array_equal(same, d.labels == 1)
    # seeded: same seed, same pairs; another seed, other false pairs
    again = paper_datasets(db, seed=0)
    np.testing.assert_array_equal(again["theta1"].xr_index, d1.xr_index)
    other = paper_datasets(db, seed=1)
    assert not np.array_equal(other["theta1"].xr_index, d1.xr_index)


def _unrendered(cfg: DatabaseConfig) -> dbmod.Database:
    """A database on ``cfg``'s grid with blank masks: the pair sets need only its labels."""
    xr_labels = np.array([(a, b) for a in cfg.theta1_grid for b in cfg.theta2_grid])
    n, s = len(xr_labels), cfg.image_size
    blank = np.zeros((n, s, s), bool)
    xb_labels = EncoderConfig().quantise_deg(xr_labels)
    return dbmod.Database(
        blank, xb_labels, xr_labels, np.zeros(n, np.int64), blank.copy(), xr_labels, cfg
    )


def test_the_paper_splits_hold_both_their_ends_on_the_1_degree_grid() -> None:
    """Table I: D_theta2^1 holds theta1 in [-5, 10], ^2 [11, 30], ^3 [31, 50], ends
    included (the 10-degree test grid above has no angle at 10, 11, 30, 31 or 50)."""
    cfg = DatabaseConfig(theta2_range_deg=(-2.0, 2.0), backgrounds=("colon",), image_size=8)
    sets = paper_datasets(_unrendered(cfg))
    held = {k: set(np.unique(sets[f"theta2_{k}"].x1_labels[:, 0]).tolist()) for k in (1, 2, 3)}
    assert held[1] == set(np.arange(-5.0, 11.0).tolist())
    assert held[2] == set(np.arange(11.0, 31.0).tolist())
    assert held[3] == set(np.arange(31.0, 51.0).tolist())


def test_a_grid_theta1_in_no_split_is_refused() -> None:
    """Half-degree steps put -5.5, 10.5 and 30.5 between the paper's splits: their frames
    would be in no theta2 set."""
    cfg = DatabaseConfig(theta1_range_deg=(-5.5, 50.0), theta2_range_deg=(-2.0, 2.0),
                         backgrounds=("colon",), image_size=8)  # fmt: skip
    with pytest.raises(EndoservoError, match=r"theta1 = -5.5, 10.5, 30.5 deg in no split"):
        paper_datasets(_unrendered(cfg))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"step_deg": 0.5}, "step_deg"),
        ({"theta1_range_deg": (50, -5)}, "high < low"),
        ({"backgrounds": ()}, "backgrounds"),
        ({"backgrounds": ("mars",)}, "unknown"),
        ({"image_size": 2}, "image_size"),
        ({"pose_scatter": "gaussian"}, r"pose_scatter='gaussian' is unknown; valid: encoder"),
    ],
)
def test_config_rejects_bad_values(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(EndoservoError, match=match):
        DatabaseConfig(**kwargs)  # type: ignore[arg-type]


def test_a_background_file_enters_the_hash_by_its_bytes(tmp_path: Path) -> None:
    """A photo replaced at the same path must not reuse the database of the old one."""
    photo = tmp_path / "bg.png"
    cv2.imwrite(str(photo), np.full((48, 64, 3), (40, 60, 180), np.uint8))
    cfg = dbmod.DatabaseConfig(backgrounds=(str(photo),))
    first = cfg.config_hash()
    assert cfg.config_hash() == first  # deterministic
    cv2.imwrite(str(photo), np.full((48, 64, 3), (40, 180, 60), np.uint8))
    assert cfg.config_hash() != first
    photo.unlink()  # gone since the config was made: named, not an OSError traceback
    with pytest.raises(EndoservoError, match=r"backgrounds\[0\]=.*bg.png' cannot be read"):
        cfg.config_hash()


def test_a_path_named_like_a_builtin_is_a_file_and_hashed_by_its_bytes(tmp_path, monkeypatch):
    # load_background reads Path("colon") as a file: it must not share the procedural
    # colon's hash, and replacing the file must change it
    monkeypatch.chdir(tmp_path)
    cv2.imwrite(str(tmp_path / "colon.png"), np.full((48, 64, 3), 200, np.uint8))
    (tmp_path / "colon.png").rename(tmp_path / "colon")
    builtin = DatabaseConfig(backgrounds=("colon",)).config_hash()
    as_file = DatabaseConfig(backgrounds=(Path("colon"),)).config_hash()
    assert as_file != builtin
    (tmp_path / "colon").write_bytes(cv2.imencode(".png", np.zeros((48, 64, 3), np.uint8))[1])
    assert DatabaseConfig(backgrounds=(Path("colon"),)).config_hash() != as_file


def test_a_cache_root_that_is_a_file_is_named(tmp_path):
    (tmp_path / "afile").write_text("not a directory")
    with pytest.raises(EndoservoError, match=r"database cache directory=.*afile"):
        build_database(CFG, tmp_path / "afile", progress=False)


def test_numpy_numbers_are_stored_as_python_numbers() -> None:
    """np.int64(16) rendered the whole database and then failed in json.dumps; it also
    hashed differently from 16, so the same config had two cache keys."""
    cfg = DatabaseConfig(step_deg=25.0, image_size=np.int64(16), seed=np.int64(0))
    assert type(cfg.image_size) is int and type(cfg.seed) is int
    assert cfg.config_hash() == DatabaseConfig(step_deg=25.0, image_size=16, seed=0).config_hash()
