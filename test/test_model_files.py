"""Bad model files: every case is refused by the loader itself, for its own reason
(issue 15, Deliver 4), for stabilised, unstabilised and time-mode models.

Each case names the message it must produce (``pytest.raises(match=...)``) and the
message names the file. A case refused for another reason (e.g. a NaN target caught by
the stabiliser instead of the loader's finiteness check) fails here.
"""
from __future__ import annotations

import json
import re
import zipfile

import numpy as np
import pytest

from gmmkvs_ros.learning.errors import ModelFileError
from gmmkvs_ros.learning.model import TrajectoryModel
from gmmkvs_ros.learning.model_file import FILE_VERSION
from test_model import demos

KINDS = ["state-stabilized", "state-unstabilized", "time"]


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """One good file per kind of model: {kind: (path, model)}."""
    out = {}
    top = tmp_path_factory.mktemp("models")
    P, T = demos()
    for kind in KINDS:
        if kind == "time":
            t = np.linspace(0, 1, 100)
            m = TrajectoryModel(n_components=3, mode="time", random_state=0).fit(
                [np.column_stack([t**2, np.sin(t)]) + 0.01 * i for i in range(3)], [t] * 3)
        else:
            m = TrajectoryModel(k_max=6, stabilize=kind == "state-stabilized", random_state=0).fit(P, T)
        path = top / f"{kind}.npz"
        m.save(path)
        out[kind] = (path, m)
    return out


def _arrays(path):
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _save(dst, data):
    with open(dst, "wb") as fh:
        np.savez(fh, **data)


def _header(fn):
    def change(d):
        h = json.loads(str(d["header"]))
        fn(h)
        d["header"] = np.array(json.dumps(h))  # allow_nan: json.dumps writes NaN / Infinity
    return change


def _set(**entries):
    return lambda d: d.update(entries)


def _with(key, fn):
    return lambda d: d.update({key: fn(d[key])})


def _poke(value, index=0):
    def f(a):
        a = a.copy()
        a.reshape(-1)[index] = value
        return a
    return f


