"""Errors of the learning layer (TrajectoryModel, its data and its file format)."""
from __future__ import annotations

from gmmkvs_ros.errors import LearningError, StorageError

__all__ = ["ModelInputError", "NotFittedError", "ModelFileError"]


class ModelInputError(LearningError, ValueError):
    """Bad hyperparameter or data given to TrajectoryModel; the message says the fix."""


class NotFittedError(ModelInputError):
    """The model was used before fit() or load()."""


class ModelFileError(LearningError, StorageError):
    """A model file that cannot be read: missing, corrupt, wrong format or version."""
