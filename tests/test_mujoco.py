"""The MuJoCo engine: the generated model against Pinocchio, the wrist sensor and its
compensation, springs as tendons, and the closed loop against the quasi-static simulate()."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import safe_manip as sm
from safe_manip.config import DynamicsConfig
from safe_manip.engine import EngineUnavailableError, make_engine
from safe_manip.exceptions import InvalidProblemError
from safe_manip.loop import ClosedLoop
from safe_manip.problems import problem_from_dict

mujoco = pytest.importorskip("mujoco")

from safe_manip.engine.mujoco import MuJoCoEngine, arm_mjcf, physical_inertia  # noqa: E402

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"


def _arms() -> list[tuple[str, sm.Arm]]:
    arms: list[tuple[str, sm.Arm]] = [("puma560", sm.Puma560())]
    try:
        from safe_manip.robots import RobotSpec

        arms += [(name, RobotSpec(name).build()) for name in ("ur5", "panda")]
    except sm.InvalidArgumentError:  # example-robot-data not installed
        pass
    return arms


def _physical_model(arm: sm.Arm) -> pin.Model:
    """The arm's Pinocchio model with the inertias the MJCF carries (:func:`physical_inertia`)."""
    model = pin.Model(arm.model)
    for j in range(1, model.njoints):
        inertia = model.inertias[j]
        model.inertias[j] = pin.Inertia(
            inertia.mass, inertia.lever, physical_inertia(np.asarray(inertia.inertia))
        )
    return model


@pytest.mark.parametrize(("name", "arm"), _arms(), ids=lambda x: x if isinstance(x, str) else "")
def test_generated_model_matches_pinocchio(name: str, arm: sm.Arm) -> None:
    """FK of the tool, mass matrix and gravity torques of the MJCF equal Pinocchio's (massless
    gripper), at random configurations within the limits."""
    xml = arm_mjcf(arm, DynamicsConfig(gripper_mass=0.0))
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    model = _physical_model(arm)
    data = model.createData()
    tool_site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tool")
    rng = np.random.default_rng(0)
    lower = np.clip(arm.q_lower, -np.pi, np.pi)
    upper = np.clip(arm.q_upper, -np.pi, np.pi)
    M_pin = np.zeros((arm.n_joints, arm.n_joints))
    for _ in range(10):
        q = rng.uniform(lower, upper)
        d.qpos[:] = q
        d.qvel[:] = 0.0
        mujoco.mj_forward(m, d)
        pose = arm.fk(q)
        # FK: 1e-9 m / rad, round-off of the same chain of placements.
        assert np.allclose(d.site_xpos[tool_site], pose.translation, atol=1e-9)
        assert np.allclose(d.site_xmat[tool_site].reshape(3, 3), pose.rotation, atol=1e-9)
        M = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, M)
        M_pin = pin.crba(model, data, q)
        M_pin = np.triu(M_pin) + np.triu(M_pin, 1).T
        # Mass matrix and gravity: 1e-7 relative; MuJoCo keeps the same inertias (the 1e-9 mass
        # floor of massless links is far below it).
        assert np.allclose(M, M_pin, rtol=1e-7, atol=1e-7)
        gravity = pin.computeGeneralizedGravity(model, data, q)
        assert np.allclose(d.qfrc_bias, gravity, rtol=1e-7, atol=1e-6)
    assert np.allclose(m.dof_armature, arm.model.armature)
    assert np.allclose(m.jnt_range[:, 0], arm.q_lower)
    assert np.allclose(m.jnt_range[:, 1], arm.q_upper)
    # Against the published (unphysical) inertias: only the PUMA's link 3 changes, by 0.0075 kg m².
    M_orig = pin.crba(arm.model, arm.model.createData(), q)
    M_orig = np.triu(M_orig) + np.triu(M_orig, 1).T
    assert np.max(np.abs(M_pin - M_orig)) <= (0.0076 if name == "puma560" else 1e-12)


def test_physical_inertia() -> None:
    published = np.diag([0.066, 0.086, 0.0125])  # the PUMA's link 3: 0.066 + 0.0125 < 0.086
    fixed = np.linalg.eigvalsh(physical_inertia(published))
    assert np.all(fixed[[0, 1]].sum() >= fixed[2] - 1e-12)
    assert np.allclose(sorted(fixed), [0.086 - 0.066, 0.066, 0.086])  # the smallest raised
    ok = np.diag([0.13, 0.524, 0.539])
    assert np.allclose(physical_inertia(ok), ok)


def _problem(name: str) -> sm.ManipulationProblem:
    return sm.load_problem(PROBLEMS / f"{name}.toml")


