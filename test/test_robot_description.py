"""The robot's own description: a URDF with other link names and a tool link, from a file
or from the latched /robot_description topic (over a real rclpy graph).

ROBOT below is the AUBO-C5 chain of shared/facts/aubo_c5.md with the controller's joint
names but none of the package URDF's link names, no ``world`` link, no inertials, and an
extra ``tool0`` link 0.1 m beyond the flange, as a driver's description of an arm with a
tool would have.
"""
from __future__ import annotations


import numpy as np
import pytest

from gmmkvs_ros.robot.kinematics import ArmKinematics, KinematicsError, load_robot_description

ROBOT = """<?xml version="1.0"?>
<robot name="customer_c5">
  <link name="base"/>
  <link name="link1"/><link name="link2"/><link name="link3"/>
  <link name="link4"/><link name="link5"/><link name="link6"/>
  <link name="tool0"/>
  <joint name="shoulder_joint" type="revolute">
    <parent link="base"/><child link="link1"/>
    <origin xyz="0 0 0.122" rpy="0 0 3.141592653589793"/><axis xyz="0 0 1"/>
    <limit lower="-3.05" upper="3.05" effort="133" velocity="2.566"/>
  </joint>
  <joint name="upperArm_joint" type="revolute">
    <parent link="link1"/><child link="link2"/>
    <origin xyz="0 0.1215 0" rpy="-1.5707963267948966 -1.5707963267948966 0"/><axis xyz="0 0 1"/>
    <limit lower="-3.05" upper="3.05" effort="133" velocity="2.566"/>
  </joint>
  <joint name="foreArm_joint" type="revolute">
    <parent link="link2"/><child link="link3"/>
    <origin xyz="0.408 0 0" rpy="-3.141592653589793 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3.05" upper="3.05" effort="133" velocity="2.566"/>
  </joint>
  <joint name="wrist1_joint" type="revolute">
    <parent link="link3"/><child link="link4"/>
    <origin xyz="0.376 0 0" rpy="3.141592653589793 0 1.5707963267948966"/><axis xyz="0 0 1"/>
    <limit lower="-3.05" upper="3.05" effort="13.5" velocity="3.107"/>
  </joint>
  <joint name="wrist2_joint" type="revolute">
    <parent link="link4"/><child link="link5"/>
    <origin xyz="0 0.1025 0" rpy="-1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3.05" upper="3.05" effort="13.5" velocity="3.107"/>
  </joint>
  <joint name="wrist3_joint" type="revolute">
    <parent link="link5"/><child link="link6"/>
    <origin xyz="0 -0.094 0" rpy="1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3.05" upper="3.05" effort="13.5" velocity="3.107"/>
  </joint>
  <joint name="tool0_joint" type="fixed">
    <parent link="link6"/><child link="tool0"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/>
  </joint>
</robot>
"""
FRAMES = {"base_frame": "base", "tool_frame": "link6"}
#: The k = 2 skill of _fit() rises 0.18 m above its demonstrations from READY, which the
#: default keep-in box (demonstrated workspace + 0.10 m) refuses; these tests are about the
#: description, so they plan with a wider box (the workspace gate has its own tests).
WIDE_MARGIN = 0.25
Q = np.array([[0.0, -0.26, 1.74, 0.43, 1.57, 0.0], [0.4, 0.2, 1.1, -0.3, 1.2, 0.8]])


def _fit(seeds=range(4)):
    from bad_bags import motion

    from gmmkvs_ros.robot.skill import MotionSkill

    times, pos = zip(*(motion(seed=s, duration=2.5, rate=100.0) for s in seeds))
    return MotionSkill(space="cartesian", n_components=2, random_state=0).fit(list(times), list(pos))


# -- the description itself (no ROS) ---------------------------------------------------------
def test_other_link_names_give_the_package_arm() -> None:
    desc = load_robot_description(ROBOT, source="test", **FRAMES)
    assert (desc.base_frame, desc.tool_frame, desc.source) == ("base", "link6", "test")
    kin, ref = desc.kinematics(), ArmKinematics()
    np.testing.assert_allclose(kin.fk_poses(Q), ref.fk_poses(Q), atol=1e-12)
    np.testing.assert_allclose(kin.reference_poses(), ref.reference_poses(), atol=1e-12)


def test_the_tool_link_is_the_flange_moved_along_z() -> None:
    kin = load_robot_description(ROBOT, base_frame="base", tool_frame="tool0").kinematics()
    ref = ArmKinematics()
    for q in Q:
        T = ref.fk(q, "flange")
        np.testing.assert_allclose(kin.fk(q)[:3, 3], T[:3, 3] + 0.1 * T[:3, 2], atol=1e-12)


def test_a_file_source_reads_the_file(tmp_path) -> None:
    f = tmp_path / "robot.urdf"
    f.write_text(ROBOT)
    desc = load_robot_description(str(f), **FRAMES)
    assert desc.urdf == ROBOT and desc.source == str(f)
    with pytest.raises(KinematicsError, match="cannot read"):
        load_robot_description(str(tmp_path / "none.urdf"), **FRAMES)


