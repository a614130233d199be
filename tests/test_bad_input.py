"""Bad input that used to slip through: corrupted episode files and implausible problem files.

Each case starts from a valid episode (or problem), corrupts one entry, and checks that loading
raises the domain error (``EpisodeFileError`` / ``InvalidProblemError``) naming the file and the
field.
"""

from __future__ import annotations

import copy
import math
import re
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import safe_manip as sm
from safe_manip.problems import problem_from_dict
from safe_manip.simulation import _ARRAYS
from safe_manip.validation.campaign import _random_start

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
LINE_SPRING = ROOT / "problems" / "line_spring.toml"

Arrays = dict[str, np.ndarray]


def _line_spring() -> dict[str, Any]:
    """problems/line_spring.toml without its controller and sensor tables (defaults instead):
    the checks under test do not depend on them."""
    data = tomllib.loads(LINE_SPRING.read_text(encoding="utf-8"))
    del data["controller"], data["sensor"]
    return data


# ---------------------------------------------------------------------------- episodes


HELD = sm.Status.HOLD_BAD_MEASUREMENT.value


def _episode(n: int = 50) -> sm.Episode:
    """A valid n-tick episode built directly (independent of the controller), as ``simulate``
    would write it: the arm creeping from ``qn``, probing then moving, and three ticks where the
    sensor dropped out (NaN measured wrench, NaN task error, status ``hold_bad_measurement``)."""
    rng = np.random.default_rng(7)
    robot = sm.Puma560()
    q = np.asarray(robot.qn) + np.outer(np.arange(n), [1e-3, -5e-4, 2e-4, 1e-3, 5e-4, -1e-3])
    task_frame = robot.fk(q[0])
    statuses = [sm.Status.PROBING.value] * 10 + [sm.Status.NORMAL.value] * (n - 10)
    for k in (5, 20, 21):
        statuses[k] = HELD
    status = np.array(statuses, dtype=str)
    held = status == HELD
    wrench_true = rng.normal(size=(n, 6))
    wrench = wrench_true + 0.01 * rng.normal(size=(n, 6))
    wrench[held] = np.nan
    task_error = np.linspace(0.01, 0.001, n)
    task_error[held] = np.nan
    K = np.diag([800.0, 800.0, 1600.0, 2.0, 2.0, 1.0])  # [N/m, N·m/rad]
    return sm.Episode(
        t=np.arange(n) * 1e-3,
        q=q,
        pose=np.array([task_frame.actInv(robot.fk(qk)).homogeneous for qk in q]),
        wrench=wrench,
        wrench_true=wrench_true,
        element_forces=np.abs(rng.normal(size=(n, 2))),
        twist=1e-3 * rng.normal(size=(n, 6)),
        status=status,
        task_error=task_error,
        position_error=np.linspace(0.01, 0.001, n),
        orientation_error=np.linspace(0.1, 0.0, n),
        energy=np.linspace(0.0, 0.01, n),
        energy_estimate=np.linspace(0.0, 0.011, n),
        stiffness_estimate=np.repeat(0.9 * K[None], n, axis=0),
        stiffness_true=np.repeat(K[None], n, axis=0),
        alpha=np.full(n, 0.05),
        wrench_ratio=np.linspace(0.1, 0.5, n),
        force_ratio=np.linspace(0.1, 0.4, n),
        solve_time=np.full(n, 2e-5),
        tick_time=np.full(n, 5e-5),
        name="synthetic",
    )


@pytest.fixture(scope="module")
def episode_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _episode().save(tmp_path_factory.mktemp("episode") / "valid.npz")


def _read(path: Path) -> Arrays:
    with np.load(path, allow_pickle=False) as data:
        return {key: data[key] for key in data.files}


def _write(arrays: Arrays, path: Path) -> Path:
    np.savez(path, **arrays)
    return path


def _set(name: str, index: Any, value: float) -> Callable[[Arrays], None]:
    def corrupt(arrays: Arrays) -> None:
        arrays[name] = arrays[name].astype(float)
        arrays[name][index] = value

    return corrupt


def _replace(name: str, make: Callable[[np.ndarray], Any]) -> Callable[[Arrays], None]:
    def corrupt(arrays: Arrays) -> None:
        arrays[name] = np.asarray(make(arrays[name]))

    return corrupt


def _not_increasing(arrays: Arrays) -> None:
    arrays["t"][5] = arrays["t"][4]