def test_sensor_reads_the_weight_and_compensation_removes_it() -> None:
    """At rest with no environment wrench, the sensor carries the gripper's weight (the flange
    supports it) and the compensated reading is zero."""
    problem = _problem("triangle_goal_a").replace(dynamics=DynamicsConfig(gripper_mass=0.8))
    loop = ClosedLoop(problem, engine="mujoco")
    engine = loop.engine
    assert isinstance(engine, MuJoCoEngine)
    states = loop.environment.states(pin.SE3.Identity())
    reading = engine.reading(loop, states, np.zeros(6))
    f_flange = engine.sensor_wrench()[:3]
    # The flange pushes the gripper up by its weight (world z), 1e-9 N.
    pose = loop.robot.fk(loop.q)
    flange_pose = pose * loop.robot.tool.inverse()
    assert np.allclose(flange_pose.rotation @ f_flange, [0.0, 0.0, 0.8 * 9.81], atol=1e-6)
    assert np.allclose(reading, 0.0, atol=1e-6)


def test_inertia_compensation_sees_only_the_environment() -> None:
    """A shaking arm without environment: inertia compensation reads ~0, weight-only
    compensation reads m·a (the K − mω² of issue #14)."""
    problem = _problem("triangle_goal_a")
    readings: dict[str, list[float]] = {}
    for mode in ("inertia", "gravity"):
        p = problem.replace(dynamics=DynamicsConfig(gripper_mass=0.5, compensation=mode))
        loop = ClosedLoop(p, engine="mujoco")
        engine = loop.engine
        assert isinstance(engine, MuJoCoEngine)
        loop.environment = sm.SpringEnvironment(
            [sm.Bushing(pin.SE3.Identity(), pin.SE3.Identity(), np.zeros(3), np.zeros(3))]
        )
        zero_states = loop.environment.states(pin.SE3.Identity())
        values = []
        for k in range(400):
            qdot = 0.3 * np.sin(2 * np.pi * 5.0 * k * 1e-3) * np.ones(6)
            loop.q = engine.advance(loop, qdot, 1e-3)
            values.append(float(np.linalg.norm(engine.reading(loop, zero_states, np.zeros(6))[:3])))
        readings[mode] = values
    assert max(readings["inertia"]) < 1e-6  # [N]: exact dynamics, exact joint motion
    assert max(readings["gravity"]) > 0.1  # [N]: m a of a 0.5 kg gripper shaking at 5 Hz


def test_tendons_give_the_same_wrench_as_the_applied_springs() -> None:
    """Line springs as MuJoCo tendons: the same wrench on the gripper as SpringEnvironment's,
    and the same joint torques Jᵀw."""
    problem = _problem("triangle_goal_b").replace(dynamics=DynamicsConfig(springs="tendons"))
    loop = ClosedLoop(problem, engine="mujoco")
    engine = loop.engine
    assert isinstance(engine, MuJoCoEngine)
    m, d = engine.model, engine.data
    rng = np.random.default_rng(1)
    for _ in range(5):
        q = problem.q0 + rng.normal(scale=0.02, size=6)
        d.qpos[:] = q
        mujoco.mj_forward(m, d)
        pose_world = loop.robot.fk(q)
        w_env = sm.spatial.rotate_screw(
            problem.environment.wrench(loop.task_frame.actInv(pose_world)),
            loop.task_frame.rotation,
        )
        assert np.allclose(engine.tendon_wrench(), w_env, atol=1e-9)
        J = loop.robot.jacobian(q)
        assert np.allclose(d.qfrc_spring, J.T @ w_env, atol=1e-9)


def _summary(e: sm.Episode) -> tuple[bool, float]:
    return e.reached_goal, e.max_wrench_ratio


@pytest.mark.parametrize(
    ("name", "duration"), [("triangle_goal_a", None), ("triangle_goal_b", 2.5)]
)
def test_closed_loop_matches_simulate(name: str, duration: float | None) -> None:
    """Triangle A and B: the same outcome and peak true ratio (within 0.012) as simulate()."""
    problem = _problem(name)
    if duration is not None:
        problem = problem.replace(duration=duration)
    quasi = sm.simulate(problem)
    dyn = sm.simulate(problem, engine="mujoco")
    assert dyn.reached_goal == quasi.reached_goal
    assert abs(dyn.max_wrench_ratio - quasi.max_wrench_ratio) <= 0.012
    assert dyn.max_wrench_ratio <= 1.0
    assert np.allclose(dyn.q[0], quasi.q[0])


def test_random_environment_matches_simulate() -> None:
    from safe_manip.validation.campaign import random_trial

    problem = random_trial(0, 3, ("none",)).problem
    quasi = sm.simulate(problem)
    dyn = sm.simulate(problem, engine="mujoco")
    assert dyn.reached_goal == quasi.reached_goal
    assert abs(dyn.max_wrench_ratio - quasi.max_wrench_ratio) <= 0.012
    assert dyn.max_wrench_ratio <= 1.0


