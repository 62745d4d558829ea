"""Workspace and self-collision gate (gmmkvs_ros.robot.collision), checked against the
independent oracle in test/workspace_oracle.py.

* the URDF's capsules, the pairs checked and the batched point kinematics agree with an
  oracle that reads the URDF itself;
* the gate refuses a motion through the table and one folding the forearm into the base,
  naming the sample time, the links or the plane; boundary cases of the box and the plane;
* no false refusals: the sample demonstrations and the plans ``gmmkvs demo`` makes from
  its held-out starts pass;
* MotionSkill.plan and the generator (over a real rclpy graph) refuse with the reason;
* a hypothesis property: on random motions the gate and the oracle agree (gate accepts
  => no violation; violation => gate refuses; gate refuses => near a limit or violation).
"""
from __future__ import annotations

import dataclasses
import os
import time

import numpy as np
import pytest

import workspace_cases as wc
import workspace_oracle as wo
from gmmkvs_ros.robot.collision import (
    WorkspaceError,
    WorkspaceGate,
    WorkspaceSettings,
    demonstrated_workspace,
)
from gmmkvs_ros.robot.gate import sample_trajectory
from gmmkvs_ros.robot.link_points import CollisionModelError, _ChainFK, check_points
from gmmkvs_ros.robot.spaces import PlanningError
from gmmkvs_ros.robot.kinematics import ArmKinematics
from gmmkvs_ros.robot.skill import MotionSkill
from gmmkvs_ros.robot.timing import load_joint_limits, time_parameterize
from gmmkvs_ros.data.paths import config_path, samples_dir

READY = np.array([0.0, -0.26, 1.74, 0.43, 1.57, 0.0])
KIN = ArmKinematics()
LIM = load_joint_limits()
ARM = wo.load_arm()
DEMOS_DIR = samples_dir() / "demos"


@pytest.fixture(scope="module")
def gate() -> WorkspaceGate:
    return WorkspaceGate(KIN)


@pytest.fixture(scope="module")
def sample_demos():
    from gmmkvs_ros.data.demos import read_demonstrations

    return read_demonstrations(DEMOS_DIR)


def _timed(path, q_now=None, vs=0.5):
    path = np.asarray(path, float)
    q_now = path[0] if q_now is None else q_now
    return time_parameterize(path, LIM, vs, vs, approach_from=q_now), q_now


def _oracle(traj, q_now, box, s: WorkspaceSettings = WorkspaceSettings(), arm=ARM, pairs=None):
    t, Q, fam = wo.dense_samples(traj.times, traj.positions, traj.velocities,
                                 traj.accelerations, q_now)
    return wo.check_motion(arm, t, Q, fam, box=box, table_height=s.table_height,
                           table_margin=s.table_margin,
                           self_collision_margin=s.self_collision_margin,
                           pairs=wo.capsule_pairs(arm) if pairs is None else pairs,
                           gate_rate=s.sample_rate, check_workspace=s.check_workspace,
                           check_self_collision=s.check_self_collision)


# --------------------------------------------------------------------------- the model
def test_every_link_has_a_capsule_and_the_pairs_match_the_oracle(gate):
    assert set(ARM.capsules) == {"aubo_base", "shoulder_Link", "upperArm_Link", "foreArm_Link",
                                 "wrist1_Link", "wrist2_Link", "wrist3_Link"}
    pairs = {frozenset(p) for p in wo.capsule_pairs(ARM)}
    assert {frozenset(p) for p in gate.checked_pairs} == pairs
    assert len(pairs) == 13
    # adjacent links are never checked; two pairs overlap by construction
    for a, b in [("aubo_base", "shoulder_Link"), ("upperArm_Link", "foreArm_Link"),
                 ("wrist2_Link", "wrist3_Link")]:
        assert gate.excluded_pairs[(a, b)] == "adjacent links"
    assert "by construction" in gate.excluded_pairs[("aubo_base", "upperArm_Link")]
    assert "by construction" in gate.excluded_pairs[("wrist1_Link", "wrist3_Link")]
    # the forearm/wrist and base/shoulder pairs the operator cares about are checked
    assert frozenset(("shoulder_Link", "foreArm_Link")) in pairs
    assert frozenset(("aubo_base", "wrist3_Link")) in pairs


