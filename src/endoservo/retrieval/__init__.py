"""Retrieval: the feature database and exact nearest-neighbour search (paper Eq. 17).

Backends ``kdtree`` (the paper's k-d tree, scipy), ``brute`` (NumPy) and, when the
optional package is installed, ``faiss`` share one interface (:class:`FeatureIndex`):
``make_index(name).build(features, labels).query(q, k)`` returns a
:class:`SearchResult`, identical across backends.
"""

from endoservo.retrieval.search import (
    BruteForceIndex,
    FaissIndex,
    FeatureIndex,
    KDTreeIndex,
    SearchResult,
    available_backends,
    load_index,
    make_index,
    save_index,
)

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
