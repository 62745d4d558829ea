"""``gmmkvs train BAG_OR_DIR... -o MODEL``: learn a MotionSkill from demonstration bags."""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from gmmkvs_ros.app.plots import plot_paths_3d, plot_selection
from gmmkvs_ros.cli._common import (
    Progress,
    add_demo_options,
    check_output_path,
    fail,
    float_list,
    k_choice,
    model_arg,
    read_and_preprocess,
    theta_value,
)
from gmmkvs_ros.errors import GmmkvsError

NAME = "train"
HELP = ("Learn a motion (GMM with k chosen by KVS, elbow or BIC; GMR) from demonstration "
        "bags and write the model file and PNG plots.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("inputs", nargs="+", type=Path, metavar="BAG_OR_DIR",
                        help="rosbag2 directories, .mcap/.db3/.bag files, or folders holding them")
    parser.add_argument("-o", "--output", type=Path, required=True, metavar="MODEL",
                        help="model file to write (atomically; .npz is conventional)")
    parser.add_argument("--space", choices=("cartesian", "joint"), default="cartesian",
                        help="learn tool positions (cartesian, default) or the six joints")
    parser.add_argument("--k", type=k_choice, default="kvs", metavar="kvs|elbow|bic|N",
                        help="how k is chosen, or k itself (default kvs)")
    parser.add_argument("--k-max", type=model_arg("k_max"), default=15,
                        help="largest k tried (default 15)")
    parser.add_argument("--theta", type=theta_value, default="auto",
                        help="KVS scaling weight: 'auto' or a number > 0 (default auto)")
    parser.add_argument("--tool-offset", default="0,0,0", metavar="X,Y,Z",
                        help="tool point in the flange frame, m (default 0,0,0)")
    parser.add_argument("--random-state", type=model_arg("random_state"), default=0, help="seed of k-means/EM (default 0)")
    parser.add_argument("--reg-covar", type=model_arg("reg_covar"), default=None,
                        help="added to covariance diagonals in the standardised space "
                             "(default: TrajectoryModel's); raise it if EM reports a "
                             "non positive-definite covariance")
    parser.add_argument("--mode", choices=("phase", "state"), default="phase",
                        help="phase: GMR of position given the motion's phase, exactly to the "
                             "goal (default, docs/accuracy.md); state: the paper's dynamical "
                             "system (docs/stability.md)")
    parser.add_argument("--no-stabilize", action="store_true",
                        help="state mode: do not enforce convergence to the target (not for the robot)")
    parser.add_argument("--plots", type=Path, default=None, metavar="DIR",
                        help="folder for the PNG plots (default MODEL's name + '_plots')")
    parser.add_argument("--no-plots", action="store_true", help="write no plots")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    add_demo_options(parser)


