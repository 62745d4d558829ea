"""Bad-input matrix, ROS-free surfaces (issue 7 item 1): bags, demonstrations, k selection,
model files.

Each case asserts: the exception is the module's own error type (a GmmkvsError: a ValueError
for bad input, an OSError for an unreadable bag or model file),
its message names the problem (and the file where there is one), and nothing on disk was
changed (sha256 of every file before/after). Bags are written with rosbags' writer
(test/bad_bags.py), not with the project's, so the reader meets foreign files.
"""
from __future__ import annotations

import hashlib
import io
import json
import os
import pickle
import re
import zipfile
from pathlib import Path

import numpy as np
import pytest

from bad_bags import (
    JOINTS,
    file_digest,
    mcap_of,
    motion,
    tree_digest,
    write_joint_bag,
    write_string_bag,
)
from gmmkvs_ros.errors import GmmkvsError
from gmmkvs_ros.data import demos as demos_mod
from gmmkvs_ros.learning import kselect
from gmmkvs_ros.learning import model as model_mod
from gmmkvs_ros.learning.errors import ModelFileError
from gmmkvs_ros.robot import skill as skill_mod

# ----------------------------------------------------------------------------- bags


def _good(tmp: Path, name="good", **kw) -> Path:
    t, q = motion(**kw)
    return write_joint_bag(tmp / name, t, q)


def _corrupt(tmp):
    bag = _good(tmp, "corrupt")
    f = mcap_of(bag)
    data = bytearray(f.read_bytes())
    rng = np.random.default_rng(1)
    # scramble everything after the magic + header: records become garbage
    data[40:] = rng.integers(0, 256, len(data) - 40, dtype=np.uint8).tobytes()
    f.write_bytes(bytes(data))
    return bag


