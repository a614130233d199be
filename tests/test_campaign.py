"""Randomised safety campaign (issue 7, items 1, 4, 5, 6): generator, oracle, runner, files."""

from __future__ import annotations

import json

import numpy as np
import pinocchio as pin
import pytest

import safe_manip as sm
from safe_manip.cli import main
from safe_manip.validation.campaign import (
    FAMILIES,
    FAULTS,
    LIMIT_SLACK,
    CampaignFileError,
    CampaignReport,
    load_report,
    random_trial,
    reachability,
    run_campaign,
    run_trial,
)

#: The campaign of the default suite (CI, issue 7: ~50 trials every time), every trial checked
#: at every tick: ~76 s of CPU, ~40 s on 2 workers.
SMALL_SEED, SMALL_TRIALS = 11, 50


@pytest.fixture(scope="module")
def small_campaign() -> sm.campaign.CampaignReport:
    return run_campaign(SMALL_TRIALS, SMALL_SEED, workers=2)


def test_a_campaign_on_another_solver_runs_every_trial_on_it(small_campaign):
    report = run_campaign(2, SMALL_SEED, workers=1, solver="daqp")
    assert [t["solver"] for t in report.trials] == ["daqp", "daqp"]
    assert report.summary()["violations"] == 0
    assert "solver" not in small_campaign.trials[0]  # the default is not recorded
    with pytest.raises(sm.InvalidArgumentError, match="solver"):
        run_campaign(1, SMALL_SEED, solver="no_such_solver")


def test_trials_are_reproducible_and_independent_of_the_campaign_size():
    a, b = random_trial(3, 5), random_trial(3, 5)
    assert np.array_equal(a.problem.q0, b.problem.q0)
    assert a.problem.goal.isApprox(b.problem.goal)
    assert a.fault == b.fault
    assert not np.array_equal(random_trial(3, 6).problem.q0, a.problem.q0)


def test_generated_problems_are_valid():
    robot = sm.Puma560()
    families, verdicts = set(), set()
    for i in range(16):
        trial = random_trial(5, i)
        problem = trial.problem
        families.add(trial.family)
        verdicts.add(trial.reach.verdict)
        assert robot.within_limits(problem.q0)
        assert abs(problem.q0[4]) > 0.3
        springs = [e for e in problem.environment.elements if isinstance(e, sm.LineSpring)]
        assert len(springs) <= 8
        for spring in springs:
            assert 100.0 <= spring.stiffness <= 5000.0
        w = problem.environment.wrench(pin.SE3.Identity())
        assert np.linalg.norm(w[:3]) <= 0.3 * 25.0  # [N]: the start is well inside the limit
    assert families == set(FAMILIES)
    assert {"reachable", "unreachable"} <= verdicts


def test_oracle_on_the_paper_triangle():
    a = sm.load_problem("problems/triangle_goal_a.toml")
    b = sm.load_problem("problems/triangle_goal_b.toml")
    reach_a = reachability(a.environment, a.goal, a.controller)
    reach_b = reachability(b.environment, b.goal, b.controller)
    assert reach_a.verdict == "reachable"
    # In the limit's fixed metric ‖[f; m/L]‖ (L = 0.1 m): 16.8 N (18.3 N with α̂, before).
    assert reach_a.path_peak == pytest.approx(16.78 / 25.0, abs=0.01)
    assert reach_b.verdict == "unreachable"
    assert reach_b.goal_ratio >= 1.15


def test_small_campaign_has_no_violation_and_reaches_every_reachable_goal(small_campaign):
    s = small_campaign.summary()
    assert s["trials"] == SMALL_TRIALS
    assert s["ticks"] > 50_000
    assert s["violations"] == 0, s["violation_details"]
    assert s["exceptions"] == 0
    assert s["max_wrench_ratio"] <= LIMIT_SLACK
    assert s["max_force_ratio"] <= LIMIT_SLACK
    assert np.isfinite(s["max_wrench_ratio_true_alpha"])  # the diagnostic is recorded
    assert s["goals_reachable"] >= 20
    assert s["goals_reached"] == s["goals_reachable"], s["goals_missed_trials"]
    assert s["unreachable_stopped_short"] == s["unreachable"]


def test_campaign_is_deterministic_across_executors(small_campaign):
    """Trial i is the same whether run in a worker process or here."""
    record = run_trial(SMALL_SEED, 0)
    first = small_campaign.trials[0]
    for key in ("ticks", "max_wrench_ratio", "reached_goal", "fault", "family"):
        assert record[key] == first[key]


def test_a_slice_of_a_campaign_runs_the_same_trials(small_campaign):
    """``first`` runs trials first, first + 1, ... of the same campaign, trial for trial."""
    part = run_campaign(2, SMALL_SEED, workers=1, first=3)
    assert [t["index"] for t in part.trials] == [3, 4]
    for record, whole in zip(part.trials, small_campaign.trials[3:5], strict=True):
        for key in ("ticks", "max_wrench_ratio", "max_wrench_ratio_true_alpha", "fault"):
            assert record[key] == whole[key]


def test_report_round_trip_is_atomic(small_campaign, tmp_path):
    path = small_campaign.save(tmp_path / "campaign.json")
    assert not list(tmp_path.glob("*.tmp"))
    back = load_report(path)
    assert back.summary() == json.loads(path.read_text())["summary"]
    assert back.seed == SMALL_SEED


