"""``gmmkvs make-samples``: regenerate msg_samples/ (seeded, byte for byte)."""
from __future__ import annotations

import argparse
import filecmp
import sys
import tempfile
from pathlib import Path

NAME = "make-samples"
HELP = ("Synthesize the 9 sample demonstrations (rosbag2 MCAP, /joint_states at 200 Hz) "
        "and the sample message YAMLs; --check compares a fresh run with existing files.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-o", "--out", type=Path, default=None,
                        help="output folder (default: the package's msg_samples/)")
    parser.add_argument("--seed", type=int, default=None, help="random seed (default: the samples' seed)")
    parser.add_argument("-n", type=int, default=None, help="number of demonstrations, 1..9 (default 9)")
    parser.add_argument("--force", action="store_true", help="replace existing samples")
    parser.add_argument("--check", action="store_true",
                        help="regenerate into a temporary folder and compare with --out byte for byte")


def _default_out() -> Path:
    from gmmkvs_ros.data.paths import samples_dir

    try:
        return samples_dir()
    except FileNotFoundError:
        return Path("msg_samples")


def run(args: argparse.Namespace) -> int:
    from gmmkvs_ros.experiments.samples import DEFAULT_SEED, N_DEMOS, SampleError, make_samples

    out = args.out if args.out is not None else _default_out()
    seed = DEFAULT_SEED if args.seed is None else args.seed
    n = N_DEMOS if args.n is None else args.n
    try:
        if args.check:
            with tempfile.TemporaryDirectory(prefix="gmmkvs-samples-") as tmp:
                report = make_samples(tmp, seed=seed, n=n)
                diffs = []
                for rel, digest in report["files"].items():
                    mine = out / rel
                    if not mine.is_file():
                        diffs.append(f"missing: {mine}")
                    elif not filecmp.cmp(mine, Path(tmp) / rel, shallow=False):
                        diffs.append(f"differs: {mine}")
            if diffs:
                print("\n".join(diffs), file=sys.stderr)
                print(f"gmmkvs make-samples: {len(diffs)} of {len(report['files'])} files differ "
                      f"from a fresh run with seed {seed}", file=sys.stderr)
                return 1
            print(f"{len(report['files'])} files in {out} are identical to a fresh run (seed {seed})")
            return 0
        report = make_samples(out, seed=seed, n=n, overwrite=args.force,
                              progress=lambda line: print(line, flush=True))
    except SampleError as err:
        print(f"gmmkvs make-samples: {err}", file=sys.stderr)
        return 1
    except OSError as err:
        print(f"gmmkvs make-samples: cannot write {out}: {err}", file=sys.stderr)
        return 1
    size = sum((out / rel).stat().st_size for rel in report["files"])
    print(f"wrote {len(report['files'])} files ({size / 1e6:.2f} MB) to {out} with seed {seed}")
    return 0
