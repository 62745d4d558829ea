"""Reduced reproduction run: structure and determinism of results.json, and the paper's claim.

The claim is checked on errors recomputed here from the stored trajectories (not on the
numbers the run wrote): GMM-KVS at least 15 % below the elbow-k GMM and below the DMP.
"""
import json
import math

import numpy as np
import pytest

from gmmkvs_ros import cli
from gmmkvs_ros.experiments import sim_report
from gmmkvs_ros.experiments import simulation as sim

QUICK_METHODS = ("DMP", "GMM", "GMM-KVS", "GMM-KVS-unstab", "GMM-KVS-phase")


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("repro")
    code = cli.main(["reproduce", "--out", str(out), "--systems", "1", "--quick",
                     "--methods", *QUICK_METHODS, "--quiet"])
    assert code == 0
    return out


def test_cli_writes_every_output(quick_run):
    names = {p.name for p in quick_run.iterdir()}
    expected = {"results.json", "table.md", "trajectories.npz", "fig4_demonstrations.png",
                "fig5_sse_elbow.png", "fig6_smp_kvs.png", "fig7_system1_trajectories.png",
                "fig10_errors.png"}
    assert expected <= names
    assert not [n for n in names if n.endswith(".tmp")]
    for n in expected:
        if n.endswith(".png"):
            assert (quick_run / n).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with np.load(quick_run / "trajectories.npz", allow_pickle=False) as z:
        assert "system1__start1__true" in z.files and z["system1__start1__GMM-KVS"].shape[1] == 2


def test_results_structure(quick_run):
    r = json.loads((quick_run / "results.json").read_text())
    assert r["format"] == sim.RESULTS_FORMAT
    assert r["config"]["methods"] == list(QUICK_METHODS)
    assert set(r["systems"]) == {"system1"}
    so = r["systems"]["system1"]
    assert [s["number"] for s in so["starts"]] == [1, 4]  # first inside, first outside
    assert [s["where"] for s in so["starts"]] == ["inside", "outside"]
    for name in QUICK_METHODS:
        info = so["methods"][name]
        if name == "DMP":
            assert info["k"] is None and info["teacher"] == "nearest"
            continue
        sel = info["selection"]
        assert 1 <= info["k"] <= 15 and sel["k"] == info["k"]
        assert sel["ks"] == list(range(1, 16)) and len(sel["sse_total"]) == 15
        if sel["method"] == "kvs":
            assert len(sel["log_scores"]) == 15 and sel["theta"] > 0
    for start in so["starts"]:
        for name in QUICK_METHODS:
            e = start["errors"][name]
            assert e["n_points"] == 801
            if not e["diverged"]:
                assert math.isclose(e["overall"], (e["mae"] + e["rmse"]) / 2)
                assert e["rmse"] >= e["mae"] >= 0
    for name in QUICK_METHODS:
        a = r["summary"][name]["all"]
        assert a["n_starts"] == 2
        if not a.get("diverged"):
            lo, hi = a["mae_ci95"]
            assert lo <= a["mae_mean"] <= hi
    assert set(r["relative_improvement"]) == {"GMM-KVS_vs_GMM", "GMM-KVS_vs_DMP",
                                              "GMM-KVS_vs_GMM-KVS-unstab"}
    assert r["paper"]["table1"]["GMM-KVS"]["overall"] == 0.0171
    assert r["wall_time_s"]["total"] > 0


def test_table_has_paper_numbers(quick_run):
    table = (quick_run / "table.md").read_text()
    for needle in ("0.0625", "0.0258", "0.0171", "[0.0436, 0.0705]", "[0.0097, 0.0221]",
                   "Relative improvement", "| 4 | system1 | outside |"):
        assert needle in table


def test_two_runs_identical_apart_from_wall_time(quick_run):
    cfg = sim.SimulationConfig(systems=(1,), methods=QUICK_METHODS, starts_per_side=1)
    again, _ = sim.run_simulation(cfg, keep_trajectories=False)
    first = json.loads((quick_run / "results.json").read_text())
    # through JSON, as the file holds it
    again = json.loads(json.dumps(again))
    assert sim.strip_wall_times(first) == sim.strip_wall_times(again)


def test_mean_ci95_matches_t_interval():
    from scipy import stats

    v = [0.01, 0.03, 0.02, 0.05, 0.04]
    got = sim.mean_ci95(v)
    lo, hi = stats.t.interval(0.95, len(v) - 1, loc=np.mean(v), scale=stats.sem(v))
    assert got["n"] == 5 and math.isclose(got["mean"], 0.03)
    assert np.allclose(got["ci95"], [lo, hi])
    assert sim.mean_ci95([0.1])["ci95"] is None


