"""Bad-input matrix over the real rclpy graph (issue 7 item 1): generator, learner, recorder.

One process per node for the whole module (started once, shared by the cases, in a
private ROS domain on loopback). Every case asserts a clear refusal (Trigger
success=False with a message naming the problem, or a rejected parameter set with its
reason), that the node is still alive and serving, and that nothing was lost or
overwritten (sha256 of the model file and every bag before/after). The generator cases
also assert that nothing reached the controller topic; the one good plan at the end is
checked by the independent oracle (test/safety_oracle.py).
"""
from __future__ import annotations

import json
import math
import os
import re
import shutil
import subprocess
import threading
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.ros
pytest.importorskip("rclpy", reason="rclpy (ros extra) is not installed: node tests need a ROS graph")

import rosgraph as rg  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from bad_bags import JOINTS, READY, file_digest, mcap_of, motion, tree_digest, write_joint_bag  # noqa: E402



def _text(resp) -> str:
    return resp.message


def _alive(proc: "rg.NodeProcess", probe: "rg.Probe", node: str) -> None:
    """The node process runs and answers a parameter query."""
    assert proc.alive(), f"{node} died:\n{proc.output()[-3000:]}"
    got = probe.get_parameters(node, ["use_sim_time"], timeout=10.0)
    assert "use_sim_time" in got


# ---------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("bad_input_nodes")


class StatePublisher:
    """Publishes a JointState from the probe at a fixed rate until changed or stopped."""

    def __init__(self, probe: "rg.Probe") -> None:
        from sensor_msgs.msg import JointState

        self._JointState = JointState
        self.pub = probe.publisher(JointState, "/joint_states", 10)
        self._node = probe.node
        self._lock = threading.Lock()
        self._names: list[str] | None = None
        self._q: list[float] | None = None
        self._v: list[float] | None = None
        self._timer = probe.node.create_timer(0.02, self._tick)

    def set(self, q, names=JOINTS, velocity=None) -> None:
        with self._lock:
            self._q = [float(v) for v in q]
            self._names = list(names)
            self._v = None if velocity is None else [float(v) for v in velocity]

    def silence(self) -> None:
        with self._lock:
            self._q = None

    def once(self, q, names=JOINTS) -> None:
        self.silence()
        self._publish(list(names), [float(v) for v in q])

    def _publish(self, names, q, v=None) -> None:
        msg = self._JointState()
        msg.header.stamp = self._node.get_clock().now().to_msg()
        msg.name = names
        msg.position = q
        if v is not None:
            msg.velocity = v
        self.pub.publish(msg)

    def _tick(self) -> None:
        with self._lock:
            names, q, v = self._names, self._q, self._v
        if q is not None:
            self._publish(names, q, v)


@pytest.fixture(scope="module")
def states(probe):
    return StatePublisher(probe)


# =========================================================================== generator
MODEL_TOPIC = "/bad_input/model"
TRAJ_TOPIC = "/bad_input/joint_trajectory"


