"""The package's error hierarchy: one base, one base per layer, I/O apart from bad input.

Every exception the package raises for a reason the user can act on derives from
:class:`GmmkvsError`, through the base of the layer that raises it::

    GmmkvsError
    ├── DataError         data/        (bags, demonstrations, demo store)
    ├── LearningError     learning/    (k selection, GMM/GMR, stability, model files)
    ├── RobotError        robot/       (kinematics, collision, timing, planning)
    ├── RosError          ros/         (node parameters, generation, training requests)
    ├── ExperimentsError  experiments/ (paper and arm experiments, metrics, samples)
    ├── CliError          cli/
    └── StorageError      (also an OSError) a file could not be read or written

Each concrete class is defined once, in its own layer's module (e.g.
``gmmkvs_ros.data.bag_metadata.BagError``), and adds a second base that says what kind of
failure it is:

* bad input (a value, array or demonstration the caller passed) also derives from
  ``ValueError``, as scikit-learn's estimators do, so ``except ValueError`` callers keep
  working;
* I/O failures (a bag or model file unreadable, corrupt or partly written) derive from
  :class:`StorageError`, an ``OSError`` and never a ``ValueError``: a corrupt file is not
  a wrong argument, and ``except (OSError, ...)`` already handles unreadable files.

Catch :class:`GmmkvsError` to handle "anything the package explains"; keep catching
``ValueError`` where numpy / scikit-learn raise it.

This module imports nothing, so every layer may import it.
"""
from __future__ import annotations

__all__ = [
    "GmmkvsError",
    "DataError",
    "LearningError",
    "RobotError",
    "RosError",
    "ExperimentsError",
    "CliError",
    "StorageError",
]


class GmmkvsError(Exception):
    """Base of every gmmkvs_ros error; the message says what happened and what to do."""


class DataError(GmmkvsError):
    """Data layer: bags, demonstrations and the demo store."""


class LearningError(GmmkvsError):
    """Learning layer: k selection, mixtures, GMR, stabilisation, model files."""


class RobotError(GmmkvsError):
    """Robot layer: kinematics, collision, timing, joint states and motion planning."""


class RosError(GmmkvsError):
    """ROS adapter layer: node parameters, conversions, generation and training requests."""


class AppError(GmmkvsError):
    """Application layer: the training pipeline and its worker process."""


class ExperimentsError(GmmkvsError):
    """Experiments layer: the paper's and the arm's evaluations, metrics and samples."""


class CliError(GmmkvsError):
    """The offline ``gmmkvs`` command."""


class StorageError(GmmkvsError, OSError):
    """A file could not be read or written: unreadable, corrupt, truncated, partly written.

    An ``OSError`` (the message is its only argument, ``errno`` is None), never a
    ``ValueError``.
    """
