"""Dataset: the X^b / X^r database and the four pair datasets of paper Table I.

``build_database(DatabaseConfig(...), root)`` renders (or reuses, keyed by the config's
hash) CAD silhouettes X^r and segmented endoscope masks X^b; ``paper_datasets(db)``
gives the balanced pair sets D_theta1 and D_theta2^1..3.
"""

from endoservo.dataset.database import (
    DATABASE_FORMAT,
    PAPER_THETA1_SPLITS,
    Database,
    DatabaseConfig,
    PairSet,
    build_database,
    check_splits,
    grid_values,
    in_split,
    load_database,
    paper_datasets,
)

__all__ = [
    "DATABASE_FORMAT",
    "PAPER_THETA1_SPLITS",
    "Database",
    "DatabaseConfig",
    "PairSet",
    "build_database",
    "check_splits",
    "grid_values",
    "in_split",
    "load_database",
    "paper_datasets",
]
