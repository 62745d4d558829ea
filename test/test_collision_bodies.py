"""The table and keep-in box checks of the workspace gate see the link BODIES (the collision
URDF's capsules), checked against the independent oracle in test/workspace_oracle.py.

* a configuration whose link origins all clear the table (or stay inside the box) while a
  link body crosses it by a hair is refused and names that body; the body just clear
  passes (boundaries at 0.999 / 1.001 of the radius);
* the links below the table by construction are exempt from the table check only, listed
  with the reason, and follow table_height;
* a sampled trajectory whose bodies dip below the table while its origins stay above it;
* every sample demonstration replayed passes its own skill's box; an old skill file's
  origins-only box is checked at the origins, with a note.
"""
from __future__ import annotations

import numpy as np
import pytest

import workspace_oracle as wo
from gmmkvs_ros.robot.collision import (
    WorkspaceGate,
    WorkspaceSettings,
    demonstrated_workspace,
)
from gmmkvs_ros.robot.kinematics import ArmKinematics
from gmmkvs_ros.robot.skill import MotionSkill
from gmmkvs_ros.robot.timing import load_joint_limits, time_parameterize
from gmmkvs_ros.data.paths import samples_dir

READY = np.array([0.0, -0.26, 1.74, 0.43, 1.57, 0.0])
KIN = ArmKinematics()
LIM = load_joint_limits()
ARM = wo.load_arm()
FACES = ("x_min", "y_min", "z_min", "x_max", "y_max", "z_max")
#: Poses reaching low over the table: the upper arm tilted forward, the wrist turned down.
LOW_POSES = [READY + [0.0, -0.45, 0.0, 0.0, 0.0, 0.0],
             READY + [0.6, -0.4, 0.3, -0.6, 0.0, 0.0],
             np.array([-1.93, 1.65, 2.92, 1.46, 1.69, 0.56])]  # the elbow's ball lowest


@pytest.fixture(scope="module")
def sample_demos():
    from gmmkvs_ros.data.demos import read_demonstrations

    demos = read_demonstrations(samples_dir() / "demos")
    assert len(demos) == 9
    return demos


def _gate(**kw) -> WorkspaceGate:
    return WorkspaceGate(KIN, settings=WorkspaceSettings(check_self_collision=False, **kw))


def _named(text: str, verb: str) -> set[str]:
    """The points a workspace reason names before ``verb``."""
    return set(text.split(" s) the ", 1)[1].split(f" {verb}", 1)[0].split(", "))


def _bodies(q):
    names, P, r = wo.body_points(ARM, wo.link_poses(ARM, np.asarray(q, float)[None]))
    return names, P[0], r


# --------------------------------------------------------------------------- table
@pytest.mark.parametrize("pose", range(len(LOW_POSES)))
def test_a_body_through_the_table_is_refused_though_every_origin_clears(pose):
    q = LOW_POSES[pose]
    names, P, r = _bodies(q)
    body = np.array([n.endswith(" body") for n in names])
    # the lowest moving-link body end: its ball bottom is where the check must bite
    cand = [c for c in np.nonzero(body)[0] if not wo.table_exempt(ARM, P[c, 2] - 0.9 * r[c])[c]]
    c = min(cand, key=lambda k: P[k, 2] - r[k])
    link = names[c]
    for scale, refused in ((0.999, True), (1.001, False)):
        floor = P[c, 2] - scale * r[c]
        checked = ~wo.table_exempt(ARM, floor)
        # premise: every origin and the tool clear the floor, only bodies go below it
        assert P[~body, 2].min() > floor, (pose, floor)
        # only bodies cross: the lowest one (and any sharing its end, e.g. wrist2/wrist3)
        crossing = {names[k] for k in np.nonzero(checked & (P[:, 2] - r < floor))[0]}
        assert (link in crossing and all(n.endswith(" body") for n in crossing)) if refused \
            else not crossing, (pose, scale, crossing)
        rep = _gate(table_height=floor - 0.03).check_samples([0.0], q[None])
        assert rep.ok is not refused, (pose, scale, rep.reasons)
        if refused:
            assert rep.codes == {"workspace_table"}
            text = rep.reasons[0]
            assert _named(text, "come(s) down") == crossing
            assert f"come(s) down to z = {P[c, 2] - r[c]:.3f} m" in text
            assert f"{0.001 * r[c]:.4f} m too low" in text
            assert " origin" not in text and "tool" not in text
    # the origins-only view (what the gate checked before) sees nothing below either floor
    origins = wo.checked_points(ARM, wo.link_poses(ARM, q[None]))[1][0]
    assert origins[:, 2].min() > P[c, 2] - 0.999 * r[c]


