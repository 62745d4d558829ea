"""`make mutation`: mutation testing of the safety- and data-critical code (not in CI).

mutmut 3.8.1 (configured in setup.cfg ``[mutmut]``: files, fast test files) mutates the
functions below one mutant at a time and runs the tests that reach each function. This
script runs it on those functions only and prints, per module, how many mutants the tests
kill, the surviving ones, and whether each module reaches the target (>= 90 % killed).
A timeout counts as killed (the mutant made the code hang, which the tests notice);
"no tests" and "suspicious" count as survivors.

    .venv/bin/python test/mutation.py                 # every module
    .venv/bin/python test/mutation.py --only gate     # one module (gate, bag, model, kselect, mixture, braking)
    .venv/bin/python test/mutation.py --report        # only summarise the last run
    .venv/bin/python test/mutation.py --sample 40     # a fixed random sample per module

A full run is long (a few thousand mutants, each running the pytest subset that reaches
its function); ``--sample N --seed S`` mutates a reproducible random sample of N mutants
per module and reports the kill rate of that sample.

``mutmut show <name>`` prints the diff of one mutant. Results stay in ``mutants/``.
"""
from __future__ import annotations

import argparse
import fnmatch
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TARGET = 0.90

#: module -> (source file or files, mutant name patterns); class methods are named
#: x<sep>Class<sep>method
_S = "\u01c1"  # the separator mutmut puts between a class and its method names
MODULES = {
    "gate": ("gmmkvs_ros/robot/gate.py", [
        f"gmmkvs_ros.robot.gate.x_{f}__mutmut_*" for f in (
            "validate_joint_trajectory", "_well_formed", "_endpoint_reasons", "_motion_reasons",
            "motion_bounds", "_segment_bounds", "_cubic_coeffs",
            "_quintic_coeffs", "_polyval", "_max_abs_quadratic", "_sampled_max")]),
    "bag": (("gmmkvs_ros/data/bag_writer.py", "gmmkvs_ros/data/bag_recovery.py"), [
        f"gmmkvs_ros.data.bag_writer.x{_S}McapFile{_S}*",
        *(f"gmmkvs_ros.data.bag_writer.x{_S}Rosbag2McapWriter{_S}{m}__mutmut_*" for m in (
            "write_raw", "flush", "close", "abort", "__exit__", "_check_open")),
        *(f"gmmkvs_ros.data.bag_recovery.x_{f}__mutmut_*" for f in (
            "recover_bag", "scan_mcap", "_rewrite", "_tally", "_add_topics",
            "_report_complete"))]),
    "model": ("gmmkvs_ros/learning/model_file.py", [
        f"gmmkvs_ros.learning.model_file.x_{f}__mutmut_*" for f in (
            "read_model", "_from_arrays", "_read_header", "_check_arrays", "_read_stabilizer",
            "_check_npz_size", "_refuse_constant", "_is_int")]),
    "kselect": ("gmmkvs_ros/learning/kselect.py", [
        f"gmmkvs_ros.learning.kselect.x_{f}__mutmut_*" for f in (
            "select_k", "_select", "_validate_X", "standardize",
            "kvs_choose", "smp_log", "_kmeans_path", "_bic_path", "_cluster_sse")]),
    "mixture": ("gmmkvs_ros/learning/mixture.py", [
        *(f"gmmkvs_ros.learning.mixture.x{_S}BatchedGaussianMixture{_S}{m}__mutmut_*" for m in (
            "fit_predict", "_batched", "_center_and_features", "_log_prob_by_component",
            "_estimate_log_prob", "_estimate_log_prob_resp", "_m_step", "_initialize",
            "_moments")),
        "gmmkvs_ros.learning.mixture.x__quadratic_features__mutmut_*"]),
    "braking": ("gmmkvs_ros/robot/braking.py", ["gmmkvs_ros.robot.braking.*"]),
}
DETECTED = {"killed", "timeout", "segfault", "caught by type check"}

