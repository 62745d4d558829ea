"""The versioned file format of a fitted TrajectoryModel: write, read, validate.

A model file is an npz archive without pickles: a JSON header (format, version,
hyperparameters, fitted scalars, the k selection, the stabiliser's scalars), JSON user
metadata, and float arrays (weights, means, covariances, target, stabilizer_P). Writes
are atomic (:func:`gmmkvs_ros.data.fileio.atomic_path`); a reader refuses anything it
cannot prove to be a consistent model (wrong format or version, shapes, non-finite or
non-symmetric entries, a zip bomb) with a :class:`ModelFileError` that names the fix.
"""
from __future__ import annotations

import io
import json
import numbers
import os
import zipfile
from typing import Any, Sequence

import numpy as np

from gmmkvs_ros.data.fileio import atomic_path, read_regular_file
from gmmkvs_ros.learning.errors import ModelFileError
from gmmkvs_ros.learning.gmr import GMRError
from gmmkvs_ros.learning.kselect import KSelection
from gmmkvs_ros.learning.stability import Stabilizer, StabilityError

__all__ = ["write_model", "read_model", "FILE_FORMAT", "FILE_VERSION",
           "MAX_FILE_BYTES", "MAX_ENTRIES", "MAX_UNCOMPRESSED_BYTES"]

FILE_FORMAT = "gmmkvs_ros.TrajectoryModel"
#: 2 adds mode="phase" and the theta_divisor / offset_blend hyperparameters; version-1
#: files (state / time modes) still load, with those at their defaults.
FILE_VERSION = 2
_READABLE_VERSIONS = (1, 2)
#: Limits on a model file a reader accepts (a real model is a few kB to a few MB): the
#: file itself, its number of npz entries and their decompressed total. A zip bomb or a
#: planted file is refused before it can exhaust memory or stall a node.
MAX_FILE_BYTES = 64 << 20
MAX_ENTRIES = 64
MAX_UNCOMPRESSED_BYTES = 256 << 20
_REQUIRED = ("header", "metadata", "weights", "means", "covariances", "target")


def _is_int(v: Any) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def _check_npz_size(infos: Sequence[zipfile.ZipInfo]) -> None:
    """Refuse an npz whose entries are too many or decompress to too much (a zip bomb)."""
    if len(infos) > MAX_ENTRIES:
        raise ModelFileError(f"{len(infos)} entries (a model has at most {MAX_ENTRIES}); "
                             "this is not a model file")
    total = sum(i.file_size for i in infos)
    if total > MAX_UNCOMPRESSED_BYTES:
        raise ModelFileError(f"entries decompress to {total} bytes (more than the "
                             f"{MAX_UNCOMPRESSED_BYTES} accepted); this is not a model file")


def _refuse_constant(name: str) -> float:
    """json.loads hook: NaN/Infinity in a model file (save() never writes them) is refused,
    whatever the model's mode or stabilize setting."""
    raise ModelFileError(f"header or metadata holds {name}; the file is corrupt, retrain the model")


# --------------------------------------------------------------------------- write


def write_model(model, path: str | os.PathLike, meta_json: str) -> None:
    """Write a fitted model atomically.

    Parameters
    ----------
    model : TrajectoryModel
        Fitted.
    path : path-like
    meta_json : str
        The user metadata, already serialised (``TrajectoryModel.save`` checks it).
    """
    st = model.stabilizer_
    header = {
        "format": FILE_FORMAT,
        "version": FILE_VERSION,
        "params": model.get_params(),
        "mode": model.mode,
        "n_components_": model.n_components_,
        "n_features_in_": model.n_features_in_,
        "duration_": model.duration_,
        "converged_": model.converged_,
        "n_samples_": model.n_samples_,
        "n_demonstrations_": model.n_demonstrations_,
        "selection": None if model.selection_ is None else model.selection_.to_dict(),
        "stabilizer": None if st is None else {
            "gamma": st.gamma, "kappa": st.kappa, "logp_in": st.logp_in,
            "logp_out": st.logp_out, "r_target": st.r_target,
        },
    }
    arrays = {
        "header": np.array(json.dumps(header, allow_nan=False)),
        "metadata": np.array(meta_json),
        "weights": model.weights_,
        "means": model.means_,
        "covariances": model.covariances_,
        "target": model.target_,
    }
    if st is not None:
        arrays["stabilizer_P"] = st.P
    with atomic_path(path, suffix=".npz") as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)


# --------------------------------------------------------------------------- read


def read_model(cls, path: str | os.PathLike):
    """Read a file written by :func:`write_model`; never unpickles.

    Parameters
    ----------
    cls : type
        TrajectoryModel (or a subclass) to construct.
    path : path-like

    Raises
    ------
    ModelFileError
        Missing/unreadable file, not a model file, unsupported version, or
        inconsistent / non-finite contents.
    """
    path = os.fspath(path)
    try:
        # Regular files only, never blocking (a FIFO would hang the caller) and bounded.
        raw = read_regular_file(path, MAX_FILE_BYTES)
        with np.load(io.BytesIO(raw), allow_pickle=False) as npz:
            _check_npz_size(npz.zip.infolist())
            data = {name: npz[name] for name in npz.files}
    except FileNotFoundError as err:
        raise ModelFileError(f"{path}: no such model file; train one first (gmmkvs train)") from err
    except MemoryError as err:  # an npy header claiming a huge array
        raise ModelFileError(f"{path}: not a readable model file (an entry claims more "
                             f"memory than is available: {err}); retrain the model") from err
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as err:
        raise ModelFileError(
            f"{path}: not a readable model file ({err}); re-save or retrain the model"
        ) from err
    try:
        return _from_arrays(cls, data)
    except ModelFileError as err:
        raise ModelFileError(f"{path}: {err}") from None
    except (KeyError, TypeError, ValueError, AttributeError) as err:
        raise ModelFileError(f"{path}: inconsistent model file ({err}); retrain the model") from err