@pytest.mark.parametrize("urdf, frames, match", [
    # the package's default frames are not links of this URDF: the message lists the links
    (ROBOT, {}, r"base_frame 'aubo_base' is not a link.*link6"),
    (ROBOT, {"base_frame": "base", "tool_frame": "wrist3_Link"}, "tool_frame 'wrist3_Link'"),
    (ROBOT, {"base_frame": "link2", "tool_frame": "link6"}, "moves with joint 'upperArm_joint'"),
    (ROBOT, {"base_frame": "base", "tool_frame": "link4"}, "moves only with"),
    (ROBOT.replace('"wrist3_joint"', '"wrist3"'), FRAMES,
     r"missing \['wrist3_joint'\], extra \['wrist3'\]"),
    (ROBOT.replace('name="tool0_joint" type="fixed"', 'name="gripper_joint" type="revolute"')
     .replace('<origin xyz="0 0 0.1" rpy="0 0 0"/>',
              '<origin xyz="0 0 0.1"/><axis xyz="0 0 1"/><limit lower="0" upper="1" '
              'effort="1" velocity="1"/>'), FRAMES, r"missing \[\], extra \['gripper_joint'\]"),
    ("<robot name='x'><link name='a'/>", FRAMES, "parse"),
])
def test_unusable_descriptions_are_refused_with_the_reason(urdf, frames, match) -> None:
    with pytest.raises(KinematicsError, match=match):
        load_robot_description(urdf, source="/robot_description", **frames)


def test_a_skill_plans_on_the_robots_description_and_refuses_another_arm(tmp_path) -> None:
    from gmmkvs_ros.learning.errors import ModelFileError
    from gmmkvs_ros.robot.skill import MotionSkill

    f = tmp_path / "skill.json"
    skill = _fit()
    skill.save(f)
    # the same arm under other link names: plans exactly as with the package URDF
    mine = MotionSkill.load(f, urdf=ROBOT, **FRAMES)
    from gmmkvs_ros.robot.collision import WorkspaceSettings

    wide = WorkspaceSettings(workspace_margin=WIDE_MARGIN)
    a, b = skill.plan(Q[0], workspace=wide), mine.plan(Q[0], workspace=wide)
    np.testing.assert_allclose(b.trajectory.positions, a.trajectory.positions, atol=1e-9)
    np.testing.assert_allclose(b.tool_path, a.tool_path, atol=1e-9)
    # the tool link as flange puts the learned path 0.1 m elsewhere: refused
    with pytest.raises(ModelFileError, match="different arm"):
        MotionSkill.load(f, urdf=ROBOT, base_frame="base", tool_frame="tool0")


def test_rounded_angles_are_the_same_arm_a_shorter_link_is_not(tmp_path) -> None:
    """The flange-pose check tolerates rpy written to 4 decimals, not a 1 mm change."""
    from gmmkvs_ros.learning.errors import ModelFileError
    from gmmkvs_ros.robot.skill import MotionSkill

    f = tmp_path / "skill.json"
    _fit().save(f)
    rounded = ROBOT.replace("3.141592653589793", "3.1416").replace("1.5707963267948966", "1.5708")
    assert rounded != ROBOT
    MotionSkill.load(f, urdf=rounded, **FRAMES)
    shorter = ROBOT.replace('xyz="0.376 0 0"', 'xyz="0.375 0 0"')
    with pytest.raises(ModelFileError, match="different arm"):
        MotionSkill.load(f, urdf=shorter, **FRAMES)


# -- the generator over a real rclpy graph ---------------------------------------------------
# Each test starts its own generator (its own node name), so they pass in any order; the
# shared sim_arm publishes /joint_states, and the module's probe latches ROBOT on
# /robot_description as the driver's robot_state_publisher does. Dry runs with
# execution: topic: nothing is sent, and control_msgs is not needed.

@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    import rosgraph as rg
    from bad_bags import READY
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    work = tmp_path_factory.mktemp("robot_description")
    model = work / "skill.json"
    _fit().save(model)
    domain = rg.allocate_domain_id()
    probe = rg.Probe(domain, name="robot_description_probe")
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    states = probe.subscribe(JointState, "/joint_states", 100)
    diag = probe.subscribe(DiagnosticArray, "/diagnostics", 200)
    pub = probe.publisher(String, "/robot_description", latched)
    pub.publish(String(data=ROBOT))
    sim = rg.NodeProcess("sim_arm", domain, log_dir=work / "logs",
                         params={"initial_positions": list(map(float, READY))})
    procs = [sim]
    try:
        states.wait_for(1, timeout=30.0, what="/joint_states from sim_arm")
        yield {"rg": rg, "probe": probe, "domain": domain, "work": work, "model": model,
               "latched": latched, "diag": diag, "procs": procs, "String": String,
               "base_params": {"model_path": str(model), "dry_run": True, "execution": "topic",
                               "workspace_margin": WIDE_MARGIN}}
    finally:
        for proc in procs:
            proc.close()
        probe.close()


