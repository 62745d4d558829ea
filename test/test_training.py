"""The one training pipeline (app/training.py) and its worker process (app/worker.py).

``gmmkvs train`` and the learner's training are the same function: same bags skipped, same
report, byte-identical plots for the same data.
"""
from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import time
from pathlib import Path

import pytest

from bad_bags import motion, write_corrupt_bag, write_demo_folder, write_joint_bag

from gmmkvs_ros.app.training import TrainingConfig, TrainingError, train_skill
from gmmkvs_ros.app.worker import Worker, WorkerCrashed, WorkerTimeout

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """4 good bags, one corrupt bag and one unfinished recording under .partial/."""
    folder = write_demo_folder(tmp_path_factory.mktemp("training_demos"), 4, noise_seed=11,
                               duration=2.0)
    write_corrupt_bag(folder / "demo_corrupt", seed=9)
    write_joint_bag(folder / ".partial" / "demo_0099", *motion(seed=9))
    return folder


def test_report_names_what_was_read_skipped_and_chosen(demo_dir, tmp_path):
    lines: list[str] = []
    cfg = TrainingConfig(sources=(str(demo_dir),), space="joint", k_max=5,
                         plot_dir=str(tmp_path / "plots"))
    skill, rep = train_skill(cfg, lines.append)
    assert rep.n_demos == 4 and [Path(s).name for s in rep.sources] == [
        "demo_0", "demo_1", "demo_2", "demo_3"]
    assert [Path(s["path"]).name for s in rep.skipped] == ["demo_corrupt"]
    assert any("unfinished recording" in w and "demo_0099" in w for w in rep.warnings)
    assert rep.k == skill.model_.n_components_ and rep.method == "kvs" and rep.theta > 0
    assert rep.curve["ks"] == list(range(1, 6)) and len(rep.curve["scores"]) == 5
    assert rep.n_points == sum(p["output_samples"] for p in rep.preprocessing)
    assert sorted(Path(p).name for p in rep.plots) == ["k_selection.png", "reproductions_3d.png"]
    assert all(Path(p).read_bytes()[:8] == PNG for p in rep.plots) and rep.plot_error is None
    assert sum(line.startswith("read ") for line in lines) == 4
    doc = json.loads(json.dumps(rep.to_dict(), allow_nan=False))  # strict JSON
    assert doc["k"] == rep.k and doc["training_time"] > 0 and doc["skipped"][0]["reason"]
    text = rep.text()
    assert f"chosen k = {rep.k} by kvs" in text and "<- chosen" in text and "demo_corrupt" in text
    assert f"k={rep.k}" in rep.message() and "skipped 1 unusable bag" in rep.message()


def test_fixed_k_reports_no_curve(demo_dir):
    _, rep = train_skill(TrainingConfig(sources=(str(demo_dir / "demo_1"),), space="cartesian",
                                        n_components=2))
    assert rep.k == 2 and rep.method == "fixed" and rep.curve is None and rep.theta is None
    assert "k = 2 (fixed)" in rep.text() and rep.plots == []


@pytest.mark.parametrize("sources,pattern", [
    (("{root}/nope",), "not found.*nope"),
    (("{root}/demo_corrupt",), "demo_corrupt"),  # named itself: must be usable
    (("{only_partial}",), "found 0 demonstrations.*1 unfinished.*gmmkvs recover"),
    ((), "no demonstrations given"),
])
def test_unusable_sources_fail_naming_them(demo_dir, sources, pattern, tmp_path):
    shutil.copytree(demo_dir / ".partial", tmp_path / ".partial")
    cfg = TrainingConfig(sources=tuple(s.format(root=demo_dir, only_partial=tmp_path)
                                       for s in sources))
    with pytest.raises(TrainingError, match=pattern):
        train_skill(cfg)


def test_too_few_demonstrations_say_how_many(demo_dir):
    with pytest.raises(TrainingError, match="found 4 usable.*at least 5.*demo_corrupt"):
        train_skill(TrainingConfig(sources=(str(demo_dir),), space="joint", min_demos=5))


