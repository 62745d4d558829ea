"""``gmmkvs evaluate DEMOS...``: the paper's arm experiment (Table 2) on these demonstrations."""
from __future__ import annotations

import argparse
from pathlib import Path

from gmmkvs_ros.cli._common import Progress, fail, model_arg, theta_value
from gmmkvs_ros.errors import GmmkvsError

NAME = "evaluate"
HELP = ("The paper's arm experiment (Table 2): DMP, GMM (elbow k) and GMM-KVS (state mode) "
        "and the default GMM-KVS-phase, leave-one-out from three demonstrations' starts; "
        "MAE/RMSE/overall in mm next to the paper's values, path errors next to the data's "
        "floor; results.json, table.md, Figs 12-14.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("demos", nargs="*", type=Path, metavar="DEMOS",
                        help="bags or folders of bags (default: the package's msg_samples/demos)")
    parser.add_argument("--out", type=Path, default=Path("arm_evaluation"), metavar="DIR",
                        help="output folder (default ./arm_evaluation)")
    parser.add_argument("--test", default=None, metavar="I,J,K",
                        help="1-based numbers of the test demonstrations in sorted order "
                             "(default: first, middle, last)")
    parser.add_argument("--methods", nargs="+", choices=("DMP", "GMM", "GMM-KVS", "GMM-KVS-phase"),
                        default=["DMP", "GMM", "GMM-KVS", "GMM-KVS-phase"],
                        help="methods (default all four; GMM-KVS-phase is the product's default)")
    parser.add_argument("--k-max", type=model_arg("k_max"), default=15, help="protocol: 15")
    parser.add_argument("--theta", type=theta_value, default="auto", help="protocol: auto")
    parser.add_argument("--topic", default="/joint_states", help="JointState topic")
    parser.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")


def run(args: argparse.Namespace) -> int:
    from gmmkvs_ros.data.demos import read_demonstrations
    from gmmkvs_ros.data.demonstration import DemoError
    from gmmkvs_ros.experiments.arm import (
        PAPER_TABLE2,
        ArmConfig,
        ArmExperimentError,
        run_arm_experiment,
        write_outputs,
    )

    progress = Progress(args.quiet)
    paths = args.demos
    if not paths:
        from gmmkvs_ros.data.paths import samples_dir

        paths = [samples_dir() / "demos"]
    test = None
    if args.test:
        try:
            test = tuple(int(x) - 1 for x in args.test.split(","))
        except ValueError:
            return fail(NAME, f"--test must be 1-based numbers separated by commas, got {args.test!r}", 2)
    try:
        demos = read_demonstrations(paths, topic=args.topic)
        progress(f"read {len(demos)} demonstrations from {', '.join(map(str, paths))}")
        cfg = ArmConfig(test=test, k_max=args.k_max, theta=args.theta,
                        methods=tuple(dict.fromkeys(args.methods)))
        results, trajs = run_arm_experiment(demos, cfg, progress=progress)
        written = write_outputs(results, trajs, args.out, figures=not args.no_figures)
    except (DemoError, ArmExperimentError) as err:
        return fail(NAME, str(err))
    except (GmmkvsError, ValueError) as err:  # package errors (before OSError: BagError is one)
        return fail(NAME, str(err))
    except OSError as err:
        return fail(NAME, f"cannot write {args.out}: {err}")
    print(f"Table 2, arm experiment: {len(demos)} demonstrations, test starts "
          f"{', '.join(results['tests'])} (leave-one-out), errors in mm")
    print(f"{'method':<13} {'avg MAE':>9} {'avg RMSE':>9} {'overall':>9}   |  paper: "
          f"{'avg MAE':>8} {'avg RMSE':>9} {'overall':>8}")
    for m, v in results["summary"].items():
        p = PAPER_TABLE2.get(m)
        paper = (f"       {p['mae']:8.4f} {p['rmse']:9.4f} {p['overall']:8.4f}" if p
                 else "       (not in the paper)")
        print(f"{m:<13} {v['avg_mae_mm']:9.4f} {v['avg_rmse_mm']:9.4f} {v['overall_mm']:9.4f}   |  "
              + paper)
    for k, v in results["improvement"].items():
        paper = "not in the paper" if v["paper"] is None else f"paper {100 * v['paper']:.1f} %"
        print(f"overall improvement {k}: ours {100 * v['ours']:.1f} %, {paper}")
    ph = results.get("posthoc_path_summary") or {}
    if ph:
        print("post-hoc, NOT the protocol: path shape only (arc-length resampled, whole "
              "motions), next to the data's floor (nearest other demonstration moved to the "
              "test start: shifted / offset faded out) and the lift (peak height) error:")
        print(f"{'method':<13} {'MAE':>9} {'RMSE':>9} {'overall':>9} {'floor shift':>12} "
              f"{'floor fade':>11} {'lift err':>9}")
        for m, v in ph.items():
            print(f"{m:<13} {v['avg_mae_mm']:9.4f} {v['avg_rmse_mm']:9.4f} {v['overall_mm']:9.4f} "
                  f"{v['avg_floor_shift_mm']:12.2f} {v['avg_floor_fade_mm']:11.2f} "
                  f"{v['avg_lift_error_mm']:9.2f}")
    for p in written:
        print(f"wrote {p}")
    return 0
