"""Trajectory safety property, long run (issue 7 item 3): >= 1000 hypothesis cases.

Same property as test/test_trajectory_safety.py (which runs a few dozen cases in CI):
random trained models (normal and adversarial: few points, huge velocities, targets
near the joint limits; joint and Cartesian space; KVS-chosen or fixed k) and random
start states (in the demonstrated region, near limits, near singularities, anywhere,
outside the limits). Every trajectory ``MotionSkill.plan`` returns is checked by the
independent oracles in test/safety_oracle.py (limits, timing) and test/workspace_oracle.py
(keep-in box from the demonstrations, table plane, link capsules, densely re-sampled);
every refusal must carry a reason.

A second property runs the workspace gate alone on as many random timed joint motions
(2-4 random poses: folding arms, dips below the table, exits through every box face) and
compares it with the workspace oracle both ways: a motion the gate accepts has no
violation, a violation is refused, and a refusal is a violation or within the oracle's
sampling tolerance of one (no false refusals).

Prints one JSON document (bench/_common.py format) with the counts: tried, passed,
rejected_with_reason, train_rejected, violations, crashes, the reasons seen, and the
workspace property's counts (``workspace_*``).

    .venv/bin/python bench/trajectory_safety.py            # 1000 cases
    .venv/bin/python bench/trajectory_safety.py --cases 3000
    .venv/bin/python bench/trajectory_safety.py --quick    # 100 cases
"""
from __future__ import annotations

import collections
import os
import re
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "test"))

from _common import base_parser, emit, log, make_result, make_skipped  # noqa: E402


def _reason_class(text: str) -> str:
    """A short class of a refusal reason, for the histogram (first clause, numbers masked)."""
    head = re.split(r"[:;(]", text, maxsplit=1)[0]
    head = re.sub(r"[-+]?\d+(\.\d+)?(e[-+]?\d+)?", "#", head)
    return head.strip()[:80]


