"""Feature database and exact nearest-neighbour search (paper §II-C-e, Eq. 17).

The CAD renders X^r are embedded once; the database holds their features (N, D) and
labels (N, K), e.g. K = 2 joint angles in degrees. A query feature's estimate is the
label of its nearest render in Euclidean distance (Eq. 17).

Every backend shares one call signature (:class:`FeatureIndex`) and returns the *same*
answer: the k nearest rows by exact Euclidean distance, computed in float64 by one
shared formula, with ties broken by the lower database index. Each backend only
proposes candidates (a superset of the true k nearest, with a safety margin) and the
shared code ranks them, so backends agree to the bit.

``"kdtree"``
    ``scipy.spatial.cKDTree``, the paper's choice. In a 256-D feature space a k-d tree
    prunes little, so it is not faster than brute force; it is kept for fidelity.
``"brute"``
    NumPy: one float64 matrix product per query chunk, then the exact re-ranking.
``"faiss"``
    ``faiss.IndexFlatL2``, only when the optional ``faiss`` package is importable.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np
from safetensors import SafetensorError
from safetensors.numpy import load as st_load
from safetensors.numpy import save as st_save
from scipy.spatial import cKDTree

from endoservo import __version__
from endoservo.errors import EndoservoError, check_int
from endoservo.io import read_bytes, read_format_record, write_bytes_atomic, write_json_atomic

__all__ = [
    "BruteForceIndex",
    "FaissIndex",
    "FeatureIndex",
    "KDTreeIndex",
    "SearchResult",
    "available_backends",
    "load_index",
    "make_index",
    "save_index",
]

_FORMAT = "endoservo.feature-index"
_FORMAT_VERSION = 1
_TENSORS = "index.safetensors"
_META = "index.json"
_REL_MARGIN = 1e-9  # candidate margin on squared distances, relative to their scale
_CHUNK_BYTES = 32 * 2**20  # float64 working memory per query chunk (brute force)


@dataclass(frozen=True)
class SearchResult:
    """The k nearest database rows of M queries, nearest first.

    Attributes
    ----------
    indices
        (M, k) int64 database rows.
    distances
        (M, k) float64 Euclidean distances, non-decreasing along each row.
    labels
        (M, k, K) float64 labels of those rows.
    """

    indices: np.ndarray
    distances: np.ndarray
    labels: np.ndarray

    @property
    def nearest_labels(self) -> np.ndarray:
        """(M, K) labels of the nearest row: the estimate of Eq. 17."""
        return self.labels[:, 0, :]


@runtime_checkable
class FeatureIndex(Protocol):
    """What every search backend offers."""

    name: str

    @property
    def size(self) -> int:
        """Number N of database rows (0 before :meth:`build`)."""
        ...

    @property
    def dim(self) -> int:
        """Feature dimension D."""
        ...

    def build(self, features: np.ndarray, labels: np.ndarray) -> FeatureIndex:
        """Index features (N, D) float32 with labels (N, K); returns the index itself."""
        ...

    def query(self, q: np.ndarray, k: int = 1) -> SearchResult:
        """The k nearest rows of each query (M, D)."""
        ...

    @property
    def features(self) -> np.ndarray:
        """(N, D) float32 database features."""
        ...

    @property
    def labels(self) -> np.ndarray:
        """(N, K) float64 database labels."""
        ...


def _rank(
    q64: np.ndarray, db64: np.ndarray, cands: list[np.ndarray], k: int
) -> tuple[np.ndarray, np.ndarray]:
    """Exact k nearest of each query among its candidates: THE shared formula.

    Squared distances are accumulated over the D coordinates in a fixed, sequential
    order for every (query, row) pair, so the result of a pair does not depend on where
    the row sits in memory or on which other candidates came with it; ties in distance
    are broken by the lower index.

    Parameters
    ----------
    q64
        (m, D) float64 queries.
    db64
        (N, D) float64 database.
    cands
        m candidate index arrays, each holding at least the k nearest.
    k
        Neighbours to keep.

    Returns
    -------
    (indices (m, k) int64, squared distances (m, k) float64)
    """
    m = q64.shape[0]
    cmax = max(len(c) for c in cands)
    cand = np.full((m, cmax), -1, np.int64)
    for i, c in enumerate(cands):
        cand[i, : len(c)] = c
    valid = cand >= 0
    diff = db64[np.where(valid, cand, 0)] - q64[:, None, :]  # (m, cmax, D)
    sq = np.zeros((m, cmax))
    for j in range(q64.shape[1]):
        sq += diff[:, :, j] ** 2
    sq[~valid] = np.inf
    order = np.lexsort((np.where(valid, cand, np.iinfo(np.int64).max), sq), axis=-1)[:, :k]
    return np.take_along_axis(cand, order, 1), np.take_along_axis(sq, order, 1)


#: Features are stored and compared as float32; larger values would become inf.
_FLOAT32_MAX = float(np.finfo(np.float32).max)


def _check_array(name: str, x: object, width: int | None = None) -> np.ndarray:
    if not isinstance(x, np.ndarray):
        raise EndoservoError(f"{name} is a {type(x).__name__}; expected a numpy array")
    if x.ndim != 2:
        # a 1-D query is one vector (1, D); 1-D labels are one label per row (N, 1)
        if name == "labels":
            fix = f"{name}[:, None] for one value per row"
        else:
            fix = f"{name}[None, :] for a single vector"
        hint = f"; use {fix}" if x.ndim == 1 else ""
        raise EndoservoError(f"{name} has shape {x.shape}; expected a 2-D array{hint}")
    if not (np.issubdtype(x.dtype, np.floating) or np.issubdtype(x.dtype, np.integer)):
        raise EndoservoError(f"{name} has dtype {x.dtype}; expected a float array")
    if width is not None and x.shape[1] != width:
        raise EndoservoError(
            f"{name} has dimension {x.shape[1]} (shape {x.shape}); the database has D={width}"
        )
    if not np.all(np.isfinite(x)):
        raise EndoservoError(f"{name} contains NaN or infinite values; expected finite values")
    if x.size and x.dtype.itemsize > 4 and np.max(np.abs(x)) > _FLOAT32_MAX:
        raise EndoservoError(
            f"{name} holds {float(np.max(np.abs(x))):g} in magnitude; valid: within float32's "
            f"range (|x| <= {_FLOAT32_MAX:g}), to which features are cast"
        )
    return x


class _IndexBase:
    """Validation, storage and exact ranking shared by the backends."""

    name: ClassVar[str] = ""

    def __init__(self) -> None:
        self._features = np.zeros((0, 0), np.float32)
        self._features64 = np.zeros((0, 0), np.float64)
        self._labels = np.zeros((0, 0), np.float64)

    @property
    def size(self) -> int:
        return int(self._features.shape[0])

    @property
    def dim(self) -> int:
        return int(self._features.shape[1])

    @property
    def features(self) -> np.ndarray:
        return self._features

    @property
    def labels(self) -> np.ndarray:
        return self._labels

    def __repr__(self) -> str:
        return f"{type(self).__name__}(size={self.size}, dim={self.dim})"

    def build(self, features: np.ndarray, labels: np.ndarray) -> _IndexBase:
        """Index ``features`` (N, D) with ``labels`` (N, K).

        Features are stored as float32 (the embedding's precision); distances are
        computed from them in float64.
        """
        features = _check_array("features", features)
        labels = _check_array("labels", labels)
        if features.shape[0] == 0 or features.shape[1] == 0:
            raise EndoservoError(
                f"features has shape {features.shape}; the database needs N >= 1 rows, D >= 1"
            )
        if labels.shape[0] != features.shape[0]:
            raise EndoservoError(
                f"labels has {labels.shape[0]} rows but features has {features.shape[0]}; "
                "expected one label row per feature row"
            )
        # a copy: a view of the caller's array would change what save_index writes
        self._features = np.array(features, dtype=np.float32, order="C", copy=True)
        self._features64 = self._features.astype(np.float64)
        self._labels = np.array(labels, dtype=np.float64)
        self._build()
        return self

    def query(self, q: np.ndarray, k: int = 1) -> SearchResult:
        """The ``k`` nearest database rows of each query row, nearest first.

        Parameters
        ----------
        q
            (M, D) query features (cast to float32 like the database); M may be 0.
        k
            Neighbours per query, 1 to N.

        Returns
        -------
        SearchResult
            Indices (M, k), distances (M, k), labels (M, k, K); ties in distance are
            ordered by database index.
        """
        if self.size == 0:
            raise EndoservoError(f"{type(self).__name__} is empty; call build(features, labels)")
        q = _check_array("q", q, self.dim)
        k = check_int("k", k, 1, self.size)
        q64 = np.ascontiguousarray(q, dtype=np.float32).astype(np.float64)
        m = q64.shape[0]
        indices = np.empty((m, k), np.int64)
        sq = np.empty((m, k), np.float64)
        cands = self._candidates(q64, k) if m else []
        start = 0
        while start < m:  # rank in blocks that keep (rows, candidates, D) within budget
            stop, cmax = start + 1, len(cands[start])
            while stop < m:
                c = max(cmax, len(cands[stop]))
                if (stop + 1 - start) * c * self.dim * 8 > _CHUNK_BYTES:
                    break
                stop, cmax = stop + 1, c
            indices[start:stop], sq[start:stop] = _rank(
                q64[start:stop], self._features64, cands[start:stop], k
            )
            start = stop
        distances = np.sqrt(sq)
        return SearchResult(indices, distances, self._labels[indices])

    def save(self, path_dir: str | Path, metadata: dict[str, Any] | None = None) -> Path:
        """Shorthand for :func:`save_index`."""
        return save_index(self, path_dir, metadata)

    # backends implement these two
    def _build(self) -> None:
        raise NotImplementedError

    def _candidates(self, q64: np.ndarray, k: int) -> list[np.ndarray]:
        """One index array per query (M >= 1): a superset of its k nearest rows."""
        raise NotImplementedError


class BruteForceIndex(_IndexBase):
    """Exact search by NumPy: a float64 matrix product, then exact re-ranking."""

    name = "brute"

    def _build(self) -> None:
        self._norms = np.einsum("ij,ij->i", self._features64, self._features64)

    def _candidates(self, q64: np.ndarray, k: int) -> list[np.ndarray]:
        n = self.size
        chunk = max(1, _CHUNK_BYTES // (8 * n))
        max_norm = float(self._norms.max())
        out: list[np.ndarray] = []
        for start in range(0, q64.shape[0], chunk):
            qc = q64[start : start + chunk]
            qn = np.einsum("ij,ij->i", qc, qc)
            sq = qn[:, None] + self._norms[None, :] - 2.0 * (qc @ self._features64.T)
            kth = np.partition(sq, k - 1, axis=1)[:, k - 1]
            margin = _REL_MARGIN * (qn + max_norm) + 1e-300
            keep = sq <= (kth + margin)[:, None]
            out.extend(np.flatnonzero(row) for row in keep)
        return out


class KDTreeIndex(_IndexBase):
    """Exact search with ``scipy.spatial.cKDTree`` (the paper's k-d tree).

    Parameters
    ----------
    leafsize
        cKDTree leaf size.
    """

    name = "kdtree"

    def __init__(self, leafsize: int = 16) -> None:
        super().__init__()
        self.leafsize = check_int("leafsize", leafsize, 1)
        self._tree: cKDTree | None = None

    def _build(self) -> None:
        self._tree = cKDTree(self._features64, leafsize=self.leafsize)

    def _candidates(self, q64: np.ndarray, k: int) -> list[np.ndarray]:
        assert self._tree is not None
        dist, _ = self._tree.query(q64, k=k)
        kth = np.asarray(dist, np.float64).reshape(q64.shape[0], k)[:, -1]
        radius = kth * (1.0 + _REL_MARGIN) + 1e-12
        balls = self._tree.query_ball_point(q64, radius)
        return [np.asarray(b, np.int64) for b in balls]


def _faiss_module() -> Any:
    try:
        import faiss  # type: ignore[import-not-found]
    except ImportError:
        return None
    return faiss


class FaissIndex(_IndexBase):
    """Exact search with ``faiss.IndexFlatL2`` (optional: needs the faiss package)."""

    name = "faiss"

    def __init__(self) -> None:
        self._faiss = _faiss_module()
        if self._faiss is None:
            raise EndoservoError(
                "the faiss backend needs the optional faiss package (pip install faiss-cpu); "
                "valid without it: kdtree, brute"
            )
        super().__init__()

    def _build(self) -> None:
        self._index = self._faiss.IndexFlatL2(self.dim)
        self._index.add(self._features)
        self._scale = float(np.einsum("ij,ij->i", self._features64, self._features64).max())

    def _candidates(self, q64: np.ndarray, k: int) -> list[np.ndarray]:
        q32 = np.ascontiguousarray(q64, dtype=np.float32)
        sq, _ = self._index.search(q32, k)  # float32 squared distances
        qn = np.einsum("ij,ij->i", q64, q64)
        margin = 1e-4 * (qn + self._scale) + 1e-6  # float32 arithmetic: a wider margin
        cands = []
        for i in range(q32.shape[0]):
            _, _, idx = self._index.range_search(q32[i : i + 1], float(sq[i, -1] + margin[i]))
            cands.append(np.asarray(idx, np.int64))
        return cands


_BACKENDS: dict[str, type[_IndexBase]] = {
    "kdtree": KDTreeIndex,
    "brute": BruteForceIndex,
    "faiss": FaissIndex,
}


def available_backends() -> tuple[str, ...]:
    """Names :func:`make_index` accepts here (``"faiss"`` only if it is importable)."""
    return tuple(n for n in _BACKENDS if n != "faiss" or _faiss_module() is not None)


def make_index(name: str, **options: Any) -> FeatureIndex:
    """A new, empty index of backend ``name`` ("kdtree", "brute" or "faiss").

    ``options`` go to the backend: ``leafsize`` for "kdtree", none for the others.
    """
    if not isinstance(name, str) or name not in _BACKENDS:
        raise EndoservoError(f"index backend {name!r} is unknown; valid: {', '.join(_BACKENDS)}")
    accepted = ("leafsize",) if name == "kdtree" else ()
    unknown = sorted(set(options) - set(accepted))
    if unknown:
        raise EndoservoError(
            f"index backend {name!r} takes no option {', '.join(map(repr, unknown))}; valid: "
            + (", ".join(accepted) or "no options")
        )
    return _BACKENDS[name](**options)  # type: ignore[return-value]


def save_index(
    index: FeatureIndex, path_dir: str | Path, metadata: dict[str, Any] | None = None
) -> Path:
    """Write an index's features and labels (``index.safetensors``) + ``index.json``.

    Both files are written atomically; the JSON records the backend, the shapes, the
    SHA-256 of the tensors file and ``metadata`` (JSON-serialisable).
    """
    if index.size == 0:
        raise EndoservoError("cannot save an empty index; call build(features, labels) first")
    metadata = {} if metadata is None else metadata
    try:
        json.dumps(metadata)
    except (TypeError, ValueError) as exc:
        raise EndoservoError(f"metadata is not JSON-serialisable: {exc}") from None
    directory = Path(path_dir)
    blob = st_save(
        {
            "features": np.ascontiguousarray(index.features),
            "labels": np.ascontiguousarray(index.labels),
        },
        metadata={"format": _FORMAT},
    )
    write_bytes_atomic(directory / _TENSORS, blob)
    write_json_atomic(
        directory / _META,
        {
            "format": _FORMAT,
            "format_version": _FORMAT_VERSION,
            "endoservo_version": __version__,
            "backend": index.name,
            "size": index.size,
            "dim": index.dim,
            "label_dim": int(index.labels.shape[1]),
            "tensors_sha256": hashlib.sha256(blob).hexdigest(),
            "metadata": metadata,
        },
    )
    return directory


def load_index(
    path_dir: str | Path, backend: str | None = None
) -> tuple[FeatureIndex, dict[str, Any]]:
    """Read an index written by :func:`save_index` and rebuild it.

    Parameters
    ----------
    path_dir
        The index directory.
    backend
        Backend to rebuild with; the saved one by default.

    Returns
    -------
    (FeatureIndex, dict)
        The built index and the saved metadata.
    """
    directory = Path(path_dir)
    meta_path, tensors_path = directory / _META, directory / _TENSORS
    for p in (meta_path, tensors_path):
        if not p.is_file():
            raise EndoservoError(f"{p} does not exist; expected an index saved by save_index")
    record = read_format_record(
        meta_path, _FORMAT, _FORMAT_VERSION, "expected an index saved by save_index"
    )
    blob = read_bytes(tensors_path)
    if hashlib.sha256(blob).hexdigest() != record.get("tensors_sha256"):
        raise EndoservoError(
            f"{tensors_path} is corrupted or does not belong to {meta_path} (SHA-256 mismatch)"
        )
    try:
        tensors = st_load(blob)
        features, labels = tensors["features"], tensors["labels"]
    except (SafetensorError, KeyError, ValueError) as exc:
        raise EndoservoError(f"{tensors_path} is corrupted: {exc}") from None
    expected = (record.get("size"), record.get("dim"))
    if features.shape != expected or labels.shape[0] != features.shape[0]:
        raise EndoservoError(
            f"{tensors_path} holds features {features.shape} and labels {labels.shape}; "
            f"{meta_path} says {expected}"
        )
    index = make_index(backend if backend is not None else str(record.get("backend")))
    index.build(features, labels)
    metadata = record.get("metadata", {})
    return index, metadata if isinstance(metadata, dict) else {}
