"""``gmmkvs demo``: a shortened whole loop (4 demonstrations, 1 held out) and Ctrl-C teardown.

The demo runs as its own process on this module's ROS_DOMAIN_ID (loopback only) and
starts sim_arm, recorder, learner and generator itself.
"""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import rosgraph as rg



def _pid_alive(pid: int) -> bool:
    import psutil

    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


class _StateOnly:
    """The part of a demo Session that move_to reads before it sends anything."""

    def __init__(self, q):
        self.q = q
        self.events = []

    def state(self):
        import numpy as np

        return self.q.copy(), np.zeros(6)


class _Recorder:
    def __init__(self):
        self.sent = []

    def publish(self, msg):
        self.sent.append(msg)


@pytest.mark.parametrize("dq", [[0, 0.8, 0, 0, 0, 0], [1.5, 0, 0, 0, 0, 0]],
                         ids=["shoulder", "base"])
def test_jog_leaving_the_workspace_is_refused_before_anything_is_sent(dq):
    """The demo's jog to a start pose passes the workspace gate like a generated motion:
    a straight joint move that leaves the keep-in box is refused with the gate's reason and
    never reaches the controller topic."""
    import numpy as np

    from gmmkvs_ros.cli._demo_session import DemoFailed, move_to
    from gmmkvs_ros.robot.skill import MotionSkill
    from gmmkvs_ros.robot.timing import load_joint_limits
    from test_skill import demos

    times, pos = demos()
    skill = MotionSkill(space="cartesian", n_components=3, random_state=0).fit(times, pos)
    q0 = np.asarray(pos[0][0], float)
    pub = _Recorder()
    with pytest.raises(DemoFailed, match=r"rejected by the workspace check: workspace_box: "):
        move_to(_StateOnly(q0), pub, q0 + np.array(dq), load_joint_limits(), skill)
    assert pub.sent == []


def test_path_comparison_is_by_arc_length_in_mm():
    import numpy as np

    from gmmkvs_ros.cli._demo_report import compare_paths, resample_by_arc_length

    s = np.linspace(0.0, 1.0, 50)
    path = np.column_stack([s, np.sin(s), 0.0 * s])
    slow_start = np.column_stack([s**3, np.sin(s**3), 0.0 * s])  # same path, other speed
    assert compare_paths(path, slow_start, path[-1])["mae"] < 0.5
    shifted = path + np.array([0.0, 0.0, 0.01])
    scores = compare_paths(path, shifted, path[-1])
    assert scores["mae"] == pytest.approx(10.0) and scores["rmse"] == pytest.approx(10.0)
    assert scores["final_distance"] == pytest.approx(10.0)
    pts = resample_by_arc_length(np.repeat(path, 3, axis=0), 20)  # duplicates are harmless
    assert pts.shape == (20, 3) and np.allclose(pts[0], path[0]) and np.allclose(pts[-1], path[-1])


def test_out_folder_reused_only_when_written_by_the_demo(tmp_path):
    from gmmkvs_ros.cli.demo import _prepare_out
    from gmmkvs_ros.cli._demo_session import DemoFailed

    out = tmp_path / "out"
    _prepare_out(out)
    (out / "demos" / "demo_01").mkdir(parents=True)
    (out / "results.json").write_text("{}")
    _prepare_out(out)  # a second run replaces the first one's outputs
    assert sorted(p.name for p in out.iterdir()) == [".gmmkvs_demo"]
    other = tmp_path / "precious"
    other.mkdir()
    (other / "thesis.tex").write_text("keep me")
    with pytest.raises(DemoFailed, match="not empty"):
        _prepare_out(other)
    assert (other / "thesis.tex").read_text() == "keep me"