def _start(g, name: str, params: dict, ros_args=()):
    """A generator named ``name``, with its ~/generate service up."""
    from std_srvs.srv import Trigger

    proc = g["rg"].NodeProcess("generator", g["domain"], log_dir=g["work"] / "logs",
                               params={**g["base_params"], **params},
                               ros_args=["-r", f"__node:={name}", *ros_args])
    g["procs"].append(proc)
    try:
        g["probe"].client(Trigger, f"/{name}/generate", timeout=30.0)
    except TimeoutError:
        raise AssertionError(f"{name} did not come up:\n{proc.output()}") from None
    return proc


def _generate(g, name: str, until=lambda r: r.success or "received yet" not in r.message,
              what="an answer with joint states"):
    """~/generate until ``until(response)`` (discovery and latched samples are not instant)."""
    def attempt():
        r = g["probe"].trigger(f"/{name}/generate", timeout=30.0)
        return r if until(r) else None

    return g["rg"].wait_until(attempt, 30.0, f"/{name}/generate: {what}", interval=0.2)


def _preview(g, name: str):
    from nav_msgs.msg import Path as PathMsg

    return g["probe"].subscribe(PathMsg, f"/{name}/planned_path", g["latched"])


@pytest.mark.ros
def test_generator_waits_for_then_uses_the_latched_robot_description(graph) -> None:
    g = graph
    # its own description topic: nothing is on it until this test publishes
    private = "/robot_description_late"
    path = _preview(g, "generator_late")
    proc = _start(g, "generator_late", {"robot_description_source": "topic", **FRAMES},
                  ros_args=["-r", f"/robot_description:={private}"])
    resp = _generate(g, "generator_late")
    assert not resp.success and "no robot description" in resp.message, resp.message
    assert private in resp.message
    pub = g["probe"].publisher(g["String"], private, g["latched"])
    pub.publish(g["String"](data=ROBOT))
    resp = _generate(g, "generator_late", until=lambda r: r.success, what="a plan")
    assert resp.message.startswith("planned (dry run"), resp.message + proc.output()
    path.wait_for(1, timeout=10.0, what="the preview")
    msg = path.last()
    assert msg.header.frame_id == "base"  # base_frame, not a frame the driver lacks
    # the preview is the package arm's tool path (the same chain under other names)
    from gmmkvs_ros.robot.skill import MotionSkill

    target = np.asarray(MotionSkill.load(g["model"]).model_.target_)
    last = msg.poses[-1].pose.position
    assert np.linalg.norm([last.x - target[0], last.y - target[1], last.z - target[2]]) < 0.01


@pytest.mark.ros
def test_a_late_generator_reads_the_latched_sample_and_refuses_a_model_for_another_flange(graph) -> None:
    g = graph
    proc = _start(g, "generator_tool0", {"robot_description_source": "topic",
                                         "base_frame": "base", "tool_frame": "tool0"})
    resp = _generate(g, "generator_tool0", until=lambda r: "no robot description" not in r.message
                     and "received yet" not in r.message, what="the latched description used")
    # the description arrived (latched, published before this node existed); the model does
    # not fit its flange: nothing planned, and the node keeps running
    assert not resp.success
    assert "different arm" in resp.message and "tool0" in resp.message, resp.message

    def status():
        for arr in g["diag"].messages[::-1]:
            for st in arr.status:
                if st.name.endswith("/generator_tool0"):
                    values = {kv.key: kv.value for kv in st.values}
                    # the newest status; older ones may predate the description
                    return values if values["robot_description"] != "none" else None
        return None

    values = g["rg"].wait_until(status, 10.0, "generator diagnostics naming the description")
    assert values["robot_description"] == "/robot_description"
    assert "different arm" in values.get("model_error", ""), values
    assert proc.alive


@pytest.mark.ros
def test_a_file_source_with_the_wrong_frames_exits_with_the_reason(graph, tmp_path) -> None:
    g = graph
    f = tmp_path / "robot.urdf"
    f.write_text(ROBOT)
    proc = g["rg"].NodeProcess("generator", g["domain"], log_dir=g["work"] / "logs",
                               params={**g["base_params"], "urdf_path": str(f)},  # aubo_base...
                               ros_args=["-r", "__node:=generator_file"])
    try:
        rc = proc.wait(timeout=60.0)
        out = proc.output()
    finally:
        proc.close()
    assert rc == 2, out
    assert "base_frame 'aubo_base' is not a link" in out and "urdf_path" in out, out


@pytest.mark.ros
def test_a_file_source_with_the_robots_urdf_plans_in_its_base_frame(graph, tmp_path) -> None:
    g = graph
    f = tmp_path / "robot.urdf"
    f.write_text(ROBOT)
    path = _preview(g, "generator_urdf")
    proc = _start(g, "generator_urdf", {"urdf_path": str(f), **FRAMES})
    resp = _generate(g, "generator_urdf")
    assert resp.success, resp.message + proc.output()
    path.wait_for(1, timeout=10.0, what="the preview of generator_urdf")
    assert path.last().header.frame_id == "base"
