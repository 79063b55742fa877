"""Embedding: the siamese CNN (paper §II-C-c, Fig. 5), its loss, training and files.

``SiameseNet`` maps a (B, 1, S, S) mask batch to (B, D) features with one shared
``Branch``; ``contrastive_loss`` + ``l2_penalty`` are Eq. 13-15; ``train_siamese`` trains
it resumably; ``save_model`` / ``load_model`` store it as safetensors + JSON; and
``embed_masks`` turns bool masks into float32 features for retrieval.
"""

from endoservo.embedding.checkpoint import (
    WeightsMismatchError,
    load_model,
    save_model,
    saved_weights_sha256,
)
from endoservo.embedding.loss import ContrastiveLoss, contrastive_loss, l2_penalty, pair_distance
from endoservo.embedding.model import (
    Branch,
    SiameseConfig,
    SiameseNet,
    architecture_hash,
    embed_masks,
    masks_to_tensor,
)
from endoservo.embedding.train import EpochInfo, TrainConfig, TrainResult, train_siamese

__all__ = [
    "Branch",
    "ContrastiveLoss",
    "EpochInfo",
    "SiameseConfig",
    "SiameseNet",
    "TrainConfig",
    "TrainResult",
    "WeightsMismatchError",
    "architecture_hash",
    "contrastive_loss",
    "embed_masks",
    "l2_penalty",
    "load_model",
    "masks_to_tensor",
    "pair_distance",
    "save_model",
    "saved_weights_sha256",
    "train_siamese",
]