def test_raising_the_margin_never_drops_a_pair(gate):
    wide = WorkspaceGate(KIN, settings=WorkspaceSettings(self_collision_margin=0.05))
    assert wide.checked_pairs == gate.checked_pairs


@pytest.mark.parametrize("tool", [(0.0, 0.0, 0.0), (0.02, -0.01, 0.12)])
def test_batched_point_kinematics_match_pinocchio_and_the_oracle(tool):
    kin = ArmKinematics(tool_offset=tool)
    Q = np.random.default_rng(3).uniform(LIM.lower, LIM.upper, (40, 6))
    P = _ChainFK(kin.model, check_points(kin), kin._bMo).positions(Q)
    names = [p[0] for p in check_points(kin)]
    assert names[-1] == "tool" and names[0] == "shoulder_Link origin"
    for i, q in enumerate(Q):
        np.testing.assert_allclose(P[i, -1], kin.fk(q)[:3, 3], atol=1e-12)
        np.testing.assert_allclose(P[i, 3], kin.fk(q, "wrist1_Link")[:3, 3], atol=1e-12)
    names_o, P_o = wo.checked_points(wo.load_arm(tool_offset=tool),
                                     wo.link_poses(wo.load_arm(tool_offset=tool), Q))
    assert names_o == names
    np.testing.assert_allclose(P, P_o, atol=1e-12)


def test_point_kinematics_are_in_the_base_frame_of_a_mounted_arm():
    text = config_path("aubo_c5.urdf").read_text()
    mount = '<child link="aubo_base"/>\n    <origin xyz="0 0 0" rpy="0 0 0"/>'
    assert mount in text
    mounted = text.replace(mount, '<child link="aubo_base"/>\n    '
                                  '<origin xyz="0.3 -0.2 0.75" rpy="0 0.2 1.0"/>')
    kin = ArmKinematics(mounted)
    Q = np.random.default_rng(4).uniform(LIM.lower, LIM.upper, (10, 6))
    P = _ChainFK(kin.model, check_points(kin), kin._bMo).positions(Q)
    for i, q in enumerate(Q):
        np.testing.assert_allclose(P[i, -1], kin.fk(q)[:3, 3], atol=1e-12)
    # the same verdicts as the arm on the floor: table and box are in the base frame
    traj, q_now = _fold_motion()
    a, b = WorkspaceGate(KIN).check(traj, q_now), WorkspaceGate(kin).check(traj, q_now)
    assert a.reasons == b.reasons and not a.ok


def test_segment_distance_oracle_on_known_cases():
    z = np.zeros((1, 3))
    e = lambda *v: np.array([v], float)  # noqa: E731
    assert wo.segment_distance(z, e(1, 0, 0), e(0, 1, 0), e(1, 1, 0))[0] == pytest.approx(1.0)
    assert wo.segment_distance(z, e(1, 0, 0), e(2, 0, 0), e(3, 0, 0))[0] == pytest.approx(1.0)
    assert wo.segment_distance(z, e(1, 0, 0), e(0.5, -1, 1), e(0.5, 1, 1))[0] == pytest.approx(1.0)
    assert wo.segment_distance(z, e(1, 0, 0), e(0.5, 0, 0), e(0.5, 0, 0))[0] == pytest.approx(0.0)


def test_sampling_covers_the_waypoints_the_start_and_the_controller_rate():
    path = READY + np.linspace(0, 1, 30)[:, None] * np.array([0.4, 0.2, -0.3, 0.1, 0.2, 0.3])
    q_now = READY + 0.004
    traj, _ = _timed(path, q_now)
    t, Q = sample_trajectory(traj, q_now, rate=200.0)
    assert t[0] == 0.0 and np.allclose(Q[0], q_now)
    for i in (0, 7, len(traj.times) - 1):
        k = int(np.argmin(np.abs(t - traj.times[i]) + 10 * (t < traj.times[0] - 1e-12)))
        np.testing.assert_allclose(Q[k], traj.positions[i], atol=1e-12)
    main = t[t > traj.times[0]]
    assert np.max(np.diff(np.unique(main))) <= 1 / 200 + 1e-12