@pytest.fixture(scope="module")
def skill_files(work):
    """A good Cartesian model file, a truncated one and one with an unreachable target."""
    from gmmkvs_ros.robot.skill import MotionSkill

    times, pos = [], []
    for seed in range(4):
        t, q = motion(seed=seed, duration=2.5, rate=40.0)
        times.append(t)
        pos.append(q)
    skill = MotionSkill(space="cartesian", n_components=3, random_state=0).fit(times, pos)
    good = work / "gen_model.json"
    skill.save(good)
    trunc = work / "gen_model_truncated.json"
    trunc.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    unreachable = work / "gen_model_unreachable.json"
    raw = good.read_bytes()
    if raw[:2] == b"PK":  # npz + JSON header: move the learned target out of reach
        import io

        with np.load(io.BytesIO(raw), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        if "target" in arrays and arrays["target"].shape == (3,):
            arrays["target"] = np.array([2.0, 2.0, 2.0])  # 3.5 m from the base; reach ~0.9 m
            buf = io.BytesIO()
            np.savez(buf, **arrays)
            unreachable.write_bytes(buf.getvalue())
        else:
            unreachable = None
    else:
        doc = json.loads(raw)
        if isinstance(doc.get("target"), list):
            doc["target"] = [2.0, 2.0, 2.0]
            unreachable.write_text(json.dumps(doc))
        else:
            unreachable = None
    return {"good": good, "truncated": trunc, "unreachable": unreachable}


@pytest.fixture(scope="module")
def generator(domain, work, probe):
    proc = rg.NodeProcess(
        "generator", domain,
        params={"model_path": str(work / "no_model_here.json"), "model_topic": MODEL_TOPIC,
                "trajectory_topic": TRAJ_TOPIC, "max_state_age": 0.3, "execution": "topic"},
        log_dir=work / "logs",
    )
    try:
        probe.client(Trigger, "/generator/generate",
                     timeout=20.0)
    except TimeoutError:
        proc.close()
        raise AssertionError(f"generator did not come up:\n{proc.output()}")
    yield proc
    rc = proc.terminate()
    assert rc == 0, proc.output()[-3000:]


@pytest.fixture(scope="module")
def traj_seen(probe):
    from trajectory_msgs.msg import JointTrajectory

    return probe.subscribe(JointTrajectory, TRAJ_TOPIC, 10)


@pytest.fixture(scope="module")
def announcer(probe):
    """``announce(path, seq, topic=MODEL_TOPIC)``: a latched model announcement."""
    from std_msgs.msg import String

    pubs = {}

    def announce(path: Path, seq: int, topic: str = MODEL_TOPIC):
        if topic not in pubs:
            pubs[topic] = probe.publisher(String, topic, rg.latched_qos())
        pubs[topic].publish(String(data=json.dumps({"model_path": str(path), "sequence": seq})))

    return announce


def _generate_until(probe, pattern: str, timeout: float = 10.0, success: bool = False,
                    node: str = "generator"):
    """Call ~/generate until it answers ``success`` with a headline matching ``pattern``.

    Polling is how the test learns that the graph delivered the input (a state, a model
    announcement); only the human headline (before the JSON fields) is matched. A refusal
    sends nothing, so while one is awaited a call whose answer does not come within 5 s is
    simply made again: the first answer on a new client's reply path can be lost to
    discovery (seen once in a full run: 15 s without an answer from a node that refuses
    everything). An awaited success is never re-sent.
    """
    last = []

    def attempt():
        try:
            r = probe.trigger(f"/{node}/generate", timeout=15.0 if success else 5.0)
        except TimeoutError:
            if success:
                raise
            return None
        last.append(r)
        headline = r.message.split(" | {", 1)[0]
        return r if (r.success == success and re.search(pattern, headline, re.IGNORECASE)) else None

    try:
        return rg.wait_until(attempt, timeout, f"generate answer matching {pattern!r}", interval=0.05)
    except TimeoutError:
        raise AssertionError(f"no answer matched {pattern!r}; last: {last[-1].message if last else None}")


Q_OUT = READY.copy()
Q_OUT[0] = 3.3  # beyond the +-3.05 rad driver limit

# (case, what to do before calling, regex of the refusal).
# The first four need a generator that never had a model or an arm state: each gets a new
# one (``pristine``). The others run on the module's generator, from a known start: the
# good model loaded and a stale state (see _reset_generator), whatever ran before.
PRISTINE_CASES = [
    ("no_model", None, r"no model"),
    ("model_file_truncated", "announce_truncated", r"no model.*could not load|could not load"),
    ("missing_joint_states", "announce_good", r"no /joint_states received"),
    ("joint_missing_in_state", "announce_good+state_5_joints", r"wrist3_joint|missing"),
]
GEN_CASES = [
    ("nan_in_state", "state_nan", r"non-finite|nan"),
    ("fewer_positions_than_names", "state_short", r"^(?!.*non-finite).*(position|names|length|missing)"),
    ("stale_joint_states", "state_once", r"s old|stale|max_state_age"),
    ("arm_still_moving", "state_moving", r"at rest|max_start_speed|moving"),
    ("start_outside_limits", "state_outside", r"limit"),
    ("unreachable_target", "announce_unreachable", r"unreach|IK failed|workspace|could not load"),
]
#: Cases in which a plan could be made before the input under test arrives (a fresh single
#: state; the good model before the unreachable one is loaded): dry_run keeps it off the
#: controller topic until the refusal shows up.
GUARDED = ("state_once", "announce_unreachable")
_SEQ = iter(range(10, 10**6))  # announcement sequence numbers, increasing


def _set_dry_run(probe, node: str, value: bool) -> None:
    (res,) = probe.set_parameters(node, {"dry_run": value})
    assert res.successful, res.reason


def _reset_generator(probe, states, announcer, skill_files) -> None:
    """The good model loaded, then the arm's state gone stale (a refusal no case expects).

    A dry-run success proves the model and a good state arrived (newer than any bad one a
    previous case left); silencing the states then makes every answer "... s old" until
    the input under test arrives.
    """
    _set_dry_run(probe, "generator", True)
    try:
        announcer(skill_files["good"], next(_SEQ))
        states.set(READY)
        _generate_until(probe, r"dry.run|planned|not published", timeout=15.0, success=True)
        states.silence()
        _generate_until(probe, r"s old", timeout=10.0)
    finally:
        _set_dry_run(probe, "generator", False)


def _apply(setup, states, announce, skill_files) -> None:
    """Send the input of a case ("a+b": a, then b)."""
    if setup and "+" in setup:
        for part in setup.split("+"):
            _apply(part, states, announce, skill_files)
    elif setup == "announce_truncated":
        announce(skill_files["truncated"], next(_SEQ))
    elif setup == "announce_good":
        announce(skill_files["good"], next(_SEQ))
    elif setup == "state_5_joints":
        states.set(READY[:5], JOINTS[:5])
    elif setup == "state_short":
        states.set(READY[:5], JOINTS)
    elif setup == "state_nan":
        q = READY.copy()
        q[2] = math.nan
        states.set(q)
    elif setup == "state_once":
        states.once(READY)
    elif setup == "state_moving":
        states.set(READY, velocity=[0.3, 0.0, 0.0, 0.0, 0.0, 0.0])
    elif setup == "state_outside":
        states.set(Q_OUT)
    elif setup == "announce_unreachable":
        if skill_files["unreachable"] is None:
            pytest.fail("the model file has no target field to make unreachable (format changed?)")
        states.set(READY)
        announce(skill_files["unreachable"], next(_SEQ))
    else:
        assert setup is None, setup


def _check_refusal(resp, case, traj_seen, n_traj, skill_files, digests) -> None:
    print(f"\n[{case}] {resp.message}")
    assert not resp.success, resp.message
    assert resp.message.startswith("not generated:"), resp.message
    assert len(traj_seen) == n_traj, "a refused plan still reached the controller topic"
    assert {k: file_digest(v) for k, v in skill_files.items() if v} == digests


@pytest.mark.parametrize("case,setup,pattern", PRISTINE_CASES, ids=[c[0] for c in PRISTINE_CASES])
def test_new_generator_refuses(case, setup, pattern, domain, work, probe, states, announcer,
                               skill_files, traj_seen):
    digests = {k: file_digest(v) for k, v in skill_files.items() if v}
    states.silence()  # a node started after this never receives an arm state
    node, model_topic = f"gen_{case}", f"/bad_input/{case}/model"
    proc = rg.NodeProcess(
        "generator", domain, log_dir=work / "logs", ros_args=["-r", f"__node:={node}"],
        params={"model_path": str(work / "no_model_here.json"), "model_topic": model_topic,
                "trajectory_topic": TRAJ_TOPIC, "max_state_age": 0.3, "execution": "topic"})
    try:
        probe.client(Trigger, f"/{node}/generate", timeout=30.0)
        n_traj = len(traj_seen)
        _apply(setup, states, lambda path, seq: announcer(path, seq, model_topic), skill_files)
        resp = _generate_until(probe, pattern, timeout=10.0, node=node)
        _check_refusal(resp, case, traj_seen, n_traj, skill_files, digests)
        _alive(proc, probe, node)
    finally:
        states.silence()
        assert proc.terminate() == 0, proc.output()[-3000:]


@pytest.mark.parametrize("case,setup,pattern", GEN_CASES, ids=[c[0] for c in GEN_CASES])
def test_generator_refuses(case, setup, pattern, generator, probe, states, announcer, skill_files,
                           traj_seen, work):
    digests = {k: file_digest(v) for k, v in skill_files.items() if v}
    _reset_generator(probe, states, announcer, skill_files)
    n_traj = len(traj_seen)
    guarded = setup in GUARDED
    if guarded:
        _set_dry_run(probe, "generator", True)
        # from a fresh good state, so that the stale one of the reset cannot answer
        states.set(READY)
        _generate_until(probe, r"dry.run|planned|not published", timeout=15.0, success=True)
    _apply(setup, states, announcer, skill_files)
    try:
        resp = _generate_until(probe, pattern, timeout=10.0)
    finally:
        if guarded:
            _set_dry_run(probe, "generator", False)
    _check_refusal(resp, case, traj_seen, n_traj, skill_files, digests)
    _alive(generator, probe, "generator")


GEN_PARAM_CASES = [
    ("velocity_scaling", 1.5),
    ("velocity_scaling", 0.0),
    ("velocity_scaling", -0.5),
    ("velocity_scaling", float("nan")),
    ("acceleration_scaling", 2.0),
    ("max_state_age", 100.0),
    ("waypoint_period", 0.0),
    ("velocity_scaling", "fast"),
    ("trajectory_topic", "/elsewhere"),
]


@pytest.mark.parametrize("name,value", GEN_PARAM_CASES, ids=[f"{n}={v}" for n, v in GEN_PARAM_CASES])
def test_generator_rejects_parameter_at_run_time(name, value, generator, probe):
    before = probe.get_parameters("generator", [name])[name]
    (res,) = probe.set_parameters("generator", {name: value})
    assert not res.successful, f"{name}={value!r} was accepted"
    assert res.reason, "rejection without a reason"
    after = probe.get_parameters("generator", [name])[name]
    assert after == before or (isinstance(before, float) and math.isnan(before) and math.isnan(after))
    _alive(generator, probe, "generator")


def test_generator_still_plans_safely_after_the_bad_inputs(generator, probe, states, announcer,
                                                          skill_files, traj_seen):
    """The same node, after every refusal above: a good request gives a safe trajectory."""
    from safety_oracle import check_trajectory, load_oracle_limits
    from safety_cases import gate_settings

    states.set(READY)
    announcer(skill_files["good"], next(_SEQ))
    n0 = len(traj_seen)
    resp = _generate_until(probe, r"^sent trajectory", timeout=15.0, success=True)
    assert resp.success, resp.message
    traj_seen.wait_for(n0 + 1, timeout=10.0)
    msg = traj_seen.last()
    t = np.array([p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec for p in msg.points])
    P = np.array([p.positions for p in msg.points])
    V = np.array([p.velocities for p in msg.points])
    A = np.array([p.accelerations for p in msg.points]) if len(msg.points[0].accelerations) else None
    params = probe.get_parameters("generator", ["velocity_scaling", "acceleration_scaling"])
    g = gate_settings()
    verdict = check_trajectory(
        tuple(msg.joint_names), t, P, V, A, READY, load_oracle_limits(),
        velocity_scaling=params["velocity_scaling"],
        acceleration_scaling=params["acceleration_scaling"],
        position_margin=g["position_margin"], start_tolerance=g["start_tolerance"])
    assert verdict.ok, verdict.violations
    assert msg.header.stamp.sec == 0 and msg.header.stamp.nanosec == 0


def _traj_arrays(msg):
    t = np.array([p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec for p in msg.points])
    P = np.array([p.positions for p in msg.points])
    V = np.array([p.velocities for p in msg.points])
    A = np.array([p.accelerations for p in msg.points]) if len(msg.points[0].accelerations) else None
    return t, P, V, A


def test_generator_published_trajectories_pass_the_oracle(generator, probe, states, traj_seen,
                                                          announcer, skill_files):
    """Several starts (demonstrated region, near a wrist singularity, far away) through the
    graph: every trajectory that reaches the controller topic passes the oracle, and every
    refusal has a reason."""
    from safety_oracle import check_trajectory, load_oracle_limits
    from safety_cases import gate_settings

    _reset_generator(probe, states, announcer, skill_files)  # the good model, whatever ran before
    rng = np.random.default_rng(7)
    starts = [READY + rng.normal(0.0, 0.15, 6) for _ in range(3)]
    wrist = READY.copy()
    wrist[4] = 0.02
    starts += [wrist, np.array([1.5, -0.8, 1.2, 1.0, 1.2, -1.0])]
    params = probe.get_parameters("generator", ["velocity_scaling", "acceleration_scaling"])
    g = gate_settings()
    lim = load_oracle_limits()
    outcomes = []
    for q in starts:
        states.set(q)

        def attempt():
            n0 = len(traj_seen)
            r = probe.trigger("/generator/generate", timeout=15.0)
            if not r.success:
                head = r.message.split(" | {", 1)[0]
                return ("refused", head) if "planning failed" in head else None
            traj_seen.wait_for(n0 + 1, timeout=10.0)
            msg = traj_seen.last()
            t, P, V, A = _traj_arrays(msg)
            if np.max(np.abs(P[0] - q)) > g["start_tolerance"] + 1e-9:
                return None  # planned from the previous state: the new one had not arrived
            return ("sent", msg)

        kind, what = rg.wait_until(attempt, 15.0, "a plan from the new state", interval=0.05)
        if kind == "refused":
            assert what.strip(), "refusal without a reason"
            outcomes.append("refused")
            continue
        t, P, V, A = _traj_arrays(what)
        verdict = check_trajectory(tuple(what.joint_names), t, P, V, A, q, lim,
                                   velocity_scaling=params["velocity_scaling"],
                                   acceleration_scaling=params["acceleration_scaling"],
                                   position_margin=g["position_margin"],
                                   start_tolerance=g["start_tolerance"])
        assert verdict.ok, (q, verdict.violations)
        outcomes.append("sent")
    print(f"\ngenerator over the graph: {outcomes}")
    assert "sent" in outcomes
    states.set(READY)


# ============================================================================= learner
@pytest.fixture(scope="module")
def learner_dirs(work):
    d = work / "learner"
    (d / "demos").mkdir(parents=True)
    return d


@pytest.fixture(scope="module")
def learner(domain, learner_dirs, probe):
    proc = rg.NodeProcess(
        "learner", domain,
        params={"demo_dir": str(learner_dirs / "missing_demos"),
                "model_path": str(learner_dirs / "model.json"),
                "space": "joint", "k_max": 5, "write_plots": False},
        log_dir=learner_dirs / "logs",
    )
    try:
        probe.client(Trigger, "/learner/train", timeout=20.0)
    except TimeoutError:
        proc.close()
        raise AssertionError(f"learner did not come up:\n{proc.output()}")
    yield proc
    rc = proc.terminate()
    assert rc == 0, proc.output()[-3000:]


def _add_good_demos(folder: Path, n=3):
    for seed in range(n):
        t, q = motion(seed=10 + seed, duration=2.5, rate=50.0)
        write_joint_bag(folder / f"good_{seed}", t, q)


def _train(probe):
    return probe.trigger("/learner/train", timeout=60.0)


def _learner_uses(probe, demo_dir: Path) -> None:
    """Point the learner at ``demo_dir`` (no bag_paths, k_max 5): any test order works."""
    results = probe.set_parameters("learner", {"demo_dir": str(demo_dir), "bag_paths": [""],
                                               "k_max": 5})
    assert all(r.successful for r in results), [r.reason for r in results]


def _ensure_model(probe, learner_dirs: Path) -> Path:
    """The good demonstrations in demo_dir and a model trained from them."""
    demos = learner_dirs / "demos"
    if not list(demos.glob("good_*")):
        _add_good_demos(demos)
    _learner_uses(probe, demos)
    model = learner_dirs / "model.json"
    if not model.is_file():
        resp = _train(probe)
        assert resp.success, resp.message
    return model


def test_learner_missing_demo_dir(learner, probe, learner_dirs):
    _learner_uses(probe, learner_dirs / "missing_demos")
    before = file_digest(learner_dirs / "model.json")
    resp = _train(probe)
    assert not resp.success
    assert "missing_demos" in resp.message and re.search(r"not found", resp.message), resp.message
    assert file_digest(learner_dirs / "model.json") == before
    _alive(learner, probe, "learner")


def test_learner_empty_demo_dir(learner, probe, learner_dirs):
    empty = learner_dirs / "empty_demos"
    empty.mkdir(exist_ok=True)
    _learner_uses(probe, empty)
    before = file_digest(learner_dirs / "model.json")
    resp = _train(probe)
    assert not resp.success and re.search(r"0 demonstration|no demonstration|no .*bag|found 0", resp.message, re.I), resp.message
    assert file_digest(learner_dirs / "model.json") == before
    _alive(learner, probe, "learner")


def test_learner_good_training_works(learner, probe, learner_dirs):
    if not list((learner_dirs / "demos").glob("good_*")):
        _add_good_demos(learner_dirs / "demos")
    _learner_uses(probe, learner_dirs / "demos")
    resp = _train(probe)
    assert resp.success, resp.message
    assert (learner_dirs / "model.json").is_file()


def _corrupt_bag(folder: Path) -> Path:
    t, q = motion(seed=99)
    bag = write_joint_bag(folder / "zz_corrupt", t, q)
    f = mcap_of(bag)
    data = bytearray(f.read_bytes())
    data[40:] = bytes((b * 7 + 3) % 256 for b in data[40:])
    f.write_bytes(bytes(data))
    return bag


def _nan_bag(folder: Path) -> Path:
    t, q = motion(seed=98)
    q[40:60, 1] = np.nan
    return write_joint_bag(folder / "zz_nan", t, q)


def _still_bag(folder: Path) -> Path:
    t, q = motion(seed=97, still=True)
    return write_joint_bag(folder / "zz_still", t, q)


LEARNER_BAD_DEMOS = [("corrupt_bag", _corrupt_bag), ("nan_demo", _nan_bag), ("still_demo", _still_bag)]


@pytest.mark.parametrize("case,make", LEARNER_BAD_DEMOS, ids=[c[0] for c in LEARNER_BAD_DEMOS])
def test_learner_bad_demo_is_skipped_in_a_folder_and_refused_by_name(case, make, learner, probe,
                                                                      learner_dirs):
    """In demo_dir an unusable bag is skipped and named (issue 14 item 6); named in
    bag_paths it is refused and the previous model is kept."""
    model = _ensure_model(probe, learner_dirs)
    bad = make(learner_dirs / "demos")
    before_bags = tree_digest(learner_dirs / "demos")
    try:
        resp = _train(probe)
        assert resp.success, f"{case} in the folder blocked the training: {resp.message}"
        assert bad.name in resp.message and "skipped 1" in resp.message, resp.message
        assert tree_digest(learner_dirs / "demos") == before_bags, "a bag changed"
        before_model = file_digest(model)
        (res,) = probe.set_parameters("learner", {"bag_paths": [str(bad)]})
        assert res.successful, res.reason
        try:
            resp = _train(probe)
        finally:
            (res,) = probe.set_parameters("learner", {"bag_paths": [""]})
            assert res.successful, res.reason
        assert not resp.success, f"trained on {case} named in bag_paths: {resp.message}"
        assert bad.name in resp.message, f"the message does not name {bad.name}: {resp.message}"
        assert file_digest(model) == before_model, "previous model changed"
        _alive(learner, probe, "learner")
    finally:
        shutil.rmtree(bad)


LEARNER_PARAM_CASES = [
    ("theta", 0.0), ("theta", -1.0), ("theta", float("nan")), ("theta", "big"),
    ("k_max", 0), ("k_max", 10_000), ("k_method", "silhouette"), ("space", "polar"),
    ("tool_offset", [0.0, 0.0, 5.0]), ("k_max", "many"),
]


@pytest.mark.parametrize("name,value", LEARNER_PARAM_CASES, ids=[f"{n}={v}" for n, v in LEARNER_PARAM_CASES])
def test_learner_rejects_parameter_at_run_time(name, value, learner, probe):
    before = probe.get_parameters("learner", [name])[name]
    (res,) = probe.set_parameters("learner", {name: value})
    assert not res.successful, f"{name}={value!r} accepted"
    assert res.reason
    assert probe.get_parameters("learner", [name])[name] == before
    _alive(learner, probe, "learner")


def test_learner_k_max_above_the_data(learner, probe, learner_dirs, work):
    """k_max larger than the points of a tiny demonstration set: refused, old model kept."""
    tiny = work / "tiny_demos"
    t, q = motion(seed=5, duration=0.35, rate=100.0)  # 36 points: fewer than k_max=50
    write_joint_bag(tiny / "tiny_0", t, q)
    model = _ensure_model(probe, learner_dirs)
    before = file_digest(model)
    results = probe.set_parameters("learner", {"bag_paths": [str(tiny)], "k_max": 50})
    assert all(r.successful for r in results), [r.reason for r in results]
    try:
        resp = _train(probe)
        print(f"\n[k_max above data] {resp.message}")
        assert not resp.success, resp.message
        assert re.search(r"k_max|points|few|short", resp.message, re.I), resp.message
        assert file_digest(model) == before
    finally:
        results = probe.set_parameters(
            "learner", {"bag_paths": [str(learner_dirs / "demos")], "k_max": 5})
        assert all(r.successful for r in results), [r.reason for r in results]
    _alive(learner, probe, "learner")


# ============================================================================ recorder
REC = "rec_bad"  # node name of the shared recorder process


@pytest.fixture(scope="module")
def rec_dir(work):
    d = work / "recorder_demos"
    d.mkdir()
    return d


@pytest.fixture(scope="module")
def recorder(domain, rec_dir, probe, work, states):
    proc = rg.NodeProcess("recorder", domain, params={"demo_dir": str(rec_dir)},
                          ros_args=["-r", f"__node:={REC}"], log_dir=work / "logs")
    try:
        probe.client(Trigger, f"/{REC}/start",
                     timeout=20.0)
    except TimeoutError:
        proc.close()
        raise AssertionError(f"recorder did not come up:\n{proc.output()}")
    yield proc
    rc = proc.terminate()
    assert rc == 0, proc.output()[-3000:]


@pytest.fixture(scope="module")
def first_bag(recorder, probe, rec_dir, states):
    """One good recording made before the bad cases; its bytes must never change."""
    _start_ok(probe, states)
    rg.wait_until(lambda: probe.trigger(f"/{REC}/stop").success, 10.0, "a stop that saves")
    bags = [p for p in rec_dir.iterdir() if (p / "metadata.yaml").is_file()]
    assert len(bags) == 1, list(rec_dir.iterdir())
    return bags[0], tree_digest(bags[0])


def _rec_unchanged(first_bag):
    bag, digest = first_bag
    assert tree_digest(bag) == digest, f"{bag} changed"


def _start_ok(probe, states):
    """~/start once the probe's good state reached the recorder (a previous test may have
    left a refused one as the latest: "no usable /joint_states")."""
    states.set(READY)
    last = []

    def attempt():
        r = probe.trigger(f"/{REC}/start")
        last.append(r.message)
        return r if r.success or "no usable /joint_states" not in r.message else None

    r = rg.wait_until(attempt, 10.0, "a start with a good state", interval=0.05)
    assert r.success, r.message
    return r


def _start_refused(probe, states, pattern: str):
    """~/start with the arm's state flowing must be refused for ``pattern``.

    A refusal for another reason (the good state the probe just published has not reached
    the recorder yet, after a previous test's bad one) is asked again; a start that
    succeeds is discarded and fails the test.
    """
    states.set(READY)
    last = []

    def attempt():
        r = probe.trigger(f"/{REC}/start")
        last.append(r.message)
        if r.success:
            probe.trigger(f"/{REC}/discard")
            raise AssertionError(f"start accepted: {r.message}")
        return r if re.search(pattern, r.message) else None

    try:
        return rg.wait_until(attempt, 10.0, f"a start refused for {pattern!r}", interval=0.05)
    except TimeoutError:
        raise AssertionError(f"no refusal matched {pattern!r}; last: {last[-1:]}") from None


def test_recorder_stop_without_start(recorder, probe, first_bag):
    r = probe.trigger(f"/{REC}/stop")
    assert not r.success and re.search(r"not recording", r.message), r.message
    _rec_unchanged(first_bag)
    _alive(recorder, probe, REC)


def test_recorder_discard_without_start(recorder, probe, first_bag):
    r = probe.trigger(f"/{REC}/discard")
    assert not r.success and re.search(r"not recording", r.message), r.message
    _alive(recorder, probe, REC)


def test_recorder_start_twice(recorder, probe, first_bag, states, rec_dir):
    _start_ok(probe, states)
    try:
        r2 = probe.trigger(f"/{REC}/start")
        assert not r2.success and re.search(r"already recording", r2.message), r2.message
    finally:
        r3 = probe.trigger(f"/{REC}/discard")
        assert r3.success, r3.message
    _rec_unchanged(first_bag)
    _alive(recorder, probe, REC)


ESCAPES = ["../escaped", "/tmp/gmmkvs_escaped_abs", "a/../../escaped", "~/escaped", ".hidden",
           "sub/../../../escaped"]


@pytest.mark.parametrize("name", ESCAPES)
def test_recorder_demo_name_cannot_escape_demo_dir(name, recorder, probe, first_bag, rec_dir, work):
    outside_before = sorted(p.name for p in work.iterdir())
    (res,) = probe.set_parameters(REC, {"demo_name": name})
    assert not res.successful, f"demo_name={name!r} accepted"
    assert re.search(r"demo_name", res.reason), res.reason
    assert probe.get_parameters(REC, ["demo_name"])["demo_name"] == ""
    assert sorted(p.name for p in work.iterdir()) == outside_before
    assert not Path("/tmp/gmmkvs_escaped_abs").exists()
    _rec_unchanged(first_bag)
    _alive(recorder, probe, REC)


def test_recorder_demo_name_through_a_symlink_cannot_escape(recorder, probe, first_bag, rec_dir, work, states):
    outside = work / "outside_target"
    outside.mkdir()
    (rec_dir / "link").symlink_to(outside, target_is_directory=True)
    try:
        (res,) = probe.set_parameters(REC, {"demo_name": "link/evil"})
        if res.successful:  # a plain name is valid; the resolution must refuse at start
            _start_refused(probe, states, r"outside")
        assert list(outside.iterdir()) == [], "a bag was written outside demo_dir"
    finally:
        (rec_dir / "link").unlink()
        probe.set_parameters(REC, {"demo_name": ""})
    _rec_unchanged(first_bag)
    _alive(recorder, probe, REC)


def test_recorder_existing_name_is_never_overwritten(recorder, probe, first_bag, states):
    bag, _ = first_bag
    (res,) = probe.set_parameters(REC, {"demo_name": bag.name})
    assert res.successful, res.reason
    try:
        _start_refused(probe, states, r"exists")
    finally:
        probe.set_parameters(REC, {"demo_name": ""})
    _rec_unchanged(first_bag)
    _alive(recorder, probe, REC)


def test_recorder_refuses_another_arms_joint_names(recorder, probe, first_bag, states):
    states.set(READY, [f"joint_{i}" for i in range(1, 7)])

    def refused_start():
        r = probe.trigger(f"/{REC}/start")
        if r.success:  # the foreign names had not arrived yet: undo and ask again
            probe.trigger(f"/{REC}/discard")
            return None
        return r

    r = rg.wait_until(refused_start, 10.0, "a refused start")
    assert re.search(r"shoulder_joint|joint_1|mismatch|names", r.message), r.message
    states.set(READY)
    _rec_unchanged(first_bag)
    _alive(recorder, probe, REC)


REC_PARAM_CASES = [
    ("segmentation", "bogus"), ("speed_threshold", -1.0), ("still_time", 0.0), ("chunk_size", 0),
    ("flush_period", 0.0), ("max_duration", -5.0), ("demo_dir", "/tmp/elsewhere"),
    ("qos_depth", 0), ("name_prefix", "../up"), ("speed_threshold", float("nan")),
]


@pytest.mark.parametrize("name,value", REC_PARAM_CASES, ids=[f"{n}={v}" for n, v in REC_PARAM_CASES])
def test_recorder_rejects_parameter_at_run_time(name, value, recorder, probe, first_bag):
    before = probe.get_parameters(REC, [name])[name]
    (res,) = probe.set_parameters(REC, {name: value})
    assert not res.successful, f"{name}={value!r} accepted"
    assert res.reason
    assert probe.get_parameters(REC, [name])[name] == before
    _rec_unchanged(first_bag)
    _alive(recorder, probe, REC)


# ---- demo_dir not writable / disk full: a recorder process of their own each -----------
def _mount_tmpfs(path: Path, options: str) -> bool:
    path.mkdir(parents=True, exist_ok=True)
    try:
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)],
                           capture_output=True, text=True, timeout=20)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return r.returncode == 0


