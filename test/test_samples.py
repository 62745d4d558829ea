"""msg_samples: deterministic regeneration, size, and the properties the README promises."""
from __future__ import annotations

import filecmp
from pathlib import Path

import numpy as np
import pytest
import yaml

from gmmkvs_ros.data.demos import read_demonstration, read_demonstrations
from gmmkvs_ros.robot.kinematics import ArmKinematics
from gmmkvs_ros.data.arm import JOINT_NAMES
from gmmkvs_ros.experiments.samples import (
    PLACE_POSITION,
    SampleError,
    design_demonstrations,
    make_samples,
)

SAMPLES = Path(__file__).resolve().parent.parent / "msg_samples"


@pytest.fixture(scope="module")
def demos():
    return read_demonstrations(SAMPLES / "demos")


def test_regeneration_is_byte_identical(tmp_path):
    report = make_samples(tmp_path)
    assert len(report["files"]) == 20  # 9 x (metadata.yaml + mcap) + 2 YAMLs
    for rel in report["files"]:
        assert filecmp.cmp(SAMPLES / rel, tmp_path / rel, shallow=False), rel
    with pytest.raises(SampleError, match="exist already"):
        make_samples(tmp_path)


def test_size_limit():
    total = sum(f.stat().st_size for f in SAMPLES.rglob("*") if f.is_file())
    assert total <= 5_000_000


def test_nine_bags_at_200_hz(demos):
    assert [Path(d.source).name for d in demos] == [f"demo_{i:02d}" for i in range(1, 10)]
    for d in demos:
        assert d.joint_names == JOINT_NAMES
        assert d.stats["rate_hz"] == pytest.approx(200.0, rel=1e-3)
        assert d.stats["duplicates"] == 0 and d.stats["out_of_order"] == 0
        assert d.velocities is not None
        assert 4.0 < d.duration < 10.0
    info = yaml.safe_load((SAMPLES / "demos" / "demo_01" / "metadata.yaml").read_text())
    assert info["rosbag2_bagfile_information"]["relative_file_paths"] == ["demo_01_0.mcap"]


def test_human_like_motion(demos):
    kin = ArmKinematics()
    ends = []
    for d in demos:
        p = kin.fk_positions(d.positions)
        ends.append(p[-1])
        speed = np.linalg.norm(np.gradient(p, d.times, axis=0), axis=1)
        smooth = np.convolve(speed, np.ones(40) / 40, mode="same")  # 0.2 s average
        n = len(smooth)
        # pauses: only tremor (< 3 mm) for the first/last 0.5 s; the peak lies mid-motion
        assert np.linalg.norm(p[:100] - p[0], axis=1).max() < 0.003
        assert np.linalg.norm(p[-100:] - p[-1], axis=1).max() < 0.003
        peak = int(np.argmax(smooth))
        assert 0.25 * n < peak < 0.75 * n
        assert 0.3 < smooth.max() < 0.6
        # joints stay well inside limits, away from singular poses
        assert np.all(d.positions > kin.lower + 0.5) and np.all(d.positions < kin.upper - 0.5)
        assert min(kin.manipulability(q) for q in d.positions[::50]) > 0.03
    # one place pose, different starts
    ends = np.array(ends)
    assert np.abs(ends - PLACE_POSITION).max() < 0.005
    starts = np.array([kin.fk_positions(d.positions[:1])[0] for d in demos])
    assert np.min([np.linalg.norm(a - b) for i, a in enumerate(starts) for b in starts[i + 1:]]) > 0.03


def test_tremor_6_to_10_hz_about_1_mm(demos):
    kin = ArmKinematics()
    d = demos[0]
    p = kin.fk_positions(d.positions)
    # during the start pause the hand only trembles: remove the mean and look at the spectrum
    n = int(0.55 * 200)
    x = p[:n] - p[:n].mean(axis=0)
    amp = np.abs(x).max()
    assert 0.3e-3 < amp < 2e-3
    spec = np.abs(np.fft.rfft(x, n=4096, axis=0)).sum(axis=1)
    freqs = np.fft.rfftfreq(4096, d=1 / 200)
    assert 5.5 <= freqs[np.argmax(spec[1:]) + 1] <= 10.5


def test_designs_vary_via_points():
    designs = design_demonstrations()
    vias = np.array([d.waypoints[1] - d.waypoints[0] for d in designs])
    assert np.ptp(vias[:, 2]) > 0.02  # lift heights differ
    assert all(np.array_equal(d.waypoints[-1], PLACE_POSITION) for d in designs)


def test_message_yamls():
    js = yaml.safe_load((SAMPLES / "joint_state.yaml").read_text())
    assert js["name"] == list(JOINT_NAMES) and len(js["position"]) == 6
    first = read_demonstration(SAMPLES / "demos" / "demo_01")
    assert np.allclose(js["position"], first.positions[0], atol=1e-6)
    jt = yaml.safe_load((SAMPLES / "joint_trajectory.yaml").read_text())
    assert jt["header"]["stamp"] == {"sec": 0, "nanosec": 0}
    assert jt["joint_names"] == list(JOINT_NAMES)
    t = [p["time_from_start"]["sec"] + p["time_from_start"]["nanosec"] * 1e-9 for p in jt["points"]]
    assert t[0] == pytest.approx(3.0) and np.all(np.diff(t) > 0)
    assert jt["points"][-1]["velocities"] == [0.0] * 6
    assert all(len(p["positions"]) == 6 == len(p["velocities"]) for p in jt["points"])


def _fill(msg, values):
    """Assign YAML values to a real ROS message the way `ros2 topic pub` does (types checked)."""
    import importlib
    import re

    fields = msg.get_fields_and_field_types()
    for key, val in values.items():
        assert key in fields, f"{type(msg).__name__} has no field {key!r}"
        ftype = fields[key]
        m = re.fullmatch(r"sequence<(\w+)/(\w+)>", ftype)
        if m:
            cls = getattr(importlib.import_module(f"{m[1]}.msg"), m[2])
            setattr(msg, key, [_fill(cls(), v) for v in val])
        elif "/" in ftype:
            pkg, name = ftype.split("/")
            sub = getattr(importlib.import_module(f"{pkg}.msg"), name)()
            setattr(msg, key, _fill(sub, val))
        else:
            setattr(msg, key, val)  # rclpy's setters check the type and range
    return msg


def test_message_yamls_fill_real_ros_messages():
    sensor_msgs = pytest.importorskip("sensor_msgs.msg")
    trajectory_msgs = pytest.importorskip("trajectory_msgs.msg")
    js = _fill(sensor_msgs.JointState(), yaml.safe_load((SAMPLES / "joint_state.yaml").read_text()))
    assert list(js.name) == list(JOINT_NAMES) and len(js.position) == 6
    jt = _fill(trajectory_msgs.JointTrajectory(),
               yaml.safe_load((SAMPLES / "joint_trajectory.yaml").read_text()))
    assert len(jt.points) > 10 and jt.points[0].time_from_start.sec == 3
