"""``gmmkvs demo --out DIR``: the whole loop on a simulated AUBO-C5, over a real ROS 2 graph.

Steps (each timed; any failure ends the run with a non-zero exit status):

1. start ``sim_arm``, ``recorder``, ``learner`` and ``generator`` as child processes on
   loopback DDS (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a ``ROS_DOMAIN_ID``),
   with a session params file derived from ``config/gmmkvs.yaml``;
2. record a bag of the whole session (every topic, raw CDR) with
   :class:`gmmkvs_ros.data.bag_writer.Rosbag2McapWriter`;
3. play each sample demonstration (``msg_samples/demos``) through the simulated arm's
   hand-guided mode while the recorder records it (``~/start`` / ``~/stop``);
4. hold out some demonstrations, set the learner's ``bag_paths`` to the others and call
   ``~/train``;
5. for each held-out demonstration: move the arm to its start pose (a validated
   trajectory, as an operator jogging the arm), call ``~/generate``, let the simulated arm
   execute, and compare the executed tool path with the held-out demonstration;
6. print k, the per-trajectory errors and the final distances to the target; write
   ``results.json``, the plots and the session bag; always stop the processes
   (also on Ctrl-C / SIGTERM).
"""
from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from gmmkvs_ros.cli._demo_report import compare_paths, fmt, plot_trials, print_table, write_json
from gmmkvs_ros.cli._demo_session import NODES, DemoFailed, Session, move_to
from gmmkvs_ros.ros.graph import NodeGroup, use_loopback

NAME = "demo"
HELP = (
    "Run the whole loop on a simulated AUBO-C5 (sim_arm, recorder, learner, generator on "
    "loopback DDS): record the sample demonstrations, train, generate from held-out starts"
)

_SERVICES = ("/sim_arm/hand_guide", "/recorder/start", "/recorder/stop", "/learner/train",
             "/generator/generate", "/generator/stop")


