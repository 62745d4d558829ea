"""Bad-input matrix, the offline ``gmmkvs`` command (issue 7 item 1).

Each case runs ``gmmkvs_ros.cli.main(argv)`` in-process (fast: one interpreter) and
asserts a non-zero exit code, a message on stderr naming the problem, and that the
existing model file and bags are byte-identical afterwards. No case needs ROS.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from bad_bags import READY, file_digest, mcap_of, motion, tree_digest, write_joint_bag

COMMANDS = Path(__file__).resolve().parent.parent / "gmmkvs_ros" / "commands"


def run_cli(argv, capsys) -> tuple[int, str, str]:
    from gmmkvs_ros import cli

    try:
        rc = cli.main([str(a) for a in argv])
    except SystemExit as exc:  # argparse refusals exit 2
        rc = exc.code if isinstance(exc.code, int) else 1
    out = capsys.readouterr()
    return int(rc or 0), out.out, out.err


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """Good demos, a trained model (trained once with the CLI itself), and bad inputs."""
    root = tmp_path_factory.mktemp("cli")
    demos = root / "demos"
    for seed in range(3):
        t, q = motion(seed=seed, duration=2.5, rate=50.0)
        write_joint_bag(demos / f"demo_{seed}", t, q)
    bad = root / "bad"
    t, q = motion(seed=7)
    b = write_joint_bag(bad / "corrupt_bag", t, q)
    f = mcap_of(b)
    f.write_bytes(f.read_bytes()[:40] + bytes(range(256)) * 8)
    t, q = motion(seed=8)
    q[30:130, 0] = np.nan  # a third of it: refused (an isolated NaN is repaired, issue 14)
    write_joint_bag(bad / "nan_bag", t, q)
    from bad_bags import write_string_bag

    write_string_bag(bad / "string_bag")
    t, q = motion(seed=9)
    write_joint_bag(bad / "other_topic_bag", t, q, topic="/arm/joint_states")
    t, q = motion(seed=10, still=True)
    write_joint_bag(bad / "still_bag", t, q)
    t, q = motion(seed=11, duration=0.02)
    write_joint_bag(bad / "short_bag", t, q)
    return {"root": root, "demos": demos, "bad": bad}


@pytest.fixture(scope="module")
def model(world):
    import contextlib
    import io

    from gmmkvs_ros import cli

    path = world["root"] / "model.json"
    err = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        rc = cli.main(["train", str(world["demos"]), "-o", str(path), "--space", "joint",
                       "--k-max", "5"])
    assert rc == 0, err.getvalue()
    assert path.is_file()
    return path


def _snapshot(world, model):
    return file_digest(model), tree_digest(world["demos"]), tree_digest(world["bad"])


TRAIN_CASES = [
    ("corrupt_bag", lambda w: [w["bad"] / "corrupt_bag"], r"corrupt_bag"),
    ("nan_bag", lambda w: [w["bad"] / "nan_bag"], r"nan_bag|nan|finite"),
    ("missing_path", lambda w: [w["root"] / "no_such_bag"], r"no_such_bag"),
    ("wrong_message_type", lambda w: [w["bad"] / "string_bag"], r"string_bag.*(type|String)"),
    ("missing_topic", lambda w: [w["bad"] / "other_topic_bag"], r"other_topic_bag.*/joint_states"),
    ("standing_still", lambda w: [w["bad"] / "still_bag"], r"still_bag.*(still|motion|move)"),
    ("too_short", lambda w: [w["bad"] / "short_bag"], r"short_bag.*(short|few|at least)"),
    ("theta_zero", lambda w: [w["demos"], "--theta", "0"], r"theta"),
    ("theta_negative", lambda w: [w["demos"], "--theta", "-2"], r"theta"),
    ("theta_nan", lambda w: [w["demos"], "--theta", "nan"], r"theta"),
    ("unknown_k_method", lambda w: [w["demos"], "--k", "silhouette"], r"silhouette|--k|k method|invalid"),
    ("k_max_zero", lambda w: [w["demos"], "--k-max", "0"], r"k.max"),
    ("k_max_above_data", lambda w: [w["demos"], "--k-max", "100000"], r"k.max"),
    ("unknown_space", lambda w: [w["demos"], "--space", "polar"], r"polar|space|invalid choice"),
]


@pytest.mark.parametrize("case,args,pattern", TRAIN_CASES, ids=[c[0] for c in TRAIN_CASES])
def test_train_refuses_and_keeps_the_model(case, args, pattern, world, model, capsys):
    before = _snapshot(world, model)
    rc, out, err = run_cli(["train", *args(world), "-o", model, "--space", "joint"], capsys)
    assert rc != 0, f"exit 0 for {case}; stdout: {out[-500:]}"
    assert re.search(pattern, err, re.IGNORECASE), f"stderr: {err[-1500:]}"
    assert "Traceback" not in err, err
    assert _snapshot(world, model) == before, "the model or a bag changed"


def test_train_output_into_missing_folder_writes_nothing(world, model, capsys):
    target = world["root"] / "a_file"
    target.write_text("keep")
    rc, _, err = run_cli(["train", world["demos"], "-o", target / "model.json", "--space", "joint",
                          "--k-max", "3"], capsys)
    assert rc != 0 and "a_file" in err and "Traceback" not in err, err
    assert target.read_text() == "keep"


def _bad_model_files(world, model):
    d = world["root"] / "bad_models"
    d.mkdir(exist_ok=True)
    trunc = d / "truncated.json"
    trunc.write_bytes(model.read_bytes()[: model.stat().st_size // 2])
    empty = d / "empty.json"
    empty.write_bytes(b"")
    return {"truncated": trunc, "empty": empty, "missing": d / "missing.json"}


START_OK = ",".join(f"{v:.3f}" for v in READY)
Q_OUT = READY.copy()
Q_OUT[1] = 3.4
START_OUT = ",".join(f"{v:.3f}" for v in Q_OUT)

GEN_CASES = [
    ("start_five_values", "good", "0,0,0,0,0", r"start|6|six"),
    ("start_not_numbers", "good", "a,b,c,d,e,f", r"start|number|float|invalid"),
    ("start_nan", "good", "nan,0,1,0,1,0", r"start|finite|nan"),
    ("start_outside_limits", "good", START_OUT, r"limit|upperArm_joint"),
    ("model_truncated", "truncated", START_OK, r"truncated\.json"),
    ("model_empty", "empty", START_OK, r"empty\.json"),
    ("model_missing", "missing", START_OK, r"missing\.json"),
]


@pytest.mark.parametrize("case,which,start,pattern", GEN_CASES, ids=[c[0] for c in GEN_CASES])
def test_generate_refuses(case, which, start, pattern, world, model, capsys):
    files = _bad_model_files(world, model)
    path = model if which == "good" else files[which]
    out_file = world["root"] / f"traj_{case}.yaml"
    before = _snapshot(world, model)
    rc, out, err = run_cli(["generate", path, "--start", start, "-o", out_file], capsys)
    assert rc != 0, f"exit 0 for {case}: {out[-500:]}"
    assert re.search(pattern, err, re.IGNORECASE), f"stderr: {err[-1500:]}"
    assert "Traceback" not in err, err
    assert not out_file.exists(), "a trajectory file was written for a refused request"
    assert _snapshot(world, model) == before


def test_generate_good_request_works(world, model, capsys):
    """Control case: the same model and a good start give a trajectory file."""
    out_file = world["root"] / "traj_ok.yaml"
    rc, out, err = run_cli(["generate", model, "--start", START_OK, "-o", out_file], capsys)
    assert rc == 0, err
    assert out_file.is_file() and out_file.stat().st_size > 0


INSPECT_CASES = [
    ("garbage_file", lambda w: _garbage(w), r"garbage\.bin"),
    ("corrupt_bag", lambda w: w["bad"] / "corrupt_bag", r"corrupt_bag"),
    ("missing", lambda w: w["root"] / "nothing_here", r"nothing_here"),
]


def _garbage(world):
    p = world["root"] / "garbage.bin"
    p.write_bytes(bytes(range(256)))
    return p


@pytest.mark.parametrize("case,arg,pattern", INSPECT_CASES, ids=[c[0] for c in INSPECT_CASES])
def test_inspect_refuses(case, arg, pattern, world, capsys):
    before = tree_digest(world["bad"])
    rc, out, err = run_cli(["inspect", arg(world)], capsys)
    assert rc != 0, out[-500:]
    assert re.search(pattern, err, re.IGNORECASE) and "Traceback" not in err, err
    assert tree_digest(world["bad"]) == before


RECOVER_CASES = [
    ("missing_dir", lambda w: w["root"] / "no_dir", r"no_dir"),
    ("a_file", lambda w: _garbage(w), r"garbage\.bin"),
]


@pytest.mark.parametrize("case,arg,pattern", RECOVER_CASES, ids=[c[0] for c in RECOVER_CASES])
def test_recover_refuses(case, arg, pattern, world, capsys):
    rc, out, err = run_cli(["recover", arg(world)], capsys)
    assert rc != 0, out[-500:]
    assert re.search(pattern, err + out, re.IGNORECASE) and "Traceback" not in err, err


def test_recover_leaves_complete_bags_alone(world, capsys):
    before = tree_digest(world["demos"])
    rc, out, err = run_cli(["recover", world["demos"]], capsys)
    assert rc == 0, err
    assert tree_digest(world["demos"]) == before