def test_cli_and_learner_train_the_same_model_with_the_same_plots(demo_dir, tmp_path):
    """One pipeline: the same bags give the same k, report fields and plot bytes."""
    from gmmkvs_ros import cli
    from gmmkvs_ros.ros.nodes.learner import LearnerConfig, train

    out = tmp_path / "cli" / "skill.json"
    out.parent.mkdir()
    buf, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(err):
        rc = cli.main(["train", str(demo_dir), "-o", str(out), "--space", "joint", "--k-max", "5",
                       "--json", "--quiet"])
    assert rc == 0, err.getvalue()
    assert "demo_corrupt" in err.getvalue() and "demo_0099" in err.getvalue()  # warned
    from_cli = json.loads(buf.getvalue())
    cfg = LearnerConfig(demo_dir=str(demo_dir), model_path=str(tmp_path / "node" / "skill.json"),
                        space="joint", k_max=5)
    _, rep = train(cfg)
    from_node = rep.to_dict()
    for key in ("k", "method", "theta", "curve", "n_demos", "n_points", "sources", "skipped",
                "target", "preprocessing"):
        assert from_cli[key] == from_node[key], key
    assert [Path(p).name for p in from_cli["plots"]] == [Path(p).name for p in from_node["plots"]]
    for a, b in zip(from_cli["plots"], from_node["plots"]):
        assert Path(a).read_bytes() == Path(b).read_bytes(), (a, b)


def test_cli_keeps_the_model_when_training_fails(demo_dir, tmp_path):
    from gmmkvs_ros import cli

    shutil.copytree(demo_dir / ".partial", tmp_path / "only_partial" / ".partial")
    model = tmp_path / "skill.json"
    model.write_bytes(b"previous")
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        rc = cli.main(["train", str(tmp_path / "only_partial"), "-o", str(model), "--no-plots"])
    assert rc == 1 and model.read_bytes() == b"previous"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["only_partial", "skill.json"]


# ------------------------------------------------------------------------------- worker
def _sleep(seconds: float) -> float:
    time.sleep(seconds)
    return seconds


def _fail(text: str) -> None:
    raise TrainingError(text)


def _blas_threads() -> list[int]:
    from threadpoolctl import threadpool_info

    import numpy  # noqa: F401  (loads the BLAS whose pool is limited)

    return [int(p["num_threads"]) for p in threadpool_info()]


@pytest.fixture(scope="module")
def worker():
    w = Worker(nice=5, blas_threads=1)
    yield w
    w.close()


def test_worker_runs_at_lower_priority_with_one_blas_thread(worker):
    assert worker.call(os.nice, 0) == os.nice(0) + 5
    threads = worker.call(_blas_threads)
    assert threads and all(n == 1 for n in threads)
    assert worker.pid is not None and worker.pid != os.getpid()


def test_worker_returns_results_and_reraises_errors(worker):
    assert worker.call(_sleep, 0.0) == 0.0
    with pytest.raises(TrainingError, match="bad demos"):
        worker.call(_fail, "bad demos")
    assert worker.call(_sleep, 0.01) == 0.01  # still serving after an error


def _unpicklable_result():
    return lambda: None


def test_worker_reports_what_cannot_cross_the_process_boundary(worker):
    with pytest.raises(RuntimeError, match="not transferable"):
        worker.call(_unpicklable_result)
    with pytest.raises(Exception, match="pickle|Can't|lambda"):
        worker.call(lambda: None)  # refused before anything is sent
    assert worker.call(_sleep, 0.0) == 0.0  # the same worker serves on


def test_worker_timeout_stops_the_job_and_a_new_worker_serves_next(worker):
    pid = worker.call(os.getpid)
    with pytest.raises(WorkerTimeout, match="did not finish within 0.5 s"):
        worker.call(_sleep, 30.0, timeout=0.5)
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)  # the stuck worker is gone
    assert worker.call(os.getpid) != pid


def test_worker_crash_is_reported_and_the_next_call_restarts_it(worker):
    pid = worker.call(os.getpid)
    with pytest.raises(WorkerCrashed, match="exit code 3"):
        worker.call(os._exit, 3)
    assert worker.call(os.getpid) != pid


def test_training_runs_in_the_worker(demo_dir, worker, tmp_path):
    from gmmkvs_ros.app.training import train_and_install
    from gmmkvs_ros.robot.skill import MotionSkill

    model = tmp_path / "skill.json"
    rep = worker.call(train_and_install, TrainingConfig(sources=(str(demo_dir),), space="joint",
                                                        k_max=4), str(model))
    assert rep.model_path == str(model) and rep.timings["save"] > 0
    assert MotionSkill.load(model).model_.n_components_ == rep.k
    with pytest.raises(TrainingError, match="not found"):
        worker.call(train_and_install, TrainingConfig(sources=(str(tmp_path / "x"),)), str(model))
    shutil.rmtree(tmp_path / "x", ignore_errors=True)
