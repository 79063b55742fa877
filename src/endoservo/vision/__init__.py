"""Vision: instrument segmentation (the paper's classical pipeline, §II-C-a, Fig. 3).

``segment(frame, config) -> mask`` takes an (H, W, 3) uint8 RGB frame and returns an
(H, W) bool mask of the instrument; ``segment_stages`` also returns the intermediate
images of Fig. 3; ``iou`` scores a mask against ground truth; ``read_frame`` reads a frame
from an image file.
"""

from endoservo.vision.segmentation import (
    SegmentationConfig,
    SegmentationStages,
    iou,
    read_frame,
    segment,
    segment_stages,
)

__all__ = [
    "SegmentationConfig",
    "SegmentationStages",
    "iou",
    "read_frame",
    "segment",
    "segment_stages",
]
