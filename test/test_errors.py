"""gmmkvs_ros/errors.py: every package exception is a GmmkvsError of its layer; I/O errors
are OSErrors and never ValueErrors; bad-input errors stay ValueErrors (sklearn convention).

The classes are found by importing every module of the package, so a new exception that
skips the hierarchy fails here, named.
"""
from __future__ import annotations

import importlib
import inspect
import pkgutil

import pytest

import gmmkvs_ros
from gmmkvs_ros import errors

LAYER_BASE = {
    "data": errors.DataError,
    "learning": errors.LearningError,
    "robot": errors.RobotError,
    "app": errors.AppError,
    "ros": errors.RosError,
    "experiments": errors.ExperimentsError,
    "cli": errors.CliError,
}
#: A file that cannot be read or written: OSError, not ValueError.
IO_ERRORS = {"BagError", "BagWriteError", "ModelFileError"}
#: Not bad input either: a controller that did not take the trajectory, a demo run that failed.
RUNTIME_ERRORS = {"ExecutionError", "DemoFailed", "WorkerCrashed"}


def _package_exceptions() -> dict[str, type]:
    found: dict[str, type] = {}
    for info in pkgutil.walk_packages(gmmkvs_ros.__path__, prefix="gmmkvs_ros."):
        if info.name.endswith("__main__"):
            continue
        module = importlib.import_module(info.name)
        for name, obj in vars(module).items():
            if (inspect.isclass(obj) and issubclass(obj, Exception)
                    and not issubclass(obj, Warning) and obj.__module__ == module.__name__
                    and not name.startswith("_")):
                found[f"{module.__name__}.{name}"] = obj
    return found


EXCEPTIONS = _package_exceptions()


def test_the_package_defines_its_exceptions():
    names = {q.rsplit(".", 1)[1] for q in EXCEPTIONS}
    assert {"BagError", "DemoError", "ModelInputError", "PlanningError", "ParameterError",
            "TrainingError", "ReplayError"} <= names
    assert len(names) == len(EXCEPTIONS), "an exception class name is defined twice"


@pytest.mark.parametrize("qualname", sorted(EXCEPTIONS))
def test_every_exception_is_a_gmmkvs_error_of_its_layer(qualname):
    cls = EXCEPTIONS[qualname]
    assert issubclass(cls, errors.GmmkvsError)
    layer = qualname.split(".")[1]
    if layer != "errors":
        assert issubclass(cls, LAYER_BASE[layer]), f"{qualname} is not a {LAYER_BASE[layer].__name__}"
    name = qualname.rsplit(".", 1)[1]
    if name in IO_ERRORS:
        assert issubclass(cls, errors.StorageError) and issubclass(cls, OSError)
    if issubclass(cls, (errors.StorageError, OSError)):
        assert not issubclass(cls, ValueError), f"{qualname}: an I/O error must not be a ValueError"
    elif layer != "errors" and name not in RUNTIME_ERRORS:
        assert issubclass(cls, ValueError), f"{qualname}: bad input keeps ValueError"


def test_io_errors_carry_their_message_as_oserror():
    from gmmkvs_ros.data.bag_metadata import BagWriteError
    from gmmkvs_ros.learning.errors import ModelFileError

    for cls in (BagWriteError, ModelFileError):
        err = cls("/x/y: cannot be read")
        assert str(err) == "/x/y: cannot be read" and err.errno is None
        with pytest.raises(errors.GmmkvsError):
            raise err
        try:
            raise err
        except ValueError:  # pragma: no cover - the failure this test exists for
            pytest.fail(f"{cls.__name__} was caught as a ValueError")
        except OSError:
            pass


def test_unreadable_files_raise_storage_errors(tmp_path):
    from gmmkvs_ros.data.demos import read_demonstration
    from gmmkvs_ros.learning.model import TrajectoryModel

    junk = tmp_path / "model.npz"
    junk.write_bytes(b"PK\x03\x04 not a zip")
    with pytest.raises(errors.StorageError) as info:
        TrajectoryModel.load(junk)
    assert not isinstance(info.value, ValueError)
    with pytest.raises(errors.GmmkvsError):
        read_demonstration(tmp_path / "no_such_bag")