# --------------------------------------------------------------------------- refusals
def test_motion_through_the_table_is_refused_with_time_and_points(gate):
    # the upper arm tilts forward: the tool goes from z = 0.27 m down to -0.07 m
    traj, q_now = _timed(np.linspace(READY, READY + [0, -0.6, 0, 0, 0, 0], 40))
    box = gate.box
    rep = gate.check(traj, q_now)
    assert not rep.ok and rep.codes == {"workspace_table"}
    text = rep.reasons[0]
    assert "table_height 0 m + table_margin 0.03 m" in text
    # the reported time is where the dense oracle sees the first link body (not exempt)
    # reach z = 0.03 m (within a controller period), and the reason names those bodies
    t, Q, _ = wo.dense_samples(traj.times, traj.positions, traj.velocities, traj.accelerations,
                               q_now)
    names, P, r = wo.body_points(ARM, wo.link_poses(ARM, Q))
    low = (P[:, :, 2] - r < 0.03) & ~wo.table_exempt(ARM, 0.03)
    t_cross = t[low.any(axis=1)].min()
    assert abs(rep.first_violation_time - t_cross) <= 1 / 200 + 1e-9
    first = {names[c] for c in np.nonzero(low[np.argmin(np.where(low.any(axis=1), t, np.inf))])[0]}
    assert first and all(n.endswith(" body") for n in first), first
    assert all(f"{n}" in text.split(" come(s) down")[0] for n in first), (first, text)
    # the tool point itself crosses later and is named in that sample's reason then
    t_tool = t[P[:, names.index("tool"), 2] < 0.03].min()
    assert t_tool > rep.first_violation_time
    assert f"at t={rep.first_violation_time:.3f} s" in text
    verdict = _oracle(traj, q_now, box)
    assert not verdict.ok and "below table_height" in verdict.violations[0]


def _fold_motion():
    """Upper arm upright, elbow folding the forearm down onto the shoulder and base."""
    q0 = np.array([0.0, 0.0, 0.4, 0.0, 1.57, 0.0])
    q1 = np.array([0.0, 0.0, 2.95, 0.0, 1.57, 0.0])
    return _timed(np.linspace(q0, q1, 40))


def test_forearm_folding_into_the_base_is_refused_with_the_links(gate):
    traj, q_now = _fold_motion()
    rep = gate.check(traj, q_now)
    assert "self_collision" in rep.codes
    sc = [r for r in rep.reasons if not r.startswith("workspace_table: ")]
    assert all(r.startswith("self_collision: at t=") and "capsule distance" in r for r in sc)
    # the wrist reaches the shoulder first, then the forearm itself
    assert any("shoulder_Link and foreArm_Link" in r for r in sc)
    assert "shoulder_Link and wrist" in sc[0]
    # and the wrist bodies come down to the table before that (their origins do not)
    assert rep.reasons[0].startswith("workspace_table: ") and " origin" not in rep.reasons[0]
    assert "the wrist2_Link body, wrist3_Link body come(s) down" in rep.reasons[0]
    verdict = _oracle(traj, q_now, gate.box)
    assert not verdict.ok and any("foreArm_Link" in v for v in verdict.violations)
    # the workspace part alone does not see it: the refusal is the capsules'
    only_ws = WorkspaceGate(KIN, settings=WorkspaceSettings(check_self_collision=False))
    assert "self_collision" not in only_ws.check(traj, q_now).codes


def _pose_gate(**kw):
    return WorkspaceGate(KIN, settings=WorkspaceSettings(check_self_collision=False, **kw))


def _lowest_body(q, table_margin=0.03, eps=1e-6):
    """Oracle: the lowest checked point (ball bottom z, name, column) at configuration q
    (6,) that the table check does not exempt when the floor is just above it."""
    names, P, r = wo.body_points(ARM, wo.link_poses(ARM, q[None]))
    low = P[0, :, 2] - r
    for c in np.argsort(low):
        if not wo.table_exempt(ARM, low[c] + eps)[c]:
            return float(low[c]), names[c], int(c)
    raise AssertionError("every point exempt")


