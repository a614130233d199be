"""Closed loop on the simulator: the paper's triangle experiment and the shipped problems."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

import safe_manip as sm
from safe_manip.cli import main

#: The wrench limit is a safety property: the true ‖Γ₆w‖ may exceed w_max by 1 % at most.
LIMIT_SLACK = 1.01

_CACHE: dict[tuple[str, str, str], sm.Episode] = {}


def paper_setup(problem: sm.ManipulationProblem) -> sm.ManipulationProblem:
    """The paper's section VI.A configuration: ideal sensor, K from the initial probe only."""
    return dataclasses.replace(
        problem,
        sensor=sm.SensorConfig(),
        controller=problem.controller.replace(estimator={"kind": "probe", "filter_window": 1}),
    )


def episode(name: str, planner: str = "qp", setup: str = "paper") -> sm.Episode:
    """Closed-loop run of a shipped problem, in the paper's setup or the file's defaults (sensor
    noise, 200-sample filter, online RLS estimate with excitation)."""
    key = (name, planner, setup)
    if key not in _CACHE:
        problem = sm.load_problem(f"problems/{name}.toml")
        if setup == "paper":
            problem = paper_setup(problem)
        _CACHE[key] = sm.simulate(problem, planner=planner)
    return _CACHE[key]


def _assert_safe(ep: sm.Episode) -> None:
    assert np.all(np.isfinite(ep.q))
    assert np.all(np.isfinite(ep.twist))
    assert ep.max_wrench_ratio <= LIMIT_SLACK, ep.max_wrench_ratio
    assert ep.max_force_ratio <= LIMIT_SLACK, ep.max_force_ratio


def test_triangle_goal_a_is_reached_within_the_limit():
    ep = episode("triangle_goal_a")
    assert ep.reached_goal
    assert ep.position_error[-1] < 1e-3  # [m]
    assert ep.orientation_error[-1] < 0.01  # [rad]
    _assert_safe(ep)
    assert ep.max_wrench_ratio <= 1.0


def test_triangle_goal_b_stops_short_and_holds_at_the_limit():
    ep = episode("triangle_goal_b")
    assert not ep.reached_goal
    _assert_safe(ep)
    # It gets to the limit (within the 5 % planning margin) and holds there.
    assert ep.max_wrench_ratio >= 0.9
    tail = ep.wrench_ratio[-500:]
    assert tail.min() >= 0.9
    assert np.ptp(ep.position_error[-500:]) < 1e-3  # holding, not drifting [m]
    # The task error decreases until the limit binds.
    moving = np.flatnonzero(ep.status != sm.Status.PROBING.value)
    binding = np.flatnonzero(ep.status == sm.Status.LIMIT_ACTIVE.value)
    assert binding.size > 0
    approach = ep.task_error[moving[0] + 1 : binding[0]]
    assert np.all(np.diff(approach) <= 1e-9)
    assert ep.task_error[binding[0]] < ep.task_error[moving[0]]


def test_daqp_fast_path_closes_the_loop_like_osqp():
    """solver="daqp" (DAQP called directly) on goal B, files' defaults: as safe as OSQP, and
    it stops where OSQP does."""
    pytest.importorskip("daqp")
    problem = sm.load_problem("problems/triangle_goal_b.toml")
    daqp = sm.simulate(problem, solver="daqp")
    osqp = episode("triangle_goal_b", setup="defaults")
    _assert_safe(daqp)
    assert not daqp.reached_goal
    assert abs(daqp.position_error[-1] - osqp.position_error[-1]) < 1e-3  # [m]


@pytest.mark.parametrize("name", ["line_spring", "flexible_hinge", "membrane", "regions"])
def test_shipped_problems_reach_their_goals_safely(name):
    ep = episode(name)
    assert ep.reached_goal
    _assert_safe(ep)


@pytest.mark.parametrize(
    "name",
    ["triangle_goal_a", "triangle_goal_b", "line_spring", "flexible_hinge", "membrane", "regions"],
)
def test_default_setup_is_safe_with_noise_filter_and_online_estimate(name):
    """The files' defaults: sensor noise, the paper's 200-sample filter (100 ms of lag), online
    RLS with excitation. The limit holds throughout; reachable goals are reached."""
    ep = episode(name, setup="default")
    _assert_safe(ep)
    problem = sm.load_problem(f"problems/{name}.toml")
    if problem.expect_reachable:
        assert ep.reached_goal
    else:
        assert not ep.reached_goal
        assert ep.max_wrench_ratio >= 0.9


@pytest.mark.parametrize("name", ["triangle_goal_a", "triangle_goal_b"])
def test_potential_field_baseline_runs_and_makes_progress(name):
    """The paper's planner, for comparison: it moves towards the goal; only the QP guarantees
    the limit, so its wrench is recorded (README), not asserted."""
    ep = episode(name, "potential")
    assert ep.planner == "potential"
    assert np.all(np.isfinite(ep.twist))
    assert ep.position_error[-1] < 0.5 * ep.position_error[0]


