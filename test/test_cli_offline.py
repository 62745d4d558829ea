"""Smoke tests of the offline CLI on msg_samples: train -> generate, inspect, evaluate, recover."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from bad_bags import messages_before
from gmmkvs_ros import cli
from gmmkvs_ros.data.demos import read_demonstration
from gmmkvs_ros.data.arm import JOINT_NAMES

SAMPLES = Path(__file__).resolve().parent.parent / "msg_samples" / "demos"
MINE = ("train", "generate", "inspect", "evaluate", "make-samples", "recover")


def run(argv, capsys):
    try:
        rc = cli.main([str(a) for a in argv])
    except SystemExit as exc:
        rc = exc.code if isinstance(exc.code, int) else 1
    out = capsys.readouterr()
    return int(rc or 0), out.out, out.err


@pytest.mark.parametrize("cmd", MINE)
def test_help(cmd, capsys):
    rc, out, _ = run([cmd, "--help"], capsys)
    assert rc == 0 and out.startswith(f"usage: gmmkvs {cmd}")


@pytest.fixture(scope="module")
def subset(tmp_path_factory):
    """Three sample bags (a fresh clone has them in msg_samples/demos)."""
    root = tmp_path_factory.mktemp("subset")
    for name in ("demo_02", "demo_05", "demo_08"):
        shutil.copytree(SAMPLES / name, root / name)
    return root


@pytest.fixture(scope="module")
def model(subset, tmp_path_factory):
    import contextlib
    import io

    out = tmp_path_factory.mktemp("model") / "skill.npz"
    buf, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(err):
        rc = cli.main(["train", str(subset), "-o", str(out), "--rate", "50", "--k-max", "8"])
    assert rc == 0, err.getvalue()
    return out, buf.getvalue(), err.getvalue()


def test_train_prints_k_curve_timings_and_writes_plots(model):
    path, out, err = model
    assert path.is_file()
    assert "chosen k = " in out and "<- chosen" in out
    assert "timings: read" in out and ", fit " in out and ", save " in out
    assert "read 3/3" in err  # progress
    plots = path.with_name("skill_plots")
    assert (plots / "k_selection.png").stat().st_size > 1000
    assert (plots / "reproductions_3d.png").stat().st_size > 1000


def test_generate_yaml_and_bag(model, tmp_path, capsys):
    path = model[0]
    q0 = read_demonstration(SAMPLES / "demo_04").positions[0]
    start = ",".join(f"{v:.6f}" for v in q0)
    rc, _, err = run(["generate", path, f"--start={start}", "-o", tmp_path / "t.yaml"], capsys)
    assert rc == 0, err
    msg = yaml.safe_load((tmp_path / "t.yaml").read_text())
    assert msg["joint_names"] == list(JOINT_NAMES)
    assert msg["header"]["stamp"] == {"sec": 0, "nanosec": 0}
    pts = msg["points"]
    t = [p["time_from_start"]["sec"] + 1e-9 * p["time_from_start"]["nanosec"] for p in pts]
    assert np.all(np.diff(t) > 0) and t[0] > 0
    assert np.allclose(pts[0]["positions"], q0, atol=1e-6)
    assert pts[-1]["velocities"] == [0.0] * 6
    assert "validated" in err
    # the same as a rosbag2 bag with one JointTrajectory message (start as separate numbers)
    rc, _, err = run(["generate", path, "--start", *[f"{v:.6f}" for v in q0],
                      "-o", tmp_path / "traj_bag"], capsys)
    assert rc == 0, err
    from rosbags.highlevel import AnyReader

    with AnyReader([tmp_path / "traj_bag"]) as reader:
        (conn, _t, raw), = list(reader.messages())
        traj = reader.deserialize(raw, conn.msgtype)
    assert conn.topic == "/joint_trajectory_controller/joint_trajectory"
    assert len(traj.points) == len(pts)
    assert np.allclose(traj.points[-1].positions, pts[-1]["positions"])
    # a refusal writes nothing and says why
    rc, _, err = run(["generate", path, "--start", "0,0,0,0,0", "-o", tmp_path / "bad.yaml"], capsys)
    assert rc != 0 and "--start needs 6" in err and not (tmp_path / "bad.yaml").exists()


def test_inspect_bag_and_model(model, capsys):
    rc, out, err = run(["inspect", SAMPLES / "demo_03", model[0]], capsys)
    assert rc == 0, err
    assert "/joint_states  sensor_msgs/msg/JointState" in out
    assert "demonstration: 974 joint states" in out
    assert "model, phase mode, d = 3" in out and "cartesian space" in out  # the default
    rc, out, _ = run(["inspect", "--json", SAMPLES / "demo_03"], capsys)
    info = json.loads(out)[0]
    assert info["demonstration"]["samples"] == 974 and info["messages"] == 974


def test_evaluate_small(subset, tmp_path, capsys):
    rc, out, err = run(["evaluate", subset, "--out", tmp_path / "ev", "--k-max", "6",
                        "--no-figures", "--quiet"], capsys)
    assert rc == 0, err
    assert "8.4633" in out and "5.8294" in out  # the paper's Table 2 beside ours
    res = json.loads((tmp_path / "ev" / "results.json").read_text())
    assert res["tests"] == ["demo_02", "demo_05", "demo_08"]
    assert len(res["rows"]) == 12
    for row in res["rows"]:
        assert row["mae_mm"] > 0 and row["rmse_mm"] >= row["mae_mm"]
        assert row["floor_fade_mm"] > 0 and row["floor_shift_mm"] > 0
    assert set(res["summary"]) == {"DMP", "GMM", "GMM-KVS", "GMM-KVS-phase"}
    # the default ends at the goal and its path is within 3x the data's floor (the faded
    # floor; the state-mode rows are not held to this)
    ph = res["posthoc_path_summary"]["GMM-KVS-phase"]
    assert ph["avg_mae_mm"] < 3.0 * ph["avg_floor_fade_mm"]
    assert ph["avg_mae_mm"] < res["posthoc_path_summary"]["GMM-KVS"]["avg_mae_mm"]
    for row in res["rows"]:
        if row["method"] == "GMM-KVS-phase":
            assert row["posthoc_path"]["final_distance_mm"] < 10.0  # the learned goal ~ demo end
    assert "floor" in out
    table = (tmp_path / "ev" / "table.md").read_text()
    assert "| GMM-KVS |" in table and "Post-hoc" in table and "not in the paper" in table
    with np.load(tmp_path / "ev" / "trajectories.npz", allow_pickle=False) as z:
        assert z["test1__reference"].shape == z["test1__GMM-KVS"].shape


def test_evaluate_needs_three(subset, tmp_path, capsys):
    rc, _, err = run(["evaluate", subset / "demo_02", subset / "demo_05", "--out", tmp_path], capsys)
    assert rc != 0 and "at least 3 demonstrations" in err


def test_recover_moves_staged_partial(tmp_path, capsys):
    demo_dir = tmp_path / "demos"
    shutil.copytree(SAMPLES / "demo_01", demo_dir / "demo_0001")
    staged = demo_dir / ".partial" / "demo_0002"
    staged.mkdir(parents=True)
    data = (SAMPLES / "demo_02" / "demo_02_0.mcap").read_bytes()
    (staged / "demo_0002_0.mcap").write_bytes(data[: len(data) // 2])
    before = (demo_dir / "demo_0001" / "demo_01_0.mcap").read_bytes()
    rc, out, err = run(["recover", demo_dir], capsys)
    assert rc == 0, err
    assert "recovered demo_0002" in out
    demo = read_demonstration(demo_dir / "demo_0002")
    assert demo.n_samples == messages_before(SAMPLES / "demo_02" / "demo_02_0.mcap", len(data) // 2)
    assert (demo_dir / "demo_0001" / "demo_01_0.mcap").read_bytes() == before
    rc, out, _ = run(["recover", demo_dir], capsys)
    assert rc == 0 and "no partial bags" in out
    rc, _, err = run(["recover", tmp_path / "nope"], capsys)
    assert rc == 2 and "nope" in err


def test_recover_nested_staging_bare_partial_and_dry_run(tmp_path, capsys):
    """One walk finds nested .partial folders, bare partial bags and closed-but-staged bags."""
    top = tmp_path / "top"
    data = (SAMPLES / "demo_02" / "demo_02_0.mcap").read_bytes()
    for folder in (top / "sub" / ".partial" / "demo_0001", top / "bare"):
        folder.mkdir(parents=True)
        (folder / f"{folder.name}_0.mcap").write_bytes(data[: len(data) // 2])
    shutil.copytree(SAMPLES / "demo_01", top / "sub" / "demo_0001")  # the staged name is taken
    shutil.copytree(SAMPLES / "demo_03", top / ".partial" / "demo_03")  # complete, never moved
    (top / ".partial" / "empty").mkdir()
    before = sorted(p.relative_to(top) for p in top.rglob("*"))
    rc, out, err = run(["recover", "--dry-run", top], capsys)
    assert rc == 0, err
    assert "3 partial bag(s)" in out and "would move to" in out and "demo_0001_recovered" in out
    assert sorted(p.relative_to(top) for p in top.rglob("*")) == before
    rc, out, err = run(["recover", top], capsys)
    assert rc == 0, err
    assert not (top / ".partial").exists() and not (top / "sub" / ".partial").exists()
    assert read_demonstration(top / "demo_03").n_samples > 0
    assert (top / "bare" / "metadata.yaml").is_file()
    assert sorted(p.name for p in (top / "sub" / "demo_0001_recovered").iterdir()) == [
        "demo_0001_recovered_0.mcap", "demo_0001_recovered_0.mcap.truncated", "metadata.yaml"]
    assert read_demonstration(top / "sub" / "demo_0001_recovered").n_samples == messages_before(
        SAMPLES / "demo_02" / "demo_02_0.mcap", len(data) // 2)
    rc, out, _ = run(["recover", top], capsys)
    assert rc == 0 and "no partial bags" in out


def test_make_samples_refuses_to_overwrite(tmp_path, capsys):
    (tmp_path / "demos").mkdir()
    rc, _, err = run(["make-samples", "-o", tmp_path], capsys)
    assert rc == 1 and "--force" in err


def test_inspect_partial_bag_says_recover(tmp_path, capsys):
    bag = tmp_path / "cut"
    bag.mkdir()
    data = (SAMPLES / "demo_03" / "demo_03_0.mcap").read_bytes()
    (bag / "cut_0.mcap").write_bytes(data[:60000])
    rc, out, err = run(["inspect", bag], capsys)
    assert rc == 0, err
    assert "(PARTIAL)" in out and f"gmmkvs recover {bag}" in out
    assert "truncated or corrupt" in out
    rc, out, err = run(["recover", "--json", "--no-backup", tmp_path], capsys)
    assert rc == 0, err
    rep = json.loads(out.splitlines()[-1])
    assert rep["ok"] and rep["action"] == "rebuilt" and rep["final"] == str(bag)
    assert sorted(p.name for p in bag.iterdir()) == ["cut_0.mcap", "metadata.yaml"]


def test_generate_to_a_goal(model, tmp_path, capsys):
    path = model[0]
    goal = "0.12,0.45,0.25"
    rc, _, err = run(["generate", path, "--start=0,-0.26,1.74,0.43,1.57,0", f"--goal={goal}",
                      "-o", tmp_path / "g.yaml"], capsys)
    assert rc == 0, err
    assert "from the goal, validated" in err
    import yaml

    from gmmkvs_ros.robot.kinematics import ArmKinematics

    doc = yaml.safe_load((tmp_path / "g.yaml").read_text())
    pts = doc["points"] if isinstance(doc, dict) and "points" in doc else doc["trajectory"]["points"]
    q_end = np.asarray(pts[-1]["positions"], float)
    np.testing.assert_allclose(ArmKinematics().fk(q_end)[:3, 3], [0.12, 0.45, 0.25], atol=1e-4)
    rc, _, err = run(["generate", path, "--start=0,-0.26,1.74,0.43,1.57,0", "--goal=1.5,0,0.3"],
                     capsys)
    assert rc != 0 and "outside the arm's reachable workspace" in err