def test_table_plane_boundary():
    q = READY[None]
    z_min, _, _ = _lowest_body(READY)
    ok = _pose_gate(table_height=z_min - 0.03 - 1e-6).check_samples([0.0], q)
    assert ok.ok, ok.reasons
    bad = _pose_gate(table_height=z_min - 0.03 + 1e-6).check_samples([0.0], q)
    assert bad.codes == {"workspace_table"}
    assert _pose_gate(table_height=z_min - 1e-6, table_margin=0.0).check_samples([0.0], q).ok
    assert not _pose_gate(table_height=z_min + 1e-6, table_margin=0.0).check_samples([0.0], q).ok


@pytest.mark.parametrize("face", range(6))
def test_box_boundary_on_every_face(face):
    q = READY[None]
    _, P, r = wo.body_points(ARM, wo.link_poses(ARM, q))
    lo, hi = (P[0] - r[:, None]).min(axis=0), (P[0] + r[:, None]).max(axis=0)
    box = np.concatenate([lo - 0.2, hi + 0.2])
    ax = face % 3
    for eps, ok in ((1e-6, True), (-1e-6, False)):
        b = box.copy()
        b[face] = (lo[ax] - eps) if face < 3 else (hi[ax] + eps)
        rep = _pose_gate(workspace_box=tuple(b), table_height=-1.0).check_samples([0.0], q)
        assert rep.ok is ok, (face, eps, rep.reasons)
        if not ok:
            assert rep.codes == {"workspace_box"}
            name = ("x_min", "y_min", "z_min", "x_max", "y_max", "z_max")[face]
            assert f"through its {name} face" in rep.reasons[0]
            assert "box from the configured workspace_box" in rep.reasons[0]


# --------------------------------------------------------------------------- no false refusals
def test_sample_demonstrations_pass_the_gate(sample_demos):
    ws = demonstrated_workspace(KIN, [d.positions for d in sample_demos])
    gate = WorkspaceGate(KIN, demonstrated=ws)
    assert gate.box_source.startswith("the demonstrated workspace")
    box = wo.demonstrated_box(ARM, [d.positions for d in sample_demos], 0.10)
    np.testing.assert_allclose(gate.box, box, atol=1e-12)
    pairs = wo.capsule_pairs(ARM)
    for d in sample_demos:
        rep = gate.check_samples(d.times, d.positions)
        assert rep.ok, (d.source, rep.reasons)
        v = wo.check_motion(ARM, d.times, d.positions, box=box, table_height=0.0,
                            table_margin=0.03, self_collision_margin=0.005, pairs=pairs)
        assert v.ok and not v.near, (d.source, v)


@pytest.fixture(scope="module")
def demo_skill(sample_demos):
    """The skill ``gmmkvs demo`` trains: demonstrations 1,2,4,5,7,8 (3, 6, 9 held out)."""
    train = [d for i, d in enumerate(sample_demos, start=1) if i not in (3, 6, 9)]
    skill = MotionSkill(space="cartesian", n_components="kvs", random_state=0)
    return skill.fit([d.times for d in train], [d.positions for d in train])


@pytest.mark.parametrize("held_out", [3, 6, 9])
def test_plans_from_the_held_out_demo_starts_pass(demo_skill, sample_demos, held_out):
    q0 = sample_demos[held_out - 1].positions[0]
    plan = demo_skill.plan(q0, velocity_scaling=0.5, acceleration_scaling=0.5)
    assert plan.workspace.ok and plan.workspace.notes == []
    assert plan.workspace.samples > len(plan.trajectory.times)
    assert "workspace" in plan.timings
    v = _oracle(plan.trajectory, q0, plan.workspace.box)
    assert v.ok, v.violations


def test_skill_file_keeps_the_demonstrated_workspace_and_old_files_get_the_default(
        demo_skill, sample_demos, tmp_path):
    path = tmp_path / "skill.json"
    demo_skill.save(path)
    loaded = MotionSkill.load(path)
    assert loaded.workspace_ == demo_skill.workspace_
    q0 = sample_demos[2].positions[0]
    assert loaded.plan(q0).workspace.box == demo_skill.plan(q0).workspace.box
    loaded.workspace_ = None  # as read from a file written before the workspace was stored
    plan = loaded.plan(q0)
    assert plan.workspace.box == WorkspaceSettings().default_workspace_box
    assert any("stores no demonstrated workspace" in n for n in plan.workspace.notes)