def _reflected_pose(arrays: Arrays) -> None:
    arrays["pose"][3, :3, 0] *= -1.0  # orthonormal, det = -1


def _empty(arrays: Arrays) -> None:
    for name in _ARRAYS:
        arrays[name] = arrays[name][:0]


_ONE_D = [name for name in _ARRAYS if name not in ("q", "pose", "wrench", "wrench_true")]
_ONE_D = [n for n in _ONE_D if n not in ("element_forces", "twist", "status")]
_ONE_D = [n for n in _ONE_D if not n.startswith("stiffness")]
#: Arrays the simulator always writes finite (`wrench` and `task_error` may hold NaN: no value).
_FINITE = [name for name in _ARRAYS if name not in ("wrench", "task_error", "status")]

# (corruption, field the message must name, what else it must say)
EPISODE_CASES = [
    *(
        pytest.param(_replace(name, lambda a: a.flat[0]), name, "0-d", id=f"0-d {name}")
        for name in ("t", "q", "pose", "task_error", "status")
    ),
    *(
        pytest.param(_set(name, 2, value), name, "non-finite", id=f"{label} {name}")
        for name in _FINITE
        for value, label in ((np.nan, "NaN"), (np.inf, "inf"))
    ),
    pytest.param(_set("wrench", (2, 0), np.inf), "wrench", "inf", id="inf wrench"),
    pytest.param(_set("task_error", 2, -np.inf), "task_error", "inf", id="inf task_error"),
    pytest.param(_set("t", -1, -1.0), "t", "strictly increasing", id="t decreasing"),
    pytest.param(_not_increasing, "t", "strictly increasing", id="t repeated"),
    pytest.param(_set("pose", (3, 3, 3), 2.0), "pose", "SE\\(3\\)", id="pose last row"),
    pytest.param(_set("pose", (3, 3, 0), 0.1), "pose", "SE\\(3\\)", id="pose shear row"),
    pytest.param(_set("pose", (3, 0, 0), 1.01), "pose", "SE\\(3\\)", id="pose not orthonormal"),
    pytest.param(_reflected_pose, "pose", "SE\\(3\\)", id="pose reflection"),
    pytest.param(_replace("wrench", lambda a: a[:, :2]), "wrench", "shape", id="(N, 2) wrench"),
    pytest.param(_replace("wrench_true", lambda a: a[:, :3]), "wrench_true", "shape", id="wt"),
    pytest.param(_replace("twist", lambda a: a[..., None]), "twist", "shape", id="(N, 6, 1)"),
    pytest.param(_replace("q", lambda a: a[:, :5]), "q", "shape", id="(N, 5) q"),
    pytest.param(_replace("pose", lambda a: a[:, :3]), "pose", "shape", id="(N, 3, 4) pose"),
    pytest.param(
        _replace("stiffness_estimate", lambda a: a[:, 0]), "stiffness_estimate", "shape", id="K̂"
    ),
    pytest.param(
        _replace("element_forces", lambda a: a[:, 0]), "element_forces", "shape", id="forces 1-d"
    ),
    *(
        pytest.param(_replace(name, lambda a: a[:, None]), name, "shape", id=f"(N, 1) {name}")
        for name in _ONE_D
    ),
    pytest.param(_replace("status", lambda a: a[:, None]), "status", "shape", id="(N, 1) status"),
    pytest.param(_replace("q", lambda a: a.astype(str)), "q", "float", id="str q"),
    pytest.param(_replace("t", lambda a: a > 0), "t", "float", id="bool t"),
    pytest.param(
        _replace("status", lambda a: np.where(np.arange(len(a)) == 2, "flying", a)),
        "status",
        "'flying'",
        id="unknown status",
    ),
    pytest.param(_replace("status", lambda a: np.zeros(len(a))), "status", "str", id="num status"),
    *(
        pytest.param(_replace("w_max", lambda a, v=v: v), "w_max", "finite positive", id=label)
        for v, label in (
            (np.nan, "NaN w_max"),
            (np.inf, "inf w_max"),
            (-25.0, "negative w_max"),
            (0.0, "zero w_max"),
            ("25", "str w_max"),
            ([25.0, 25.0], "1-d w_max"),
        )
    ),
    *(
        pytest.param(_replace(key, lambda a: [str(a), "x"]), key, "0-d str", id=f"1-d {key}")
        for key in ("name", "planner", "solver")
    ),
    pytest.param(_replace("solver", lambda a: 3.0), "solver", "0-d str", id="numeric solver"),
    pytest.param(_empty, "t", "at least one tick", id="no ticks"),
]