def _umount(path: Path) -> None:
    subprocess.run(["umount", str(path)], capture_output=True, timeout=20)
    if os.path.ismount(path):
        subprocess.run(["umount", "-l", str(path)], capture_output=True, timeout=20)


def _one_off_recorder(domain, demo_dir, name, work, **extra):
    proc = rg.NodeProcess("recorder", domain, params={"demo_dir": str(demo_dir), **extra},
                          ros_args=["-r", f"__node:={name}"], log_dir=work / "logs")
    return proc


def test_recorder_demo_dir_not_writable(domain, probe, states, work, first_bag, recorder):
    ro = work / "ro_mount"
    mounted = _mount_tmpfs(ro, "ro,size=64k")
    how = "read-only tmpfs" if mounted else "demo_dir below a regular file (no mount permission)"
    if mounted:
        demo_dir = ro / "demos"
    else:
        (work / "plain_file").write_text("x")
        demo_dir = work / "plain_file" / "demos"
    name = "rec_ro"
    proc = _one_off_recorder(domain, demo_dir, name, work)
    try:
        try:
            probe.client(Trigger, f"/{name}/start",
                         timeout=20.0)
        except TimeoutError:
            # refusing at start-up is a clear error too, if it says why and exits non-zero
            rc = proc.wait(5.0)
            assert rc != 0 and str(demo_dir) in proc.output(), proc.output()[-2000:]
            return
        states.set(READY)
        r = probe.trigger(f"/{name}/start")
        assert not r.success, r.message
        assert re.search(r"read-only|not a directory|permission|cannot", r.message, re.I), r.message
        assert "demos" in r.message, r.message
        _alive(proc, probe, name)
        assert proc.terminate() == 0, proc.output()[-2000:]
    finally:
        proc.close()
        if mounted:
            _umount(ro)
    print(f"\nnot-writable demo_dir simulated with: {how}; start -> {r.message}")
    _rec_unchanged(first_bag)


