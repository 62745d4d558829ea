"""learning/params.py: one constraint table, enforced identically by the estimator, the CLI
and the learner node (its parameters over a real rclpy graph).

Every case is one bad value written three ways (Python value, command-line text, ROS
parameter value); all three front ends must refuse it with the table's own message,
``constraint_message(name, value, table[name])``.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

import rosgraph as rg

from gmmkvs_ros.learning.kselect import SelectionInputError, select_k
from gmmkvs_ros.learning.errors import ModelInputError
from gmmkvs_ros.learning.model import TrajectoryModel
from gmmkvs_ros.learning.params import (
    SELECT_K_CONSTRAINTS,
    TRAINING_CONSTRAINTS,
    TRAJECTORY_MODEL_CONSTRAINTS,
    Boolean,
    Interval,
    NoneValue,
    Options,
    check_param,
    coerce,
    constraint_message,
    parse_text,
)

TABLE = TRAJECTORY_MODEL_CONSTRAINTS
NAN = float("nan")

# (estimator parameter, Python value, CLI flag, CLI text, node parameter, node value)
CASES = [
    ("k_max", 0, "--k-max", "0", "k_max", 0),
    ("k_max", 51, "--k-max", "51", "k_max", 51),
    ("n_components", 0, "--k", "0", "n_components", 0),
    ("n_components", 51, "--k", "51", "n_components", 51),
    ("theta", 0.0, "--theta", "0", "theta", "0"),
    ("theta", -2.0, "--theta", "-2", "theta", "-2"),
    ("theta", "big", "--theta", "big", "theta", "big"),
    ("reg_covar", 0.0, "--reg-covar", "0", "reg_covar", 0.0),
    ("reg_covar", 2.0, "--reg-covar", "2", "reg_covar", 2.0),
    ("reg_covar", NAN, "--reg-covar", "nan", "reg_covar", NAN),
    ("random_state", -1, "--random-state", "-1", "random_state", -1),
]
# The training's preprocessing (no estimator: the CLI, LearnerConfig and the node share it).
TRAINING_CASES = [
    ("motion_threshold", 0.0, "--motion-threshold", "0", "motion_threshold", 0.0),
    ("motion_threshold", 0.6, "--motion-threshold", "0.6", "motion_threshold", 0.6),
    ("resample_rate", -1.0, "--rate", "-1", "resample_rate", -1.0),
    ("smoothing_window", 11.0, "--smoothing", "11", "smoothing_window", 11.0),
]
IDS = [f"{c[0]}={c[1]!r}" for c in CASES]
ALL_CASES = CASES + TRAINING_CASES
ALL_IDS = [f"{c[0]}={c[1]!r}" for c in ALL_CASES]
# Accepted at every front end (the bounds themselves, text as the CLI and node take it).
GOOD = [
    ("k_max", 50, "--k-max", "50", "k_max", 50),
    ("n_components", 1, "--k", "1", "n_components", 1),
    ("theta", 0.5, "--theta", "0.5", "theta", "0.5"),
    ("reg_covar", 1.0, "--reg-covar", "1", "reg_covar", 1.0),
    ("random_state", 2**31 - 1, "--random-state", str(2**31 - 1), "random_state", 2**31 - 1),
]


def _expected(name, value):
    return constraint_message(name, value, {**TRAINING_CONSTRAINTS, **TABLE}[name])


@pytest.fixture(scope="module")
def demos():
    t = np.linspace(0.0, 1.0, 40)
    return [np.c_[np.cos(t + s), np.sin(t + s)] for s in (0.0, 0.1)], [t, t]


def _bad_value(constraints):
    """A value no constraint of the list accepts (derived from the table itself)."""
    if any(isinstance(c, Boolean) for c in constraints):
        return "yes"
    options = [c for c in constraints if isinstance(c, Options)]
    intervals = [c for c in constraints if isinstance(c, Interval)]
    if intervals:
        iv = intervals[0]
        if iv.left is not None:
            return type(iv.left)(iv.left - 1) if iv.kind == "int" else float(iv.left) - 1.0
        return float(iv.right) + 1.0
    if options:
        return "no-such-option"
    raise AssertionError(f"no bad value for {constraints}")


# --------------------------------------------------------------------------- estimator side
@pytest.mark.parametrize("name", sorted(TABLE))
def test_trajectory_model_enforces_every_table_entry(name, demos):
    value = _bad_value(TABLE[name])
    with pytest.raises(ModelInputError) as err:
        TrajectoryModel(**{name: value}).fit(*demos)
    assert str(err.value) == _expected(name, value)
    assert isinstance(err.value, ValueError)


@pytest.mark.parametrize("name", sorted(SELECT_K_CONSTRAINTS))
def test_select_k_enforces_every_table_entry(name):
    value = _bad_value(SELECT_K_CONSTRAINTS[name])
    X = np.random.default_rng(0).normal(size=(30, 2))
    with pytest.raises(SelectionInputError) as err:
        select_k(X, **{name: value})
    assert str(err.value) == constraint_message(name, value, SELECT_K_CONSTRAINTS[name])


def test_shared_hyperparameters_have_one_constraint():
    # theta_divisor: the model's None means "the mode's default", select_k gets the number.
    for name in set(TABLE) & set(SELECT_K_CONSTRAINTS) - {"theta_divisor"}:
        assert TABLE[name] == SELECT_K_CONSTRAINTS[name], name
    assert SELECT_K_CONSTRAINTS["method"][0].options == TABLE["n_components"][0].options


@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_estimator_refuses(case, demos):
    name, value = case[:2]
    with pytest.raises(ModelInputError) as err:
        TrajectoryModel(**{name: value}).fit(*demos)
    assert str(err.value) == _expected(name, value)
    if name in SELECT_K_CONSTRAINTS:
        with pytest.raises(SelectionInputError) as err:
            select_k(np.random.default_rng(1).normal(size=(30, 2)), **{name: value})
        assert str(err.value) == _expected(name, value)


def test_text_parsing_and_descriptions():
    assert parse_text(TABLE, "n_components", " BIC ") == "bic"
    assert parse_text(TABLE, "n_components", "7") == 7
    assert parse_text(TABLE, "theta", "AUTO") == "auto"
    assert parse_text(TABLE, "theta", "0.25") == 0.25
    assert parse_text(TABLE, "theta", "big") == "big"
    assert coerce(TABLE, "theta", "1e-3", ValueError) == 1e-3
    assert check_param(TABLE, "theta", True) is not None  # a bool is no number
    assert check_param(TABLE, "theta_divisor", None) is None
    assert check_param(TABLE, "k_max", 3.0) is not None  # a float is no k
    assert check_param(TABLE, "stabilize", np.bool_(True)) is None
    assert str(Interval("real", 0.0, 1.0, closed="right")) == "a finite number in (0, 1]"
    assert str(Interval("int", 1, None)) == "an integer >= 1"
    assert str(Options(("auto",))) == "'auto'"
    assert str(NoneValue()) == "None"
    assert _expected("theta", -2.0) == ("theta=-2.0 is not valid; it must be 'auto' or a "
                                        "finite number > 0")
    assert not Interval("real", 0, None).is_satisfied_by(math.inf)


@pytest.mark.parametrize("case", ALL_CASES, ids=ALL_IDS)
def test_learner_config_refuses(case):
    from gmmkvs_ros.ros.nodes.learner import LearnerConfig, LearnerConfigError

    name, value, _, _, param, node_value = case
    with pytest.raises(LearnerConfigError) as err:
        LearnerConfig(**{param: node_value}).validate()
    assert _expected(name, value) in str(err.value)


# --------------------------------------------------------------------------- CLI side
def _cli(argv, capsys):
    from gmmkvs_ros import cli

    try:
        rc = cli.main([str(a) for a in argv])
    except SystemExit as exc:
        rc = exc.code
    return rc, capsys.readouterr().err


@pytest.mark.parametrize("case", ALL_CASES, ids=ALL_IDS)
def test_cli_refuses(case, capsys, tmp_path):
    name, value, flag, text = case[:4]
    rc, err = _cli(["train", tmp_path / "demos", "-o", tmp_path / "m.npz", f"{flag}={text}"],
                   capsys)
    assert rc == 2
    assert f"argument {flag}: {_expected(name, value)}" in err, err


@pytest.mark.parametrize("case", GOOD, ids=[c[0] for c in GOOD])
def test_cli_accepts_the_bounds(case, capsys, tmp_path):
    from gmmkvs_ros.cli import build_parser

    name, value, flag, text = case[:4]
    args = build_parser().parse_args(["train", str(tmp_path), "-o", "m.npz", f"{flag}={text}"])
    dest = "k" if flag == "--k" else flag[2:].replace("-", "_")
    assert getattr(args, dest) == value
    TrajectoryModel(**{name: value})._validate_params()


# --------------------------------------------------------------------------- node side
@pytest.fixture(scope="module")
def domain():
    return rg.allocate_domain_id()


@pytest.fixture(scope="module")
def probe(domain):
    p = rg.Probe(domain, name="params_test_probe")
    yield p
    p.close()


@pytest.fixture(scope="module")
def learner(domain, probe, tmp_path_factory):
    from std_srvs.srv import Trigger

    work = tmp_path_factory.mktemp("params_learner")
    proc = rg.NodeProcess("learner", domain, log_dir=work / "logs", params={
        "demo_dir": str(work / "demos"), "model_path": str(work / "skill.json")})
    try:
        probe.client(Trigger, "/learner/train", timeout=30.0)
    except TimeoutError:
        proc.close()
        raise AssertionError(f"learner did not come up:\n{proc.output()}")
    yield proc
    proc.close()


@pytest.mark.parametrize("case", ALL_CASES, ids=ALL_IDS)
def test_node_parameter_set_refused(case, learner, probe):
    name, value, _, _, param, node_value = case
    before = probe.get_parameters("learner", [param])[param]
    (res,) = probe.set_parameters("learner", {param: node_value})
    assert not res.successful
    assert _expected(name, value) in res.reason, res.reason
    assert probe.get_parameters("learner", [param])[param] == before
    assert learner.alive()


@pytest.mark.parametrize("case", GOOD, ids=[c[0] for c in GOOD])
def test_node_parameter_accepts_the_bounds(case, learner, probe):
    param, node_value = case[4:]
    (res,) = probe.set_parameters("learner", {param: node_value})
    assert res.successful, res.reason
    assert probe.get_parameters("learner", [param])[param] == node_value


def test_node_refuses_bad_start_up_values_with_the_table_text(tmp_path):
    # One process per parameter, started together (start-up is what costs).
    cases = {c[4]: c for c in CASES if not (isinstance(c[5], float) and math.isnan(c[5]))}
    domain = rg.allocate_domain_id()  # not the running learner's graph
    procs = {param: rg.NodeProcess("learner", domain, log_dir=tmp_path / param, params={
        param: c[5], "model_path": str(tmp_path / "m.json"), "demo_dir": str(tmp_path)})
        for param, c in cases.items()}
    try:
        for param, proc in procs.items():
            rc = proc.wait(timeout=60.0)
            out = proc.output()
            name, value = cases[param][:2]
            assert rc == 2, out
            assert _expected(name, value) in out, out
    finally:
        for proc in procs.values():
            proc.close()


@pytest.mark.parametrize("case", [c for c in CASES if c[0] in ("k_max", "theta", "random_state")],
                         ids=lambda c: f"{c[0]}={c[1]!r}")
def test_arm_experiment_config_uses_the_table(case):
    from gmmkvs_ros.experiments.arm import ArmConfig, ArmExperimentError

    name, value = case[:2]
    with pytest.raises(ArmExperimentError) as err:
        ArmConfig(**{name: value}).validate()
    assert str(err.value) == _expected(name, value)