@pytest.mark.parametrize(("corrupt", "field", "what"), EPISODE_CASES)
def test_episode_load_refuses(
    episode_file: Path, tmp_path: Path, corrupt: Callable[[Arrays], None], field: str, what: str
) -> None:
    arrays = _read(episode_file)
    corrupt(arrays)
    path = _write(arrays, tmp_path / "bad.npz")
    with pytest.raises(sm.simulation.EpisodeFileError, match=f"`{field}`.*{what}") as info:
        sm.Episode.load(path)
    assert str(path) in str(info.value)


def test_valid_episode_loads(episode_file: Path) -> None:
    episode = sm.Episode.load(episode_file)
    assert len(episode) == 50
    held = episode.status == HELD
    assert np.isnan(episode.wrench[held]).all()  # sensor dropouts are legitimate
    assert np.isnan(episode.task_error[held]).all()


def test_every_status_loads(episode_file: Path, tmp_path: Path) -> None:
    """The accepted statuses come from the enum: every member, including new ones, loads."""
    arrays = _read(episode_file)
    values = [s.value for s in sm.Status]
    arrays["status"] = np.array([values[i % len(values)] for i in range(len(arrays["t"]))])
    arrays["task_error"] = np.nan_to_num(arrays["task_error"])
    episode = sm.Episode.load(_write(arrays, tmp_path / "statuses.npz"))
    assert set(episode.status) == set(values)


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    name=st.sampled_from([*_ARRAYS, "w_max", "name", "planner", "solver"]),
    shape=st.lists(st.integers(0, 7), max_size=3).map(tuple),
    fill=st.sampled_from([0.0, 1.0, -1.0, np.nan, np.inf, "normal"]),
)
def test_episode_load_never_raises_anything_else(
    episode_file: Path, name: str, shape: tuple[int, ...], fill: Any
) -> None:
    """Any array replaced by any shape/value: loads, or raises EpisodeFileError naming it."""
    arrays = _read(episode_file)
    arrays[name] = np.full(shape, fill)
    with tempfile.TemporaryDirectory() as tmp:
        path = _write(arrays, Path(tmp) / "fuzz.npz")
        try:
            sm.Episode.load(path)
            message = ""
        except sm.simulation.EpisodeFileError as exc:
            message = str(exc)
    if message:
        assert message.startswith(f"{path}: `")


# ---------------------------------------------------------------------------- problems


@pytest.fixture(scope="module")
def problem_data() -> dict[str, Any]:
    return _line_spring()


def _q0_deg(**joints: float) -> dict[str, Any]:
    q0 = [0.0, 45.0, -180.0, 0.0, 45.0, 0.0]  # Puma560.qn [deg]
    for name, value in joints.items():
        q0[int(name[1:]) - 1] = value
    return {"q0_deg": q0}


def _q0_rad(**joints: float) -> dict[str, Any]:
    q0 = [0.0, math.pi / 4, -math.pi, 0.0, math.pi / 4, 0.0]
    for name, value in joints.items():
        q0[int(name[1:]) - 1] = value
    return {"q0": q0}


def _goal_rpy(rpy: list[float]) -> Callable[[dict[str, Any]], None]:
    def corrupt(data: dict[str, Any]) -> None:
        data["goal"]["rpy"] = rpy

    return corrupt


def _robot(table: dict[str, Any]) -> Callable[[dict[str, Any]], None]:
    def corrupt(data: dict[str, Any]) -> None:
        data["robot"] = table

    return corrupt


_TOOL = {"translation": [0.0, 0.0, 0.1]}