def test_recorder_disk_full(domain, probe, states, work, first_bag, recorder):
    full = work / "full_mount"
    size = 48 * 1024
    mounted = _mount_tmpfs(full, f"size={size}")
    if not mounted:
        pytest.skip("cannot mount a tmpfs here (not root); no quota mechanism available either")
    name = "rec_full"
    demo_dir = full / "demos"
    proc = _one_off_recorder(domain, demo_dir, name, work, chunk_size=4096, flush_period=0.1)
    try:
        probe.client(Trigger, f"/{name}/start", timeout=20.0)
        states.set(READY + 0.01)
        r = probe.trigger(f"/{name}/start")
        assert r.success, r.message
        # 48 KiB hold ~250 JointState messages: at 50 Hz the disk is full in ~5 s
        def failed():
            st = probe.get_parameters(name, ["use_sim_time"])  # the node answers meanwhile
            assert "use_sim_time" in st
            return shutil.disk_usage(full).free < 4096
        rg.wait_until(failed, 30.0, "the tmpfs to fill up", interval=0.2)
        stop = probe.trigger(f"/{name}/stop")
        assert not stop.success, stop.message
        assert re.search(r"no space|ENOSPC|disk full|errno 28", stop.message, re.I), stop.message
        assert re.search(r"gmmkvs recover", stop.message), stop.message
        print(f"\ndisk full (tmpfs {size} B): stop -> {stop.message}")
        _alive(proc, probe, name)
        # the node keeps serving: another start fails clearly (the disk is still full) or works
        r2 = probe.trigger(f"/{name}/start")
        if r2.success:
            probe.trigger(f"/{name}/discard")
        else:
            assert r2.message, "refusal without a reason"
        _alive(proc, probe, name)
        assert proc.terminate() == 0, proc.output()[-2000:]
    finally:
        proc.close()
        _umount(full)
    _rec_unchanged(first_bag)