def test_a_trajectory_whose_bodies_dip_below_the_table_between_origins():
    traj = time_parameterize(np.linspace(READY, LOW_POSES[0], 40), LIM, 0.5, 0.5,
                             approach_from=READY)
    t, Q, fam = wo.dense_samples(traj.times, traj.positions, traj.velocities,
                                 traj.accelerations, READY)
    names, P, r = wo.body_points(ARM, wo.link_poses(ARM, Q))
    body = np.array([n.endswith(" body") for n in names])
    z_origins = P[:, ~body, 2].min()
    # a floor 8 mm under the lowest origin or tool position of the whole motion
    floor = z_origins - 0.008
    low = (P[:, :, 2] - r < floor) & ~wo.table_exempt(ARM, floor)
    assert low.any() and not low[:, ~body].any()
    s = WorkspaceSettings(table_height=floor - 0.03, check_self_collision=False)
    rep = WorkspaceGate(KIN, settings=s).check(traj, READY)
    assert rep.codes == {"workspace_table"}
    # the first refused sample is where the dense oracle sees a body cross (one period)
    t_cross = t[low.any(axis=1)].min()
    assert abs(rep.first_violation_time - t_cross) <= 1 / s.sample_rate + 1e-9
    assert " body" in rep.reasons[0].split(" come(s) down")[0]
    v = wo.check_motion(ARM, t, Q, fam, box=rep.box, table_height=s.table_height,
                        table_margin=s.table_margin, self_collision_margin=0.0, pairs=[],
                        check_self_collision=False)
    assert not v.ok and " body at t=" in v.violations[0]
    # a floor 1 cm lower than the bodies' lowest: accepted by both
    clear = float((P[:, :, 2] - r)[:, ~wo.table_exempt(ARM, floor - 0.05)].min()) - 0.01
    s2 = WorkspaceSettings(table_height=clear - 0.03, check_self_collision=False)
    assert WorkspaceGate(KIN, settings=s2).check(traj, READY).ok


# --------------------------------------------------------------------------- exemptions
def test_the_table_exemptions_are_listed_and_follow_table_height():
    gate = _gate()
    # the base sits on its mounting face: its capsule's lower end reaches 0.075 m below it
    assert list(gate.table_exempt) == ["aubo_base"]
    assert gate.table_exempt["aubo_base"].startswith("1 of 2 envelope end points below "
                                                     "table_height + table_margin (0.03 m)")
    assert "exempt from the table check only" in gate.table_exempt["aubo_base"]
    assert gate.check_samples([0.0], READY[None]).ok  # so READY is not refused for it
    for table in (-0.2, -0.05, 0.0, 0.02, 0.1):
        floor = table + 0.03
        exempt = wo.table_exempt(ARM, floor)
        names = wo.body_points(ARM, wo.link_poses(ARM, READY[None]))[0]
        expected = list(dict.fromkeys(names[c][:-len(" body")] for c in np.nonzero(exempt)[0]))
        assert list(_gate(table_height=table).table_exempt) == expected, table
    assert _gate(table_height=-0.2).table_exempt == {}  # nothing is below: nothing exempt
    assert list(_gate(table_height=0.1).table_exempt) == ["aubo_base", "shoulder_Link",
                                                          "upperArm_Link"]
    # the exemption is from the table only: the base body still counts for the box
    box = (-1.0, -1.0, -0.07, 1.0, 1.0, 1.25)
    rep = _gate(workspace_box=box).check_samples([0.0], READY[None])
    assert rep.codes == {"workspace_box"}
    assert "the aubo_base body leave(s) the keep-in box through its z_min face by 0.0050 m" \
        in rep.reasons[0]


# --------------------------------------------------------------------------- box faces
@pytest.mark.parametrize("face", range(6))
def test_a_body_through_a_box_face_is_refused_though_every_origin_is_inside(face):
    q = LOW_POSES[1]
    names, P, r = _bodies(q)
    body = np.array([n.endswith(" body") for n in names])
    ax, sign = face % 3, (-1.0 if face < 3 else 1.0)
    reach = sign * P[:, ax] + r  # how far each ball reaches past its centre, outwards
    c = int(np.argmax(reach))
    wide = np.concatenate([(P - r[:, None]).min(axis=0) - 0.5, (P + r[:, None]).max(axis=0) + 0.5])
    for scale, refused in ((0.999, True), (1.001, False)):
        b = wide.copy()
        b[face] = P[c, ax] + sign * scale * r[c]
        assert np.all(sign * P[~body, ax] < sign * b[face])  # every origin and the tool inside
        rep = _gate(workspace_box=tuple(b), table_height=-1.0).check_samples([0.0], q[None])
        assert rep.ok is not refused, (face, scale, rep.reasons)
        if refused:
            assert rep.codes == {"workspace_box"}
            out = {names[k] for k in np.nonzero(sign * P[:, ax] + r > sign * b[face])[0]}
            assert names[c] in out and all(n.endswith(" body") for n in out)
            assert _named(rep.reasons[0], "leave(s)") == out
            assert (f"leave(s) the keep-in box through its {FACES[face]} face "
                    f"by {0.001 * r[c]:.4f} m") in rep.reasons[0]
            v = wo.check_motion(ARM, np.zeros(1), q[None], box=b, table_height=-1.0,
                                table_margin=0.03, self_collision_margin=0.0, pairs=[],
                                check_self_collision=False)
            assert v.min_box_clearance == pytest.approx(-0.001 * r[c], abs=1e-12)