def _truncated(tmp):
    bag = _good(tmp, "truncated")
    f = mcap_of(bag)
    data = f.read_bytes()
    f.write_bytes(data[: len(data) // 3])
    return bag


def _zero_bytes(tmp):
    bag = _good(tmp, "zerobytes")
    mcap_of(bag).write_bytes(b"")
    return bag


def _no_messages(tmp):
    return write_joint_bag(tmp / "nomsgs", np.zeros(0), np.zeros((0, 6)))


def _empty_dir(tmp):
    d = tmp / "emptydir"
    d.mkdir()
    return d


def _not_a_bag(tmp):
    f = tmp / "notes.mcap"
    f.write_text("this is not an mcap file\n")
    return f


def _wrong_type(tmp):
    return write_string_bag(tmp / "wrongtype")


def _missing_topic(tmp):
    t, q = motion()
    return write_joint_bag(tmp / "missingtopic", t, q, topic="/other_joint_states")


def _with_nan(tmp):
    t, q = motion()
    q[len(q) // 2, 2] = np.nan
    return write_joint_bag(tmp / "nan", t, q)


def _with_inf(tmp):
    t, q = motion()
    q[len(q) // 3, 4] = np.inf
    return write_joint_bag(tmp / "inf", t, q)


def _joint_missing(tmp):
    t, q = motion()
    return write_joint_bag(tmp / "fivejoints", t, q[:, :5], names=JOINTS[:5])


def _wrong_names(tmp):
    t, q = motion()
    names = ("joint_1", "joint_2", "joint_3", "joint_4", "joint_5", "joint_6")
    return write_joint_bag(tmp / "wrongnames", t, q, names=names)


def _too_short(tmp):
    t, q = motion(duration=0.02, rate=100.0)  # 3 messages
    return write_joint_bag(tmp / "tooshort", t, q)


def _standing_still(tmp):
    t, q = motion(still=True)
    return write_joint_bag(tmp / "still", t, q)


# name -> (builder, regex the message must match, stage: "read" or "prepare")
BAG_CASES = {
    "corrupt_bytes": (_corrupt, r"corrupt|invalid|cannot|could not|unreadable|damaged|truncat", "read"),
    "zero_byte_mcap": (_zero_bytes, r"empty|corrupt|invalid|truncat|no message|cannot|could not", "read"),
    "no_messages": (_no_messages, r"no message|empty|0 message|none|joint_states", "read"),
    "empty_directory": (_empty_dir, r"no .*bag|not a bag|empty|no .*mcap|metadata|nothing", "read"),
    "not_an_mcap": (_not_a_bag, r"not .*bag|mcap|corrupt|invalid|cannot|unknown|unsupported|could not", "read"),
    "wrong_message_type": (_wrong_type, r"type|String|JointState", "read"),
    "missing_topic": (_missing_topic, r"/joint_states|topic", "read"),
    "nan_position": (_with_nan, r"nan|non-finite|finite|inf", "prepare"),
    "inf_position": (_with_inf, r"nan|non-finite|finite|inf", "prepare"),
    "joint_missing": (_joint_missing, r"wrist3_joint|missing", "read"),
    "wrong_joint_names": (_wrong_names, r"shoulder_joint|missing|joint name|names", "read"),
    "too_short": (_too_short, r"short|few|at least|samples|points|messages", "prepare"),
    "standing_still": (_standing_still, r"still|no motion|not move|motion|idle|stationary", "prepare"),
}


def _read_and_prepare(path: Path):
    demo = demos_mod.read_demonstration(path)
    clean, report = demos_mod.preprocess(demo)
    return demo, clean, report


@pytest.mark.parametrize("case", sorted(BAG_CASES))
def test_bad_bag_is_refused_clearly(case, tmp_path):
    build, pattern, stage = BAG_CASES[case]
    path = build(tmp_path)
    before = tree_digest(tmp_path)
    with pytest.raises(GmmkvsError) as info:
        _read_and_prepare(path)
    err = info.value
    msg = str(err)
    assert isinstance(err, demos_mod.DemoError), f"{type(err).__name__}: {msg}"
    assert re.search(pattern, msg, re.IGNORECASE), msg
    # the user must be told WHICH file: the bag folder or file name appears in the message
    assert path.name in msg, f"message does not name {path.name}: {msg}"
    assert tree_digest(tmp_path) == before, "reading a bad bag changed files on disk"


def test_truncated_bag_reads_what_is_readable_or_says_why(tmp_path):
    """A bag cut short: either a clear DemoError naming it, or the readable prefix with a note."""
    path = _truncated(tmp_path)
    full_t, _ = motion()
    before = tree_digest(tmp_path)
    try:
        demo = demos_mod.read_demonstration(path)
    except demos_mod.DemoError as err:
        assert path.name in str(err) and re.search(r"truncat|cut|corrupt|incomplete", str(err), re.I)
    else:
        assert 0 < len(demo.times) < len(full_t)
        assert np.all(np.isfinite(demo.positions))
        text = json.dumps(demo.stats, default=str).lower()
        assert re.search(r"truncat|cut|incomplete|unreadable|partial|not read", text), demo.stats
    assert tree_digest(tmp_path) == before


def test_joints_in_another_order_work(tmp_path):
    t, q = motion(seed=3)
    perm = [3, 0, 5, 1, 4, 2]
    path = write_joint_bag(tmp_path / "shuffled", t, q[:, perm], names=[JOINTS[i] for i in perm])
    demo = demos_mod.read_demonstration(path)
    assert tuple(demo.joint_names) == JOINTS
    np.testing.assert_allclose(demo.positions, q, atol=1e-12)
    ref = demos_mod.read_demonstration(write_joint_bag(tmp_path / "ordered", t, q))
    np.testing.assert_array_equal(demo.positions, ref.positions)


def test_extra_joints_are_ignored(tmp_path):
    """A gripper joint in the message (common on real robots) must not break reading."""
    t, q = motion(seed=4)
    q7 = np.hstack([q, np.full((len(q), 1), 0.02)])
    path = write_joint_bag(tmp_path / "gripper", t, q7, names=list(JOINTS) + ["gripper_joint"])
    demo = demos_mod.read_demonstration(path)
    np.testing.assert_allclose(demo.positions, q, atol=1e-12)


def test_recording_in_progress_is_not_read_as_a_demonstration(tmp_path):
    """The recorder stages bags in demo_dir/.partial: a training meanwhile must skip them."""
    for i in range(2):
        _good(tmp_path / "demos", f"demo_000{i + 1}", seed=i)
    staged = _good(tmp_path / "demos" / ".partial", "demo_0003", seed=5)
    (staged / "metadata.yaml").unlink()
    f = mcap_of(staged)
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    before = tree_digest(tmp_path)
    demos = demos_mod.read_demonstrations([tmp_path / "demos"])
    assert sorted(Path(d.source).name for d in demos) == ["demo_0001", "demo_0002"]
    assert tree_digest(tmp_path) == before


def test_one_bad_bag_in_a_folder_is_named(tmp_path):
    _good(tmp_path / "dir", "a_good")
    _corrupt(tmp_path / "dir")
    before = tree_digest(tmp_path)
    with pytest.raises(demos_mod.DemoError) as info:
        demos_mod.read_demonstrations([tmp_path / "dir"])
    assert "corrupt" in str(info.value)
    assert tree_digest(tmp_path) == before


# ---------------------------------------------------------------------- k selection


def _blobs(n=60, seed=0):
    rng = np.random.default_rng(seed)
    return np.vstack([rng.normal(c, 0.1, (n, 2)) for c in ((0, 0), (2, 0), (0, 2))])


KSEL_CASES = {
    "k_max_above_distinct_points": (dict(X=np.repeat(np.eye(3), 4, axis=0), k_max=5), r"k_max"),
    "k_max_above_n_points": (dict(X=_blobs(2), k_max=15), r"k_max"),
    "k_max_zero": (dict(X=_blobs(), k_max=0), r"k_max"),
    "theta_zero": (dict(X=_blobs(), theta=0.0), r"theta"),
    "theta_negative": (dict(X=_blobs(), theta=-1.0), r"theta"),
    "theta_nan": (dict(X=_blobs(), theta=float("nan")), r"theta"),
    "theta_inf": (dict(X=_blobs(), theta=float("inf")), r"theta"),
    "theta_text": (dict(X=_blobs(), theta="big"), r"theta"),
    "unknown_method": (dict(X=_blobs(), method="silhouette"), r"method|silhouette"),
    "nan_in_X": (dict(X=np.where(np.arange(360).reshape(180, 2) == 7, np.nan, _blobs())), r"nan|inf"),
    "one_row": (dict(X=np.zeros((1, 2)), k_max=1), r"sample|row|at least"),
    "ragged_X": (dict(X=[[0.0, 1.0], [2.0]]), r"array|shape|numeric|convert"),
}


@pytest.mark.parametrize("case", sorted(KSEL_CASES))
def test_bad_k_selection_input(case):
    kwargs, pattern = KSEL_CASES[case]
    with pytest.raises(ValueError) as info:
        kselect.select_k(**kwargs)
    assert isinstance(info.value, kselect.SelectionInputError), type(info.value)
    assert re.search(pattern, str(info.value), re.IGNORECASE), str(info.value)


# --------------------------------------------------------------------------- model


@pytest.fixture(scope="module")
def saved_model(tmp_path_factory):
    """A small valid model file (joint-like 3-D data) and its bytes."""
    d = tmp_path_factory.mktemp("model")
    rng = np.random.default_rng(0)
    pos, tim = [], []
    for i in range(3):
        x0 = rng.normal(0, 1, 3)
        t = np.linspace(0, 2, 120)
        s = t / 2
        b = 10 * s**3 - 15 * s**4 + 6 * s**5
        pos.append(x0[None, :] * (1 - b)[:, None] + rng.normal(0.0, 1e-3, (120, 3)))
        tim.append(t)
    m = model_mod.TrajectoryModel(n_components=3, random_state=0).fit(pos, tim)
    path = d / "model.json"
    m.save(path, metadata={"arm": "aubo_c5", "purpose": "bad-input test"})
    return path, path.read_bytes()


def _crafted(kind: str, good: bytes, tmp: Path, sentinel: Path) -> bytes:
    class Boom:  # pickling this would create the sentinel file when unpickled
        def __reduce__(self):
            return (os.system, (f"touch {sentinel}",))

    if kind == "pickle":
        return pickle.dumps(Boom())
    if kind == "npz_object_array":
        buf = io.BytesIO()
        np.savez(buf, weights=np.array([Boom()], dtype=object))
        return buf.getvalue()
    if kind == "zip_with_pickle":
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w") as z:
            z.writestr("data.pkl", pickle.dumps(Boom()))
        return buf.getvalue()
    if kind == "json_object_hook":  # jsonpickle / yaml-style tags must be data, never code
        doc = {"py/reduce": [{"py/function": "os.system"}, {"py/tuple": [f"touch {sentinel}"]}],
               "!!python/object/apply:os.system": [f"touch {sentinel}"]}
        return json.dumps(doc).encode()
    raise ValueError(kind)


def _load_any(good: bytes) -> tuple[str, dict]:
    """The model file as ("npz", {name: array}) or ("json", doc), whatever format it uses."""
    if good[:2] == b"PK":
        with np.load(io.BytesIO(good), allow_pickle=False) as z:
            return "npz", {k: z[k] for k in z.files}
    return "json", json.loads(good)


def _dump_any(kind: str, doc) -> bytes:
    if kind == "npz":
        buf = io.BytesIO()
        np.savez(buf, **doc)
        return buf.getvalue()
    return json.dumps(doc).encode()


def _json_entries(kind, doc):
    """(setter, parsed JSON) for every JSON document inside the file."""
    if kind == "json":
        yield (lambda new: new), doc
        return
    for k, v in doc.items():
        if v.dtype.kind == "U" and v.ndim == 0:
            try:
                parsed = json.loads(str(v))
            except ValueError:
                continue
            yield k, parsed


def _find_keys(doc, pred, path=()):
    if isinstance(doc, dict):
        for k, v in doc.items():
            if pred(k, v):
                yield path + (k,)
            yield from _find_keys(v, pred, path + (k,))


def _set(doc, keypath, value):
    for k in keypath[:-1]:
        doc = doc[k]
    doc[keypath[-1]] = value


def _other_version(good: bytes) -> bytes:
    kind, doc = _load_any(good)
    n = 0
    for key, parsed in list(_json_entries(kind, doc)):
        keys = list(_find_keys(parsed, lambda k, v: str(k).lower() in ("version", "format_version", "file_version")))
        for kp in keys:
            _set(parsed, kp, 999)
            n += 1
        if kind == "npz":
            doc[key] = np.array(json.dumps(parsed))
    assert n, "model file has no version field: cannot tell future formats apart"
    return _dump_any(kind, doc)


def _set_array(good: bytes, name: str, value) -> bytes:
    kind, doc = _load_any(good)
    if kind == "npz":
        keys = [k for k in doc if k.rstrip("_") == name]
        assert keys, f"model file has no {name}"
        for k in keys:
            doc[k] = np.asarray(value, dtype=float)
    else:
        keys = list(_find_keys(doc, lambda k, v: str(k).rstrip("_") == name))
        assert keys, f"model file has no {name}"
        for kp in keys:
            _set(doc, kp, np.asarray(value, dtype=float).tolist())
    return _dump_any(kind, doc)


def _wrong_dimension(good: bytes) -> bytes:
    return _set_array(good, "means", [[0.0, 1.0]])


def _nan_weights(good: bytes) -> bytes:
    kind, doc = _load_any(good)
    k = len(doc["weights"]) if kind == "npz" and "weights" in doc else 3
    return _set_array(good, "weights", [np.nan] * k)


MODEL_CASES = {
    "truncated": (lambda good: good[: len(good) // 2], r"truncat|corrupt|invalid|json|cannot|could not|parse"),
    "empty_file": (lambda good: b"", r"empty|truncat|corrupt|invalid|json|cannot|parse"),
    "binary_garbage": (lambda good: bytes(range(256)) * 4, r"corrupt|invalid|json|not a|cannot|decode|parse"),
    "other_version": (_other_version, r"version"),
    "wrong_dimension": (_wrong_dimension, r"shape|dimension|means|invalid|inconsistent"),
    "nan_weights": (_nan_weights, r"weight|finite|nan|invalid"),
    "json_list": (lambda good: b"[1, 2, 3]", r"not a|invalid|object|model|format"),
}


@pytest.mark.parametrize("case", sorted(MODEL_CASES))
def test_bad_model_file(case, saved_model, tmp_path):
    path, good = saved_model
    make, pattern = MODEL_CASES[case]
    bad = tmp_path / "model.json"
    bad.write_bytes(make(good))
    digest = file_digest(bad)
    with pytest.raises(GmmkvsError) as info:
        model_mod.TrajectoryModel.load(bad)
    assert isinstance(info.value, ModelFileError), f"{type(info.value).__name__}: {info.value}"
    msg = str(info.value)
    assert re.search(pattern, msg, re.IGNORECASE), msg
    assert bad.name in msg, f"message does not name the file: {msg}"
    assert file_digest(bad) == digest
    assert file_digest(path) == hashlib.sha256(good).hexdigest()


@pytest.mark.parametrize("kind", ["pickle", "npz_object_array", "zip_with_pickle", "json_object_hook"])
@pytest.mark.parametrize("suffix", [".json", ".npz"])
def test_model_file_crafted_to_run_code_does_not(kind, suffix, saved_model, tmp_path):
    _, good = saved_model
    sentinel = tmp_path / "PWNED"
    bad = tmp_path / f"model{suffix}"
    bad.write_bytes(_crafted(kind, good, tmp_path, sentinel))
    with pytest.raises(GmmkvsError) as info:
        model_mod.TrajectoryModel.load(bad)
    assert isinstance(info.value, ModelFileError), f"{type(info.value).__name__}: {info.value}"
    assert not sentinel.exists(), "loading a model file executed code"


def test_model_round_trip_is_exact(saved_model, tmp_path):
    """The control case: the good file loads, and re-saving it gives the same predictions."""
    path, good = saved_model
    m = model_mod.TrajectoryModel.load(path)
    assert m.metadata_.get("arm") == "aubo_c5"
    x = np.array([[0.3, -0.2, 0.5]])
    m.save(tmp_path / "again.json", metadata=m.metadata_)
    m2 = model_mod.TrajectoryModel.load(tmp_path / "again.json")
    np.testing.assert_array_equal(m.predict_velocity(x), m2.predict_velocity(x))


def test_model_save_failure_keeps_the_old_file(saved_model, tmp_path):
    """Saving into a folder that does not exist fails clearly and writes nothing."""
    path, good = saved_model
    m = model_mod.TrajectoryModel.load(path)
    target = tmp_path / "file_not_dir"
    target.write_text("x")
    with pytest.raises((OSError, ValueError)):
        m.save(target / "model.json")
    assert target.read_text() == "x"
    assert sorted(os.listdir(tmp_path)) == ["file_not_dir"], "a temp file was left behind"


# ------------------------------------------------------------- skill files (arm identity)


@pytest.fixture(scope="module")
def saved_skill(tmp_path_factory):
    d = tmp_path_factory.mktemp("skill")
    times, pos = [], []
    for seed in range(3):
        t, q = motion(seed=seed, duration=2.5, rate=40.0)
        times.append(t)
        pos.append(q)
    skill = skill_mod.MotionSkill(space="cartesian", n_components=3, random_state=0).fit(times, pos)
    path = d / "skill.npz"
    skill.save(path)
    return path, path.read_bytes()


def _edit_skill_meta(good: bytes, fn) -> bytes:
    kind, doc = _load_any(good)
    assert kind == "npz", "skill files are TrajectoryModel npz files"
    meta = json.loads(str(doc["metadata"]))
    fn(meta["skill"])
    doc["metadata"] = np.array(json.dumps(meta))
    return _dump_any(kind, doc)


def _other_joints(m):
    m["joint_names"] = [f"joint_{i}" for i in range(1, 7)]


def _other_skill_version(m):
    m["version"] = 999


def _other_urdf_hash(m):
    m["urdf"] = {"sha256": "0" * 64, "source": "ur5.urdf"}


def _joint_space_claim(m):
    m["space"] = "joint"  # a 3-feature Cartesian model claiming to be a joint skill


SKILL_CASES = {
    "trained_for_other_joints": (_other_joints, r"joint_1|joints"),
    "other_skill_version": (_other_skill_version, r"version"),
    "trained_for_other_urdf": (_other_urdf_hash, r"URDF|ur5"),
    "space_does_not_match_model": (_joint_space_claim, r"features|joint|space"),
}


@pytest.mark.parametrize("case", sorted(SKILL_CASES))
def test_skill_file_for_another_arm_is_refused(case, saved_skill, tmp_path):
    path, good = saved_skill
    fn, pattern = SKILL_CASES[case]
    bad = tmp_path / "skill.npz"
    bad.write_bytes(_edit_skill_meta(good, fn))
    with pytest.raises(GmmkvsError) as info:
        skill_mod.MotionSkill.load(bad)
    assert isinstance(info.value, ModelFileError), f"{type(info.value).__name__}: {info.value}"
    assert re.search(pattern, str(info.value), re.I) and bad.name in str(info.value), str(info.value)
    assert file_digest(path) == hashlib.sha256(good).hexdigest()


def test_skill_loaded_for_a_different_urdf_is_refused(saved_skill):
    """Same file, but the arm it is loaded for has another forearm length."""
    from gmmkvs_ros.data.paths import config_path

    path, _ = saved_skill
    urdf = config_path("aubo_c5.urdf").read_text().replace('xyz="0.408 0 0"', 'xyz="0.425 0 0"')
    assert 'xyz="0.425 0 0"' in urdf
    with pytest.raises(ModelFileError, match=r"URDF"):
        skill_mod.MotionSkill.load(path, urdf=urdf)
    assert skill_mod.MotionSkill.load(path).space == "cartesian"  # control: the right arm loads


def test_plain_model_file_is_not_a_skill(saved_model):
    path, _ = saved_model
    with pytest.raises(ModelFileError, match=r"MotionSkill"):
        skill_mod.MotionSkill.load(path)