@pytest.mark.parametrize("kind", ["is_a_directory", "below_a_file"])
def test_learner_unwritable_model_path(kind, learner, probe, learner_dirs, work):
    """A model_path that cannot be written: clear failure, nothing destroyed, old model kept."""
    old = _ensure_model(probe, learner_dirs)
    before = file_digest(old)
    if kind == "is_a_directory":
        target = work / "model_dir_not_file"
        target.mkdir(exist_ok=True)
        (target / "keep.txt").write_text("keep")
    else:
        (work / "a_plain_file").write_text("plain")
        target = work / "a_plain_file" / "model.json"
    (res,) = probe.set_parameters("learner", {"model_path": str(target)})
    try:
        if not res.successful:  # refusing the parameter itself is a clear error too
            assert res.reason
            return
        resp = _train(probe)
        print(f"\n[model_path {kind}] {resp.message}")
        assert not resp.success, resp.message
        assert re.search(r"model_dir_not_file|a_plain_file", resp.message), resp.message
        if kind == "is_a_directory":
            assert (target / "keep.txt").read_text() == "keep"
            leftovers = [p.name for p in work.iterdir() if p.name.startswith(".model_dir_not_file")]
            assert not leftovers, f"temporary files left behind: {leftovers}"
        else:
            assert (work / "a_plain_file").read_text() == "plain"
        assert file_digest(old) == before
    finally:
        (res,) = probe.set_parameters("learner", {"model_path": str(old)})
        assert res.successful, res.reason
    _alive(learner, probe, "learner")