def main(argv=None) -> int:
    p = base_parser(__doc__.splitlines()[0])
    p.add_argument("--cases", type=int, default=1000, help="hypothesis examples to run (>= 1000)")
    p.add_argument("--model-seeds", type=int, default=10, help="distinct model seeds per kind")
    p.add_argument("--seed", type=int, default=None,
                   help="hypothesis seed (default: a fresh random one, printed; CI replays a "
                        "fixed derandomized sequence, the bench explores new cases each run)")
    args = p.parse_args(argv)
    n_cases = 100 if args.quick else args.cases
    t_start = time.perf_counter()
    try:
        import hypothesis  # noqa: F401
        from gmmkvs_ros.robot import skill as _skill  # noqa: F401
    except ImportError as err:
        emit("trajectory_safety", [make_skipped("trajectory_safety", f"not importable: {err}")], t_start,
             args.out)
        return 0
    from hypothesis import HealthCheck, given, settings
    from hypothesis import seed as hypothesis_seed
    from hypothesis import strategies as st

    from safety_cases import (
        MODEL_KINDS,
        START_KINDS,
        ModelSpec,
        fitted_skill,
        make_demos,
        oracle_limits,
        run_case,
    )
    from workspace_cases import judge_motion, judge_plan

    outcomes: list = []
    times: list[float] = []
    reasons = collections.Counter()
    train_reasons = collections.Counter()
    violations: list[dict] = []
    crashes: list[dict] = []
    by_start = collections.defaultdict(collections.Counter)
    by_model = collections.defaultdict(collections.Counter)

    run_seed = args.seed if args.seed is not None else int.from_bytes(os.urandom(4), "little")
    log(f"hypothesis seed {run_seed} (rerun these cases with --seed {run_seed})")

    @hypothesis_seed(run_seed)
    @settings(max_examples=n_cases, deadline=None, database=None, derandomize=False,
              suppress_health_check=list(HealthCheck), phases=[hypothesis.Phase.generate])
    @given(
        seed=st.integers(0, args.model_seeds - 1),
        kind=st.sampled_from(MODEL_KINDS),
        space=st.sampled_from(["joint", "cartesian"]),
        kvs=st.booleans(),
        start_kind=st.sampled_from(START_KINDS),
        start_seed=st.integers(0, 2**31 - 1),
        vs=st.floats(0.05, 1.0),
        as_=st.floats(0.05, 1.0),
    )
    def case(seed, kind, space, kvs, start_kind, start_seed, vs, as_):
        spec = ModelSpec(seed=seed, kind=kind, space=space, n_components="kvs" if kvs else 3)
        t0 = time.perf_counter()
        res = run_case(spec, start_kind, start_seed, vs, as_)
        if res.outcome == "passed":  # the workspace oracle judges it too
            demos = make_demos(spec, oracle_limits())[1]
            wv = judge_plan(demos, res.plan, res.start)
            if not wv.ok:
                res.outcome, res.detail = "violation", "workspace: " + "; ".join(wv.violations)
        times.append(time.perf_counter() - t0)
        outcomes.append(res.outcome)
        by_start[start_kind][res.outcome] += 1
        by_model[f"{kind}/{space}"][res.outcome] += 1
        row = {"model": vars(spec) if hasattr(spec, "__dict__") else str(spec), "start_kind": start_kind,
               "start_seed": start_seed, "velocity_scaling": vs, "acceleration_scaling": as_,
               "detail": res.detail}
        if res.outcome == "rejected":
            reasons[_reason_class(res.detail)] += 1
            if start_kind == "outside_limits":
                pass
        elif res.outcome == "train_rejected":
            train_reasons[_reason_class(res.detail)] += 1
        elif res.outcome == "violation":
            violations.append(row)
        elif res.outcome == "crash":
            crashes.append(row)
        elif res.outcome == "passed" and start_kind == "outside_limits":
            violations.append({**row, "detail": "planned from a start outside the hard limits"})
        if len(outcomes) % 50 == 0:
            c = collections.Counter(outcomes)
            log(f"{len(outcomes)} cases: {dict(c)} ({time.perf_counter() - t_start:.0f} s, "
                f"{fitted_skill.cache_info().currsize} models)")

    case()

    ws_outcomes: collections.Counter = collections.Counter()
    ws_codes: collections.Counter = collections.Counter()
    ws_bad: list[dict] = []

    @hypothesis_seed(run_seed)  # the same seed: one --seed reruns both properties
    @settings(max_examples=n_cases, deadline=None, database=None, derandomize=False,
              suppress_health_check=list(HealthCheck), phases=[hypothesis.Phase.generate])
    @given(seed=st.integers(0, 2**31 - 1), n_via=st.integers(1, 3), vs=st.floats(0.1, 1.0),
           table=st.sampled_from([0.0, -0.05, 0.1]), margin=st.sampled_from([0.0, 0.005, 0.02]))
    def motion_case(seed, n_via, vs, table, margin):
        outcome, rep, v = judge_motion(seed, n_via, vs, table, margin)
        ws_outcomes[outcome] += 1
        ws_codes.update(rep.codes)
        if outcome not in ("accepted", "refused"):
            ws_bad.append({"seed": seed, "n_via": n_via, "vs": vs, "table": table,
                           "margin": margin, "outcome": outcome, "gate": rep.reasons[:3],
                           "oracle": v.violations})
        n = sum(ws_outcomes.values())
        if n % 100 == 0:
            log(f"workspace property: {n} motions: {dict(ws_outcomes)}")

    t_ws = time.perf_counter()
    motion_case()
    ws_seconds = time.perf_counter() - t_ws
    counts = collections.Counter(outcomes)
    tried = len(outcomes)
    summary = {
        "tried": tried,
        "passed": counts["passed"],
        "rejected_with_reason": counts["rejected"],
        "train_rejected_with_reason": counts["train_rejected"],
        "violations": len(violations),
        "crashes": len(crashes),
        "models_fitted": fitted_skill.cache_info().currsize,
        "hypothesis_seed": run_seed,
        "workspace_motions": sum(ws_outcomes.values()),
        "workspace_accepted": ws_outcomes["accepted"],
        "workspace_refused": ws_outcomes["refused"],
        "workspace_missed": ws_outcomes["missed"],
        "workspace_false_refusals": ws_outcomes["false_refusal"],
        "workspace_bad_reasons": ws_outcomes["bad_reason"],
    }
    log(f"done: {summary}")
    result = make_result(
        "trajectory_safety_case_time", "s/case", times,
        description="plan + independent check per hypothesis case (model fit cached per spec)",
        extra={**summary,
               "rejection_reasons": dict(reasons.most_common()),
               "training_rejection_reasons": dict(train_reasons.most_common()),
               "by_start_kind": {k: dict(v) for k, v in by_start.items()},
               "by_model_kind": {k: dict(v) for k, v in by_model.items()},
               "violation_examples": violations[:20],
               "crash_examples": crashes[:20],
               "workspace_refusal_codes": dict(ws_codes),
               "workspace_seconds": ws_seconds,
               "workspace_disagreements": ws_bad[:20]},
    )
    emit("trajectory_safety", [result], t_start, args.out, counts=summary)
    return 0 if not violations and not crashes and not ws_bad else 1


if __name__ == "__main__":
    sys.exit(main())