def test_plan_refuses_with_the_reason_and_switching_off_is_reported(demo_skill, sample_demos):
    q0 = sample_demos[2].positions[0]
    high = WorkspaceSettings(table_height=0.2)
    with pytest.raises(PlanningError, match="workspace and collision check: workspace_table: at t="):
        demo_skill.plan(q0, workspace=high)
    off = dataclasses.replace(high, check_workspace=False)
    plan = demo_skill.plan(q0, workspace=off)
    assert plan.workspace.ok
    assert plan.workspace.notes == ["check_workspace is false: that check is OFF for this motion"]


# --------------------------------------------------------------------------- bad settings
@pytest.mark.parametrize("kw, fragment", [
    ({"workspace_box": (0, 0, 0, 1, 1)}, "workspace_box must be 6 finite numbers"),
    ({"workspace_box": (0, 0, 1, 1, 1, 0.5)}, "every minimum must be below its maximum"),
    ({"table_margin": -0.01}, "table_margin must be in [0.0, 1.0]"),
    ({"self_collision_margin": float("nan")}, "self_collision_margin must be a finite number"),
    ({"sample_rate": 1.0}, "sample_rate must be in [10.0, 10000.0]"),
    ({"check_workspace": "yes"}, "check_workspace must be true or false"),
    ({"default_workspace_box": ()}, "default_workspace_box must be 6 numbers"),
])
def test_bad_settings_are_named(kw, fragment):
    with pytest.raises(WorkspaceError) as err:
        WorkspaceSettings(**kw)
    assert fragment in str(err.value)


def _strip_collisions(text: str) -> str:
    while "<collision>" in text:
        a = text.index("<collision>")
        text = text[:a] + text[text.index("</collision>") + len("</collision>"):]
    return text


def test_capsules_fit_a_robot_description_with_other_link_names_and_no_collisions():
    text = config_path("aubo_c5.urdf").read_text()
    robot = _strip_collisions(text.replace("aubo_base", "base").replace("foreArm_Link", "forearm"))
    theirs = WorkspaceGate(ArmKinematics(robot, base_frame="base"))  # the package's capsules
    ours = WorkspaceGate(KIN)
    rename = {"aubo_base": "base", "foreArm_Link": "forearm"}
    assert theirs.checked_pairs == [tuple(rename.get(n, n) for n in p) for p in ours.checked_pairs]
    traj, q_now = _fold_motion()
    a, b = ours.check(traj, q_now), theirs.check(traj, q_now)
    assert a.first_violation_time == b.first_violation_time
    assert [r.replace("foreArm_Link", "forearm") for r in a.reasons] == b.reasons


def test_collision_urdf_without_usable_geometry_or_for_another_arm_is_refused(tmp_path):
    text = config_path("aubo_c5.urdf").read_text()
    bare = _strip_collisions(text)
    with pytest.raises(CollisionModelError, match="no <collision> elements"):
        WorkspaceGate(KIN, bare)
    # the table and box checks need the envelopes too: no silent fallback to the origins
    with pytest.raises(CollisionModelError, match="table, keep-in box"):
        WorkspaceGate(KIN, bare, WorkspaceSettings(check_self_collision=False))
    off = WorkspaceSettings(check_self_collision=False, check_workspace=False)
    assert WorkspaceGate(KIN, bare, off).checked_pairs == []
    capsule = text.replace('<cylinder radius="0.045" length="0.376"/>',
                           '<capsule radius="0.045" length="0.376"/>')
    with pytest.raises(CollisionModelError, match=r"\['foreArm_Link'\] could not be loaded"):
        WorkspaceGate(KIN, capsule)
    longer = text.replace('<origin xyz="0.376 0 0"', '<origin xyz="0.386 0 0"')
    with pytest.raises(CollisionModelError, match="wrist1_joint sits 10.00 mm .* another arm"):
        WorkspaceGate(ArmKinematics(longer))
    # through a skill: a refusal with the reason, never a plan without the check
    skill = MotionSkill(space="joint", n_components=2).fit(
        [np.linspace(0, 2, 50)], [np.linspace(READY, READY + 0.3, 50)])
    with pytest.raises(PlanningError, match="workspace check unavailable: .*no <collision>"):
        (tmp_path / "bare.urdf").write_text(bare)
        skill.plan(READY, workspace=WorkspaceSettings(collision_urdf=str(tmp_path / "bare.urdf")))