@pytest.mark.parametrize(
    ("content", "match"),
    [
        ("", "not a readable"),
        ("{not json", "not a readable"),
        ('{"format": "other"}', "not a campaign report"),
        ('{"format": "safe-manip-campaign", "version": 1, "seed": 0}', "`trials`"),
    ],
)
def test_load_report_rejects_bad_files(tmp_path, content, match):
    path = tmp_path / "bad.json"
    path.write_text(content)
    with pytest.raises(CampaignFileError, match=match):
        load_report(path)
    with pytest.raises(CampaignFileError, match="no such file"):
        load_report(tmp_path / "absent.json")


@pytest.mark.parametrize(
    ("kwargs", "argument"),
    [
        ({"trials": 0}, "trials"),
        ({"trials": 2, "workers": 0}, "workers"),
        ({"trials": 2, "first": -1}, "first"),
    ],
)
def test_run_campaign_rejects_bad_arguments(kwargs, argument):
    with pytest.raises(sm.InvalidArgumentError, match=f"`{argument}`"):
        run_campaign(**kwargs)
    with pytest.raises(sm.InvalidArgumentError, match="`faults`"):
        random_trial(0, 0, faults=["meteor"])


def test_cli_campaign_prints_the_figures_and_saves_json(tmp_path, capsys):
    out = tmp_path / "c.json"
    code = main(["campaign", "--trials", "2", "--seed", "4", "--workers", "1", "--out", str(out)])
    text = capsys.readouterr().out
    assert code == 0
    for figure in (
        "trials",
        "ticks",
        "violations",
        "max ‖[f;m/L]‖/w_max",
        "goals reached",
        "faults",
    ):
        assert figure in text
    assert load_report(out).summary()["trials"] == 2


def _without_timing(report: sm.campaign.CampaignReport) -> str:
    """The report's trials and summary without the wall and CPU times, as canonical JSON
    (NaN values compare equal as text)."""
    timing = {"wall_time", "cpu_time"}
    trials = [{k: v for k, v in t.items() if k not in timing} for t in report.trials]
    summary = {k: v for k, v in report.summary().items() if k not in timing}
    return json.dumps({"trials": trials, "summary": summary}, sort_keys=True)


def test_campaign_on_a_local_dask_cluster(small_campaign):
    """A Dask LocalCluster — a scheduler and two worker processes, started here — gives the
    process pool's report, trial for trial (timing apart)."""
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        report = run_campaign(3, SMALL_SEED, scheduler=cluster.scheduler_address)
    assert report.scheduler == cluster.scheduler_address
    assert report.workers == 0
    pool = CampaignReport(SMALL_SEED, small_campaign.trials[:3])
    assert [t["index"] for t in report.trials] == [0, 1, 2]
    assert _without_timing(report) == _without_timing(pool)


@pytest.fixture(scope="module")
def campaign_of_50() -> dict:
    report = run_campaign(50, 2024)
    print(report.format())
    return report.summary()


@pytest.mark.slow
def test_campaign_of_50_trials_is_safe(campaign_of_50):
    assert campaign_of_50["violations"] == 0, campaign_of_50["violation_details"]


@pytest.mark.slow
def test_the_trial_29_limit_cycle_stays_within_the_limit():
    """Seed 2024 trial 29 as drawn before the estimate faults existed (membrane + line spring,
    probe K̂, noise, 50-sample filter): it limit-cycled to 1.056 w_max (α̂ metric) on main; the
    safety budget keeps the true ‖[f; m/L]‖ at 0.863 w_max."""
    record = run_trial(2024, 29, FAULTS[:10])
    assert record["fault"] == "sensor_noise"
    assert record["fault_detail"]["filter_window"] == 50
    assert record["violation_counts"] == {}


@pytest.mark.slow
def test_campaign_of_50_trials_reaches_every_reachable_goal(campaign_of_50):
    s = campaign_of_50
    assert s["goals_reached"] == s["goals_reachable"], s["goals_missed_trials"]


#: The violating trials of the 1000-trial campaign of seed 2026 (issue 7), as regression
#: tests: 559 (probe + 50-sample filter: K̂ ≈ 0.5 K, 1.078 w_max) fixed by the probe's filtered
#: poses; 832 (the RLS warm-up scaled its excitation from the filtered wrench, 24.5 ticks late:
#: 1.145 w_max, then froze without information) fixed by scaling it from the wrench now and
#: returning towards the start; 904 (α̂ −22 % in 10 ticks at the limit: 1.049 w_max, 0.952 with
#: the true α) fixed by rate-limiting α's fall where it would push the wrench past the limit.
CAMPAIGN_2026_VIOLATIONS = [
    pytest.param(559, id="559-probe-filter-lag"),
    pytest.param(832, id="832-warmup-lag-deadlock"),
    pytest.param(904, id="904-alpha-jump"),
    pytest.param(712, id="712-alpha-jump"),  # the same α drop, after the 1.0 s warm-up
]


@pytest.mark.slow
@pytest.mark.parametrize("index", CAMPAIGN_2026_VIOLATIONS)
def test_the_violating_trials_of_campaign_2026_are_safe(index):
    record = run_trial(2026, index)
    assert record["violation_counts"] == {}, record["violations"]
    assert record["max_wrench_ratio"] <= LIMIT_SLACK
    if record["counted_for_goal"]:
        assert record["reached_goal"]