def test_energy_tracked_from_work_matches_the_environment():
    ep = episode("triangle_goal_a")
    scale = max(1e-3, float(np.max(np.abs(ep.energy))))
    assert np.max(np.abs(ep.energy_estimate - ep.energy)) <= 0.02 * scale


def test_probe_estimate_is_close_to_the_true_stiffness_at_the_start():
    ep = episode("triangle_goal_a")
    first = np.flatnonzero(ep.status != sm.Status.PROBING.value)[0]
    K_hat, K = ep.stiffness_estimate[first], ep.stiffness_true[0]
    # Translational block: the probe's finite 2 mm motions see K to within a few percent.
    assert np.linalg.norm(K_hat[:3, :3] - K[:3, :3]) <= 0.05 * np.linalg.norm(K[:3, :3])


def test_episode_round_trip(tmp_path):
    ep = episode("triangle_goal_a")
    path = ep.save(tmp_path / "ep.npz")
    back = sm.Episode.load(path)
    assert back.name == ep.name
    assert back.reached_goal == ep.reached_goal
    for name in ("t", "q", "pose", "wrench_true", "stiffness_estimate", "status"):
        assert np.array_equal(getattr(back, name), getattr(ep, name))
    assert not list(tmp_path.glob("*.tmp"))  # written atomically, nothing left behind


@pytest.mark.parametrize(
    "content", [b"", b"not a zip file", b"PK\x03\x04truncated"], ids=["empty", "text", "truncated"]
)
def test_episode_load_rejects_bad_files(tmp_path, content):
    path = tmp_path / "bad.npz"
    path.write_bytes(content)
    with pytest.raises(sm.simulation.EpisodeFileError, match=r"bad\.npz"):
        sm.Episode.load(path)


def test_episode_load_names_a_missing_array(tmp_path):
    path = tmp_path / "partial.npz"
    np.savez(path, t=np.zeros(3))
    with pytest.raises(sm.simulation.EpisodeFileError, match="missing"):
        sm.Episode.load(path)
    with pytest.raises(sm.simulation.EpisodeFileError, match="no such file"):
        sm.Episode.load(tmp_path / "absent.npz")


def test_cli_run_prints_a_summary_and_writes_figures(tmp_path, capsys):
    code = main(["run", "problems/triangle_goal_a.toml", "--out", str(tmp_path), "--quiet"])
    assert code == 0
    out = capsys.readouterr().out
    assert "reached the goal" in out
    assert "max ‖Γ₆w‖/w_max" in out
    figures = sorted(p.name for p in tmp_path.glob("*.png"))
    assert any(name.startswith("fig5") for name in figures)
    assert any(name.startswith("fig6") for name in figures)
    summary = json.loads(next(tmp_path.glob("summary_*.json")).read_text())
    assert summary[0]["reached_goal"] is True


def test_cli_reports_a_bad_problem_file(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 3\n")
    assert main(["run", str(bad), "--out", str(tmp_path)]) == 2
    assert "bad.toml" in capsys.readouterr().err


def test_cli_show(capsys):
    assert main(["show", "problems/line_spring.toml"]) == 0
    assert "stiffness" in capsys.readouterr().out
    assert main(["show", "problems/panda_hinge.toml"]) == 0  # the problem's own arm
    assert "7 joints, end effector 'panda_hand_tcp'" in capsys.readouterr().out


def test_cli_run_with_estimator_options_writes_the_estimate_figure(tmp_path, capsys):
    args = ["run", "problems/flexible_hinge.toml", "--out", str(tmp_path), "--quiet"]
    assert main([*args, "--estimator", "probe", "--excitation", "none"]) == 0
    assert "K estimate error" in capsys.readouterr().out
    assert list(tmp_path.glob("stiffness_error_*.png"))


# ---------------------------------------------------------------------------- other arms


@pytest.mark.parametrize("name", ["ur5_membrane", "panda_hinge"])
def test_other_arms_reach_their_goals_within_the_limit(name: str) -> None:
    """The UR5 (6 joints) and the Panda (7, fingers locked) on the paper's environments, the
    file defaults (sensor noise, online estimate): the goal is reached, the limit held."""
    ep = episode(name, setup="file")
    assert ep.q.shape[1] == (7 if name == "panda_hinge" else 6)
    assert ep.reached_goal
    _assert_safe(ep)
    assert ep.max_wrench_ratio <= 1.0


def test_ur5_stops_short_of_an_unreachable_goal() -> None:
    """The same arm on the triangle's goal B: the environment, not the arm, decides: it stops
    short and holds at the limit."""
    ur5 = sm.load_problem("problems/ur5_membrane.toml")
    b = sm.load_problem("problems/triangle_goal_b.toml")
    problem = b.replace(robot=ur5.robot, tool=ur5.tool, q0=ur5.q0)
    ep = sm.simulate(problem)
    assert not ep.reached_goal
    _assert_safe(ep)
    assert ep.wrench_ratio[-500:].min() >= 0.9  # at the limit, holding