def test_bad_configuration_is_rejected(capsys, tmp_path):
    with pytest.raises(sim.ExperimentError, match="unknown or no methods"):
        sim.SimulationConfig(methods=("GMM", "SEDS")).validate()
    with pytest.raises(ValueError, match="unknown benchmark system"):
        sim.SimulationConfig(systems=(4,)).validate()
    with pytest.raises(sim.ExperimentError, match="starts_per_side"):
        sim.SimulationConfig(starts_per_side=5).validate()
    with pytest.raises(SystemExit):
        cli.main(["reproduce", "--out", str(tmp_path), "--theta", "-1"])
    assert "theta=-1.0 is not valid" in capsys.readouterr().err


def test_seed_study_reruns_the_same_experiment(quick_run, tmp_path):
    cfg = sim.SimulationConfig(systems=(1,), methods=("GMM-KVS",), starts_per_side=1)
    study = sim.seed_study(cfg, [0])
    first = json.loads((quick_run / "results.json").read_text())
    assert study["seeds"] == [0]
    run = study["runs"][0]
    assert run["k"]["GMM-KVS"]["system1"] == first["systems"]["system1"]["methods"]["GMM-KVS"]["k"]
    assert run["overall"]["GMM-KVS"] == first["summary"]["GMM-KVS"]["all"]["overall"]
    (tmp_path / "table.md").write_text("# t\n")
    sim_report.write_seed_study(study, tmp_path)
    assert json.loads((tmp_path / "seeds.json").read_text())["seeds"] == [0]
    assert "## Seed study" in (tmp_path / "table.md").read_text()


def test_phase_default_rows_run_from_the_start_to_the_target(quick_run):
    """The default's extra rows: exact start, learned target, KVS k with theta = SSE1/100.

    Not held to beat the state-mode rows here: on the paper's systems from new starts a
    phase-driven replay is worse (docs/reproduction.md gives the full-run numbers)."""
    r = json.loads((quick_run / "results.json").read_text())
    so = r["systems"]["system1"]
    assert so["methods"]["GMM-KVS-phase"]["selection"]["method"] == "kvs"
    with np.load(quick_run / "trajectories.npz", allow_pickle=False) as z:
        for st in so["starts"]:
            y = z[f"system1__start{st['number']}__GMM-KVS-phase"]
            np.testing.assert_array_equal(y[0], st["start"])  # exactly from the start
            assert np.linalg.norm(y[-1]) < 0.05  # to the learned target (~ the origin)
    sel = so["methods"]["GMM-KVS-phase"]["selection"]
    assert math.isclose(sel["theta"], sel["sse_total"][0] / 100.0, rel_tol=1e-9)


def _recomputed_overall(quick_run, starts, method: str) -> float:
    """Overall error of ``method`` (mean MAE + mean RMSE) / 2 over ``starts``, computed
    from trajectories.npz with plain numpy: Euclidean distance per time sample."""
    maes, rmses = [], []
    with np.load(quick_run / "trajectories.npz", allow_pickle=False) as z:
        for st in starts:
            key = f"system1__start{st['number']}__"
            true, gen = z[key + "true"], z[key + method]
            assert true.shape == gen.shape == (801, 2)
            d = np.sqrt(((true - gen) ** 2).sum(axis=1))
            maes.append(d.mean())
            rmses.append(np.sqrt((d * d).mean()))
    return (float(np.mean(maes)) + float(np.mean(rmses))) / 2


def test_gmm_kvs_beats_elbow_gmm_and_dmp(quick_run):
    """The paper's claim (docs/reproduction.md "Protocol": GMM-KVS overall >= 15 % below GMM
    and below DMP), on the reduced run's own trajectories.  Measured on this run: GMM
    0.0489, DMP 0.0381, GMM-KVS 0.0174 (64 % below GMM).  The absolute bound 0.03 (1.7x
    the measured error, the paper reports 0.0171) fails a model that no longer follows the
    flow (e.g. a broken GMR) even if the baselines broke the same way."""
    r = json.loads((quick_run / "results.json").read_text())
    starts = r["systems"]["system1"]["starts"]
    overall = {m: _recomputed_overall(quick_run, starts, m) for m in ("GMM", "GMM-KVS", "DMP")}
    for m, v in overall.items():  # the written summary is what the trajectories give
        assert math.isclose(r["summary"][m]["all"]["overall"], v, rel_tol=1e-9), (m, v)
    assert overall["GMM-KVS"] <= 0.85 * overall["GMM"], overall
    assert overall["GMM-KVS"] < overall["DMP"], overall
    assert overall["GMM-KVS"] < 0.03, overall
    gain = (overall["GMM"] - overall["GMM-KVS"]) / overall["GMM"]
    assert math.isclose(r["relative_improvement"]["GMM-KVS_vs_GMM"]["overall"], gain,
                        rel_tol=1e-9)
    # the two rules really chose differently: the claim is about the k rule
    methods = r["systems"]["system1"]["methods"]
    assert methods["GMM"]["selection"]["method"] == "elbow"
    assert methods["GMM-KVS"]["selection"]["method"] == "kvs"
    assert methods["GMM-KVS"]["k"] != methods["GMM"]["k"]