# --------------------------------------------------------------------------- property
hyp = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


def agree(seed: int, n_via: int, vs: float, table: float, margin: float):
    """Gate and oracle verdicts on one random motion must agree; returns the gate's."""
    outcome, rep, v = wc.judge_motion(seed, n_via, vs, table, margin)
    assert outcome in ("accepted", "refused"), (outcome, rep.reasons, v.violations)
    return rep


@settings(max_examples=int(os.environ.get("GMMKVS_WORKSPACE_EXAMPLES", "25")), deadline=None,
          derandomize=True, database=None, suppress_health_check=list(HealthCheck))
@given(seed=st.integers(0, 2**31 - 1), n_via=st.integers(1, 3), vs=st.floats(0.1, 1.0),
       table=st.sampled_from([0.0, -0.05, 0.1]), margin=st.sampled_from([0.0, 0.005, 0.02]))
def test_gate_and_oracle_agree_on_random_motions(seed, n_via, vs, table, margin):
    agree(seed, n_via, vs, table, margin)


def test_the_random_motions_exercise_every_refusal():
    codes = set()
    for seed in range(40):
        codes |= agree(seed, 2, 0.5, 0.0, 0.005).codes
    assert codes == {"self_collision", "workspace_table", "workspace_box"}


# --------------------------------------------------------------------------- generator
@pytest.mark.ros
def test_generator_refuses_through_the_table_and_names_it(tmp_path, demo_skill, sample_demos):
    import rosgraph as rg
    from gmmkvs_ros.ros.conversions import parse_trigger_message

    model = tmp_path / "skill.json"
    demo_skill.save(model)
    q0 = sample_demos[2].positions[0]
    domain = rg.allocate_domain_id()
    probe = rg.Probe(domain, name="collision_test_probe")
    sim = rg.NodeProcess("sim_arm", domain, log_dir=tmp_path / "logs",
                         params={"initial_positions": [float(v) for v in q0]})
    gen = rg.NodeProcess("generator", domain, log_dir=tmp_path / "logs",
                         params={"model_path": str(model), "table_height": 0.2,
                                 "execution": "topic"})
    try:
        from sensor_msgs.msg import JointState
        from std_srvs.srv import Trigger

        states = probe.subscribe(JointState, "/joint_states", 10)
        states.wait_for(1, timeout=15.0, what="/joint_states from sim_arm")
        probe.client(Trigger, "/generator/generate", timeout=30.0)
        resp = probe.trigger("/generator/generate", timeout=30.0)
        for _ in range(100):  # the generator's listener may not have a state yet
            if "no /joint_states" not in resp.message:
                break
            time.sleep(0.1)
            resp = probe.trigger("/generator/generate", timeout=30.0)
        assert not resp.success
        reason = parse_trigger_message(resp.message)["reason"]
        assert "workspace and collision check: workspace_table: at t=" in reason
        assert "table_height 0.2 m" in reason
        bad = probe.set_parameters("/generator", {"workspace_box": [0.0, 0.0, 0.0, 1.0, 1.0]})
        assert not bad[0].successful and "workspace_box has 5 elements" in bad[0].reason
        ok = probe.set_parameters("/generator", {"table_height": 0.0})
        assert ok[0].successful
        resp = probe.trigger("/generator/generate", timeout=30.0)
        assert resp.success, resp.message  # planned, re-checked against the newest state, sent
        fields = parse_trigger_message(resp.message)
        assert fields["published"]
        assert fields["workspace"]["box_source"].startswith("the demonstrated workspace")
        assert fields["workspace"]["notes"] == []
    finally:
        gen.close()
        sim.close()
        probe.close()
