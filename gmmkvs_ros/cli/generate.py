"""``gmmkvs generate MODEL --start q1,...,q6``: a validated joint trajectory from a model file."""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
from pathlib import Path

import numpy as np

from gmmkvs_ros.cli._common import check_output_path, fail, float_list, positive_float
from gmmkvs_ros.data.fileio import atomic_write_text

NAME = "generate"
HELP = ("Plan a validated joint trajectory (trajectory_msgs/JointTrajectory) from a start "
        "joint state with a trained model; write it as YAML (ros2 topic pub) or an MCAP bag.")

TOPIC = "/joint_trajectory_controller/joint_trajectory"
TRAJ_TYPE = "trajectory_msgs/msg/JointTrajectory"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("model", type=Path, metavar="MODEL", help="model file written by gmmkvs train")
    parser.add_argument("--start", required=True, nargs="+", metavar="q1,...,q6",
                        help="measured start joint state, rad, in the driver's joint order: "
                             "--start=q1,...,q6 (use '=' when q1 is negative) or --start q1 q2 ... q6")
    parser.add_argument("-o", "--output", type=Path, default=None, metavar="FILE",
                        help="FILE.yaml (default: YAML on stdout), or FILE.mcap / a folder name "
                             "without suffix for a rosbag2 bag holding one JointTrajectory message")
    parser.add_argument("--format", choices=("auto", "yaml", "bag"), default="auto",
                        help="output format (default: from the file name)")
    parser.add_argument("--velocity-scaling", type=positive_float("--velocity-scaling"), default=None,
                        help="fraction of the joint velocity limits, (0, 1] (default config)")
    parser.add_argument("--acceleration-scaling", type=positive_float("--acceleration-scaling"),
                        default=None, help="fraction of the acceleration limits, (0, 1] (default config)")
    parser.add_argument("--waypoint-period", type=positive_float("--waypoint-period"), default=None,
                        help="seconds between trajectory points (default config)")
    parser.add_argument("--goal", default=None, metavar="x,y,z",
                        help="end the motion here instead of the learned target: the tool "
                             "position in m (base frame) for a cartesian skill, six joint "
                             "positions in rad for a joint skill; use --goal=... when it "
                             "starts with '-'")
    parser.add_argument("--json", action="store_true", help="print a JSON summary on stderr")


def _format(args: argparse.Namespace) -> str:
    if args.format != "auto":
        return args.format
    if args.output is None or args.output.suffix.lower() in (".yaml", ".yml"):
        return "yaml"
    return "bag"


def trajectory_yaml(traj, comment: str) -> str:
    """JointTrajectory YAML (full float precision, header stamp 0 = start now)."""
    from gmmkvs_ros.data.msg_yaml import joint_trajectory_yaml

    return joint_trajectory_yaml(traj.joint_names, traj.times, traj.positions, traj.velocities,
                                 traj.accelerations, comment=comment, digits=None)


