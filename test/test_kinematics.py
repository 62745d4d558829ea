"""Tests of gmmkvs_ros.robot.kinematics (Pinocchio model of the AUBO-C5); no ROS."""
from __future__ import annotations

import subprocess
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from gmmkvs_ros.robot.kinematics import ArmKinematics, KinematicsError
from gmmkvs_ros.data.arm import JOINT_NAMES
from gmmkvs_ros.data.paths import config_path


@pytest.fixture(scope="module")
def kin() -> ArmKinematics:
    return ArmKinematics()


def test_zero_pose_flange_position(kin):
    T = kin.fk(np.zeros(6), frame="flange")
    np.testing.assert_allclose(T[:3, 3], [0.0, -0.2155, 1.0085], atol=1e-4)
    # tool frame with zero offset is the flange
    np.testing.assert_allclose(kin.fk(np.zeros(6)), T, atol=1e-12)


def test_urdf_names_and_limits_match_the_facts(kin):
    assert kin.joint_names == JOINT_NAMES == (
        "shoulder_joint", "upperArm_joint", "foreArm_joint",
        "wrist1_joint", "wrist2_joint", "wrist3_joint",
    )
    np.testing.assert_allclose(kin.lower, -3.05)
    np.testing.assert_allclose(kin.upper, 3.05)
    # stricter velocity of driver (2.5964/3.1105) and aubo_description (2.566/3.107)
    np.testing.assert_allclose(kin.velocity_limits, [2.566] * 3 + [3.107] * 3)
    root = ET.parse(config_path("aubo_c5.urdf")).getroot()
    masses = {
        link.get("name"): float(link.find("inertial/mass").get("value"))
        for link in root.findall("link") if link.find("inertial") is not None
    }
    assert masses["upperArm_Link"] == pytest.approx(10.836)
    assert masses["wrist3_Link"] == pytest.approx(0.198)
    assert len(masses) == 7


def test_urdf_xml_string_and_tool_offset(kin):
    xml = config_path("aubo_c5.urdf").read_text()
    k2 = ArmKinematics(xml, tool_offset=(0.0, 0.0, 0.1))
    q = np.array([0.2, -0.4, 1.1, 0.3, -0.7, 0.5])
    T_flange = kin.fk(q, frame="flange")
    # tool point is 0.1 m along the flange z axis
    np.testing.assert_allclose(k2.fk(q)[:3, 3], T_flange[:3, 3] + 0.1 * T_flange[:3, 2], atol=1e-12)
    np.testing.assert_allclose(k2.fk(q, frame="flange"), T_flange, atol=1e-12)


def test_batch_fk_matches_single(kin):
    Q = kin.random_configurations(20, rng=3)
    P = kin.fk_positions(Q)
    assert P.shape == (20, 3)
    for q, p in zip(Q, P):
        np.testing.assert_allclose(kin.fk(q)[:3, 3], p, atol=1e-14)


def test_jacobian_matches_finite_differences(kin):
    q = np.array([0.3, -0.2, 1.0, 0.4, 1.2, -0.3])
    J = kin.jacobian(q)
    h = 1e-6
    T0 = kin.fk(q)
    for j in range(6):
        dq = np.zeros(6)
        dq[j] = h
        T1 = kin.fk(q + dq)
        np.testing.assert_allclose((T1[:3, 3] - T0[:3, 3]) / h, J[:3, j], atol=1e-5)
        dR = T1[:3, :3] @ T0[:3, :3].T  # ~ I + [w]x h
        w = np.array([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1]]) / (2 * h)
        np.testing.assert_allclose(w, J[3:, j], atol=1e-5)


def test_manipulability_zero_at_stretched_arm(kin):
    # all zeros: upper arm and forearm aligned (elbow singularity)
    assert kin.manipulability(np.zeros(6)) < 1e-12
    assert kin.manipulability(np.array([0, 0.3, 1.2, 0.3, 1.57, 0])) > 1e-2


def test_fk_ik_round_trip_1000_poses(kin):
    """1000 random reachable full poses, warm start 0.3 rad (std) away: >= 99 % success."""
    rng = np.random.default_rng(12345)
    Q = kin.random_configurations(1000, rng)
    ok = 0
    for q in Q:
        T = kin.fk(q)
        seed = np.clip(q + rng.normal(0.0, 0.3, 6), kin.lower, kin.upper)
        res = kin.ik(T, seed)
        if res.success:
            ok += 1
            assert np.linalg.norm(kin.fk(res.q)[:3, 3] - T[:3, 3]) < 1e-4
            assert kin.within_limits(res.q)
    assert ok / len(Q) >= 0.99, ok


