"""Tests of the feature database: backends agree, exact answers, ties, files, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from endoservo.errors import EndoservoError
from endoservo.retrieval import (
    BruteForceIndex,
    FeatureIndex,
    KDTreeIndex,
    available_backends,
    load_index,
    make_index,
    save_index,
)

# Tolerances, in one place.
NAIVE_DIST_ATOL = 1e-9  # vs a float64 reference computed row by row
FAISS_DIST_ATOL = 1e-5  # faiss (optional) vs brute force: float32 arithmetic

BACKENDS = available_backends()


def _data(n: int, d: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    features = rng.normal(size=(n, d)).astype(np.float32)
    labels = np.stack([np.arange(n) % 56 - 5.0, np.arange(n) // 56 - 50.0], axis=1)
    return features, labels


def _naive(features: np.ndarray, q: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Reference: every distance in a Python loop, sorted by (distance, index)."""
    db = features.astype(np.float64)
    idx, dist = [], []
    for row in q.astype(np.float64):
        d = [float(np.sqrt(np.sum((x - row) ** 2))) for x in db]
        order = sorted(range(len(d)), key=lambda j: (d[j], j))[:k]
        idx.append(order)
        dist.append([d[j] for j in order])
    return np.array(idx), np.array(dist)


def test_make_index_names_an_option_or_backend_it_does_not_take() -> None:
    assert make_index("kdtree", leafsize=4).leafsize == 4
    with pytest.raises(EndoservoError, match=r"'brute' takes no option 'leafsize'; valid: no opt"):
        make_index("brute", leafsize=3)
    with pytest.raises(EndoservoError, match=r"'kdtree' takes no option 'k'; valid: leafsize"):
        make_index("kdtree", k=3)
    with pytest.raises(EndoservoError, match=r"index backend \['kdtree'\] is unknown"):
        make_index(["kdtree"])  # type: ignore[arg-type]


def test_backends_are_registered() -> None:
    assert {"kdtree", "brute"} <= set(BACKENDS)
    assert isinstance(make_index("kdtree"), KDTreeIndex)
    assert isinstance(make_index("brute"), BruteForceIndex)
    for name in BACKENDS:
        assert isinstance(make_index(name), FeatureIndex)


@pytest.mark.parametrize("k", [1, 3, 10])
@pytest.mark.parametrize(("n", "d"), [(500, 8), (300, 64)])
def test_kdtree_and_brute_force_agree(n: int, d: int, k: int) -> None:
    features, labels = _data(n, d, seed=n + d)
    q = np.random.default_rng(7).normal(size=(40, d)).astype(np.float32)
    results = {name: make_index(name).build(features, labels).query(q, k) for name in BACKENDS}
    ref = results["brute"]
    assert ref.indices.shape == (40, k) and ref.indices.dtype == np.int64
    assert ref.distances.shape == (40, k) and ref.labels.shape == (40, k, 2)
    for name, res in results.items():
        np.testing.assert_array_equal(res.indices, ref.indices, err_msg=name)
        if name == "faiss":  # its own float32 kernels
            np.testing.assert_allclose(res.distances, ref.distances, atol=FAISS_DIST_ATOL)
        else:  # kdtree: the same float64 distances as brute force, bit for bit
            np.testing.assert_array_equal(res.distances, ref.distances, err_msg=name)
    assert np.all(np.diff(ref.distances, axis=1) >= 0)
    np.testing.assert_array_equal(ref.labels, labels[ref.indices])
    np.testing.assert_array_equal(ref.nearest_labels, labels[ref.indices[:, 0]])


@pytest.mark.parametrize("name", BACKENDS)
def test_matches_a_naive_loop(name: str) -> None:
    features, labels = _data(120, 5, seed=3)
    q = np.random.default_rng(4).normal(size=(6, 5)).astype(np.float32)
    res = make_index(name).build(features, labels).query(q, 4)
    idx, dist = _naive(features, q, 4)
    np.testing.assert_array_equal(res.indices, idx)
    np.testing.assert_allclose(res.distances, dist, atol=NAIVE_DIST_ATOL)