# name: (change of the arrays, or a function writing the file; match; kinds it applies to)
ALL = tuple(KINDS)
STATE = ("state-stabilized", "state-unstabilized")
CASES = {
    "nan_target": (_with("target", _poke(np.nan)), r"entry 'target' contains NaN or inf$", ALL),
    "inf_target": (_with("target", _poke(-np.inf, 1)), r"entry 'target' contains NaN or inf", ALL),
    "nan_means": (_with("means", _poke(np.nan, 3)), r"entry 'means' contains NaN or inf", ALL),
    "inf_covariances": (_with("covariances", _poke(np.inf, 4)),
                        r"entry 'covariances' contains NaN or inf", ALL),
    "nan_weights": (_with("weights", _poke(np.nan)), r"entry 'weights' contains NaN or inf", ALL),
    "weights_sum": (_with("weights", lambda w: w * 2), r"weights must be positive and sum to 1$", ALL),
    "weights_negative": (_with("weights", lambda w: np.r_[-w[0], w[1:] + 2 * w[0] / max(len(w) - 1, 1)]),
                         r"weights must be positive and sum to 1$", ALL),
    "not_positive_definite": (_with("covariances", lambda c: -c),
                              r"component 0: input covariance is not positive definite", ALL),
    "means_shape": (_with("means", lambda a: a[:, :-1]), r"entry 'means' has shape", ALL),
    "target_dtype": (_with("target", lambda a: a.astype(np.int64)), r"entry 'target' has shape .* expected", ALL),
    "missing_weights": (lambda d: d.pop("weights"), r"missing entry 'weights'", ALL),
    "missing_header": (lambda d: d.pop("header"), r"missing entry 'header'", ALL),
    "header_not_text": (_set(header=np.zeros(3)), r"header entry is not a JSON string$", ALL),
    "header_not_scalar": (_with("header", lambda h: h.reshape(1)), r"header entry is not a JSON string$",
                          ALL),
    "header_not_json": (_set(header=np.array("{nope")), r"inconsistent model file", ALL),
    "metadata_not_object": (_set(metadata=np.array("[1, 2]")), r"metadata entry is not a JSON object$", ALL),
    "metadata_nan": (_set(metadata=np.array('{"x": NaN}')),
                     r"header or metadata holds NaN; the file is corrupt, retrain the model$", ALL),
    "version": (_header(lambda h: h.update(version=FILE_VERSION + 98)),
                rf"file version {FILE_VERSION + 98} is not supported \(this code reads versions "
                r"1, 2\); retrain the model with this version of gmmkvs_ros$", ALL),
    "version1_phase": (_header(lambda h: (h.update(version=1), h["params"].update(mode="phase"))),
                       r"version-1 file with mode 'phase'$", ("time",)),
    "format": (_header(lambda h: h.update(format="other")), r"not a gmmkvs_ros.TrajectoryModel file", ALL),
    "unknown_param": (_header(lambda h: h["params"].update(evil=1)), r"unknown hyperparameters in header$", ALL),
    "bad_mode": (_header(lambda h: h["params"].update(mode="x")), r"mode='x' is not valid", ALL),
    "nan_reg_covar": (_header(lambda h: h["params"].update(reg_covar=float("nan"))), r"header or metadata holds NaN; the file is corrupt, retrain the model$", ALL),
    "zero_components": (_header(lambda h: h.update(n_components_=0)), r"n_features_in_ / n_components_ must be positive integers$", ALL),
    "nan_duration": (_header(lambda h: h.update(duration_=float("nan"))), r"header or metadata holds NaN; the file is corrupt, retrain the model$", ALL),
    "inf_duration": (_header(lambda h: h.update(duration_=float("inf"))), r"header or metadata holds Infinity; the file is corrupt, retrain the model$", ALL),
    "nan_in_selection": (_header(lambda h: h["selection"].update(theta=float("nan"))), r"header or metadata holds NaN; the file is corrupt, retrain the model$",
                         STATE),
    "stabilizer_P_indefinite": (_set(stabilizer_P=-np.eye(2)), r"stabiliser P must be positive definite$", ("state-stabilized",)),
    "stabilizer_P_nan": (_set(stabilizer_P=np.full((2, 2), np.nan)),
                         r"stabiliser parameters contain NaN or inf$", ("state-stabilized",)),
    "stabilizer_P_shape": (_set(stabilizer_P=np.eye(3)), r"stabilizer_P missing or of wrong shape$",
                           ("state-stabilized",)),
    "stabilizer_P_missing": (lambda d: d.pop("stabilizer_P"), r"stabilizer_P missing or of wrong shape$", ("state-stabilized",)),
    "stabilizer_gamma_inf": (_header(lambda h: h["stabilizer"].update(gamma=float("inf"))),
                             r"header or metadata holds Infinity; the file is corrupt, retrain the model$", ("state-stabilized",)),
    "stabilizer_header_missing": (_header(lambda h: h.update(stabilizer=None)),
                                  r"stabilize=True but the file holds no stabiliser$", ("state-stabilized",)),
}
FILE_CASES = {
    "missing": (None, r"no such model file"),
    "text": (lambda p, good: p.write_text("hello"), r"not a readable model file"),
    "truncated": (lambda p, good: p.write_bytes(good.read_bytes()[:300]), r"not a readable model file"),
    "pickled_object": (lambda p, good: _save(p, {**_arrays(good), "header": np.array([{"a": 1}], dtype=object)}),
                       r"not a readable model file"),
    "zip_without_entries": (lambda p, good: zipfile.ZipFile(p, "w").close(), r"missing entry"),
}


def _params():
    for name, (_c, _m, kinds) in CASES.items():
        for kind in kinds:
            yield pytest.param(name, kind, id=f"{name}-{kind}")


@pytest.mark.parametrize("case, kind", list(_params()))
def test_bad_model_file_refused_for_its_reason(saved, tmp_path, case, kind):
    good, _model = saved[kind]
    change, match, _ = CASES[case]
    data = _arrays(good)
    change(data)
    bad = tmp_path / "bad.npz"
    _save(bad, data)
    with pytest.raises(ModelFileError) as info:
        TrajectoryModel.load(bad)
    # the reason follows the path directly (a pattern ending in $ is the whole reason)
    assert re.match(re.escape(f"{bad}: ") + f"(inconsistent model file \\()?{match}",
                    str(info.value)), info.value
    assert isinstance(info.value, OSError) and not isinstance(info.value, ValueError)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("case", sorted(FILE_CASES))
def test_unreadable_model_file_refused_for_its_reason(saved, tmp_path, case, kind):
    good, _ = saved[kind]
    make, match = FILE_CASES[case]
    bad = tmp_path / "bad.npz"
    if make is not None:
        make(bad, good)
    with pytest.raises(ModelFileError, match=match) as info:
        TrajectoryModel.load(bad)
    assert str(bad) in str(info.value)