@pytest.mark.ros
@pytest.mark.slow
def test_shortened_demo_runs_end_to_end(domain, tmp_path, control_msgs_env):
    """As `make demo` runs it: with control_msgs, so the generator uses the action."""
    from rosbags.highlevel import AnyReader

    out = tmp_path / "demo"
    t0 = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-m", "gmmkvs_ros.cli", "demo", "--out", str(out), "--limit", "4",
         "--holdout", "4", "--guide-speed", "4", "--domain-id", str(domain), "--timeout", "110"],
        env=rg.ros_env(domain), capture_output=True, text=True, timeout=150, check=False)
    wall = time.monotonic() - t0
    print(f"\nshortened demo: {wall:.1f} s\n{proc.stdout[-2500:]}")
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    res = json.loads((out / "results.json").read_text())
    assert res["ok"] and res["domain_id"] == domain
    assert res["execution"] == "action" and "FollowJointTrajectory" in proc.stdout
    assert res["exit_codes"] == {n: 0 for n in ("sim_arm", "recorder", "learner", "generator")}
    assert not any(_pid_alive(p) for p in res["pids"].values())
    assert [r["name"] for r in res["recorded"]] == [f"demo_0{i}" for i in range(1, 5)]
    for r in res["recorded"]:
        assert (Path(r["path"]) / "metadata.yaml").is_file() and r["messages"] > 100
    assert res["training"]["n_demos"] == 3 and 1 <= res["k"] <= 15
    assert f"k = {res['k']}" in proc.stdout
    (trial,) = res["trials"]
    assert trial["held_out"] == "demo_04"
    # Bounds from what this shortened demo achieves (measured: MAE 47.7 mm, RMSE 50.3 mm,
    # floor 50.9 mm, final 0.000 mm; `make demo` with 6 demonstrations: MAE 42.5-63 mm,
    # final 0.00 mm). Margin ~1.5x on the MAE, and the end point within 1 mm: a broken
    # GMR or skill wanders further off, or stops short of the target.
    assert trial["final_distance_to_target_mm"] < 1.0, trial
    # the executed path of the default (phase) skill against the data's floor: the
    # nearest of the 3 training demonstrations moved to the held-out start
    assert trial["floor_shift_mm"] > 0.0 and trial["floor_fade_mm"] > 0.0
    assert trial["rmse_mm"] >= trial["mae_mm"] > 0.0
    assert trial["mae_mm"] < 75.0, trial
    assert trial["mae_mm"] < 1.5 * trial["floor_shift_mm"], trial
    assert "floor" in proc.stdout and "lift mm" in proc.stdout
    assert all(Path(p).is_file() for p in res["plots"])
    # the session bag holds the whole graph's traffic and reads back
    bag = Path(res["session_bag"]["path"])
    with AnyReader([bag]) as reader:
        topics = {c.topic for c in reader.connections}
        count = sum(1 for _ in reader.messages())
    for topic in ("/joint_states", "/joint_trajectory_controller/joint_trajectory",
                  "/learner/model", "/generator/planned_path", "/sim_arm/events"):
        assert topic in topics, topics
    assert count == res["session_bag"]["messages"] > 1000


@pytest.mark.ros
@pytest.mark.slow
def test_ctrl_c_tears_down_every_node(domain, tmp_path):
    out = tmp_path / "demo_interrupted"
    proc = subprocess.Popen(
        [sys.executable, "-m", "gmmkvs_ros.cli", "demo", "--out", str(out), "--limit", "4",
         "--holdout", "4", "--guide-speed", "4", "--domain-id", str(domain)],
        env=rg.ros_env(domain), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines = []
    try:
        deadline = time.monotonic() + 90
        for line in proc.stdout:  # returns as soon as the demo prints progress
            lines.append(line)
            if "recorded demo_01" in line or time.monotonic() > deadline:
                break
        assert any("recorded demo_01" in ln for ln in lines), "".join(lines)
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=60)
        lines.append(proc.stdout.read())
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    text = "".join(lines)
    assert rc == 130, text
    assert "interrupted" in text
    res = json.loads((out / "results.json").read_text())
    assert not res["ok"] and "interrupted" in res["error"]
    assert res["exit_codes"] == {n: 0 for n in ("sim_arm", "recorder", "learner", "generator")}
    assert not any(_pid_alive(p) for p in res["pids"].values())