#: Surviving mutants judged equivalent (no input can tell them from the original), with why.
#: mutmut numbers mutants per function: a name holds while its function's text is unchanged.
#: They still count as survivors in ``rate``; ``rate_eq`` leaves them out.
EQUIVALENT = {
    "gmmkvs_ros.robot.gate.x__segment_bounds__mutmut_106":
        "jerk root r >= 0 instead of r > 0: at r = 0 the acceleration is 2 c2, already in A",
    "gmmkvs_ros.robot.gate.x__segment_bounds__mutmut_108":
        "jerk root r <= h instead of r < h: at r = h the acceleration is the end value, "
        "already in A",
    "gmmkvs_ros.robot.braking.x__segments__mutmut_3":
        "np.asarray(times, None): check_braking already checked the times as floats; ints "
        "give the same float coefficients",
    "gmmkvs_ros.robot.braking.x_commanded_state__mutmut_87":
        "Vq[i:i + 2]: broadcasting adds a second row; row 0, the one returned, is the "
        "original segment",
    "gmmkvs_ros.robot.braking.x_commanded_state__mutmut_91":
        "Pq[i + 1:i + 3]: as commanded_state__mutmut_87",
    "gmmkvs_ros.robot.braking.x__segments__mutmut_13":
        "np.asarray(velocities, None): check_braking already refused non-numbers (float "
        "conversion, NaN check); ints give the same float coefficients",
    "gmmkvs_ros.robot.braking.x__segments__mutmut_15":
        "np.asarray(velocities) without dtype: as _segments__mutmut_13",
    "gmmkvs_ros.robot.braking.x__segments__mutmut_59":
        "np.zeros((2, nj)) as the start acceleration: broadcasts to two identical quintic "
        "rows, so the same bounds",
    "gmmkvs_ros.robot.braking.x_check_braking__mutmut_241":
        "drifting = instead of |=: a joint that drifts in the first segment ends it away "
        "from q, and the segments between points start there, so the last batch drifts too",
    "gmmkvs_ros.robot.braking.x_commanded_state__mutmut_123":
        "Pq[i + 1:i + 3]: broadcasting adds a second row; row 0, the one returned, is the "
        "original segment",
}


#: Surviving mutants judged equivalent (no test can tell them from the original), found by
#: the function they mutate and the text of the mutated line (mutant numbers change with
#: the source, the mutation does not): module -> [(function or Class.method, mutated line, why)].  They
#: still count as survivors in the rate; the report names them and their reason.
EQUIVALENT_LINES = {
    "bag": [
        ("McapFile.__init__", "chunk_size=1 << 41,",
         "mcap's own chunk limit is set out of reach: 1 TiB and 2 TiB are both never reached"),
        ("_rewrite", "max_chunk_duration_ns=1 << 63",
         "1 << 62 ns and 1 << 63 ns are both 'never' (146 / 292 years of log time)"),
        ("scan_mcap", "record_size_limit=1 << 32",
         "a record over 2 GiB (the limit guards memory) cannot be made in a fast test"),
        ("scan_mcap", "buffering=1 << 17",
         "the read buffer size changes speed only; the reader sees the same bytes"),
    ],
    "model": [
        ("_check_arrays", "np.swapaxes(cov, 1, 2)) >= 1e-9 * scale",
         "> and >= differ only at an asymmetry of exactly 1e-9 of the largest entry"),
        ("_read_stabilizer", 'P=data["stabilizer_P"].astype(None)',
         "astype(None) is astype(float64), the same as astype(float)"),
        ("_check_arrays", "abs(w.sum() - 1.0) >= 1e-6",
         "the weight sum differs from 1 by exactly 1e-6 only for a float sum no file holds"),
        ("read_model", "np.load(io.BytesIO(raw), ) as npz",
         "allow_pickle=False is numpy's default: dropping the argument changes nothing"),
    ],
    "kselect": [
        ("_kmeans_path", "kmeans_plusplus(Xs, k_max, random_state=int(sd), )",
         "n_trials = 2 + int(log k_max) is scikit-learn's own default for n_local_trials"),
        ("_kmeans_path", "n_trials = None",
         "None makes kmeans_plusplus use its default, 2 + int(log k_max): the same value"),
        ("_cluster_sse", 'np.einsum("IJ,IJ->I", diff, diff)',
         "einsum labels are case-sensitive letters: IJ,IJ->I is the same contraction"),
        ("smp_log", "a = np.asarray(sse_per_cluster, ) / theta",
         "dividing by the float theta gives floats whatever the input dtype"),
        ("_kmeans_path", "n_init=n_init if (k > 1) or True else 1",
         "for k = 1 every restart ends at the mean: extra restarts give the same result"),
        ("_kmeans_path", "n_init=n_init if k >= 1 else 1",
         "for k = 1 every restart ends at the mean: extra restarts give the same result"),
    ],
}


def _equivalent(module: str, key: str) -> str | None:
    """The reason ``key`` is equivalent, if it is listed in :data:`EQUIVALENT_LINES`."""
    fn = key.rsplit("__mutmut_", 1)[0].rsplit(".", 1)[-1]  # x_func or x<sep>Class<sep>method
    fn = fn[2:] if fn.startswith("x_") else fn[1:].strip(_S).replace(_S, ".")
    entries = [e for e in EQUIVALENT_LINES.get(module, ()) if e[0] == fn]
    if not entries:
        return None
    from mutmut.mutation.diff_apply import get_diff_for_mutant

    try:
        diff = get_diff_for_mutant(key)
    except Exception:  # a mutant of another run (not in mutants/): no diff, no claim
        return None
    added = [ln[1:].strip() for ln in diff.splitlines() if ln.startswith("+") and not ln.startswith("++")]
    for _fn, text, why in entries:
        if any(text in ln for ln in added):
            return why
    return None