def _read_header(data: dict[str, np.ndarray]) -> tuple[dict, dict, int]:
    """(header, metadata, version) after the format and version checks."""
    for key in _REQUIRED:
        if key not in data:
            raise ModelFileError(f"missing entry {key!r}; this is not a {FILE_FORMAT} file")
    if data["header"].dtype.kind != "U" or data["header"].ndim != 0:
        raise ModelFileError("header entry is not a JSON string")
    header = json.loads(str(data["header"]), parse_constant=_refuse_constant)
    if not isinstance(header, dict) or header.get("format") != FILE_FORMAT:
        raise ModelFileError(f"not a {FILE_FORMAT} file")
    version = header.get("version")
    if version not in _READABLE_VERSIONS:
        raise ModelFileError(
            f"file version {version!r} is not supported (this code reads versions "
            f"{', '.join(map(str, _READABLE_VERSIONS))}); retrain the model with this "
            "version of gmmkvs_ros"
        )
    metadata = json.loads(str(data["metadata"]), parse_constant=_refuse_constant)
    if not isinstance(metadata, dict):
        raise ModelFileError("metadata entry is not a JSON object")
    return header, metadata, version


def _check_arrays(data: dict[str, np.ndarray], k: int, d: int, D: int) -> None:
    """Shapes, dtypes, finiteness, symmetric covariances and normalised weights."""
    expect = {"weights": (k,), "means": (k, D), "covariances": (k, D, D), "target": (d,)}
    for key, shape in expect.items():
        arr = data[key]
        if arr.dtype.kind != "f" or arr.shape != shape:
            raise ModelFileError(f"entry {key!r} has shape {arr.shape} / dtype {arr.dtype}, expected {shape} float")
        if not np.all(np.isfinite(arr)):
            raise ModelFileError(f"entry {key!r} contains NaN or inf")
    cov = data["covariances"]
    scale = np.abs(cov).max(axis=(1, 2), keepdims=True)  # rounding is relative to it
    if np.any(np.abs(cov - np.swapaxes(cov, 1, 2)) > 1e-9 * scale):
        raise ModelFileError("entry 'covariances' holds non-symmetric matrices")
    w = data["weights"]
    if np.any(w <= 0) or abs(w.sum() - 1.0) > 1e-6:
        raise ModelFileError("weights must be positive and sum to 1")


def _read_stabilizer(st: dict | None, data: dict[str, np.ndarray], target: np.ndarray,
                     d: int) -> Stabilizer | None:
    if st is None:
        return None
    if "stabilizer_P" not in data or data["stabilizer_P"].shape != (d, d) \
            or data["stabilizer_P"].dtype.kind != "f":
        raise ModelFileError("stabilizer_P missing or of wrong shape")
    try:
        return Stabilizer(
            target=target, P=data["stabilizer_P"].astype(float),
            gamma=float(st["gamma"]), kappa=float(st["kappa"]),
            logp_in=float(st["logp_in"]), logp_out=float(st["logp_out"]),
            r_target=float(st["r_target"]))
    except StabilityError as err:
        raise ModelFileError(str(err)) from err


def _from_arrays(cls, data: dict[str, np.ndarray]):
    header, metadata, version = _read_header(data)
    params = header["params"]
    if not isinstance(params, dict) or set(params) - set(cls._PARAMS):
        raise ModelFileError("unknown hyperparameters in header")
    if version == 1 and params.get("mode") not in ("state", "time"):
        raise ModelFileError(f"version-1 file with mode {params.get('mode')!r}")
    model = cls(**params)
    model._validate_params()
    d = header["n_features_in_"]
    k = header["n_components_"]
    if not (_is_int(d) and d >= 1 and _is_int(k) and k >= 1):
        raise ModelFileError("n_features_in_ / n_components_ must be positive integers")
    _check_arrays(data, k, d, 2 * d if model.mode == "state" else d + 1)  # time / phase: [t or s, x]
    model.n_components_ = int(k)
    model.n_features_in_ = int(d)
    model.weights_ = data["weights"].astype(float)
    model.means_ = data["means"].astype(float)
    model.covariances_ = data["covariances"].astype(float)
    model.target_ = data["target"].astype(float)
    model.duration_ = float(header["duration_"])
    model.converged_ = bool(header["converged_"])
    model.n_samples_ = int(header["n_samples_"])
    model.n_demonstrations_ = int(header["n_demonstrations_"])
    sel = header.get("selection")
    model.selection_ = None if sel is None else KSelection.from_dict(sel)
    model.stabilizer_ = _read_stabilizer(header.get("stabilizer"), data, model.target_, int(d))
    if model.stabilizer_ is None and model.mode == "state" and model.stabilize:
        raise ModelFileError("stabilize=True but the file holds no stabiliser")
    try:
        model._build()
    except GMRError as err:
        raise ModelFileError(str(err)) from err
    model.metadata_ = metadata
    return model