@pytest.mark.parametrize("kind", KINDS)
def test_good_files_load_identically(saved, kind):
    """Control: the unmodified file loads, so every refusal above is the change's doing."""
    path, m = saved[kind]
    m2 = TrajectoryModel.load(path)
    assert m2.get_params() == m.get_params()
    for a in ("weights_", "means_", "covariances_", "target_"):
        np.testing.assert_array_equal(getattr(m2, a), getattr(m, a))
    assert (m2.n_components_, m2.n_features_in_) == (m.n_components_, m.n_features_in_)
    assert type(m2.n_components_) is int and m2.n_components_ == len(m.weights_)
    assert (m2.converged_, m2.n_demonstrations_) == (m.converged_, m.n_demonstrations_)
    assert type(m2.converged_) is bool and type(m2.n_demonstrations_) is int
    assert (m2.stabilizer_ is None) == (kind != "state-stabilized")


@pytest.mark.parametrize("kind", KINDS)
def test_a_version_1_file_loads_with_the_new_hyperparameters_at_their_defaults(saved, tmp_path, kind):
    """Version-1 files (before mode="phase") held no theta_divisor / offset_blend: they load,
    with those at their defaults, and the mixture is the saved one."""
    path, m = saved[kind]
    data = _arrays(path)

    def to_v1(h):
        h["version"] = 1
        for name in ("theta_divisor", "offset_blend"):
            h["params"].pop(name, None)

    _header(to_v1)(data)
    _save(tmp_path / "v1.npz", data)
    m1 = TrajectoryModel.load(tmp_path / "v1.npz")
    defaults = TrajectoryModel().get_params()
    assert (m1.theta_divisor, m1.offset_blend) == (defaults["theta_divisor"], defaults["offset_blend"])
    assert m1.mode == m.mode
    for a in ("weights_", "means_", "covariances_", "target_"):
        np.testing.assert_array_equal(getattr(m1, a), getattr(m, a))
    assert (m1.stabilizer_ is None) == (kind != "state-stabilized")


def test_a_one_component_model_loads(tmp_path):
    """k = 1 is the smallest valid mixture: the loader's bound is >= 1, not > 1."""
    P, T = demos()
    m = TrajectoryModel(n_components=1, random_state=0).fit(P, T)
    m.save(tmp_path / "one.npz")
    m2 = TrajectoryModel.load(tmp_path / "one.npz")
    assert m2.n_components_ == 1
    np.testing.assert_array_equal(m2.means_, m.means_)


def test_unstabilised_nan_target_is_refused_by_the_loader_not_later(saved, tmp_path):
    """stabilize=False: nothing downstream looks at the target before a rollout, so only
    the loader's own finiteness check stands between a NaN file and the arm."""
    good, m = saved["state-unstabilized"]
    assert m.stabilize is False and m.stabilizer_ is None
    data = _arrays(good)
    data["target"] = np.array([np.nan, 0.0])
    bad = tmp_path / "nan.npz"
    _save(bad, data)
    with pytest.raises(ModelFileError, match=re.escape("entry 'target' contains NaN or inf")):
        TrajectoryModel.load(bad)



@pytest.mark.parametrize("kind", KINDS)
def test_covariance_symmetry_is_checked_relative_to_its_size(saved, tmp_path, kind):
    """Rounding-size asymmetry (1e-12 of the largest entry) loads; 1e-6 is refused."""
    good, _m = saved[kind]
    for rel, ok in ((1e-12, True), (1e-6, False)):
        data = _arrays(good)
        cov = data["covariances"].copy()
        cov[0, 0, 1] += rel * np.abs(cov[0]).max()
        data["covariances"] = cov
        bad = tmp_path / f"sym{rel}.npz"
        _save(bad, data)
        if ok:
            TrajectoryModel.load(bad)
            continue
        with pytest.raises(ModelFileError,
                           match=re.escape(f"{bad}: entry 'covariances' holds non-symmetric matrices")
                           + "$"):
            TrajectoryModel.load(bad)


def test_decompressed_size_limit_is_exact(saved, tmp_path, monkeypatch):
    """A file decompressing to exactly the limit loads; one byte over is refused, with the sizes."""
    from gmmkvs_ros.learning import model_file

    good, _ = saved["time"]
    with zipfile.ZipFile(good) as z:
        total = sum(i.file_size for i in z.infolist())
    monkeypatch.setattr(model_file, "MAX_UNCOMPRESSED_BYTES", total)
    TrajectoryModel.load(good)
    monkeypatch.setattr(model_file, "MAX_UNCOMPRESSED_BYTES", total - 1)
    with pytest.raises(ModelFileError) as info:
        TrajectoryModel.load(good)
    assert str(info.value) == (
        f"{good}: not a readable model file (entries decompress to {total} bytes (more than "
        f"the {total - 1} accepted); this is not a model file); re-save or retrain the model")
