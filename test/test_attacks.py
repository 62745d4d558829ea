"""Regression tests of the attacks on the running nodes (issue 14, "attack what was not tried").

Each test is one attack that broke something on main, written so that it fails there and
passes with the fix. The observations behind them (exact steps, what
reached the controller, what the arm did) are in the issue's closing note.

* model files: FIFO, zip bomb, npy header claiming a huge array, too many entries,
  non-symmetric covariances, a held orientation that is no rotation, a rollout bound of
  10^13 steps (a model that never reaches its target then hangs ``~/generate``);
* files where something else is expected: a model_path that is a FIFO/device is replaced
  by atomic writes; a parameter value the generator's post-set handler cannot stat
  (too long a file name) killed the generator process;
* timestamps going backwards: a 5 s clock step back mid-demonstration was sorted into a
  scrambled demonstration by the reader, and made the recorder's auto segmentation discard
  a 3 s demonstration as a blip.
"""
from __future__ import annotations

import io
import json
import math
import os
import subprocess
import sys
import textwrap
import time
import tracemalloc
import zipfile
from pathlib import Path

import numpy as np
import pytest

from bad_bags import JOINTS, motion


# ------------------------------------------------------------------------------ helpers
@pytest.fixture(scope="module")
def good_model(tmp_path_factory) -> Path:
    """A small Cartesian skill file (k=3) trained on four synthetic demonstrations."""
    from gmmkvs_ros.robot.skill import MotionSkill

    times, pos = [], []
    for seed in range(4):
        t, q = motion(seed=seed, duration=2.5, rate=40.0)
        times.append(t)
        pos.append(q)
    path = tmp_path_factory.mktemp("attack_models") / "good.npz"
    MotionSkill(space="cartesian", n_components=3, random_state=0).fit(times, pos).save(path)
    return path


def _arrays(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _with_skill_meta(arrays: dict, **changes) -> dict:
    """Copy of the npz arrays with fields of the skill metadata (or its params) replaced."""
    out = dict(arrays)
    meta = json.loads(str(out["metadata"]))
    for key, value in changes.items():
        if key in meta["skill"]["params"]:
            meta["skill"]["params"][key] = value
        else:
            meta["skill"][key] = value
    out["metadata"] = np.array(json.dumps(meta))
    return out


def _save(path: Path, arrays: dict) -> Path:
    np.savez(path, **arrays)
    return path


def _load(path: Path):
    from gmmkvs_ros.robot.skill import MotionSkill

    return MotionSkill.load(str(path))


# ------------------------------------------------------------------- model files (core)
def test_model_file_that_is_a_fifo_is_refused_without_blocking(tmp_path):
    """On main np.load opened the FIFO and blocked forever (the generator's model
    callback group hung: no diagnostics, no later announcement was ever loaded)."""
    fifo = tmp_path / "skill.npz"
    os.mkfifo(fifo)
    code = textwrap.dedent(f"""
        from gmmkvs_ros.robot.skill import MotionSkill
        from gmmkvs_ros.learning.errors import ModelFileError
        try:
            MotionSkill.load({str(fifo)!r})
        except ModelFileError as err:
            print("REFUSED", err)
    """)
    try:
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                             timeout=60).stdout
    except subprocess.TimeoutExpired:
        pytest.fail("loading a FIFO as a model file blocked (no answer within 60 s)")
    assert "REFUSED" in out and "not a regular file" in out, out