# --------------------------------------------------------------------------- demonstrations
def test_every_sample_demonstration_replayed_passes_its_own_skill_box(sample_demos):
    skill = MotionSkill(space="joint", n_components=3, random_state=0).fit(
        [d.times for d in sample_demos], [d.positions for d in sample_demos])
    assert skill.workspace_["envelopes"] is True
    np.testing.assert_allclose(
        np.concatenate([skill.workspace_["min"], skill.workspace_["max"]]),
        wo.demonstrated_box(ARM, [d.positions for d in sample_demos], 0.0), atol=1e-12)
    for d in sample_demos:
        q0 = d.positions[0]
        traj = time_parameterize(d.positions, LIM, 1.0, 1.0, approach_from=q0)
        rep = skill.check_workspace(traj, q0)
        assert rep.ok and rep.notes == [], (d.source, rep.reasons)
        # a skill of this demonstration alone with no margin: its own samples never leave
        # the box they define (it is tight: the oracle's box of the same bodies)
        ws = demonstrated_workspace(KIN, [d.positions])
        tight = WorkspaceGate(KIN, settings=WorkspaceSettings(workspace_margin=0.0),
                              demonstrated=ws)
        np.testing.assert_allclose(tight.box, wo.demonstrated_box(ARM, [d.positions], 0.0),
                                   atol=1e-12)
        rep = tight.check_samples(d.times, d.positions)
        assert rep.ok, (d.source, rep.reasons)


def test_an_old_origins_only_workspace_is_checked_at_the_origins_with_a_note(sample_demos):
    Qs = [d.positions for d in sample_demos]
    box = wo.demonstrated_box(ARM, Qs, 0.0, bodies=False)
    old = {"min": box[:3].tolist(), "max": box[3:].tolist(), "samples": 1}  # no "envelopes"
    gate = WorkspaceGate(KIN, demonstrated=old)
    assert any("box of the link origins" in n and "retrain" in n for n in gate.notes)
    for d in sample_demos:
        rep = gate.check_samples(d.times, d.positions)
        assert rep.ok, (d.source, rep.reasons)
        assert any("box of the link origins" in n for n in rep.notes)
    # the same box applied to the bodies refuses (the base body is below its z_min): why
    # an old file keeps the origins semantics rather than failing every motion
    grown = tuple(np.asarray(gate.box, float))
    bodies = WorkspaceGate(KIN, settings=WorkspaceSettings(workspace_box=grown))
    rep = bodies.check_samples(sample_demos[0].times, sample_demos[0].positions)
    assert not rep.ok and "aubo_base body" in rep.reasons[0]
    # a skill loaded from such a file plans with the note
    skill = MotionSkill(space="joint", n_components=3, random_state=0).fit(
        [d.times for d in sample_demos], Qs)
    skill.workspace_ = old
    plan = skill.plan(sample_demos[2].positions[0])
    assert plan.workspace.ok and any("box of the link origins" in n
                                     for n in plan.workspace.notes)


def test_a_skill_for_an_arm_the_capsules_do_not_fit_still_fits_with_an_origins_box(tmp_path):
    from gmmkvs_ros.data.paths import config_path
    from gmmkvs_ros.robot.spaces import PlanningError

    longer = config_path("aubo_c5.urdf").read_text().replace('<origin xyz="0.376 0 0"',
                                                              '<origin xyz="0.386 0 0"')
    (tmp_path / "longer.urdf").write_text(longer)
    path = np.linspace(READY, READY + 0.3, 50)
    skill = MotionSkill(space="joint", n_components=2, urdf=str(tmp_path / "longer.urdf")).fit(
        [np.linspace(0, 2, 50)], [path])
    assert "envelopes" not in skill.workspace_  # the origins box, as an old file's
    kin = ArmKinematics(longer)
    np.testing.assert_allclose(skill.workspace_["min"],
                               demonstrated_workspace(kin, [path], bodies=False)["min"])
    # planning needs this arm's capsules: refused with the reason, never unchecked
    with pytest.raises(PlanningError, match="capsules were made for another arm"):
        skill.plan(READY)
    # with them (here: the arm's own URDF, its collision elements moved along) it plans,
    # the box at the origins with the note
    plan = skill.plan(READY, workspace=WorkspaceSettings(
        collision_urdf=str(tmp_path / "longer.urdf")))
    assert plan.workspace.ok and any("box of the link origins" in n for n in plan.workspace.notes)
