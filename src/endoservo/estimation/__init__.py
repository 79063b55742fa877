"""Estimation: the four-network pose estimator of paper §II-C (Fig. 6).

``train_estimator(db, ...)`` trains N_theta1 and N_theta2^1..3 on the Table I datasets;
``FourNetworkEstimator.estimate(frame)`` returns a :class:`PoseEstimate`;
``save`` / ``FourNetworkEstimator.load`` store it as safetensors + JSON, and
``saved_sha256`` reads the hashes of a saved one, and ``write_reference_distances`` adds
the match-distance scale to a record saved before it had one.
"""

from endoservo.estimation.estimator import (
    ESTIMATOR_FORMAT,
    FourNetworkEstimator,
    PoseEstimate,
    saved_sha256,
    train_estimator,
    write_reference_distances,
)

__all__ = [
    "ESTIMATOR_FORMAT",
    "FourNetworkEstimator",
    "PoseEstimate",
    "saved_sha256",
    "train_estimator",
    "write_reference_distances",
]
