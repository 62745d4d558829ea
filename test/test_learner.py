"""learner: the training function (no graph) and the node over a real rclpy graph.

Graph tests run the learner as its own process on a private ROS_DOMAIN_ID (loopback only)
and talk to it through a probe node; waits are bounded and condition-based.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest

import rosgraph as rg
from bad_bags import write_corrupt_bag, write_demo_folder

from gmmkvs_ros.errors import GmmkvsError
from gmmkvs_ros.ros.nodes.learner import LearnerConfig, LearnerConfigError, train

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_demo_folder(tmp_path_factory.mktemp("learner_demos"), 5, noise_seed=5)


@pytest.fixture(scope="module")
def corrupt_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_corrupt_bag(tmp_path_factory.mktemp("learner_corrupt") / "corrupt", seed=77)


# ----------------------------------------------------------------------------- no graph
@pytest.mark.parametrize("field,value,fragment", [
    ("theta", "0", "theta"),
    ("theta", "-2", "theta"),
    ("theta", "nan", "theta"),
    ("theta", "big", "theta"),
    ("k_method", "silhouette", "k_method"),
    ("space", "polar", "space"),
    ("k_max", 0, "k_max"),
    ("model_path", " ", "model_path"),
    ("tool_offset", (0.0, 0.0, 5.0), "tool_offset"),
])
def test_config_rejects_bad_values_naming_them(field, value, fragment):
    with pytest.raises(LearnerConfigError, match=fragment):
        LearnerConfig(**{field: value}).validate()


def test_config_accepts_auto_and_numeric_theta():
    assert LearnerConfig(theta="auto").validate()
    assert LearnerConfig(theta="0.25").validate()


def test_train_writes_model_and_plots_atomically(demo_dir, tmp_path):
    from gmmkvs_ros.robot.skill import MotionSkill

    model = tmp_path / "model" / "skill.json"
    cfg = LearnerConfig(demo_dir=str(demo_dir), model_path=str(model), space="joint", k_max=8)
    skill, res = train(cfg)
    assert res.n_demos == 5
    assert res.n_points == sum(len(t) for t in _times_of(cfg))
    assert 1 <= res.k <= 8 and res.method == "kvs"
    assert res.training_time > 0
    loaded = MotionSkill.load(str(model))
    assert loaded.model_.n_components_ == res.k
    np.testing.assert_allclose(loaded.model_.means_, skill.model_.means_)
    assert res.plots and all(Path(p).read_bytes()[:8] == PNG for p in res.plots)
    # nothing but the model and the plots is left behind (no temporary files)
    assert sorted(p.name for p in model.parent.iterdir()) == sorted(
        ["skill.json"] + [Path(p).name for p in res.plots])
    summary = json.loads(json.dumps(res.to_dict()))  # JSON-serialisable
    assert summary["model_path"] == str(model) and summary["k"] == res.k


def _times_of(cfg: LearnerConfig) -> list[np.ndarray]:
    from gmmkvs_ros.data.demos import load_training_set

    tc = cfg.training_config()
    loaded = load_training_set(tc.paths, topic=tc.topic, rate=tc.rate,
                               motion_threshold=tc.motion_threshold)
    return [d.times for d in loaded.demos]


def test_fixed_k_and_cartesian_space(demo_dir, tmp_path):
    cfg = LearnerConfig(demo_dir=str(demo_dir), model_path=str(tmp_path / "m.json"),
                        space="cartesian", k_method="fixed", n_components=3, write_plots=False)
    skill, res = train(cfg)
    assert res.k == 3 and skill.model_.n_components_ == 3
    assert skill.model_.n_features_in_ == 3  # tool positions
    assert res.plots == []


def test_demo_dir_training_skips_the_recorders_staging_area(demo_dir, corrupt_bag, tmp_path):
    """A recording in progress (or cut by a crash) under demo_dir/.partial is not trained on."""
    import shutil

    root = tmp_path / "demos"
    shutil.copytree(demo_dir, root)
    shutil.copytree(corrupt_bag, root / ".partial" / "demo_0099")
    cfg = LearnerConfig(demo_dir=str(root), model_path=str(tmp_path / "m.json"), space="joint",
                        k_max=4, write_plots=False)
    _, res = train(cfg)
    assert res.n_demos == 5
    assert not any(".partial" in s for s in res.sources)
    only_partial = tmp_path / "only_partial"
    shutil.copytree(corrupt_bag, only_partial / ".partial" / "demo_0001")
    with pytest.raises(ValueError, match="found 0 demonstrations.*1 unfinished"):
        train(LearnerConfig(demo_dir=str(only_partial), model_path=str(tmp_path / "n.json")))


def test_failed_training_keeps_previous_model(demo_dir, corrupt_bag, tmp_path):
    model = tmp_path / "skill.json"
    base = dict(demo_dir=str(demo_dir), model_path=str(model), space="joint", k_max=5,
                write_plots=False)
    train(LearnerConfig(**base))
    before = model.read_bytes()
    for bad in ([str(corrupt_bag)], [str(tmp_path / "does_not_exist")]):
        with pytest.raises(GmmkvsError):
            train(LearnerConfig(**base, bag_paths=tuple(bad)))
        assert model.read_bytes() == before
        assert sorted(p.name for p in tmp_path.iterdir()) == ["skill.json"]


# ----------------------------------------------------------------------------- graph
@pytest.fixture(scope="module")
def domain() -> int:
    return rg.allocate_domain_id()


@pytest.fixture(scope="module")
def probe(domain):
    p = rg.Probe(domain, name="learner_test_probe")
    yield p
    p.close()


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("learner_graph")


@pytest.fixture(scope="module")
def learner(domain, probe, demo_dir, work):
    from std_srvs.srv import Trigger

    proc = rg.NodeProcess("learner", domain, log_dir=work / "logs", params={
        "demo_dir": str(demo_dir), "model_path": str(work / "model" / "skill.json"),
        "space": "cartesian", "k_max": 12, "diagnostics_period": 0.05,
    })
    t0 = time.monotonic()
    try:
        probe.client(Trigger, "/learner/train", timeout=30.0)
    except TimeoutError:
        proc.close()
        raise AssertionError(f"learner did not come up:\n{proc.output()}")
    print(f"\nlearner up in {time.monotonic() - t0:.2f} s")
    yield proc
    proc.close()


@pytest.fixture(scope="module")
def announcements(probe):
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    return probe.subscribe(String, "/learner/model", qos)


@pytest.fixture(scope="module")
def diagnostics(probe):
    from diagnostic_msgs.msg import DiagnosticArray

    return probe.subscribe(DiagnosticArray, "/diagnostics", 200)


def _learner_state(msg) -> str | None:
    for status in msg.status:
        if "learner" in status.name:
            return {kv.key: kv.value for kv in status.values}.get("state")
    return None


def test_train_over_service_answers_others_during_training_and_announces(
        learner, probe, announcements, diagnostics, work):
    from std_srvs.srv import Trigger

    from gmmkvs_ros.ros.conversions import parse_trigger_message
    from gmmkvs_ros.robot.skill import MotionSkill

    cli = probe.client(Trigger, "/learner/train")
    t0 = time.monotonic()
    future = cli.call_async(Trigger.Request())
    # The learner reports "training" on /diagnostics: the training callback is running...
    diagnostics.wait_for(lambda msgs: any(_learner_state(m) == "training" for m in msgs),
                         timeout=30.0, what="learner diagnostics saying training")
    # ...and meanwhile a parameter service call and diagnostics are answered.
    got = probe.get_parameters("learner", ["k_max"], timeout=10.0)
    t_param = time.monotonic() - t0
    answered_during_training = not future.done()
    rg.wait_until(future.done, 60.0, "the ~/train response")
    t_train = time.monotonic() - t0
    resp = future.result()
    print(f"\n~/train round trip {t_train:.2f} s; get_parameters answered at {t_param:.3f} s")
    assert got == {"k_max": 12}
    assert answered_during_training, "get_parameters was not answered while training ran"
    assert resp.success, resp.message
    fields = parse_trigger_message(resp.message)
    assert fields["method"] == "kvs" and 1 <= fields["k"] <= 12
    assert fields["n_demos"] == 5 and fields["n_points"] > 100
    assert fields["training_time"] > 0
    for word in (f"k={fields['k']}", "kvs", "5 demonstrations", "points"):
        assert word in resp.message
    msg = announcements.wait_for(
        lambda msgs: any(json.loads(m.data).get("sequence", 0) >= 1 for m in msgs),
        timeout=10.0, what="the ~/model announcement")
    info = json.loads(announcements.last().data)
    assert info["model_path"] == str(work / "model" / "skill.json")
    assert info["k"] == fields["k"]
    assert MotionSkill.load(info["model_path"]).model_.n_components_ == fields["k"]
    assert all(Path(p).read_bytes()[:8] == PNG for p in info["plots"])
    assert msg


def test_failed_training_keeps_previous_model_and_node_alive(learner, probe, announcements,
                                                             corrupt_bag, work):
    model = work / "model" / "skill.json"
    if not model.exists():
        assert probe.trigger("/learner/train", timeout=60.0).success
    before = model.read_bytes()
    n_announced = len(announcements)
    (res,) = probe.set_parameters("learner", {"bag_paths": [str(corrupt_bag)]})
    assert res.successful, res.reason
    try:
        resp = probe.trigger("/learner/train", timeout=60.0)
        assert not resp.success
        assert "previous model kept" in resp.message and "corrupt" in resp.message, resp.message
        assert model.read_bytes() == before
        assert len(announcements) == n_announced  # announced before answering, if at all
    finally:
        (res,) = probe.set_parameters("learner", {"bag_paths": [""]})
        assert res.successful, res.reason
    assert learner.alive()


@pytest.mark.parametrize("name,value", [
    ("theta", "0"), ("theta", "-1"), ("theta", "nan"), ("theta", 0.5),
    ("k_method", "silhouette"), ("space", "polar"), ("k_max", 0), ("k_max", 500),
    ("tool_offset", [0.0, 0.0]), ("resample_rate", -1.0), ("diagnostics_period", 2.0),
])
def test_bad_parameter_rejected_at_run_time(learner, probe, name, value):
    before = probe.get_parameters("learner", [name])[name]
    (res,) = probe.set_parameters("learner", {name: value})
    assert not res.successful, f"{name}={value!r} accepted"
    assert res.reason
    after = probe.get_parameters("learner", [name])[name]
    assert after == before
    assert learner.alive()


def test_bad_parameter_rejected_at_start_up(domain, work):
    proc = rg.NodeProcess("learner", domain, log_dir=work / "logs_bad",
                          params={"theta": "-1", "model_path": str(work / "x.json")})
    try:
        rc = proc.wait(timeout=60.0)
        out = proc.output()
    finally:
        proc.close()
    assert rc == 2, out
    assert "theta=-1.0 is not valid" in out and "> 0" in out, out


@pytest.mark.ends_module_nodes
def test_learner_exits_0_on_sigterm(learner):
    t0 = time.monotonic()
    assert learner.terminate(timeout=20.0) == 0, learner.output()[-3000:]
    print(f"\nlearner stopped on SIGTERM in {time.monotonic() - t0:.2f} s")