def test_ik_restarts_from_random_seed(kin):
    rng = np.random.default_rng(7)
    q = np.array([0.5, -0.3, 1.4, -0.2, 1.0, 0.4])
    res = kin.ik(kin.fk(q), rng.uniform(kin.lower, kin.upper), restarts=30, rng=1)
    assert res.success
    np.testing.assert_allclose(kin.fk(res.q), kin.fk(q), atol=1e-5)


def test_ik_position_with_orientation_held(kin):
    q0 = np.array([0.1, -0.3, 1.3, 0.2, 1.5, 0.0])
    T0 = kin.fk(q0)
    target = T0[:3, 3] + np.array([0.05, -0.03, 0.02])
    res = kin.ik(target, q0)  # orientation None -> the seed's orientation is held
    assert res.success and res.orientation_error <= 1e-5
    T = kin.fk(res.q)
    np.testing.assert_allclose(T[:3, 3], target, atol=1e-5)
    np.testing.assert_allclose(T[:3, :3], T0[:3, :3], atol=1e-4)
    free = kin.ik(target + np.array([0.0, 0.0, 0.05]), q0, orientation="free")
    assert free.success and free.orientation_error == 0.0


def test_ik_unreachable_target_reports_failure(kin):
    res = kin.ik(np.array([2.0, 0.0, 0.5]), np.zeros(6) + 0.1, restarts=2, rng=0)
    assert not res.success
    assert res.position_error > 0.5
    assert kin.within_limits(res.q)


def test_ik_honours_joint_limits(kin):
    # a pose only reachable with shoulder beyond +3.05 rad: the result must stay inside
    q_out = np.array([3.12, -0.3, 1.3, 0.2, 1.5, 0.0])
    res = kin.ik(kin.fk(q_out), np.array([3.0, -0.3, 1.3, 0.2, 1.5, 0.0]))
    assert kin.within_limits(res.q)


def test_bad_inputs_raise_actionable_errors(kin):
    with pytest.raises(KinematicsError, match="shape"):
        kin.fk(np.zeros(5))
    with pytest.raises(KinematicsError, match="NaN"):
        kin.fk(np.full(6, np.nan))
    with pytest.raises(KinematicsError, match="target"):
        kin.ik(np.zeros(4), np.zeros(6))
    with pytest.raises(KinematicsError, match="frame"):
        kin.fk(np.zeros(6), frame="nope")
    with pytest.raises(KinematicsError, match="does not exist"):
        ArmKinematics("/no/such/file.urdf")
    with pytest.raises(KinematicsError, match="tool_offset"):
        ArmKinematics(tool_offset=(1.0, 2.0))
    bad = config_path("aubo_c5.urdf").read_text().replace("wrist3_joint", "w3")
    with pytest.raises(KinematicsError, match="wrist3_joint"):
        ArmKinematics(bad)