# ---------------------------------------------------------------------------- bad input


def test_unknown_engine_is_refused() -> None:
    with pytest.raises(EngineUnavailableError, match=r"'warp'.*mujoco"):
        make_engine("warp")
    with pytest.raises(EngineUnavailableError):
        sm.simulate(_problem("line_spring"), engine="warp")


def _doc(**dynamics: object) -> dict[str, object]:
    import tomllib

    with open(PROBLEMS / "line_spring.toml", "rb") as f:
        doc = tomllib.load(f)
    doc["dynamics"] = dynamics
    return doc


def test_dynamics_table_is_read_and_checked() -> None:
    p = problem_from_dict(_doc(gripper_mass=0.8, servo_frequency=40.0, springs="tendons"))
    assert p.dynamics.gripper_mass == 0.8
    assert p.dynamics.springs == "tendons"
    with pytest.raises(InvalidProblemError, match=r"`dynamics.gripper_mas`: unknown key"):
        problem_from_dict(_doc(gripper_mas=0.8))
    with pytest.raises(InvalidProblemError, match=r"dynamics.springs"):
        problem_from_dict(_doc(springs="rubber"))
    with pytest.raises(InvalidProblemError, match=r"dynamics.gripper_inertia"):
        problem_from_dict(_doc(gripper_inertia=[1.0, 0.1, 0.1]))


def test_anchor_path_is_read_and_checked() -> None:
    doc = _doc()
    element = doc["environment"]["elements"][0]  # type: ignore[index]
    element["anchor_path"] = [[0.0, 0.0, 0.0, 0.0], [1.0, 0.05, 0.0, 0.0]]
    with pytest.raises(InvalidProblemError, match="environment_speed"):
        problem_from_dict(doc)
    doc["controller"]["safety"]["environment_speed"] = 0.05  # type: ignore[index]
    p = problem_from_dict(doc)
    assert p.anchor_paths[0].max_speed == pytest.approx(0.05)
    assert np.allclose(p.anchor_paths[0].offset(0.5), [0.025, 0.0, 0.0])
    element["anchor_path"] = [[1.0, 0.0, 0.0, 0.0], [0.5, 0.0, 0.0, 0.0]]
    with pytest.raises(InvalidProblemError, match=r"anchor_path\[1\]\[0\]"):
        problem_from_dict(doc)
    element["anchor_path"] = [[0.0, 0.0, 0.0]]
    with pytest.raises(InvalidProblemError, match=r"anchor_path\[0\]"):
        problem_from_dict(doc)


# ---------------------------------------------------------------------------- issue 14's cases


def _goal_b(**safety: object) -> sm.ManipulationProblem:
    problem = _problem("triangle_goal_b")
    return problem.replace(controller=problem.controller.replace(safety=safety))


@pytest.mark.slow
@pytest.mark.parametrize("latency", [1, 2, 3])
def test_declared_latency_holds_the_limit_without_a_limit_cycle(latency: int) -> None:
    """Goal B with a command latency of 1–3 ticks (declared, executed by MuJoCo's servos): no
    violation, and the ratio is steady at the limit (peak-to-peak over the last second of the
    hold <= 0.02; 0.003 measured, 0.13 before the budget share of safety.LATENCY_BUDGET_SHARE)."""
    episode = sm.simulate(_goal_b(command_latency=latency), engine="mujoco")
    assert not episode.reached_goal
    assert episode.max_wrench_ratio <= 1.0
    last = episode.wrench_ratio[episode.t >= episode.t[-1] - 1.0]
    assert np.ptp(last) <= 0.02
    assert last.max() >= 0.9  # held at the limit, not retreated from it


@pytest.mark.slow
def test_gripper_inertia_is_compensated_in_the_loop() -> None:
    """A 0.5 kg gripper: with its weight *and* inertia compensated the controller identifies the
    hinge (K̂ within 10 %) and reaches the goal; with the weight only, the inertial wrench in the
    readings contradicts the declared assumptions and the controller stops (safe, not useful)."""
    problem = _problem("flexible_hinge")
    runs = {}
    for mode in ("inertia", "gravity"):
        p = problem.replace(
            dynamics=DynamicsConfig(
                gripper_mass=0.5, gripper_inertia=(6e-4,) * 3, compensation=mode
            )
        )
        runs[mode] = sm.simulate(p, engine="mujoco")
    good, weight_only = runs["inertia"], runs["gravity"]
    assert good.reached_goal
    assert good.max_wrench_ratio <= 1.0
    assert good.stiffness_error[-1] < 0.1
    assert not weight_only.reached_goal
    assert weight_only.max_wrench_ratio <= 1.0
    assert sm.Status.ASSUMPTION_FAILED.value in set(weight_only.status)