# (corruption, key path the message must name, what else it must say)
PROBLEM_CASES = [
    pytest.param(_robot(_q0_deg(q1=170.0)), "robot.q0_deg[0]", "joint 1.*160", id="q1 > limit"),
    pytest.param(_robot(_q0_deg(q3=50.0)), "robot.q0_deg[2]", "joint 3.*45", id="q3 > limit"),
    pytest.param(_robot(_q0_deg(q3=-230.0)), "robot.q0_deg[2]", "-225", id="q3 < limit"),
    pytest.param(_robot(_q0_rad(q5=2.0)), "robot.q0[4]", "joint 5.*rad", id="q5 > limit (rad)"),
    pytest.param(_robot(_q0_deg(q5=0.0)), "robot.q0_deg[4]", "wrist singularity", id="q5 = 0"),
    pytest.param(_robot(_q0_deg(q5=-3.0)), "robot.q0_deg[4]", "wrist singularity", id="q5 = -3°"),
    pytest.param(_robot(_q0_rad(q5=0.05)), "robot.q0[4]", "wrist singularity", id="q5 0.05 rad"),
    pytest.param(_goal_rpy([0.0, 0.0, 7.0]), "goal.rpy[2]", "2π", id="rpy > 2π"),
    pytest.param(_goal_rpy([-90.0, 0.0, 0.0]), "goal.rpy[0]", "degrees", id="rpy in degrees"),
    pytest.param(
        _robot({**_q0_deg(), "tool": {**_TOOL, "rpy": [0.0, 400.0, 0.0]}}),
        "robot.tool.rpy[1]",
        "2π",
        id="tool rpy",
    ),
]


@pytest.mark.parametrize(("corrupt", "key", "what"), PROBLEM_CASES)
def test_problem_refuses(
    problem_data: dict[str, Any],
    tmp_path: Path,
    corrupt: Callable[[dict[str, Any]], None],
    key: str,
    what: str,
) -> None:
    data = copy.deepcopy(problem_data)
    corrupt(data)
    with pytest.raises(sm.InvalidProblemError, match=f"{re.escape(key)}`.*{what}") as info:
        problem_from_dict(data, source="bad.toml")
    assert info.value.key == key
    assert info.value.path == "bad.toml"


def test_problem_file_names_the_file_and_the_joint(tmp_path: Path) -> None:
    text = LINE_SPRING.read_text(encoding="utf-8").split("[controller]")[0]
    text = text.replace(
        "q0_deg = [0.0, 45.0, -180.0, 0.0, 45.0, 0.0]", "q0_deg = [0, 45, -180, 0, 0, 0]"
    )
    path = tmp_path / "singular.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(
        sm.InvalidProblemError, match=r"robot\.q0_deg\[4\]`.*wrist singularity"
    ) as info:
        sm.load_problem(path)
    assert str(info.value).startswith(str(path))


@pytest.mark.parametrize(
    "robot",
    [
        _q0_deg(),
        _q0_deg(q5=100.0),  # at the joint limit: allowed
        _q0_deg(q5=-6.0),  # just clear of the 5° singularity margin
        _q0_deg(q2=-45.0, q3=45.0, q4=170.0, q6=-266.0),  # every other joint at a limit
        _q0_rad(q5=-0.35),  # the campaign's smallest |q5|
    ],
    ids=["qn", "q5 at limit", "q5 = -6°", "limits", "campaign |q5|"],
)
def test_plausible_q0_loads(problem_data: dict[str, Any], robot: dict[str, Any]) -> None:
    data = copy.deepcopy(problem_data)
    data["robot"] = robot
    problem_from_dict(data)


@pytest.mark.parametrize("rpy", [[0.0, 0.0, 2 * math.pi], [-math.pi, math.pi / 2, 6.0]])
def test_plausible_rpy_loads(problem_data: dict[str, Any], rpy: list[float]) -> None:
    data = copy.deepcopy(problem_data)
    data["goal"]["rpy"] = rpy
    problem_from_dict(data)


def test_campaign_starts_load(problem_data: dict[str, Any]) -> None:
    robot = sm.Puma560()
    for seed in range(200):
        q0 = _random_start(np.random.default_rng(seed), robot)
        data = copy.deepcopy(problem_data)
        data["robot"] = {"q0": q0.tolist()}
        problem_from_dict(data)


def test_simulated_episode_with_dropouts_loads(tmp_path: Path) -> None:
    """What the simulator writes passes the checks, dropouts (NaN wrench and task error) too."""
    problem = problem_from_dict(_line_spring()).replace(
        duration=0.05, sensor=sm.SensorConfig(dropout_probability=0.2)
    )
    episode = sm.simulate(problem)
    held = episode.status == HELD
    assert held.any()
    back = sm.Episode.load(episode.save(tmp_path / "simulated.npz"))
    assert np.array_equal(back.wrench, episode.wrench, equal_nan=True)
    assert np.array_equal(back.task_error, episode.task_error, equal_nan=True)