def test_core_kinematics_timing_skill_import_no_ros():
    code = (
        "import sys, gmmkvs_ros.robot.kinematics, gmmkvs_ros.robot.timing, gmmkvs_ros.robot.skill; "
        "bad = [m for m in sys.modules if m.startswith('rclpy') or m.endswith('_msgs')]; "
        "assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_ik_path_follows_a_dense_path_and_reports_manipulability(kin):
    q0 = np.array([0.0, -0.26, 1.74, 0.43, 1.57, 0.0])
    T0 = kin.fk(q0)
    s = np.linspace(0.0, 1.0, 301)[:, None]
    X = T0[:3, 3] + s * np.array([0.1, 0.15, 0.05])
    res = kin.ik_path(X, T0[:3, :3], q0)
    assert res.failed_index is None and res.q.shape == (301, 6)
    np.testing.assert_allclose(kin.fk_positions(res.q), X, atol=1e-5)
    np.testing.assert_allclose(kin.fk_poses(res.q)[:, :3, :3],
                               np.broadcast_to(T0[:3, :3], (301, 3, 3)), atol=1e-4)
    np.testing.assert_allclose(res.q[0], q0, atol=1e-9)
    assert np.max(np.abs(np.diff(res.q, axis=0))) < 0.02  # continuous branch
    for i in (0, 150, 300):
        assert res.manipulability[i] == pytest.approx(kin.manipulability(res.q[i]), rel=1e-3)
    # most points need a single Newton step thanks to the extrapolated seed
    assert res.iterations <= 1.5 * len(X)


def test_ik_path_stops_at_the_first_unreachable_point(kin):
    q0 = np.array([0.0, -0.26, 1.74, 0.43, 1.57, 0.0])
    T0 = kin.fk(q0)
    s = np.linspace(0.0, 1.0, 200)[:, None]
    X = T0[:3, 3] + s * np.array([1.5, 0.0, 0.0])  # leaves the ~0.9 m workspace
    res = kin.ik_path(X, T0[:3, :3], q0)
    assert res.failed_index is not None and 0 < res.failed_index < 200
    assert res.q.shape == (res.failed_index, 6)
    assert res.position_error > 1e-6
    with pytest.raises(KinematicsError, match="positions"):
        kin.ik_path(np.zeros((5, 2)), np.eye(3), q0)
    with pytest.raises(KinematicsError, match="rotations"):
        kin.ik_path(X, np.zeros((3, 3, 3)), q0)


# -- base_frame and tool_frame -------------------------------------------------------------
READY_Q = np.array([0.0, -0.26, 1.74, 0.43, 1.57, 0.0])
QS = np.array([READY_Q, [0.4, 0.2, 1.1, -0.3, 1.2, 0.8], [-1.0, -0.7, 1.9, 1.0, -1.2, -2.0]])


def _homogeneous(xyz, rpy) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", rpy).as_matrix()  # URDF rpy: fixed-axis x, y, z
    T[:3, 3] = xyz
    return T


def _with_tcp(xyz=(0.02, 0.0, 0.15), rpy=(0.0, np.pi / 2, 0.0)) -> str:
    """The package URDF with a tool link ``tcp`` fixed to the flange."""
    tcp = (f'<link name="tcp"/><joint name="tcp_joint" type="fixed"><parent link="wrist3_Link"/>'
           f'<child link="tcp"/><origin xyz="{" ".join(map(str, xyz))}" '
           f'rpy="{" ".join(map(str, rpy))}"/></joint></robot>')
    return config_path("aubo_c5.urdf").read_text().replace("</robot>", tcp)


def _mounted(xyz=(0.3, -0.2, 0.5), rpy=(0.0, 0.0, 0.7)) -> str:
    """The package URDF with the base mounted away from the world origin (a pedestal)."""
    text = config_path("aubo_c5.urdf").read_text()
    old = '<child link="aubo_base"/>\n    <origin xyz="0 0 0" rpy="0 0 0"/>'
    assert old in text
    return text.replace(old, f'<child link="aubo_base"/>\n    <origin xyz="{" ".join(map(str, xyz))}" '
                             f'rpy="{" ".join(map(str, rpy))}"/>')


def test_tool_frame_moves_fk_by_the_tool_links_transform(kin):
    xyz, rpy = (0.02, 0.0, 0.15), (0.0, np.pi / 2, 0.0)
    tcp = ArmKinematics(_with_tcp(xyz, rpy), tool_frame="tcp")
    T_ft = _homogeneous(xyz, rpy)
    # the same tool given as a tool_offset on the flange
    as_offset = ArmKinematics(tool_offset=T_ft)
    for q in QS:
        expected = kin.fk(q, "flange") @ T_ft
        np.testing.assert_allclose(tcp.fk(q, "flange"), expected, atol=1e-12)
        np.testing.assert_allclose(tcp.fk(q), expected, atol=1e-12)  # zero tool_offset
        np.testing.assert_allclose(as_offset.fk(q), expected, atol=1e-12)
        # not the flange any more: the tool point is 0.15 m out along the flange z axis
        shift = tcp.fk(q)[:3, 3] - kin.fk(q)[:3, 3]
        assert np.linalg.norm(shift) == pytest.approx(np.hypot(0.02, 0.15), abs=1e-12)
        np.testing.assert_allclose(tcp.jacobian(q), as_offset.jacobian(q), atol=1e-12)
    # IK moves the new tool frame to the target
    goal = kin.fk(QS[1]) @ T_ft
    res = tcp.ik(goal, READY_Q)
    assert res.success
    np.testing.assert_allclose(tcp.fk(res.q), goal, atol=1e-5)


def test_base_frame_takes_out_the_mounting(kin):
    xyz, rpy = (0.3, -0.2, 0.5), (0.0, 0.0, 0.7)
    T_wb = _homogeneous(xyz, rpy)
    on_base = ArmKinematics(_mounted(xyz, rpy))  # default base_frame: aubo_base
    in_world = ArmKinematics(_mounted(xyz, rpy), base_frame="world")
    for q in QS:
        np.testing.assert_allclose(on_base.fk(q), kin.fk(q), atol=1e-12)
        np.testing.assert_allclose(in_world.fk(q), T_wb @ kin.fk(q), atol=1e-12)
        np.testing.assert_allclose(on_base.jacobian(q), kin.jacobian(q), atol=1e-12)
        R = T_wb[:3, :3]
        J = kin.jacobian(q)
        np.testing.assert_allclose(in_world.jacobian(q), np.vstack([R @ J[:3], R @ J[3:]]),
                                   atol=1e-12)
    np.testing.assert_allclose(on_base.fk_poses(QS), kin.fk_poses(QS), atol=1e-12)
    np.testing.assert_allclose(on_base.reference_poses(), kin.reference_poses(), atol=1e-12)
    assert not np.allclose(in_world.reference_poses(), kin.reference_poses(), atol=1e-3)
    # IK targets are in the base frame: the same target gives the same solution
    goal = kin.fk(QS[1])
    a, b = kin.ik(goal, READY_Q), on_base.ik(goal, READY_Q)
    assert a.success and b.success
    np.testing.assert_allclose(b.q, a.q, atol=1e-9)
    c = in_world.ik(T_wb @ goal, READY_Q)
    assert c.success
    np.testing.assert_allclose(in_world.fk(c.q), T_wb @ goal, atol=1e-5)
    s = np.linspace(0.0, 1.0, 50)[:, None]
    T0 = kin.fk(READY_Q)
    X = T0[:3, 3] + s * np.array([0.05, 0.1, 0.0])
    ref, path = kin.ik_path(X, T0[:3, :3], READY_Q), in_world.ik_path(
        X @ T_wb[:3, :3].T + T_wb[:3, 3], T_wb[:3, :3] @ T0[:3, :3], READY_Q)
    assert ref.failed_index is None and path.failed_index is None
    np.testing.assert_allclose(path.q, ref.q, atol=1e-6)


def test_frames_and_joints_that_cannot_work_are_named():
    with pytest.raises(KinematicsError, match=r"base_frame 'base_link' is not a link.*aubo_base"):
        ArmKinematics(base_frame="base_link")
    with pytest.raises(KinematicsError, match="base_frame 'shoulder_Link' moves with joint 'shoulder_joint'"):
        ArmKinematics(base_frame="shoulder_Link")
    with pytest.raises(KinematicsError, match=r"tool_frame 'wrist2_Link' moves only with \["):
        ArmKinematics(tool_frame="wrist2_Link")
    bad = config_path("aubo_c5.urdf").read_text().replace('"foreArm_joint"', '"elbow_joint"')
    with pytest.raises(KinematicsError, match=r"missing \['foreArm_joint'\], extra \['elbow_joint'\]"):
        ArmKinematics(bad)


def test_ik_and_ik_path_are_one_solver():
    """ik() and ik_path() run the same iteration: from the same seed with the same caps
    they return bit-identical joint vectors (robot/ik.py is the only IK solver)."""
    kin = ArmKinematics(tool_offset=(0.0, 0.0, 0.08))
    rng = np.random.default_rng(7)
    for q in kin.random_configurations(20, rng, margin=0.3):
        T = kin.fk(q)
        seed = np.clip(q + rng.normal(0.0, 0.05, 6), kin.lower, kin.upper)
        one = kin.ik(T, seed, max_iterations=30)
        path = kin.ik_path(T[:3, 3][None], T[:3, :3], seed, max_iterations=30)
        assert one.success == (path.failed_index is None)
        if one.success:
            np.testing.assert_array_equal(one.q, path.q[0])
