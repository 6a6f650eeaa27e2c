"""Lightning callbacks shared by the segmentation, place-recognition and fusion tasks."""

from semloc.callbacks.epoch_timer import EpochTimer
from semloc.callbacks.retrieval_validation import RetrievalValidation

__all__ = ["EpochTimer", "RetrievalValidation"]