def run(args: argparse.Namespace) -> int:
    from gmmkvs_ros.data.demos import DemoError
    from gmmkvs_ros.robot.skill import MotionSkill

    progress = Progress(args.quiet)
    problem = check_output_path(args.output)
    if problem:
        return fail(NAME, problem)
    try:
        tool_offset = float_list(args.tool_offset, 3, "--tool-offset")
    except ValueError as err:
        return fail(NAME, str(err), 2)
    missing = [str(p) for p in args.inputs if not p.exists()]
    if missing:
        return fail(NAME, f"no such bag or folder: {', '.join(missing)}")
    try:
        bags, raws, demos, reports, skipped = read_and_preprocess(args.inputs, args, progress)
    except DemoError as err:
        return fail(NAME, str(err))
    n_points = sum(d.n_samples for d in demos)
    progress(f"fitting a {args.space}-space {args.mode}-mode model on {len(demos)} demonstrations, "
             f"{n_points} points, k = {args.k} (k_max {args.k_max})")
    skill = MotionSkill(space=args.space, n_components=args.k, k_max=args.k_max,
                        theta=args.theta, stabilize=not args.no_stabilize,
                        random_state=args.random_state, tool_offset=tool_offset, mode=args.mode,
                        model_params={} if args.reg_covar is None else {"reg_covar": args.reg_covar})
    t0 = time.perf_counter()
    try:
        skill.fit([d.times for d in demos], [d.positions for d in demos])
    except (GmmkvsError, ValueError) as err:  # SkillInputError, ModelInputError, SelectionInputError
        msg = str(err)
        if "k_max" in msg or "k-max" in msg:
            msg += f" (--k-max {args.k_max})"
        if "reg_covar" in msg:
            msg += "; e.g. --reg-covar 1e-4"
        return fail(NAME, msg)
    t_fit = time.perf_counter() - t0
    model = skill.model_
    t0 = time.perf_counter()
    try:
        skill.save(args.output)
    except (OSError, ValueError) as err:
        return fail(NAME, f"cannot write {args.output}: {err}")
    t_save = time.perf_counter() - t0

    sel = model.selection_
    summary = {
        "model": str(args.output),
        "space": args.space,
        "mode": args.mode,
        "demonstrations": [str(b) for b in bags],
        "skipped": skipped,
        "points": n_points,
        "k": int(model.n_components_),
        "k_method": args.k if isinstance(args.k, str) else "fixed",
        "theta": None if sel is None else sel.theta,
        "curve": None if sel is None else {
            "ks": [int(k) for k in sel.ks],
            "scores": [float(s) for s in (sel.log_scores if sel.log_scores is not None else sel.scores)],
            "score": "log S_MP" if sel.method == "kvs" else ("total SSE" if sel.method == "elbow" else "BIC"),
            "sse_total": [float(s) for s in sel.sse_total],
        },
        "target": [float(x) for x in model.target_],
        "converged": bool(model.converged_),
        "timings_s": {"fit": round(t_fit, 4), "save": round(t_save, 4),
                      "total": round(time.perf_counter() - progress.t0, 4)},
        "preprocessing": [{k: r[k] for k in ("source", "input_samples", "output_samples", "trim")}
                          for r in reports],
        "plots": [],
    }
    if not args.no_plots:
        folder = args.plots or args.output.with_name(args.output.stem + "_plots")
        try:
            summary["plots"] = [str(p) for p in _plots(skill, demos, folder)]
        except (OSError, ValueError) as err:
            return fail(NAME, f"model written to {args.output}, but the plots failed: {err}")
        progress(f"plots in {folder}")
    if args.json:
        print(json.dumps(summary, indent=1))
    else:
        _print_summary(summary)
    return 0


def _print_summary(s: dict) -> None:
    print(f"model: {s['model']} ({s['space']} space, {s['mode']} mode, "
          f"{len(s['demonstrations'])} demonstrations, "
          f"{s['points']} points)")
    if s["curve"]:
        c = s["curve"]
        theta = f", theta = {s['theta']:.4g}" if s["theta"] is not None else ""
        print(f"chosen k = {s['k']} by {s['k_method']}{theta}")
        print(f"   k  {c['score']:>14}  {'total SSE':>12}")
        for k, sc, sse in zip(c["ks"], c["scores"], c["sse_total"]):
            mark = "  <- chosen" if k == s["k"] else ""
            print(f"  {k:2d}  {sc:14.6g}  {sse:12.6g}{mark}")
    else:
        print(f"k = {s['k']} (fixed)")
    print("timings: " + ", ".join(f"{k} {v:.3f} s" for k, v in s["timings_s"].items()))
    for p in s["plots"]:
        print(f"plot: {p}")


def _plots(skill, demos, folder: Path) -> list[Path]:
    model = skill.model_
    out = []
    if model.selection_ is not None:
        out.append(plot_selection(model.selection_, folder / "k_selection.png"))
    if skill.space == "cartesian":
        kin = skill.kinematics_
        paths = [kin.fk_positions(d.positions) for d in demos]
        scale, unit, labels = 1000.0, "mm", ("x", "y", "z")
    else:
        paths = [d.positions[:, :3] for d in demos]
        scale, unit, labels = 1.0, "rad", ("shoulder", "upperArm", "foreArm")
    repro = []
    for d, p in zip(demos, paths):
        x0 = kin.fk_positions(d.positions[:1])[0] if skill.space == "cartesian" else d.positions[0]
        roll = model.generate(x0, dt=0.01, max_duration=60.0)  # every mode, to the goal
        repro.append(roll[:, :3] * scale)
    out.append(plot_paths_3d(
        folder / "reproductions_3d.png", [p * scale for p in paths], {"model": repro},
        f"demonstrations and reproductions from their starts (k = {model.n_components_})",
        unit=unit, target=np.asarray(model.target_[:3]) * scale, axis_labels=labels))
    return out
