"""``gmmkvs train BAG_OR_DIR... -o MODEL``: learn a MotionSkill from demonstration bags."""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from gmmkvs_ros.cli._common import (
    Progress,
    add_demo_options,
    check_output_path,
    demo_settings,
    fail,
    float_list,
    k_choice,
    model_arg,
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
    from gmmkvs_ros.app.training import TrainingConfig, TrainingError, install_model, train_skill

    progress = Progress(args.quiet)
    problem = check_output_path(args.output)
    if problem:
        return fail(NAME, problem)
    try:
        tool_offset = float_list(args.tool_offset, 3, "--tool-offset")
    except ValueError as err:
        return fail(NAME, str(err), 2)
    config = TrainingConfig(
        sources=tuple(str(p) for p in args.inputs), space=args.space, n_components=args.k,
        k_max=args.k_max, theta=args.theta, mode=args.mode, stabilize=not args.no_stabilize,
        random_state=args.random_state, reg_covar=args.reg_covar,
        tool_offset=tuple(tool_offset), **demo_settings(args),
        plot_dir=None if args.no_plots else str(
            args.plots or args.output.with_name(args.output.stem + "_plots")))
    try:
        skill, report = train_skill(config, progress)
    except TrainingError as err:
        return fail(NAME, str(err))
    except (GmmkvsError, ValueError) as err:  # SkillInputError, ModelInputError, SelectionInputError
        msg = str(err)
        if "k_max" in msg or "k-max" in msg:
            msg += f" (--k-max {args.k_max})"
        if "reg_covar" in msg:
            msg += "; e.g. --reg-covar 1e-4"
        return fail(NAME, msg)
    for note in report.warnings:  # partly read bags, skipped bags: one plain line each
        print(f"warning: {note}", file=sys.stderr)
    t0 = time.perf_counter()
    try:
        report.model_path = str(install_model(skill, args.output))
    except (GmmkvsError, ValueError) as err:
        return fail(NAME, str(err))
    report.timings["save"] = time.perf_counter() - t0
    if report.plot_error:
        return fail(NAME, f"model written to {args.output}, but the plots failed: "
                          f"{report.plot_error}")
    print(json.dumps(report.to_dict(), indent=1) if args.json else report.text())
    return 0