def write_trajectory_bag(traj, bag_dir: Path) -> Path:
    """A rosbag2 MCAP bag with the trajectory as one message on the controller's topic."""
    from gmmkvs_ros.data.bag_metadata import default_qos_profile, jazzy_typestore
    from gmmkvs_ros.data.bag_writer import Rosbag2McapWriter

    ts = jazzy_typestore()
    T = ts.types
    Duration = T["builtin_interfaces/msg/Duration"]
    Point = T["trajectory_msgs/msg/JointTrajectoryPoint"]
    empty = np.zeros(0)
    points = []
    for i, t in enumerate(traj.times):
        ns = int(round(float(t) * 1e9))
        points.append(Point(
            positions=np.asarray(traj.positions[i], float),
            velocities=np.asarray(traj.velocities[i], float) if traj.velocities is not None else empty,
            accelerations=(np.asarray(traj.accelerations[i], float)
                           if traj.accelerations is not None else empty),
            effort=empty,
            time_from_start=Duration(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000),
        ))
    msg = T[TRAJ_TYPE](
        header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0),
                                        frame_id=""),
        joint_names=list(traj.joint_names),
        points=points,
    )
    tmp = bag_dir.with_name(f".{bag_dir.name}.tmp-{os.getpid()}")
    if tmp.exists():
        shutil.rmtree(tmp)
    try:
        with Rosbag2McapWriter(tmp) as w:
            w.add_topic(TOPIC, TRAJ_TYPE, [default_qos_profile()])
            w.write_raw(TOPIC, ts.serialize_cdr(msg, TRAJ_TYPE), 0)
        # the data file is named after the bag folder
        os.replace(tmp / f"{tmp.name}_0.mcap", tmp / f"{bag_dir.name}_0.mcap")
        meta = (tmp / "metadata.yaml").read_text(encoding="utf-8").replace(
            f"{tmp.name}_0.mcap", f"{bag_dir.name}_0.mcap")
        (tmp / "metadata.yaml").write_text(meta, encoding="utf-8")
        os.replace(tmp, bag_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return bag_dir


def run(args: argparse.Namespace) -> int:
    from gmmkvs_ros.learning.errors import ModelFileError
    from gmmkvs_ros.robot.skill import MotionSkill
    from gmmkvs_ros.robot.spaces import PlanningError

    try:
        q0 = float_list(",".join(args.start), 6, "--start")
    except ValueError as err:
        return fail(NAME, f"{err} (six joint positions in rad, e.g. --start 0,-0.26,1.74,0.43,1.57,0)", 2)
    goal = None
    if args.goal is not None:
        try:
            goal = [float(v) for v in args.goal.split(",")]
        except ValueError:
            return fail(NAME, f"--goal must be numbers separated by commas, got {args.goal!r}", 2)
    fmt = _format(args)
    if args.output is not None:
        problem = check_output_path(args.output)
        if problem:
            return fail(NAME, problem)
        if args.output.exists() and fmt == "bag":
            return fail(NAME, f"{args.output} exists already; bags are never overwritten")
    if not args.model.exists():
        return fail(NAME, f"{args.model}: no such model file; train one first (gmmkvs train)")
    try:
        skill = MotionSkill.load(args.model)
    except (ModelFileError, ValueError, OSError) as err:
        msg = str(err)
        if str(args.model) not in msg:
            msg = f"{args.model}: {msg}"
        return fail(NAME, msg)
    try:
        plan = skill.plan(q0, velocity_scaling=args.velocity_scaling,
                          acceleration_scaling=args.acceleration_scaling,
                          waypoint_period=args.waypoint_period, goal=goal)
    except PlanningError as err:
        return fail(NAME, f"no trajectory: {err}")
    except ValueError as err:
        return fail(NAME, str(err))
    traj = plan.trajectory
    for note in plan.workspace.notes:  # e.g. an older skill file: default keep-in box
        print(f"gmmkvs {NAME}: note: {note}", file=sys.stderr)
    unit = "m" if skill.space == "cartesian" else "rad"
    summary = {
        "model": str(args.model),
        "space": skill.space,
        "start": q0.tolist(),
        "points": int(len(traj.times)),
        "duration_s": float(traj.times[-1]),
        "final_distance": plan.final_distance,
        "final_distance_unit": unit,
        "validation": "passed",
        "timings_s": {k: round(v, 4) for k, v in plan.timings.items()},
        "output": None if args.output is None else str(args.output),
        "format": fmt,
    }
    comment = (f"trajectory_msgs/msg/JointTrajectory generated by gmmkvs generate from {args.model}\n"
               f"start {np.round(q0, 6).tolist()}; {len(traj.times)} points, {traj.times[-1]:.3f} s;\n"
               "validated: joint limits, timing, workspace box, table, self-collision;\n"
               "header stamp 0 = start now.\n"
               f"ros2 topic pub --once {TOPIC} {TRAJ_TYPE} \"$(cat FILE)\"")
    try:
        if fmt == "yaml":
            text = trajectory_yaml(traj, comment)
            if args.output is None:
                sys.stdout.write(text)
            else:
                atomic_write_text(args.output, text)
        else:
            write_trajectory_bag(traj, args.output)
    except (OSError, ValueError) as err:
        return fail(NAME, f"cannot write {args.output}: {err}")
    if args.json:
        print(json.dumps(summary), file=sys.stderr)
    else:
        print(f"trajectory: {summary['points']} points, {summary['duration_s']:.3f} s, ends "
              f"{plan.final_distance:.3g} {unit} from the {'learned target' if goal is None else 'goal'}, validated; "
              + ", ".join(f"{k} {v * 1000:.1f} ms" for k, v in plan.timings.items())
              + (f"; written to {args.output}" if args.output else ""), file=sys.stderr)
    return 0
