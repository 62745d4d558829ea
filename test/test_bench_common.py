"""Tests of the benchmark plumbing (bench/_common.py, bench/run_all.py): no ROS, seconds."""

from __future__ import annotations

import json
import os
import sys
import textwrap

import numpy as np
import pytest

BENCH = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "bench")
sys.path.insert(0, BENCH)

import _common  # noqa: E402
import run_all  # noqa: E402


def test_spread_quartiles_and_median():
    s = _common.spread([5.0, 1.0, 3.0, 2.0, 4.0])
    assert s["median"] == 3.0
    assert (s["min"], s["max"]) == (1.0, 5.0)
    assert (s["p25"], s["p75"], s["iqr"]) == (2.0, 4.0, 2.0)
    assert s["n"] == 5
    with pytest.raises(ValueError, match="at least one sample"):
        _common.spread([])


def test_make_result_ratio_targets_and_scale():
    ours = np.array([1e-6, 2e-6, 3e-6, 2e-6, 2e-6])
    theirs = ours * 150.0
    r = _common.make_result("x", "us", ours, competitor="ref", competitor_samples=theirs, scale=1e6,
                            targets=[_common.Target("value", "<=", 10.0), _common.Target("ratio", ">=", 100.0)])
    assert r["value"] == pytest.approx(2.0)
    assert r["competitor"]["value"] == pytest.approx(300.0)
    assert r["ratio"] == pytest.approx(150.0)
    assert r["ratio_spread"]["min"] == pytest.approx(150.0)
    assert [t["met"] for t in r["targets"]] == [True, True] and r["met"] is True
    slow = _common.make_result("y", "us", ours * 10, competitor="ref", competitor_samples=theirs, scale=1e6,
                               targets=[_common.Target("value", "<=", 10.0), _common.Target("ratio", ">=", 100.0)])
    assert [t["met"] for t in slow["targets"]] == [False, False] and slow["met"] is False
    json.dumps(r)  # JSON-serialisable as it is


def test_target_on_extra_and_unknown_operator():
    r = _common.make_result("z", "s", [1.0] * 5, targets=[_common.Target("agreement", ">=", 9)],
                            extra={"agreement": 8})
    assert r["met"] is False and r["targets"][0]["observed"] == 8
    with pytest.raises(ValueError, match="unknown target operator"):
        _common.Target("value", "=>", 1.0).check(1.0)
    assert _common.Target("value", "<=", 1.0).check(float("nan")) is None


def test_loglog_slope():
    n = np.array([1e3, 1e4, 1e5])
    assert _common.loglog_slope(n, 3e-5 * n) == pytest.approx(1.0)
    assert _common.loglog_slope(n, 1e-9 * n**2) == pytest.approx(2.0)


def test_paired_alternates_calls():
    order = []
    ours, theirs = _common.paired(lambda: order.append("a"), lambda: order.append("b"), repeats=5, warmup=1)
    assert order == ["a", "b"] * 6 and ours.shape == theirs.shape == (5,)


def test_atomic_write_json_leaves_no_temp(tmp_path):
    p = tmp_path / "r.json"
    _common.atomic_write_json(str(p), {"a": np.float64(1.5), "b": np.arange(3)})
    assert json.loads(p.read_text()) == {"a": 1.5, "b": [0, 1, 2]}
    assert os.listdir(tmp_path) == ["r.json"]


def test_ros_env_forces_loopback():
    env = _common.ros_env(88, base={"ROS_LOCALHOST_ONLY": "1", "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"})
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST" and env["ROS_DOMAIN_ID"] == "88"
    assert "ROS_LOCALHOST_ONLY" not in env


def test_machine_info_has_cpu_and_blas():
    m = _common.machine_info()
    assert m["cpu_count"] >= 1 and m["numpy"] == np.__version__
    assert isinstance(m["threadpools"], list)


def test_run_all_gathers_scripts(tmp_path, monkeypatch):
    good = textwrap.dedent("""
        import json, os, sys
        assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
        print(json.dumps({"benchmark": "good", "machine": {}, "results": [
            {"name": "fig", "unit": "s", "value": 1.0, "spread": {"min": 0.9, "max": 1.1},
             "competitor": {"value": 3.0}, "ratio": 3.0, "targets": [
                {"on": "ratio", "op": ">=", "threshold": 2.0, "observed": 3.0, "met": True}],
             "met": True}]}))
    """)
    (tmp_path / "good.py").write_text(good)
    (tmp_path / "broken.py").write_text("import sys; print('not json'); sys.exit(3)\n")
    (tmp_path / "_helper.py").write_text("raise SystemExit('helpers are not benchmarks')\n")
    monkeypatch.setattr(run_all, "HERE", str(tmp_path))
    assert run_all.discover() == ["broken", "good"]
    out = tmp_path / "results.json"
    rc = run_all.main(["--out", str(out)])
    data = json.loads(out.read_text())
    assert rc == 1  # a failing script makes the run fail, but the others are still gathered
    assert [b["name"] for b in data["benchmarks"]] == ["fig"]
    assert data["summary"][0]["met"] is True and data["summary"][0]["ratio"] == 3.0
    failed = {r["script"]: r for r in data["scripts"]}
    assert failed["bench/broken.py"]["rc"] == 3 and "JSON" in failed["bench/broken.py"]["error"]
    assert data["counts"] == {"figures": 1, "met": 1, "not_met": 0, "no_target_or_skipped": 0,
                              "scripts_failed": 1}


def test_report_renders_table_between_markers(tmp_path):
    import _report

    results = {"command": "python bench/run_all.py", "generated_at": "t", "total_wall_time_s": 1.0,
               "machine": {"cpu_count": 2, "threadpools": []},
               "benchmarks": [
                   _common.make_result("fast", "us", [1e-6] * 5, scale=1e6, competitor="ref",
                                       competitor_samples=[5e-4] * 5, targets=[_common.Target("ratio", ">=", 100)],
                                       extra={}) | {"script": "bench/x.py"},
                   _common.make_skipped("later", "module missing") | {"script": "bench/y.py"}],
               "scripts": [{"script": "bench/z.py", "error": "timed out"}]}
    doc = tmp_path / "perf.md"
    doc.write_text("# head\n<!-- results:begin -->\nold\n<!-- results:end -->\ntail\n")
    (tmp_path / "r.json").write_text(json.dumps(results))
    _report.main([str(tmp_path / "r.json"), str(doc)])
    text = doc.read_text()
    assert text.startswith("# head\n") and text.endswith("tail\n") and "old" not in text
    assert "| fast | 1 us |" in text and "ratio >= 100: met" in text and "500" in text
    assert "skipped: module missing" in text and "`bench/z.py`: timed out" in text