def test_zip_bomb_model_is_refused_before_decompression(good_model, tmp_path):
    """A 300 MB entry of zeros compresses to ~0.3 MB; main decompressed all of it (a 2 GB
    variant took 2 GB of memory and 8 s of the generator's model callback group)."""
    from gmmkvs_ros.learning.errors import ModelFileError

    bomb = tmp_path / "bomb.npz"
    bomb.write_bytes(good_model.read_bytes())
    n = 300 * 2**20 // 8
    with zipfile.ZipFile(bomb, "a", compression=zipfile.ZIP_DEFLATED) as zf:
        header = io.BytesIO()
        np.lib.format.write_array_header_1_0(
            header, {"descr": "<f8", "fortran_order": False, "shape": (n,)})
        with zf.open("padding.npy", "w", force_zip64=True) as fh:
            fh.write(header.getvalue())
            chunk = bytes(8 << 20)
            for _ in range(n * 8 // len(chunk)):
                fh.write(chunk)
            fh.write(bytes(n * 8 % len(chunk)))
    assert bomb.stat().st_size < 5 * 2**20
    tracemalloc.start()
    try:
        with pytest.raises(ModelFileError, match="decompress"):
            _load(bomb)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 64 * 2**20, f"{peak / 2**20:.0f} MB allocated while refusing the bomb"


def test_npy_header_claiming_a_huge_array_is_a_model_file_error(good_model, tmp_path):
    """Main raised MemoryError (not ModelFileError) from a 100-byte entry claiming 745 GiB."""
    from gmmkvs_ros.learning.errors import ModelFileError

    path = tmp_path / "huge_header.npz"
    path.write_bytes(good_model.read_bytes())
    with zipfile.ZipFile(path, "a") as zf:
        header = io.BytesIO()
        np.lib.format.write_array_header_1_0(
            header, {"descr": "<f8", "fortran_order": False, "shape": (10**11,)})
        zf.writestr("extra.npy", header.getvalue() + bytes(64))
    with pytest.raises(ModelFileError):
        _load(path)


def test_model_with_thousands_of_entries_is_refused(good_model, tmp_path):
    from gmmkvs_ros.learning.errors import ModelFileError

    arrays = _arrays(good_model)
    arrays.update({f"x{i}": np.zeros(1) for i in range(200)})
    with pytest.raises(ModelFileError, match="entries"):
        _load(_save(tmp_path / "many.npz", arrays))


def test_non_symmetric_covariance_is_refused(good_model, tmp_path):
    from gmmkvs_ros.learning.errors import ModelFileError

    arrays = _arrays(good_model)
    cov = arrays["covariances"].copy()
    cov[0, 0, 1] += 5.0  # still passes the Cholesky of GMR: main loaded and planned with it
    arrays["covariances"] = cov
    with pytest.raises(ModelFileError, match="symmetric"):
        _load(_save(tmp_path / "asym.npz", arrays))


@pytest.mark.parametrize("held", [[[math.nan] * 3] * 3, (np.eye(3) * 5.0).tolist(),
                                  np.diag([1.0, 1.0, -1.0]).tolist()],
                         ids=["nan", "scaled", "reflection"])
def test_held_orientation_must_be_a_rotation(good_model, tmp_path, held):
    """Main loaded these; planning then failed with 'SVD did not converge' (NaN) or IK."""
    from gmmkvs_ros.learning.errors import ModelFileError

    arrays = _with_skill_meta(_arrays(good_model), held_orientation=held)
    with pytest.raises(ModelFileError, match="rotation|NaN"):
        _load(_save(tmp_path / "held.npz", arrays))


def test_rollout_bound_is_limited(good_model, tmp_path):
    """max_duration 1e7 s at rollout_dt 1 ms: main loaded it, and with a model that never
    reaches its target ~/generate rolled out 10^10 steps (memory +50 MB/s, no answer)."""
    from gmmkvs_ros.learning.errors import ModelFileError
    from gmmkvs_ros.robot.skill import MotionSkill, SkillInputError

    arrays = _with_skill_meta(_arrays(good_model), max_duration=1e7, rollout_dt=1e-3)
    with pytest.raises(ModelFileError, match="rollout"):
        _load(_save(tmp_path / "endless.npz", arrays))
    with pytest.raises(SkillInputError, match="rollout"):
        MotionSkill(max_duration=1e7, rollout_dt=1e-3)._validate_params()
    MotionSkill(max_duration=60.0, rollout_dt=0.01)._validate_params()  # defaults still fine


def test_model_for_another_arm_is_refused(good_model, tmp_path):
    """Held up on main too: other joint names, or another URDF, are refused at load."""
    from gmmkvs_ros.learning.errors import ModelFileError

    other = _with_skill_meta(_arrays(good_model), joint_names=[f"joint_{i}" for i in range(1, 7)])
    with pytest.raises(ModelFileError, match="joints"):
        _load(_save(tmp_path / "other_joints.npz", other))
    meta = json.loads(str(_arrays(good_model)["metadata"]))
    urdf = dict(meta["skill"]["urdf"], sha256="0" * 64)
    if "reference_poses" in urdf:  # the arm is identified by where its flange lies
        urdf["reference_poses"] = (np.asarray(urdf["reference_poses"]) + 0.05).tolist()
    with pytest.raises(ModelFileError, match="URDF|different arm"):
        _load(_save(tmp_path / "other_urdf.npz", _with_skill_meta(_arrays(good_model), urdf=urdf)))


# --------------------------------------------------------- files where files do not belong
def test_atomic_write_does_not_replace_a_fifo_or_device(tmp_path):
    """On main a model_path naming a FIFO (or, as root, /dev/zero) was replaced by a file."""
    from gmmkvs_ros.data.fileio import atomic_write_bytes

    fifo = tmp_path / "skill.npz"
    os.mkfifo(fifo)
    with pytest.raises(OSError, match="not a regular file"):
        atomic_write_bytes(fifo, b"model")
    assert fifo.is_fifo()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["skill.npz"]  # no temporary left


def test_learner_refuses_a_fifo_as_model_path(tmp_path):
    from gmmkvs_ros.app.training import TrainingError
    from gmmkvs_ros.app.training import install_model as _save_atomically

    fifo = tmp_path / "skill.npz"
    os.mkfifo(fifo)
    with pytest.raises(TrainingError, match="not a regular file"):
        _save_atomically(object(), fifo)  # refused before the skill is touched
    assert fifo.is_fifo()


@pytest.mark.parametrize("value,fragment", [
    ("/tmp/a\x00b", "NUL"), ("x" * 5000, "characters long"),
])
def test_string_parameters_refuse_nul_and_overlong_text(value, fragment):
    from gmmkvs_ros.ros.params import ParamSpec

    assert fragment in ParamSpec("model_path", "a", "path").validate(value)
    assert fragment in ParamSpec("bag_paths", (), "paths", kind="str_list").validate(["ok", value])
    assert ParamSpec("model_path", "a", "path").validate("/tmp/" + "a" * 300) is None


# ------------------------------------------------------------------ timestamps going back
def _write_bag(bag_dir: Path, stamps_ns, log_ns, positions) -> Path:
    """A JointState bag whose header stamps and receive (log) times are given separately."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    JS, Header, Time = (ts.types[n] for n in ("sensor_msgs/msg/JointState",
                                              "std_msgs/msg/Header", "builtin_interfaces/msg/Time"))
    with Writer(bag_dir, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection("/joint_states", JS.__msgtype__, typestore=ts)
        for s, t, q in zip(stamps_ns, log_ns, positions):
            msg = JS(header=Header(stamp=Time(sec=int(s) // 10**9, nanosec=int(s) % 10**9),
                                   frame_id=""),
                     name=list(JOINTS), position=np.ascontiguousarray(q, dtype=np.float64),
                     velocity=np.zeros(0), effort=np.zeros(0))
            w.write(conn, int(t), ts.serialize_cdr(msg, JS.__msgtype__))
    return bag_dir


def test_header_stamps_stepping_back_do_not_scramble_the_demonstration(tmp_path):
    """The arm's clock steps back 5 s halfway through (NTP, a restarted driver). Main
    sorted by stamp: the end of the motion came first, interleaved with its start, and
    training went on without a word. The receive times are monotonic: use them."""
    from gmmkvs_ros.data.demos import read_demonstration

    t, q = motion(seed=1, duration=6.0, rate=100.0)
    log_ns = 1_700_000_000_000_000_000 + np.round(t * 1e9).astype(np.int64)
    stamps = log_ns.copy()
    stamps[t >= 3.0] -= 5_000_000_000
    bag = _write_bag(tmp_path / "back", stamps, log_ns, q)
    with pytest.warns(Warning, match="back"):
        demo = read_demonstration(bag)
    assert demo.stats["time_source"] == "receive"
    np.testing.assert_allclose(demo.positions, q)  # the recorded order, nothing dropped
    np.testing.assert_allclose(demo.times, t, atol=1e-9)


def test_small_stamp_reordering_is_still_sorted(tmp_path):
    """Two neighbours swapped (multi-threaded publisher): still timed by the stamps."""
    from gmmkvs_ros.data.demos import read_demonstration

    t, q = motion(seed=2, duration=2.0, rate=100.0)
    stamps = 1_700_000_000_000_000_000 + np.round(t * 1e9).astype(np.int64)
    log_ns = stamps + 1_000_000
    order = np.arange(len(t))
    order[[50, 51]] = order[[51, 50]]
    bag = _write_bag(tmp_path / "swap", stamps[order], log_ns, q[order])
    demo = read_demonstration(bag)
    assert demo.stats["time_source"] == "header" and demo.stats["out_of_order"] == 1
    np.testing.assert_allclose(demo.positions, q)


# ===================================================================== over the graph
ros = pytest.mark.ros


@pytest.fixture(scope="module")
def graph(tmp_path_factory, good_model):
    """generator (dry run, on its own model topic) and a probe, on a private domain."""
    pytest.importorskip("rclpy")
    import rosgraph as rg
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String
    from std_srvs.srv import Trigger

    work = tmp_path_factory.mktemp("attack_graph")
    dom = rg.allocate_domain_id()
    probe = rg.Probe(dom, "attack_probe")
    diag = probe.subscribe(DiagnosticArray, "/diagnostics", 200)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    announce = probe.publisher(String, "/attack/model", latched)
    gen = rg.NodeProcess("generator", dom, log_dir=work / "logs", params={
        "model_path": str(good_model), "model_topic": "/attack/model", "dry_run": True,
        "trajectory_topic": "/attack/joint_trajectory", "diagnostics_period": 0.2,
        "execution": "topic"})
    try:
        probe.client(Trigger, "/generator/generate", timeout=30.0)
    except TimeoutError:
        gen.close()
        probe.close()
        raise AssertionError(f"generator did not come up:\n{gen.output()}")
    yield {"rg": rg, "probe": probe, "gen": gen, "diag": diag, "work": work,
           "announce": lambda path, seq: announce.publish(
               String(data=json.dumps({"model_path": str(path), "sequence": seq}))),
           "announce_raw": lambda text: announce.publish(String(data=text))}
    gen.close()
    probe.close()
    rg.release_domain_id(dom)


def _generator_status(graph, since: int, predicate, timeout: float = 20.0, what: str = ""):
    """The first generator DiagnosticStatus (as a dict of values) after index ``since``
    for which ``predicate(values)`` holds."""
    def find(msgs):
        for m in msgs[since:]:
            for st in m.status:
                if "generator" in st.name:
                    values = {kv.key: kv.value for kv in st.values}
                    if predicate(values):
                        return values
        return None

    return graph["diag"].wait_for(find, timeout=timeout, what=what or "generator diagnostics")


def _alive(graph) -> None:
    assert graph["gen"].alive(), f"generator died:\n{graph['gen'].output()[-3000:]}"
    assert "use_sim_time" in graph["probe"].get_parameters("generator", ["use_sim_time"])


@ros
def test_generator_survives_a_model_path_it_cannot_stat(graph):
    """On main a model_path with a 300-character file name passed the parameter check,
    then Path.is_file() raised ENAMETOOLONG in the post-set callback and the exception
    ended the generator's executor: the process died."""
    probe = graph["probe"]
    (res,) = probe.set_parameters("generator", {"model_path": "/tmp/" + "a" * 300 + ".npz"})
    assert res.successful, res.reason
    _alive(graph)
    # (a NUL character does not survive the trip: rcl passes strings as C strings)
    (res,) = probe.set_parameters("generator", {"model_path": "/tmp/" + "b" * 5000})
    assert not res.successful and "characters long" in res.reason, res.reason
    _alive(graph)
    r = probe.trigger("/generator/generate", timeout=20.0)
    assert not r.success and "joint_states" in r.message  # still serving, no state yet


@ros
def test_generator_keeps_serving_after_a_fifo_model_announcement(graph, good_model, tmp_path):
    """On main the model callback group blocked in open() on the FIFO for good: the
    generator's diagnostics stopped and every later announcement was ignored."""
    fifo = tmp_path / "announced.npz"
    os.mkfifo(fifo)
    since = len(graph["diag"])
    graph["announce"](fifo, 101)
    values = _generator_status(graph, since, lambda v: str(fifo) in v.get("model_error", ""),
                               what="the FIFO reported in model_error")
    assert "not a regular file" in values["model_error"]
    endless = _save(tmp_path / "endless.npz",
                    _with_skill_meta(_arrays(good_model), max_duration=1e7, rollout_dt=1e-3))
    since = len(graph["diag"])
    graph["announce"](endless, 102)
    values = _generator_status(graph, since, lambda v: str(endless) in v.get("model_error", ""),
                               what="the endless-rollout model refused")
    assert "rollout" in values["model_error"]
    copy = tmp_path / "good_again.npz"
    copy.write_bytes(good_model.read_bytes())
    since = len(graph["diag"])
    graph["announce"](copy, 103)
    _generator_status(graph, since, lambda v: v.get("model_path") == str(copy)
                      and "model_error" not in v, what="the good model loaded after both")
    _alive(graph)


@ros
def test_generator_survives_malformed_model_announcements(graph, good_model, tmp_path):
    """On main '[' * 100000 on the model topic raised RecursionError in json.loads, which
    the announcement handler did not catch: the exception ended the generator's spin and
    the process died. Anyone on the graph can publish there."""
    for seq, text in enumerate(["[" * 100_000, "[1, 2]", json.dumps({"model_path": ["x"]}),
                                json.dumps({"model_path": "x" * 100_000})], start=201):
        graph["announce_raw"](text)
        time.sleep(0.3)
        _alive(graph)
    copy = tmp_path / "after_malformed.npz"
    copy.write_bytes(good_model.read_bytes())
    since = len(graph["diag"])
    graph["announce"](copy, 210)
    _generator_status(graph, since, lambda v: v.get("model_path") == str(copy),
                      what="a good model loaded after the malformed announcements")
    _alive(graph)


def test_a_raising_callback_does_not_end_the_node(tmp_path):
    """run_node keeps spinning after a callback raised (logged with its traceback): a
    node keeps running after a failed request, whatever the bug behind it."""
    import rosgraph as rg

    marker = tmp_path / "second_tick"
    code = textwrap.dedent(f"""
        import sys
        from rclpy.node import Node
        from gmmkvs_ros.ros.nodes._common import run_node

        class Flaky(Node):
            def __init__(self):
                super().__init__("flaky_attack_node")
                self.n = 0
                self.create_timer(0.05, self.tick)

            def tick(self):
                self.n += 1
                if self.n == 1:
                    raise RuntimeError("bug in a callback")
                if self.n == 3:
                    open({str(marker)!r}, "w").write("alive")

        sys.exit(run_node(Flaky, []))
    """)
    dom = rg.allocate_domain_id()
    proc = subprocess.Popen([sys.executable, "-c", code], env=rg.ros_env(dom),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        rg.wait_until(lambda: marker.exists() or proc.poll() is not None, 30.0, "two more ticks")
        assert proc.poll() is None and marker.exists(), proc.communicate(timeout=10)[0]
        proc.terminate()
        out, _ = proc.communicate(timeout=20)
        assert proc.returncode == 0, out
        assert "bug in a callback" in out and "keeps running" in out, out
    finally:
        if proc.poll() is None:
            proc.kill()
        rg.release_domain_id(dom)


@ros
def test_auto_recording_survives_a_clock_step_back(tmp_path):
    """On main before h/rec's fix (issue 14 item 8) the motion was timed by header stamps:
    the 5 s step back made its length negative and the 3 s demonstration was discarded
    as a blip. Kept as a regression test of that fix."""
    import rosgraph as rg
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    dom = rg.allocate_domain_id()
    demo_dir = tmp_path / "demos"
    with rg.Probe(dom, "attack_clock_probe") as probe:
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        status = probe.subscribe(String, "/recorder/status", latched)
        rec = rg.NodeProcess("recorder", dom, log_dir=tmp_path / "logs",
                             params={"demo_dir": str(demo_dir), "segmentation": "auto"})
        try:
            status.wait_for(1, timeout=30.0, what="recorder status")
            pub = probe.publisher(JointState, "/joint_states", 100)
            probe.wait_for_subscribers(pub, 1)
            t, q = motion(seed=1, duration=3.0, rate=100.0)
            # 1 s still, the 3 s motion (clock steps back 5 s 1.5 s into it), 2 s still
            T = np.concatenate([np.arange(100) / 100.0, 1.0 + t, 4.0 + np.arange(1, 201) / 100.0])
            Q = np.vstack([np.repeat(q[:1], 100, 0), q, np.repeat(q[-1:], 200, 0)])
            base = probe.node.get_clock().now().nanoseconds
            t0 = time.monotonic()
            for ti, qi in zip(T, Q):
                while time.monotonic() - t0 < ti:
                    time.sleep(0.001)
                ns = base + int(ti * 1e9) - (5_000_000_000 if ti >= 2.5 else 0)
                m = JointState(name=list(JOINTS), position=[float(x) for x in qi])
                m.header.stamp.sec, m.header.stamp.nanosec = ns // 10**9, ns % 10**9
                pub.publish(m)
            last = status.wait_for(
                lambda ms: json.loads(ms[-1].data)["last"] and json.loads(ms[-1].data),
                timeout=15.0, what="the demonstration's end")["last"]
        finally:
            rec.close()
    assert last.get("saved"), last
    assert sorted(p.name for p in demo_dir.glob("demo_*")), "no bag saved"


@ros
def test_generate_requests_queued_before_a_stop_do_not_move_the_arm(tmp_path, good_model):
    """Observed on main: 6 ~/generate calls sent at once, ~/stop 0.3 s after the first
    trajectory reached the controller: stop answered 'holding', then 3 more trajectories
    were published and the arm moved 0.59 rad to the target. Fixed: a ~/generate that
    arrives while one is served is refused as busy instead of queued."""
    import rosgraph as rg
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from std_srvs.srv import Trigger
    from trajectory_msgs.msg import JointTrajectory

    dom = rg.allocate_domain_id()
    with rg.Probe(dom, "attack_queue_probe") as probe:
        traj = probe.subscribe(JointTrajectory, "/joint_trajectory_controller/joint_trajectory", 50)
        states = probe.subscribe(JointState, "/joint_states", 5000)
        diag = probe.subscribe(DiagnosticArray, "/diagnostics", 100)
        sim = rg.NodeProcess("sim_arm", dom, log_dir=tmp_path / "logs")
        gen = rg.NodeProcess("generator", dom, log_dir=tmp_path / "logs",
                             params={"model_path": str(good_model), "waypoint_period": 0.002,
                                     "execution": "topic"})
        try:
            cli = probe.client(Trigger, "/generator/generate", timeout=30.0)
            states.wait_for(20, timeout=20.0, what="sim_arm states")
            rg.wait_generator_has_states(diag)  # else every call is answered "no joint states"
            futures = [cli.call_async(Trigger.Request()) for _ in range(10)]
            try:
                traj.wait_for(1, timeout=30.0, what="the first trajectory")
            except TimeoutError as err:
                answers = [f.result().message.split(" | ")[0] for f in futures if f.done()]
                raise AssertionError(f"{err}; answers so far: {answers}") from err
            time.sleep(0.3)
            answer = probe.call(Trigger, "/generator/stop", timeout=10.0)
            assert answer.success, answer.message
            t_stop, n_stop = time.monotonic(), len(states)
            rg.wait_until(lambda: all(f.done() for f in futures), 60.0, "every queued request")
            time.sleep(1.0)
            after = [m for m, t in zip(traj.messages, traj.stamps) if t > t_stop and len(m.points) > 1]
            from gmmkvs_ros.ros.conversions import joint_state_to_arrays

            q = np.array([joint_state_to_arrays(m).positions for m in states.messages[n_stop:]])
        finally:
            gen.close()
            sim.close()
    rg.release_domain_id(dom)
    assert not after, f"{len(after)} trajectories reached the controller after ~/stop answered"
    assert np.max(np.abs(q - q[-1])) < 0.05, "the arm moved on after the stop"
