"""``gmmkvs reproduce``: the paper's simulation experiment (Table 1, Figs 4-10).

Protocol: docs/reproduction.md. Writes DIR/results.json, DIR/table.md,
DIR/trajectories.npz and the PNG figures; prints progress while it runs.
"""
from __future__ import annotations

import argparse
import sys
import time

from gmmkvs_ros.errors import GmmkvsError

NAME = "reproduce"
HELP = ("reproduce the paper's simulation experiment (DMP vs GMM vs GMM-KVS on its three "
        "2-D systems): results.json, table.md and Figs 4-10 in --out DIR")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from gmmkvs_ros.cli._common import model_arg, theta_value
    from gmmkvs_ros.experiments.simulation import METHODS

    parser.add_argument("--out", required=True, metavar="DIR",
                        help="output directory (created if missing)")
    parser.add_argument("--systems", nargs="+", type=int, choices=(1, 2, 3), default=[1, 2, 3],
                        metavar="N", help="benchmark systems to run (default: 1 2 3)")
    parser.add_argument("--methods", nargs="+", choices=list(METHODS), default=list(METHODS),
                        metavar="M", help=f"methods to compare (default: all of {', '.join(METHODS)})")
    parser.add_argument("--quick", action="store_true",
                        help="one start inside and one outside per system instead of three each")
    parser.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    parser.add_argument("--k-max", type=model_arg("k_max"), default=15,
                        help="largest k tried by the k rules (protocol: 15)")
    parser.add_argument("--theta", type=theta_value, default="auto",
                        help="KVS scaling weight: 'auto' (protocol) or a number > 0")
    parser.add_argument("--random-state", type=model_arg("random_state"), default=0,
                        help="seed of k-means / EM (protocol: 0)")
    parser.add_argument("--seeds", nargs="+", type=int, metavar="S",
                        help="also rerun with these seeds (robustness study): DIR/seeds.json "
                             "and a seed table appended to DIR/table.md")
    parser.add_argument("--quiet", action="store_true", help="print only the summary")


def run(args: argparse.Namespace) -> int:
    from gmmkvs_ros.experiments.sim_report import write_outputs, write_seed_study
    from gmmkvs_ros.experiments.simulation import SimulationConfig, run_simulation, seed_study

    t0 = time.perf_counter()

    def progress(msg: str) -> None:
        if not args.quiet:
            print(f"[{time.perf_counter() - t0:6.1f} s] {msg}", flush=True)

    try:
        cfg = SimulationConfig(
            systems=tuple(args.systems),
            methods=tuple(dict.fromkeys(args.methods)),
            starts_per_side=1 if args.quick else None,
            k_max=args.k_max,
            theta=args.theta,
            random_state=args.random_state,
        ).validate()
        results, trajs = run_simulation(cfg, progress=progress,
                                        keep_trajectories=True)
        written = write_outputs(results, trajs, args.out, figures=not args.no_figures,
                                progress=progress)
        if args.seeds:
            study = seed_study(cfg, args.seeds, progress=progress)
            written += write_seed_study(study, args.out)
    except (GmmkvsError, ValueError) as err:
        print(f"gmmkvs reproduce: {err}", file=sys.stderr)
        return 2
    summ = results["summary"]
    print("method            avg MAE   avg RMSE  overall")
    for m in cfg.methods:
        a = summ[m]["all"]
        if a.get("diverged"):
            print(f"{m:16s}  diverged on at least one start")
        else:
            print(f"{m:16s}  {a['mae_mean']:.4f}    {a['rmse_mean']:.4f}    {a['overall']:.4f}")
    imp = results["relative_improvement"].get("GMM-KVS_vs_GMM", {}).get("overall")
    if imp is not None:
        print(f"GMM-KVS vs GMM (overall): {100 * imp:+.1f} % (paper: +33.7 %)")
    print(f"wrote {len(written)} files to {args.out} in {time.perf_counter() - t0:.1f} s")
    return 0