def _status() -> dict:
    from mutmut.stats import status_by_exit_code

    out = {}
    for meta in (ROOT / "mutants").rglob("*.py.meta"):
        data = json.loads(meta.read_text())
        for key, code in data.get("exit_code_by_key", {}).items():
            out[key] = status_by_exit_code[code]
    return out


def _all_mutants(name: str) -> list[str]:
    """Every mutant mutmut generates for module ``name`` that its patterns select."""
    from mutmut.mutation.file_mutation import mutate_file_contents

    _src, patterns = MODULES[name]
    keys = []
    for src in _sources(name):
        prefix = src[:-3].replace("/", ".") + "."
        mutated = mutate_file_contents(src, (ROOT / src).read_text())
        keys += [prefix + k for k in mutated.mutant_names]
    return sorted(k for k in keys if any(fnmatch.fnmatch(k, p) for p in patterns))


def _sources(name: str) -> tuple[str, ...]:
    src = MODULES[name][0]
    return (src,) if isinstance(src, str) else tuple(src)


def report(names: list[str], only: set[str] | None = None) -> bool:
    status = _status()
    if only is not None:
        status = {k: v for k, v in status.items() if k in only}
    ok = True
    print(f"\n{'module':<10} {'mutants':>8} {'killed':>8} {'rate':>7} {'equiv':>6} {'rate_eq':>8}"
          f"  target {TARGET:.0%} (on rate)")
    survivors = {}
    for name in names:
        _src, patterns = MODULES[name]
        mine = {k: v for k, v in status.items() if any(fnmatch.fnmatch(k, p) for p in patterns)}
        checked = {k: v for k, v in mine.items() if v != "not checked"}
        if not checked:
            print(f"{name:<10} {'-':>8} {'-':>8} {'-':>7}  not run")
            ok = False
            continue
        killed = sum(v in DETECTED for v in checked.values())
        rate = killed / len(checked)
        equiv = sum(bool(k in EQUIVALENT or _equivalent(name, k)) and v not in DETECTED
                    for k, v in checked.items())
        rate_eq = killed / (len(checked) - equiv) if len(checked) > equiv else 1.0
        ok &= rate >= TARGET
        print(f"{name:<10} {len(checked):>8} {killed:>8} {rate:>7.1%} {equiv:>6} {rate_eq:>8.1%}"
              f"  {'ok' if rate >= TARGET else 'BELOW'}")
        survivors[name] = sorted((k, v) for k, v in checked.items() if v not in DETECTED)
    for name, rows in survivors.items():
        if rows:
            print(f"\nsurviving in {name} ({len(rows)}; `mutmut show NAME` for the diff):")
            for k, v in rows:
                why = EQUIVALENT.get(k) or _equivalent(name, k)
                print(f"  {k}: {v}" + (f"  [equivalent: {why}]" if why else ""))
    return ok


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--only", choices=sorted(MODULES), action="append")
    p.add_argument("--report", action="store_true", help="only summarise the last run")
    p.add_argument("--max-children", type=int, default=os.cpu_count() or 2)
    p.add_argument("--sample", type=int, default=None, help="mutants per module (default: all)")
    p.add_argument("--seed", type=int, default=15)
    args = p.parse_args(argv)
    names = [n for n in (args.only or list(MODULES))
             if all((ROOT / f).is_file() for f in _sources(n))]
    missing = sorted(set(args.only or MODULES) - set(names))
    for n in missing:
        print(f"{n}: {', '.join(_sources(n))} missing in this tree; not mutated")
    chosen = None
    patterns = [pat for n in names for pat in MODULES[n][1]]
    if args.sample:
        import random

        rng = random.Random(args.seed)
        chosen = set()
        for n in names:
            keys = _all_mutants(n)
            pick = keys if len(keys) <= args.sample else rng.sample(keys, args.sample)
            print(f"{n}: {len(pick)} of {len(keys)} mutants (seed {args.seed})")
            chosen.update(pick)
        patterns = sorted(chosen)
    if not args.report:
        env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
        cmd = [str(Path(sys.executable).parent / "mutmut"), "run", "--max-children",
               str(args.max_children), *patterns]
        (ROOT / "mutants").mkdir(exist_ok=True)
        with open(ROOT / "mutants" / "mutmut-run.log", "w") as log:
            rc = subprocess.call(cmd, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
        if rc != 0:
            print(f"mutmut run exited with {rc}")
            return rc
    return 0 if report(names, chosen) else 1


if __name__ == "__main__":
    sys.exit(main())