@pytest.mark.parametrize("name", BACKENDS)
def test_near_ties_far_from_the_origin_match_a_naive_loop(name: str) -> None:
    """Six rows on a small star around a point far from the origin, queried at its centre:
    the squared distances differ in their last bits, where float32 rounding of the large
    norms (the |q|² − 2q·x + |x|² expansion) would rank them wrongly without the candidate
    margin."""
    rng = np.random.default_rng(1)
    star = np.array([[1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    wrong = 0
    for _ in range(600):
        centre = rng.normal(size=3) * 10 ** rng.uniform(0, 4)
        features = (centre + star * rng.choice([1e-3, 1e-2, 0.1, 1.0])).astype(np.float32)
        q = centre.astype(np.float32)[None, :]
        got = make_index(name).build(features, np.zeros((6, 2))).query(q, 2).indices
        wrong += not np.array_equal(got, _naive(features, q, 2)[0])
    assert wrong == 0


@pytest.mark.parametrize("name", BACKENDS)
def test_ties_are_ordered_by_index(name: str) -> None:
    # Distances from the origin: 1, 1, 1, 1, 2, 1 (row 5 duplicates row 0).
    features = np.array([[1, 0], [0, 1], [-1, 0], [0, -1], [2, 0], [1, 0]], np.float32)
    labels = np.arange(6, dtype=np.float64)[:, None]
    index = make_index(name).build(features, labels)
    origin = np.zeros((1, 2), np.float32)
    np.testing.assert_array_equal(index.query(origin, 5).indices, [[0, 1, 2, 3, 5]])
    np.testing.assert_array_equal(index.query(origin, 6).indices, [[0, 1, 2, 3, 5, 4]])
    np.testing.assert_array_equal(index.query(origin, 6).distances, [[1, 1, 1, 1, 1, 2]])
    # exact hit on a duplicated row: the lower index wins
    np.testing.assert_array_equal(index.query(features[5:6], 2).indices, [[0, 5]])


@pytest.mark.parametrize("name", BACKENDS)
def test_all_rows_identical(name: str) -> None:
    features = np.ones((50, 16), np.float32)
    index = make_index(name).build(features, np.zeros((50, 2)))
    res = index.query(np.zeros((3, 16), np.float32), 7)
    np.testing.assert_array_equal(res.indices, np.tile(np.arange(7), (3, 1)))
    np.testing.assert_allclose(res.distances, 4.0, atol=NAIVE_DIST_ATOL)


@pytest.mark.parametrize("name", BACKENDS)
def test_query_of_zero_rows(name: str) -> None:
    features, labels = _data(20, 4, seed=0)
    res = make_index(name).build(features, labels).query(np.zeros((0, 4), np.float32), 2)
    assert res.indices.shape == (0, 2) and res.labels.shape == (0, 2, 2)


def test_float64_inputs_are_cast_like_the_database() -> None:
    features, labels = _data(100, 6, seed=1)
    q = np.random.default_rng(2).normal(size=(5, 6))
    a = make_index("brute").build(features.astype(np.float64), labels).query(q, 3)
    b = make_index("brute").build(features, labels).query(q.astype(np.float32), 3)
    np.testing.assert_array_equal(a.indices, b.indices)
    np.testing.assert_array_equal(a.distances, b.distances)


def test_unknown_backend_lists_the_valid_names() -> None:
    with pytest.raises(EndoservoError, match=r"'annoy' is unknown; valid: kdtree, brute, faiss"):
        make_index("annoy")


def test_faiss_backend() -> None:
    if "faiss" not in BACKENDS:
        with pytest.raises(EndoservoError, match="pip install faiss-cpu"):
            make_index("faiss")
        pytest.skip("faiss is not installed")
    features, labels = _data(400, 32, seed=9)
    q = np.random.default_rng(1).normal(size=(20, 32)).astype(np.float32)
    a = make_index("faiss").build(features, labels).query(q, 5)
    b = make_index("brute").build(features, labels).query(q, 5)
    np.testing.assert_array_equal(a.indices, b.indices)


@pytest.mark.parametrize("name", BACKENDS)
def test_input_checks(name: str) -> None:
    features, labels = _data(10, 4, seed=0)
    index = make_index(name)
    with pytest.raises(EndoservoError, match="is empty; call build"):
        index.query(features)
    with pytest.raises(EndoservoError, match=r"features has shape \(0, 4\); the database needs"):
        index.build(features[:0], labels[:0])
    bad = features.copy()
    bad[3, 1] = np.nan
    with pytest.raises(EndoservoError, match="features contains NaN or infinite values"):
        index.build(bad, labels)
    with pytest.raises(EndoservoError, match="labels has 9 rows but features has 10"):
        index.build(features, labels[:9])
    with pytest.raises(EndoservoError, match=r"labels has shape \(10,\); expected a 2-D array; "
                       r"use labels\[:, None\] for one value per row"):  # fmt: skip
        index.build(features, labels[:, 0])
    index.build(features, labels)
    with pytest.raises(EndoservoError, match=r"q has dimension 5 .* the database has D=4"):
        index.query(np.zeros((2, 5), np.float32))
    with pytest.raises(EndoservoError, match=r"use q\[None, :\] for a single vector"):
        index.query(np.zeros(4, np.float32))
    with pytest.raises(EndoservoError, match="q contains NaN or infinite values"):
        index.query(np.full((1, 4), np.inf, np.float32))
    with pytest.raises(EndoservoError, match="k=11 is out of range; valid: an integer 1 to 10"):
        index.query(features, k=11)
    with pytest.raises(EndoservoError, match="k=0 is out of range"):
        index.query(features, k=0)
    with pytest.raises(EndoservoError, match="q has dtype <U1; expected a float array"):
        index.query(np.array([["a"] * 4]))


def test_save_and_load_round_trip(tmp_path: Path) -> None:
    features, labels = _data(200, 16, seed=5)
    q = np.random.default_rng(6).normal(size=(10, 16)).astype(np.float32)
    index = make_index("kdtree").build(features, labels)
    meta = {"network": "N_theta1", "grid_deg": [-5, 50, 1]}
    index.save(tmp_path / "db", meta)
    loaded, got_meta = load_index(tmp_path / "db")
    assert got_meta == meta and isinstance(loaded, KDTreeIndex)
    np.testing.assert_array_equal(loaded.features, index.features)
    np.testing.assert_array_equal(loaded.labels, index.labels)
    a, b = index.query(q, 3), loaded.query(q, 3)
    np.testing.assert_array_equal(a.indices, b.indices)
    brute, _ = load_index(tmp_path / "db", backend="brute")
    assert isinstance(brute, BruteForceIndex)
    np.testing.assert_array_equal(brute.query(q, 3).indices, a.indices)
    record = json.loads((tmp_path / "db" / "index.json").read_text())
    assert (record["size"], record["dim"], record["label_dim"]) == (200, 16, 2)


def test_the_index_keeps_its_own_copy_of_the_features(tmp_path: Path) -> None:
    # a float32 C array was kept as a view: editing it afterwards changed what
    # save_index wrote, though the (copied) tree still answered with the old rows
    features, labels = _data(20, 4, seed=7)
    index = make_index("kdtree").build(features, labels)
    assert not np.shares_memory(index.features, features)
    q = features[3:4].copy()
    features[3] += 100.0
    index.save(tmp_path / "db", {})
    loaded, _ = load_index(tmp_path / "db")
    assert index.query(q).indices[0, 0] == loaded.query(q).indices[0, 0] == 3


def test_bad_index_files_are_refused(tmp_path: Path) -> None:
    features, labels = _data(20, 4, seed=0)
    with pytest.raises(EndoservoError, match="cannot save an empty index"):
        save_index(make_index("brute"), tmp_path / "empty")
    with pytest.raises(EndoservoError, match="metadata is not JSON-serialisable"):
        save_index(make_index("brute").build(features, labels), tmp_path, {"x": object()})
    with pytest.raises(EndoservoError, match=r"index\.json does not exist"):
        load_index(tmp_path / "nowhere")
    save_index(make_index("brute").build(features, labels), tmp_path / "db")
    blob = bytearray((tmp_path / "db" / "index.safetensors").read_bytes())
    blob[-3] ^= 0x10
    (tmp_path / "db" / "index.safetensors").write_bytes(bytes(blob))
    with pytest.raises(EndoservoError, match="corrupted or does not belong to"):
        load_index(tmp_path / "db")
    (tmp_path / "db" / "index.json").write_text("[1, 2")
    with pytest.raises(EndoservoError, match="is corrupted: not valid JSON"):
        load_index(tmp_path / "db")


@pytest.mark.parametrize("name", BACKENDS)
def test_values_beyond_float32_are_refused_not_cast_to_inf(name: str) -> None:
    feats = np.array([[0.0, 0.0], [1e39, 0.0], [1.0, 1.0]])
    labels = np.zeros((3, 2))
    with pytest.raises(EndoservoError, match=r"features holds 1e\+39 in magnitude"):
        make_index(name).build(feats, labels)
    index = make_index(name).build(feats[[0, 2]], labels[[0, 2]])
    with pytest.raises(EndoservoError, match=r"q holds 1e\+39 in magnitude"):
        index.query(np.array([[1e39, 0.0]]))