@pytest.mark.slow
@pytest.mark.parametrize("engine", ["quasi_static", "mujoco"])
def test_anchor_moving_at_the_declared_speed(engine: str) -> None:
    """Goal B, an anchor pulled away at 50 mm/s (= the declared environment_speed = the
    retrace speed max_linear_speed) for 1 s while the robot holds at the limit: no violation."""
    from safe_manip.environment.motion import AnchorPath

    speed = 0.05  # [m/s]
    away = np.array([-0.03, 0.12, 0.0]) / np.linalg.norm([-0.03, 0.12, 0.0])  # stretches spring 0
    path = AnchorPath(np.array([0.0, 2.0, 3.0]), np.array([np.zeros(3), np.zeros(3), speed * away]))
    problem = _goal_b(environment_speed=speed).replace(anchor_paths={0: path}, duration=4.0)
    episode = sm.simulate(problem, engine=engine)
    assert episode.max_wrench_ratio <= 1.0


def test_cli_run_with_the_mujoco_engine(tmp_path: Path) -> None:
    from safe_manip.cli import main

    out = tmp_path / "out"
    assert (
        main(
            [
                "run",
                str(PROBLEMS / "line_spring.toml"),
                "--engine",
                "mujoco",
                "--out",
                str(out),
                "--quiet",
            ]
        )
        == 0
    )
    episode = sm.Episode.load(out / "line_spring_qp_mujoco.npz")
    assert episode.max_wrench_ratio <= 1.0
    with pytest.raises(SystemExit):
        main(["run", str(PROBLEMS / "line_spring.toml"), "--engine", "warp"])


def test_campaign_trial_in_mujoco() -> None:
    from safe_manip.validation.campaign import run_trial

    record = run_trial(0, 1, ("command_latency",), "mujoco")
    assert record["engine"] == "mujoco"
    assert record["fault"] == "command_latency"
    assert record["violation_counts"] == {}
    assert not record["exception"]


@pytest.mark.slow
def test_campaign_moving_anchor_trial_gives_way() -> None:
    """Campaign seed 14, trial 38: a guide's anchor moving at 17 mm/s. Retracing the recorded
    path reached 2.43 w_max; giving way along the measured wrench keeps the limit."""
    from safe_manip.validation.campaign import DYNAMIC_FAULTS, FAULTS, run_trial

    record = run_trial(14, 38, FAULTS + DYNAMIC_FAULTS, "mujoco")
    assert record["fault"] == "moving_anchor"
    assert record["violation_counts"] == {}
    assert record["max_wrench_ratio"] <= 1.0


@pytest.mark.parametrize("springs", ["applied", "tendons"])
def test_compensated_reading_is_the_environment_wrench(springs: str) -> None:
    """At a displaced pose with the servos pulling back, the compensated wrist reading is the
    environment's wrench on the gripper, whichever way the springs are made (1e-6 N: exact
    dynamics, exact joint motion)."""
    problem = _problem("triangle_goal_b").replace(dynamics=DynamicsConfig(springs=springs))
    loop = ClosedLoop(problem, engine="mujoco")
    engine = loop.engine
    assert isinstance(engine, MuJoCoEngine)
    rng = np.random.default_rng(2)
    for _ in range(3):
        q = problem.q0 + rng.normal(scale=0.02, size=6)
        engine.data.qpos[:] = q
        engine.data.qvel[:] = rng.normal(scale=0.05, size=6)
        pose = loop.task_frame.actInv(loop.robot.fk(q))
        states = loop.environment.states(pose)
        w_env = sm.spatial.rotate_screw(problem.environment.wrench(pose), loop.task_frame.rotation)
        assert np.linalg.norm(w_env[:3]) > 1.0  # [N]: the springs are loaded
        assert np.allclose(engine.reading(loop, states, w_env), w_env, atol=1e-6)


@pytest.mark.slow
def test_tendons_in_the_loop_match_the_applied_springs() -> None:
    """Goal B with the springs as MuJoCo tendons: the outcome and peak ratio of the applied
    springs (within 0.012)."""
    problem = _problem("triangle_goal_b")
    applied = sm.simulate(problem, engine="mujoco")
    tendons = sm.simulate(
        problem.replace(dynamics=DynamicsConfig(springs="tendons")), engine="mujoco"
    )
    assert tendons.reached_goal == applied.reached_goal
    assert abs(tendons.max_wrench_ratio - applied.max_wrench_ratio) <= 0.012