class _Interrupted(Exception):
    """SIGTERM/SIGINT while the demo runs (teardown still happens)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, type=Path,
                        help="output folder (demos/, model/, plots/, session bag, logs/, results.json)")
    parser.add_argument("--demos", type=Path, default=None,
                        help="folder of demonstration bags (default: the package's msg_samples/demos)")
    parser.add_argument("--limit", type=int, default=0,
                        help="use only the first N demonstrations (0: all)")
    parser.add_argument("--holdout", default="3,6,9",
                        help="1-based indices of the demonstrations held out of training and "
                             "generated from (default 3,6,9)")
    parser.add_argument("--space", choices=("cartesian", "joint"), default="cartesian",
                        help="learning space of the skill (default cartesian)")
    parser.add_argument("--k-method", default="kvs", choices=("kvs", "elbow", "bic"),
                        help="k selection (default kvs)")
    parser.add_argument("--guide-speed", type=float, default=2.0,
                        help="playback speed factor of the hand-guided demonstrations (default "
                             "2.0: the 9 samples hold 62 s of motion; the path shapes do not change)")
    parser.add_argument("--velocity-scaling", type=float, default=0.5,
                        help="generator velocity_scaling in (0, 1] (default 0.5)")
    parser.add_argument("--domain-id", type=int, default=None,
                        help="ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID, else 37)")
    parser.add_argument("--timeout", type=float, default=240.0,
                        help="give up after this many seconds in all (default 240; the run takes "
                             "about 80-100 s on 2 cores)")


# --------------------------------------------------------------------------------------
# Processes
# --------------------------------------------------------------------------------------
def _execution_mode() -> tuple[str, str]:
    """("action" | "topic", what to tell the user): the action whenever control_msgs imports."""
    from gmmkvs_ros.ros.nodes._execution import import_follow_joint_trajectory

    action, why = import_follow_joint_trajectory()
    if action is not None:
        return "action", ("the generator executes through FollowJointTrajectory "
                          "(sim_arm serves it as joint_trajectory_controller does)")
    return "topic", (f"control_msgs is not importable ({why}): the generator runs with "
                     "execution: topic (no results, no cancel); `make demo` builds the "
                     "interface first, a robot has ros-jazzy-control-msgs")


def _session_params(out: Path, args: argparse.Namespace) -> Path:
    import yaml

    from gmmkvs_ros.data.paths import config_path

    base = yaml.safe_load(config_path("gmmkvs.yaml").read_text())
    model = out / "model" / "skill.json"

    def section(node: str) -> dict:
        return base.setdefault(node, {}).setdefault("ros__parameters", {})

    section("recorder").update({"demo_dir": str(out / "demos")})
    section("sim_arm").update({"hand_guided_speed": float(args.guide_speed),
                               "hand_guided_hold_before": 0.5, "hand_guided_hold_after": 0.3})
    section("learner").update({"demo_dir": str(out / "demos"), "model_path": str(model),
                               "plot_dir": str(out / "plots"), "space": args.space,
                               "k_method": args.k_method})
    section("generator").update({"model_path": str(model),
                                 "velocity_scaling": float(args.velocity_scaling),
                                 "execution": _execution_mode()[0]})
    path = out / "params.yaml"
    tmp = path.with_suffix(".yaml.tmp")
    tmp.write_text(yaml.safe_dump(base, sort_keys=False))
    os.replace(tmp, path)
    return path


def _start_nodes(domain: int, params: Path, log_dir: Path) -> NodeGroup:
    """The four node processes (logs in ``log_dir``), each in its own session: a Ctrl-C in
    the terminal reaches only the demo, which then stops them and checks their status."""
    group = NodeGroup(domain, log_dir=log_dir, params_file=params)
    for node in NODES:
        group.start(node)
    return group


# --------------------------------------------------------------------------------------
# The run
# --------------------------------------------------------------------------------------
class _Clock:
    def __init__(self, budget: float) -> None:
        self.t0 = time.monotonic()
        self.budget = budget
        self.steps: dict[str, float] = {}

    def elapsed(self) -> float:
        return time.monotonic() - self.t0

    def left(self) -> float:
        left = self.budget - self.elapsed()
        if left <= 0:
            raise DemoFailed(f"the demo took longer than --timeout {self.budget:.0f} s")
        return left

    def log(self, text: str) -> None:
        print(f"[{self.elapsed():6.1f} s] {text}", flush=True)


_MARKER = ".gmmkvs_demo"


def _prepare_out(out: Path) -> None:
    """Create ``out``, or empty a folder an earlier ``gmmkvs demo`` made (never anything else).

    Bags are never overwritten, so a second run into the same folder replaces the first
    run's outputs. A non-empty folder without the marker file is refused.
    """
    import shutil

    if out.exists() and any(out.iterdir()):
        if not (out / _MARKER).is_file():
            raise DemoFailed(f"--out {out} is not empty and was not written by gmmkvs demo; "
                             "choose a new or empty folder")
        for child in out.iterdir():
            if child.name == _MARKER:
                continue
            if child.is_dir() and not child.is_symlink():
                shutil.rmtree(child)
            else:
                child.unlink()
    out.mkdir(parents=True, exist_ok=True)
    (out / _MARKER).write_text("written by `gmmkvs demo`; rerunning it replaces this folder's content\n")


def _sample_bags(args: argparse.Namespace) -> list[Path]:
    from gmmkvs_ros.data.demos import find_bags
    from gmmkvs_ros.data.paths import samples_dir

    folder = args.demos if args.demos is not None else samples_dir() / "demos"
    bags = sorted(find_bags(folder)) if Path(folder).exists() else []
    if args.limit > 0:
        bags = bags[: args.limit]
    if len(bags) < 2:
        raise DemoFailed(f"need at least 2 demonstration bags in {folder}, found {len(bags)}; "
                         "run `gmmkvs make-samples` or pass --demos")
    return bags


def _holdout(spec: str, n: int) -> list[int]:
    try:
        idx = sorted({int(x) for x in spec.split(",") if x.strip()})
    except ValueError:
        raise DemoFailed(f"--holdout {spec!r}: give 1-based indices like 3,6,9") from None
    idx = [i for i in idx if 1 <= i <= n]
    if not idx or len(idx) >= n:
        raise DemoFailed(f"--holdout {spec!r} leaves no training or no test demonstration "
                         f"among {n}; give 1-based indices below {n}")
    return [i - 1 for i in idx]


def _tool_positions(skill: Any, Q: np.ndarray) -> np.ndarray:
    return skill.space_.tool_positions(Q)


def _target_position(skill: Any) -> np.ndarray:
    return skill.space_.model_to_tool(np.asarray(skill.model_.target_, dtype=float)[None])[0]


def _domain(args: argparse.Namespace) -> int:
    domain = args.domain_id if args.domain_id is not None else int(os.environ.get("ROS_DOMAIN_ID", "37"))
    if not 0 <= domain <= 101:
        raise DemoFailed(f"--domain-id {domain} must be in 0..101")
    return domain


def run(args: argparse.Namespace) -> int:
    """Run the demo; 0 when every step succeeded."""
    out: Path = args.out.expanduser().resolve()
    try:
        _prepare_out(out)
        domain = _domain(args)
    except DemoFailed as err:
        print(f"gmmkvs demo: {err}", file=sys.stderr)
        return 2
    use_loopback(domain)  # this process; the node processes get it from the harness

    def _on_signal(signum: int, _frame: Any) -> None:
        raise _Interrupted(signal.Signals(signum).name)

    old_handlers = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    clock = _Clock(args.timeout)
    results: dict[str, Any] = {"out": str(out), "domain_id": domain, "ok": False}
    graph: dict[str, Any] = {}  # "nodes" (NodeGroup) and "session" once started
    status = 1
    try:
        _start_and_run(graph, results, domain, clock, out, args)
        results["ok"] = True
        status = 0
    except _Interrupted as err:
        results["error"] = f"interrupted ({err})"
        print(f"gmmkvs demo: interrupted ({err}); stopping the nodes", file=sys.stderr, flush=True)
        status = 130
    except (RuntimeError, TimeoutError) as err:  # DemoFailed and the harness's waits
        results["error"] = str(err)
        print(f"gmmkvs demo: FAILED: {err}", file=sys.stderr, flush=True)
    except Exception as err:  # report any other failure too, after the teardown below
        results["error"] = f"{type(err).__name__}: {err}"
        print(f"gmmkvs demo: FAILED: {type(err).__name__}: {err}", file=sys.stderr, flush=True)
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C must not skip teardown
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        try:
            status = _teardown(graph, results, status)
        finally:
            for sig, handler in old_handlers.items():
                signal.signal(sig, handler)
        results["wall_time"] = clock.elapsed()
        results["step_times"] = clock.steps
        write_json(out / "results.json", results)
    if status == 0:
        clock.log(f"done in {clock.elapsed():.1f} s; results in {out / 'results.json'}; "
                  f"session bag {results['session_bag']['path']} "
                  f"({results['session_bag']['messages']} messages)")
    return status


def _start_and_run(graph: dict[str, Any], results: dict[str, Any], domain: int, clock: _Clock,
                   out: Path, args: argparse.Namespace) -> None:
    """Start the graph (stored in ``graph`` for the teardown), then run the steps; what
    they find goes into ``results`` as it comes (a failure keeps what came before)."""
    bags = _sample_bags(args)
    held = _holdout(args.holdout, len(bags))
    session_bag = out / f"session_{time.strftime('%Y%m%d_%H%M%S')}"
    params = _session_params(out, args)
    results["execution"], note = _execution_mode()
    clock.log(note)
    clock.log(f"starting {', '.join(NODES)} on ROS_DOMAIN_ID={domain} (loopback only)")
    nodes = graph["nodes"] = _start_nodes(domain, params, out / "logs")
    results["pids"] = {n: p.pid for n, p in nodes.procs.items()}
    session = graph["session"] = Session(domain, session_bag)
    session.wait_for_services(_SERVICES, timeout=min(60.0, clock.left()))
    session.wait(lambda: session.q is not None, 10.0, "/joint_states from sim_arm")
    nodes.check_alive()
    session.check_alone(domain)
    clock.steps["startup"] = clock.elapsed()
    clock.log("all nodes up")
    recorded = _record_all(session, nodes, clock, bags, out)
    results["recorded"] = recorded
    results.update(_train(session, clock, recorded, held))
    results.update(_generate_all(session, nodes, clock, recorded, held, results, out, args))


def _teardown(graph: dict[str, Any], results: dict[str, Any], status: int) -> int:
    """Close the session (and its bag), stop the nodes; the status, 1 if one did not exit 0."""
    session: Session | None = graph.get("session")
    if session is not None:
        session.close()
        results["session_bag"] = {"path": str(session.bag.bag_dir),
                                  "messages": session.bag.message_count,
                                  "topics": sorted(session._bag_topics),
                                  "skipped": session.bag_skipped}
    nodes: NodeGroup | None = graph.get("nodes")
    if nodes is not None:
        codes = nodes.stop(timeout=15.0)
        results["exit_codes"] = codes
        bad = {n: c for n, c in codes.items() if c != 0}
        if bad and status == 0:
            status = 1
            results["ok"] = False
            results["error"] = f"nodes did not exit 0 on SIGTERM: {bad}"
            print(f"gmmkvs demo: FAILED: nodes did not exit 0 on SIGTERM: {bad}", file=sys.stderr)
    return status


def _record_all(session: Session, nodes: NodeGroup, clock: _Clock, bags: list[Path],
                out: Path) -> list[dict]:
    """Record every demonstration through the hand-guided simulated arm."""
    recorded: list[dict] = []
    t_rec = time.monotonic()
    for i, bag in enumerate(bags):
        name = f"demo_{i + 1:02d}"
        session.set_ok("sim_arm", {"hand_guided_bag": str(bag)})
        session.set_ok("recorder", {"demo_name": name})
        n_events = len(session.events)
        _, guide = session.trigger_ok("/sim_arm/hand_guide", timeout=10.0)
        # the arm is placed at the first pose during the call; record from a state after it
        count = session.state_count
        session.wait(lambda: session.state_count > count + 2, 5.0, "joint states after placing")
        session.trigger_ok("/recorder/start", timeout=10.0)
        session.wait_event("hand_guide_done", n_events,
                           timeout=min(float(guide.get("duration", 60.0)) + 10.0, clock.left()))
        _, info = session.trigger_ok("/recorder/stop", timeout=20.0)
        path = info.get("path") or str(out / "demos" / name)
        recorded.append({"name": name, "source": str(bag), "path": path,
                         "duration": info.get("duration"), "messages": info.get("count"),
                         "drops": info.get("drops")})
        clock.log(f"recorded {name} from {bag.name}: {fmt(info.get('duration'))} s, "
                  f"{recorded[-1]['messages']} messages, {info.get('drops')} missing "
                  "(nominal stamp periods spanned minus intervals received)")
        nodes.check_alive()
    clock.steps["record"] = time.monotonic() - t_rec
    return recorded


def _train(session: Session, clock: _Clock, recorded: list[dict], held: list[int]) -> dict[str, Any]:
    """Train on the demonstrations not held out: the ~/train summary and the announcement."""
    train_paths = [r["path"] for j, r in enumerate(recorded) if j not in held]
    session.set_ok("learner", {"bag_paths": train_paths})
    n_models = len(session.model_announcements)
    t0 = time.monotonic()
    _, summary = session.trigger_ok("/learner/train", timeout=min(60.0, clock.left()))
    res: dict[str, Any] = {"train_round_trip": time.monotonic() - t0}
    clock.steps["train"] = res["train_round_trip"]
    announced = session.wait(lambda: len(session.model_announcements) > n_models
                             and session.model_announcements[-1], 10.0, "the ~/model announcement")
    res["training"] = summary
    res["announcement"] = announced
    res["k"] = summary.get("k")
    clock.log(f"trained: k = {res['k']} ({summary.get('method')}, theta "
              f"{fmt(summary.get('theta'))}) from {summary.get('n_demos')} demonstrations, "
              f"{summary.get('n_points')} points, {summary.get('training_time', float('nan')):.2f} s")
    return res


def _generate_all(session: Session, nodes: NodeGroup, clock: _Clock, recorded: list[dict],
                  held: list[int], trained: dict[str, Any], out: Path,
                  args: argparse.Namespace) -> dict[str, Any]:
    """Generate from each held-out start, execute, compare; print and plot the trials."""
    from trajectory_msgs.msg import JointTrajectory as JointTrajectoryMsg

    from gmmkvs_ros.data.demos import read_demonstration
    from gmmkvs_ros.data.preprocess import preprocess
    from gmmkvs_ros.robot.skill import MotionSkill
    from gmmkvs_ros.robot.timing import load_joint_limits

    summary = trained["training"]
    skill = MotionSkill.load(summary.get("model_path") or trained["announcement"]["model_path"])
    target = _target_position(skill)
    limits = load_joint_limits()
    # the data's floor: the nearest TRAINING demonstration moved to the held-out start
    train_xyz = [_tool_positions(skill, preprocess(read_demonstration(recorded[i]["path"]))[0].positions)
                 for i in range(len(recorded)) if i not in held]
    pub = session.matched_publisher(JointTrajectoryMsg, "/joint_trajectory_controller/joint_trajectory")
    trials = []
    t_gen = time.monotonic()
    for j in held:
        trials.append(_trial(session, pub, skill, target, limits, recorded[j], train_xyz, args))
        t = trials[-1]
        clock.log(f"{t['held_out']} held out: generated {fmt(t['duration_s'])} s, {t['points']} "
                  f"points; executed vs demonstration MAE {t['mae_mm']:.1f} mm, RMSE "
                  f"{t['rmse_mm']:.1f} mm (floor {fmt(t['floor_shift_mm'])} / "
                  f"{fmt(t['floor_fade_mm'])} mm); final distance to target "
                  f"{t['final_distance_to_target_mm']:.2f} mm")
        nodes.check_alive()
    clock.steps["generate_and_execute"] = time.monotonic() - t_gen
    plots = list(summary.get("plots") or [])
    plot = plot_trials(out / "plots" / "held_out_trials.png", trials, recorded, held, target)
    if plot:
        plots.append(plot)
    print_table(trained["k"], summary, trials)
    return {"trials": trials, "target_xyz": target.tolist(), "plots": plots}


def _generate_at_rest(session: Session) -> tuple[Any, dict]:
    """~/generate, retried for 5 s while the generator still holds a moving state (the end
    of the jog); any other refusal fails."""
    deadline = time.monotonic() + 5.0
    while True:
        resp, gen = session.trigger_ok("/generator/generate", timeout=30.0, check=False)
        if resp.success:
            return resp, gen
        if "the arm is moving" not in resp.message or time.monotonic() > deadline:
            raise DemoFailed(f"/generator/generate failed: {resp.message}")
        count = session.state_count
        session.wait(lambda: session.state_count > count + 5, 5.0, "joint states")


def _trial(session: Session, pub: Any, skill: Any, target: np.ndarray, limits: Any, rec: dict,
           train_xyz: list[np.ndarray], args: argparse.Namespace) -> dict[str, Any]:
    """One held-out demonstration: jog to its start, generate, execute, compare (mm)."""
    from gmmkvs_ros.data.demos import read_demonstration
    from gmmkvs_ros.data.preprocess import preprocess
    from gmmkvs_ros.experiments.metrics import nearest_demo_floor, peak_error

    raw = read_demonstration(rec["path"])
    demo, _ = preprocess(raw)
    q_start = np.asarray(raw.positions[0], float)  # where the person started (at rest)
    demo_xyz = _tool_positions(skill, demo.positions)
    move_time = move_to(session, pub, q_start, limits, skill)
    # wait until the generator's view of the state is fresh and at rest
    session.wait_at_rest(q_start, 1e-3, 5.0, "the arm at rest at the start pose")
    # The generator has its own subscription: give it the same at-rest states too.
    count = session.state_count
    session.wait(lambda: session.state_count > count + 10, 5.0, "joint states at rest")
    n_events = len(session.events)
    session.start_capture()
    t0 = time.monotonic()
    _, gen = _generate_at_rest(session)
    gen_time = time.monotonic() - t0
    session.wait_event("accepted", n_events, 10.0)
    done = session.wait_event("finished", n_events, float(gen.get("duration", 30.0)) + 10.0)
    # events and joint states travel on different topics: capture until the states
    # show the final pose too
    q_final = np.asarray(done.get("positions", session.state()[0]), float)
    session.wait_at_rest(q_final, 1e-6, 5.0, "joint states at the end of the motion")
    executed_q = np.array([q for _, q in session.stop_capture()])
    executed_xyz = _tool_positions(skill, executed_q)
    errors = compare_paths(demo_xyz, executed_xyz, target)
    floor_shift = nearest_demo_floor(demo_xyz, train_xyz)[0] * 1000.0 if train_xyz else None
    floor_fade = (nearest_demo_floor(demo_xyz, train_xyz, adapt="fade")[0] * 1000.0
                  if train_xyz else None)
    return {
        "held_out": rec["name"], "source": rec["source"], "start": q_start.tolist(),
        "move_to_start_s": move_time, "generate_round_trip_s": gen_time,
        "duration_s": gen.get("duration"), "points": gen.get("points"),
        "predicted_final_distance_mm": 1000.0 * float(gen.get("final_distance", float("nan")))
        if args.space == "cartesian" else None,
        "mae_mm": errors["mae"], "rmse_mm": errors["rmse"], "overall_mm": errors["overall"],
        "final_distance_to_target_mm": errors["final_distance"],
        "floor_shift_mm": floor_shift, "floor_fade_mm": floor_fade,
        "lift_error_mm": peak_error(demo_xyz, executed_xyz) * 1000.0,
        "executed_xyz": executed_xyz[:: max(1, len(executed_xyz) // 200)].tolist(),
        "demo_xyz": demo_xyz[:: max(1, len(demo_xyz) // 200)].tolist(),
    }
