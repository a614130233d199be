"""Recorded tick QPs on disk: round trip, atomic and deterministic writes, bad files."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import qpsolvers
from conftest import random_pose

from safe_manip import ControllerConfig, InvalidArgumentError, SafeManipError
from safe_manip.planning import TickQP, build_qp, solve_reference
from safe_manip.planning.parts import Rows
from safe_manip.recording import (
    FORMAT,
    FORMAT_VERSION,
    TickFileError,
    load_metadata,
    load_ticks,
    save_ticks,
)

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ControllerConfig()
ROOT_POSE = pin.SE3(pin.exp3(np.array([0.1, -0.2, 0.3])), np.array([0.5, -0.1, 0.6]))
TICK_FIELDS = ("P", "q", "G", "h", "lb", "ub")
SOLVERS = qpsolvers.available_solvers
EXTRAS = (
    "alpha",
    "pose_error",
    "wrench",
    "wrench_limit",
    "limit_value",
    "limit_row",
    "wrench_rate",
    "trust",
    "gamma",
)


def _ticks(rng: np.random.Generator, n: int = 5) -> list[TickQP]:
    ticks = []
    for _ in range(n):
        K = np.diag([600.0, 500.0, 400.0, 2.0, 3.0, 1.0]) + rng.normal(size=(6, 6))
        wrench = rng.normal(size=6) * np.array([8, 8, 8, 0.08, 0.08, 0.08])
        pose = ROOT_POSE * random_pose(rng, 0.02, 0.1)
        goal = ROOT_POSE * random_pose(rng, 0.04, 0.1)
        ticks.append(build_qp(pose, goal, wrench, K, CONFIG))
    return ticks


pytestmark = [
    pytest.mark.filterwarnings("ignore::qpsolvers.warnings.SparseConversionWarning"),
    pytest.mark.filterwarnings("ignore:The default value of raise_error:PendingDeprecationWarning"),
]


@pytest.fixture
def ticks(rng: np.random.Generator) -> list[TickQP]:
    return _ticks(rng)


@pytest.fixture
def good_file(tmp_path: Path, ticks: list[TickQP]) -> Path:
    return save_ticks(ticks, tmp_path / "good.npz", metadata={"problem": "test"})


def _contents(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as data:
        return {key: data[key] for key in data.files}


def _rewrite(path: Path, contents: dict[str, np.ndarray]) -> Path:
    np.savez(path, **contents)
    return path


# ---------------------------------------------------------------------- round trip


def test_round_trip_keeps_every_field_bit_for_bit(good_file: Path, ticks: list[TickQP]) -> None:
    loaded = load_ticks(good_file)
    assert len(loaded) == len(ticks)
    for original, copy in zip(ticks, loaded, strict=True):
        assert isinstance(copy, TickQP)
        for name in (*TICK_FIELDS, *EXTRAS):
            np.testing.assert_array_equal(getattr(copy, name), getattr(original, name), name)
        assert copy.A is None
        assert copy.b is None
        assert isinstance(copy.alpha, float)
    assert load_metadata(good_file) == {"problem": "test"}


def test_loaded_ticks_solve_like_the_originals(good_file: Path, ticks: list[TickQP]) -> None:
    """Physical (unscaled) ticks with α: the reference path scales and verifies them the same."""
    for original, copy in zip(ticks, load_ticks(good_file), strict=True):
        a, b = solve_reference(original, "clarabel"), solve_reference(copy, "clarabel")
        assert a.status is b.status
        np.testing.assert_array_equal(a.twist, b.twist)
        direct = qpsolvers.solve_problem(copy, solver="daqp" if "daqp" in SOLVERS else "osqp")
        assert direct.found


def test_plain_problems_round_trip(tmp_path: Path, ticks: list[TickQP]) -> None:
    """Without the TickQP extras: optional fields may be absent (None) in every problem."""
    rng = np.random.default_rng(3)
    problems = []
    for _ in range(3):
        M = rng.normal(size=(4, 4))
        problems.append(
            qpsolvers.Problem(
                M @ M.T + np.eye(4), rng.normal(size=4), A=rng.normal(size=(1, 4)), b=np.ones(1)
            )
        )
    loaded = load_ticks(save_ticks(problems, tmp_path / "plain.npz"))
    for original, copy in zip(problems, loaded, strict=True):
        assert type(copy) is qpsolvers.Problem
        for name in ("P", "q", "A", "b"):
            np.testing.assert_array_equal(getattr(copy, name), getattr(original, name))
        assert all(getattr(copy, name) is None for name in ("G", "h", "lb", "ub"))
    plain = load_ticks(save_ticks([t.problem for t in ticks], tmp_path / "ticks_plain"))
    assert all(type(p) is qpsolvers.Problem for p in plain)
    assert np.isinf(plain[0].ub[-1])  # the slack's +inf bound survives


def test_writes_are_deterministic(tmp_path: Path, ticks: list[TickQP]) -> None:
    a = save_ticks(ticks, tmp_path / "a.npz", metadata={"x": [1, 2]})
    b = save_ticks(ticks, tmp_path / "b.npz", metadata={"x": [1, 2]})
    assert a.read_bytes() == b.read_bytes()


def test_suffix_is_npz(tmp_path: Path, ticks: list[TickQP]) -> None:
    path = save_ticks(ticks, tmp_path / "sub" / "ticks.data")
    assert path == tmp_path / "sub" / "ticks.npz"
    assert path.is_file()


# ---------------------------------------------------------------------- atomicity


def test_save_leaves_no_temporary_file(tmp_path: Path, ticks: list[TickQP]) -> None:
    save_ticks(ticks, tmp_path / "ticks.npz")
    save_ticks(ticks[:2], tmp_path / "ticks.npz")  # overwrite
    assert [p.name for p in tmp_path.iterdir()] == ["ticks.npz"]
    assert len(load_ticks(tmp_path / "ticks.npz")) == 2


def test_failed_save_keeps_the_old_file(
    tmp_path: Path, ticks: list[TickQP], monkeypatch: pytest.MonkeyPatch
) -> None:
    path = save_ticks(ticks, tmp_path / "ticks.npz")
    before = path.read_bytes()
    calls = {"n": 0}
    write_array = np.lib.format.write_array

    def failing(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 3:
            raise OSError("disk full")
        return write_array(*args, **kwargs)

    monkeypatch.setattr(np.lib.format, "write_array", failing)
    with pytest.raises(OSError, match="disk full"):
        save_ticks(ticks[:1], path)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["ticks.npz"]


# ---------------------------------------------------------------------- bad input to save


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda t: [], "at least one"),
        (lambda t: t[0], "sequence"),
        (lambda t: [*t, "not a problem"], r"\[5\] must be a qpsolvers.Problem"),
        (lambda t: [t[0], t[1].problem], "mixes 1 TickQP"),
    ],
)
def test_save_rejects_bad_tick_lists(tmp_path: Path, ticks: list[TickQP], make, match) -> None:
    with pytest.raises(InvalidArgumentError, match=match):
        save_ticks(make(ticks), tmp_path / "x.npz")
    assert not list(tmp_path.iterdir())


def test_save_rejects_inconsistent_problems(tmp_path: Path) -> None:
    a = qpsolvers.Problem(np.eye(2), np.zeros(2))
    b = qpsolvers.Problem(np.eye(3), np.zeros(3))
    with pytest.raises(InvalidArgumentError, match="same shape"):
        save_ticks([a, b], tmp_path / "x.npz")
    c = qpsolvers.Problem(np.eye(2), np.zeros(2), lb=-np.ones(2))
    with pytest.raises(InvalidArgumentError, match="every tick or in none"):
        save_ticks([a, c], tmp_path / "x.npz")


def test_save_rejects_metadata_that_is_not_json(tmp_path: Path, ticks: list[TickQP]) -> None:
    with pytest.raises(InvalidArgumentError, match="JSON"):
        save_ticks(ticks, tmp_path / "x.npz", metadata={"bad": object()})
    with pytest.raises(InvalidArgumentError, match="JSON"):
        save_ticks(ticks, tmp_path / "x.npz", metadata={"nan": float("nan")})


# ---------------------------------------------------------------------- bad files


def _assert_error(path: Path, key: str, match: str) -> None:
    with pytest.raises(TickFileError, match=match) as info:
        load_ticks(path)
    assert isinstance(info.value, SafeManipError)
    assert info.value.path == str(path)
    assert info.value.key == key
    assert str(path) in str(info.value)


def test_missing_file(tmp_path: Path) -> None:
    _assert_error(tmp_path / "nope.npz", "", "no such file")


def test_not_an_npz(tmp_path: Path) -> None:
    path = tmp_path / "text.npz"
    path.write_text("P, q, G, h\n", encoding="utf-8")
    _assert_error(path, "", "not a readable .npz")


def test_single_npy_array(tmp_path: Path) -> None:
    path = tmp_path / "array.npz"
    with path.open("wb") as handle:
        np.save(handle, np.zeros(3))
    _assert_error(path, "", "single .npy")


@pytest.mark.parametrize("keep", [0.2, 0.5, 0.9, 0.999])
def test_truncated_file(good_file: Path, keep: float) -> None:
    data = good_file.read_bytes()
    good_file.write_bytes(data[: int(len(data) * keep)])
    _assert_error(good_file, "", "not a readable .npz")


def test_corrupt_member(good_file: Path) -> None:
    """A zip whose central directory is intact but whose P member is garbage."""
    corrupt = good_file.with_name("corrupt.npz")
    with zipfile.ZipFile(good_file) as src, zipfile.ZipFile(corrupt, "w") as dst:
        for info in src.infolist():
            payload = src.read(info)
            dst.writestr(info.filename, b"garbage" if info.filename == "P.npy" else payload)
    _assert_error(corrupt, "P", "not a .npy array")


def test_pickled_object_array_is_refused(good_file: Path) -> None:
    contents = _contents(good_file)
    contents["metadata"] = np.array([{"evil": True}], dtype=object)
    _assert_error(_rewrite(good_file, contents), "", "not a readable .npz")


@pytest.mark.parametrize(
    "name", ["q", "rows_upper", "lb", "wrench_rate", "alpha", "rows_A", "rows_lower", "ub"]
)
def test_missing_array(good_file: Path, name: str) -> None:
    contents = _contents(good_file)
    del contents[name]
    _assert_error(_rewrite(good_file, contents), name, "missing")


@pytest.mark.parametrize("name", ["format", "version", "kind"])
def test_missing_header(good_file: Path, name: str) -> None:
    contents = _contents(good_file)
    del contents[name]
    _assert_error(_rewrite(good_file, contents), "", "missing header")


def test_unexpected_array(good_file: Path) -> None:
    contents = _contents(good_file)
    contents["A"] = np.zeros((5, 1, 7))
    contents["b"] = np.zeros((5, 1))
    _assert_error(_rewrite(good_file, contents), "A", "unexpected")


@pytest.mark.parametrize(
    ("name", "shape"),
    [
        ("q", (5, 6)),
        ("q", (4, 7)),
        ("rows_A", (5, 7, 6)),
        ("rows_upper", (5, 6)),
        ("lb", (5,)),
        ("wrench_rate", (5, 6)),
        ("alpha", (5, 1)),
        ("pose_error", (5, 7)),
    ],
)
def test_wrong_shape(good_file: Path, name: str, shape: tuple[int, ...]) -> None:
    contents = _contents(good_file)
    contents[name] = np.zeros(shape)
    _assert_error(_rewrite(good_file, contents), name, "has shape")


def test_wrong_number_of_variables_for_a_tick(good_file: Path) -> None:
    contents = _contents(good_file)
    contents["P"] = np.zeros((5, 6, 6))
    _assert_error(_rewrite(good_file, contents), "P", "7 variables")


def test_p_not_square(good_file: Path) -> None:
    contents = _contents(good_file)
    contents["P"] = np.zeros((5, 7, 6))
    _assert_error(_rewrite(good_file, contents), "P", r"\(N, n, n\)")


def test_wrong_dtype(good_file: Path) -> None:
    contents = _contents(good_file)
    contents["rows_upper"] = contents["rows_upper"].astype(int)
    _assert_error(_rewrite(good_file, contents), "rows_upper", "floats")


@pytest.mark.parametrize(("name", "value"), [("rows_upper", np.nan), ("P", np.inf), ("lb", np.nan)])
def test_non_finite_values(good_file: Path, name: str, value: float) -> None:
    contents = _contents(good_file)
    contents[name] = contents[name].copy()
    contents[name][3].flat[0] = value
    _assert_error(_rewrite(good_file, contents), name, "tick 3")


@pytest.mark.parametrize(
    ("name", "value", "match"),
    [
        ("format", np.array("other.format"), "must be 'safe_manip.ticks'"),
        ("version", np.array(FORMAT_VERSION + 1), "unsupported version"),
        ("kind", np.array("episode"), "'tick' or 'problem'"),
        ("kind", np.array(3), "must be a string"),
    ],
)
def test_bad_header(good_file: Path, name: str, value: np.ndarray, match: str) -> None:
    contents = _contents(good_file)
    contents[name] = value
    _assert_error(_rewrite(good_file, contents), name, match)


def test_bad_metadata(good_file: Path) -> None:
    contents = _contents(good_file)
    contents["metadata"] = np.array("{not json")
    path = _rewrite(good_file, contents)
    assert len(load_ticks(path)) == 5  # the ticks themselves are fine
    with pytest.raises(TickFileError, match="not valid JSON"):
        load_metadata(path)
    contents["metadata"] = np.array("[1, 2]")
    with pytest.raises(TickFileError, match="JSON object"):
        load_metadata(_rewrite(good_file, contents))


def test_file_header_constants(good_file: Path) -> None:
    contents = _contents(good_file)
    assert str(contents["format"]) == FORMAT
    assert int(contents["version"]) == FORMAT_VERSION
    assert str(contents["kind"]) == "tick"


# ---------------------------------------------------------------------- the shipped dataset


def test_shipped_dataset_is_valid() -> None:
    """data/ticks holds one valid, small recording per shipped problem (scripts/record_ticks.py)."""
    problems = sorted(p.stem for p in (ROOT / "problems").glob("*.toml"))
    files = sorted((ROOT / "data" / "ticks").glob("*.npz"))
    assert [f.stem for f in files] == problems, "regenerate: python scripts/record_ticks.py"
    assert sum(f.stat().st_size for f in files) < 3e6  # 8 problems × ~270 kB
    for path in files:
        ticks = load_ticks(path)
        meta = load_metadata(path)
        assert meta["problem"] == path.stem
        assert meta["generator"] == "scripts/record_ticks.py"
        assert len(ticks) == len(meta["qp_index"]) <= meta["qp_ticks"]
        assert all(isinstance(t, TickQP) for t in ticks)


def test_version_1_tick_files_still_load(good_file: Path) -> None:
    """Version 1 stored a TickQP's rows one-sided (G, h): such a file loads as rows with lower
    bound −inf, and the tick's one-sided form is the stored one."""
    contents = _contents(good_file)
    ticks = load_ticks(good_file)
    G = np.stack([t.G for t in ticks])
    h = np.stack([t.h for t in ticks])
    for name in ("rows_A", "rows_lower", "rows_upper"):
        del contents[name]
    contents.update(G=G, h=h, version=np.array(1))
    old = load_ticks(_rewrite(good_file, contents))
    for tick, original in zip(old, ticks, strict=True):
        assert isinstance(tick, TickQP)
        assert np.all(tick.rows.lower == -np.inf)
        np.testing.assert_array_equal(tick.G, original.G)
        np.testing.assert_array_equal(tick.h, original.h)
        x = solve_reference(original).twist
        assert tick.safe_scale(x) == pytest.approx(original.safe_scale(x), abs=1e-12)


def test_rows_with_infinite_bounds_round_trip(tmp_path: Path, ticks: list[TickQP]) -> None:
    """A row that cannot bind has ±inf bounds; the file keeps them and G, h leave it out."""
    tick = ticks[0]
    A, lower, upper = tick.rows
    free = TickQP(
        tick.P,
        tick.q,
        Rows(np.vstack([A, np.ones((1, 7))]), np.append(lower, -np.inf), np.append(upper, np.inf)),
        tick.lb,
        tick.ub,
        **{name: getattr(tick, name) for name in EXTRAS},
    )
    (loaded,) = load_ticks(save_ticks([free], tmp_path / "free.npz"))
    np.testing.assert_array_equal(loaded.rows.upper, free.rows.upper)
    assert loaded.G.shape == tick.G.shape  # the free row is not a one-sided row
