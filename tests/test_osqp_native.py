"""OSQP's C API called from compiled code (safe_manip.planning.osqp_native) against ``osqp.OSQP``:
the same sequence of set-up and warm-started updates gives the same answers bit for bit, on the
tick's own QPs and on random ones."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import safe_manip as sm
from safe_manip.planning import osqp_native
from safe_manip.planning.parts import Rows
from safe_manip.planning.solvers import OSQP_SETTINGS, OsqpWorkspace, SolveStatus, scaled_qp

osqp = pytest.importorskip("osqp")
pytestmark = pytest.mark.skipif(
    not osqp_native.AVAILABLE, reason="this osqp's C structs are not mirrored"
)

PROBLEMS = Path(__file__).resolve().parent.parent / "problems"
N_VARS = 7


class _Pair:
    """A native solver and an ``osqp.OSQP`` fed the same calls, as ``OsqpWorkspace`` makes them."""

    def __init__(self, n: int, m: int, options: dict) -> None:
        self.native = osqp_native.NativeOsqp(n, m, options)
        self.options = options
        self.python = None
        self.rows = np.repeat(np.arange(n), np.diff(self.native.P_pointers))
        self.last_Px = None

    def solve(self, P, q, A, lower, upper):
        """(native: status, polish, iterations, x, y), (the same from osqp.OSQP)."""
        nat = self.native
        Px = np.ascontiguousarray(P[nat.P_indices, self.rows])
        Ax = np.ascontiguousarray(A.ravel(order="F"))
        inputs = [a.copy() for a in (Px, Ax, q, lower, upper)]
        if self.python is None:
            assert (
                osqp_native.setup(
                    nat.handle, nat.csc, nat.settings, Px, Ax, q, lower, upper, nat.bounds
                )
                == 0
            )
            update = 0
            P_csc, A_csc = nat.pattern()
            P_csc.data[:] = Px
            A_csc.data[:] = Ax
            self.python = osqp.OSQP()
            self.python.setup(P_csc, q, A_csc, lower, upper, **self.options)
        elif np.array_equal(Px, self.last_Px):
            update = 1
            self.python.update(q=q, l=lower, u=upper, Ax=Ax)
        else:
            update = 2
            self.python.update(q=q, l=lower, u=upper, Px=Px, Ax=Ax)
        self.last_Px = Px
        status, polish, iterations, seconds = osqp_native.solve(
            nat.handle, update, Px, Ax, q, lower, upper, nat.bounds, nat.x, nat.y, nat.info
        )
        for before, after in zip(inputs, (Px, Ax, q, lower, upper), strict=True):
            np.testing.assert_array_equal(before, after)
        assert seconds >= 0.0
        result = self.python.solve(raise_error=False)
        info = result.info
        assert nat.status == str(info.status)
        assert nat.info[0]["obj_val"] == info.obj_val or (
            np.isnan(info.obj_val) and np.isnan(nat.info[0]["obj_val"])
        )
        return (status, polish, iterations, nat.x.copy(), nat.y.copy()), (
            int(info.status_val),
            int(info.status_polish),
            int(info.iter),
            np.asarray(result.x),
            np.asarray(result.y),
        )


def _assert_same(native, python) -> None:
    assert native[:3] == python[:3]
    np.testing.assert_array_equal(native[3], python[3])
    np.testing.assert_array_equal(native[4], python[4])


def test_equal_to_osqp_on_the_tick_qps() -> None:
    """Every tick QP of a goal-B run (the limit active for most of it), as OsqpWorkspace hands it
    to OSQP — in y = D x, the bounds as identity rows, warm-started from tick to tick: the same
    status, polishing, iterations, x and y, bit for bit."""
    problem = sm.load_problem(PROBLEMS / "triangle_goal_b.toml")
    episode = sm.simulate(problem, record_qp=True)
    assert len(episode.qp) > 500
    options = {k: v for k, v in OSQP_SETTINGS.items()}
    pair: _Pair | None = None
    polished = P_updates = 0
    for tick in episode.qp:
        p = scaled_qp(tick)
        m = p.A.shape[0] + N_VARS
        if pair is None or pair.native.m != m:
            pair = _Pair(N_VARS, m, options)
        A = np.vstack([p.A, np.eye(N_VARS)])
        lower = np.concatenate([p.lower, p.lb])
        upper = np.concatenate([p.upper, p.ub])
        before = pair.last_Px
        native, python = pair.solve(p.P, p.q, A, lower, upper)
        _assert_same(native, python)
        polished += native[1] == 1
        P_updates += before is not None and not np.array_equal(before, pair.last_Px)
    assert polished > 0.9 * len(episode.qp)
    assert P_updates > 100  # the comparison covers updates of P as well as of q, l, u, A


@settings(max_examples=100, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 8),
    m=st.integers(1, 12),
    contradict=st.booleans(),
    ticks=st.integers(1, 4),
)
def test_equal_to_osqp_on_random_qps(
    seed: int, n: int, m: int, contradict: bool, ticks: int
) -> None:
    """Random strictly convex QPs, set up then updated a few times (P changed or not), feasible
    or not (two rows a and −a with bounds that exclude each other): the same every time."""
    rng = np.random.default_rng(seed)
    pair = _Pair(n, m, {"eps_abs": 1e-6, "eps_rel": 1e-6, "polishing": True, "verbose": False})
    M = rng.normal(size=(n, n))
    for k in range(ticks):
        if k == 0 or rng.random() < 0.5:
            M = rng.normal(size=(n, n))
        P = M @ M.T + 0.1 * np.eye(n)
        A = rng.normal(size=(m, n))
        centre = rng.normal(size=m)
        lower, upper = centre - rng.uniform(0.0, 1.0, m), centre + rng.uniform(0.0, 1.0, m)
        upper[rng.random(m) < 0.2] = np.inf
        if contradict and m >= 2:  # a x >= 1 and -a x >= 1
            A[1] = -A[0]
            lower[:2], upper[:2] = 1.0, np.inf
        native, python = pair.solve(P, rng.normal(size=n), A, lower, upper)
        _assert_same(native, python)
        if contradict and m >= 2:
            assert native[0] in (3, 4)  # primal infeasible (inaccurate)


def test_unsupported_versions_are_not_mirrored(monkeypatch: pytest.MonkeyPatch) -> None:
    """Another osqp release, another C library version, or 64-bit integers: not called."""
    assert osqp_native._library() is not None
    monkeypatch.setattr(osqp_native.importlib.metadata, "version", lambda name: "1.2.0")
    assert osqp_native._library() is None
    monkeypatch.undo()
    monkeypatch.setattr(osqp_native, "C_VERSIONS", ("1.1.0",))
    assert osqp_native._library() is None
    monkeypatch.undo()
    import osqp.ext_builtin as ext

    monkeypatch.setattr(ext, "OSQP_USE_LONG", 1, raising=False)
    assert osqp_native._library() is None


def test_a_mirror_that_does_not_fit_the_defaults_is_refused(monkeypatch) -> None:
    """The settings struct is checked against the extension's own defaults at import."""
    fields = list(osqp_native._Settings._fields_)
    shifted = [fields[0], ("extra", osqp_native.ctypes.c_int), *fields[1:]]

    class Shifted(osqp_native.ctypes.Structure):
        _fields_ = shifted

    monkeypatch.setattr(osqp_native, "_Settings", Shifted)
    assert osqp_native._library() is None


def _problem(n: int = 3, m: int = 2):
    rng = np.random.default_rng(5)
    nat = osqp_native.NativeOsqp(n, m, {"verbose": False})
    Px = np.ones(n * (n + 1) // 2)
    Px[[0, 2, 5]] = 4.0  # (a diagonally dominant P)
    Ax = rng.normal(size=n * m)
    return nat, Px, Ax, rng.normal(size=n), -np.ones(m), np.ones(m)


def test_arrays_that_do_not_fit_are_not_handed_to_c() -> None:
    """Values for another pattern, bounds for other rows, buffers too small, a strided array:
    OSQP is not called (its C code would read or write past them), the code says so."""
    nat, Px, Ax, q, lower, upper = _problem()
    args = (nat.handle, nat.csc, nat.settings)
    assert osqp_native.setup(*args, Px[:-1], Ax, q, lower, upper, nat.bounds) == osqp_native.MISFIT
    assert osqp_native.setup(*args, Px, Ax, q, lower[:1], upper, nat.bounds) == osqp_native.MISFIT
    assert nat.handle[osqp_native.H_SOLVER] == 0
    strided = np.repeat(Ax, 2)[::2]
    assert osqp_native.setup(*args, Px, strided, q, lower, upper, nat.bounds) == osqp_native.MISFIT
    misfit = osqp_native.MISFIT
    # not set up yet
    answer = osqp_native.solve(
        nat.handle, 1, Px, Ax, q, lower, upper, nat.bounds, nat.x, nat.y, nat.info
    )
    assert answer[0] == osqp_native.NOT_SET_UP
    assert osqp_native.setup(*args, Px, Ax, q, lower, upper, nat.bounds) == 0
    for x, y, P_values in ((nat.x[:2], nat.y, Px), (nat.x, nat.y[:1], Px), (nat.x, nat.y, Px[:3])):
        answer = osqp_native.solve(
            nat.handle, 2, P_values, Ax, q, lower, upper, nat.bounds, x, y, nat.info
        )
        assert answer[0] == misfit
    answer = osqp_native.solve(
        nat.handle, 2, Px, Ax, q, lower, upper, nat.bounds, nat.x, nat.y, nat.info
    )
    assert answer[0] == 1  # solved


def test_a_failed_update_is_an_error_not_a_stale_solve() -> None:
    """l > u: osqp_update_data_vec refuses it; the code comes back (osqp.OSQP.update would
    ignore it and solve the previous data)."""
    nat, Px, Ax, q, lower, upper = _problem()
    assert (
        osqp_native.setup(nat.handle, nat.csc, nat.settings, Px, Ax, q, lower, upper, nat.bounds)
        == 0
    )
    status, code, _, _ = osqp_native.solve(
        nat.handle, 1, Px, Ax, q, upper, lower, nat.bounds, nat.x, nat.y, nat.info
    )
    assert status == osqp_native.C_ERROR
    assert code != 0


def test_setup_refuses_what_osqp_refuses_and_frees_the_solver() -> None:
    nat, Px, Ax, q, lower, upper = _problem()
    args = (nat.handle, nat.csc, nat.settings)
    assert osqp_native.setup(*args, Px, Ax, q, upper, lower, nat.bounds) != 0  # l > u
    assert nat.handle[osqp_native.H_SOLVER] == 0
    assert osqp_native.setup(*args, Px, Ax, q, lower, upper, nat.bounds) == 0
    assert nat.handle[osqp_native.H_SOLVER] != 0
    assert osqp_native.setup(*args, Px, Ax, q, lower, upper, nat.bounds) == 0  # the old one freed
    assert nat.handle[osqp_native.H_SETUPS] == 2
    nat.close()
    assert nat.handle[osqp_native.H_SOLVER] == 0
    nat.close()  # (twice is harmless)


def test_unknown_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="solver_type"):
        osqp_native.NativeOsqp(3, 2, {"solver_type": "indirect"})


def test_rho_is_applied_as_osqp_applies_it() -> None:
    """osqp.OSQP.setup(rho=…) sets it and then calls osqp_update_rho: so does setup()."""
    rng = np.random.default_rng(2)
    pair = _Pair(4, 5, {"rho": 1.0, "eps_abs": 1e-6, "eps_rel": 1e-6, "verbose": False})
    for _ in range(3):
        M = rng.normal(size=(4, 4))
        native, python = pair.solve(
            M @ M.T + np.eye(4),
            rng.normal(size=4),
            rng.normal(size=(5, 4)),
            -np.ones(5),
            np.ones(5),
        )
        _assert_same(native, python)


# ---------------------------------------------------------------------------- the workspace

_EPISODE: dict[str, sm.Episode] = {}


def _goal_b_ticks() -> list:
    if "b" not in _EPISODE:
        problem = sm.load_problem(PROBLEMS / "triangle_goal_b.toml")
        _EPISODE["b"] = sm.simulate(problem, record_qp=True)
    return list(_EPISODE["b"].qp)


def _same_outcomes(ticks, options=None) -> tuple[int, int, set]:
    """Both workspaces over ``ticks``: every outcome equal; (ticks, cold retries, messages)."""
    native = OsqpWorkspace(options)
    python = OsqpWorkspace(options, native=False)
    assert native.is_native
    assert not python.is_native
    retries = 0
    messages = set()
    for k, tick in enumerate(ticks):
        before = native.native.handle[osqp_native.H_SETUPS] if native.native is not None else 0
        a, b = native.solve(tick), python.solve(tick)
        assert a.status is b.status, k
        np.testing.assert_array_equal(a.twist, b.twist)
        assert a.slack == b.slack, k
        assert a.limit_active == b.limit_active, k
        assert a.message == b.message, k
        assert native.polished == python.polished, k
        after = native.native.handle[osqp_native.H_SETUPS]
        retries += after - before > (1 if before == 0 else 0)
        messages.add(a.message)
    return len(ticks), retries, messages


def test_the_native_workspace_is_the_python_workspace() -> None:
    """OsqpWorkspace on its own C solver answers every tick of a goal-B run as OsqpWorkspace
    on osqp.OSQP does: the same twist, slack, status, message, polishing."""
    ticks, _, messages = _same_outcomes(_goal_b_ticks())
    assert ticks > 500
    assert "" in messages


def test_the_native_workspace_retries_cold_as_the_python_one() -> None:
    """With too few iterations for some warm starts (max_iter 200, OSQP's own ρ schedule, with
    which the cold solves converge within it), the failed and unpolished solves are retried
    cold, set up afresh — with the same outcomes and messages."""
    options = {"max_iter": 200, "rho": 0.1, "adaptive_rho_interval": 50}
    _, retries, messages = _same_outcomes(_goal_b_ticks()[:1500], options)
    assert retries > 20
    assert any(m.startswith("warm start failed") for m in messages)


def test_the_native_workspace_sets_up_afresh_when_the_rows_change() -> None:
    """Ticks with another number of rows (here the joint-limit rows left out on every third)."""
    ticks = []
    for k, tick in enumerate(_goal_b_ticks()[:600]):
        if k % 3 == 2:
            tick = copy.copy(tick)
            A, lower, upper = tick.rows
            tick.rows = Rows(A[:-2], lower[:-2], upper[:-2])
        ticks.append(tick)
    native = OsqpWorkspace()
    count, _, _ = _same_outcomes(ticks)
    for tick in ticks[:6]:
        native.solve(tick)
    assert native.native.handle[osqp_native.H_SETUPS] >= 1
    assert count == 600


def test_settings_the_c_struct_lacks_use_osqp_from_python() -> None:
    workspace = OsqpWorkspace({"solver_type": "direct"})
    assert not workspace.is_native
    tick = _goal_b_ticks()[700]
    assert workspace.solve(tick).status is SolveStatus.OPTIMAL


@pytest.mark.parametrize(
    ("status", "answer"),
    [("solved", True), ("unsolved", False), ("solved inaccurate", False), ("", False)],
)
def test_only_solved_is_an_answer(status: str, answer: bool) -> None:
    """OSQP's "unsolved" and "solved inaccurate" contain "solved": neither is an answer, in
    the compiled tick's test of the C status nor in the workspace's."""
    from safe_manip import fused

    text = np.zeros(32, dtype=np.uint8)
    text[: len(status)] = np.frombuffer(status.encode(), dtype=np.uint8)
    assert fused._is(text, fused._SOLVED) is answer
    workspace = OsqpWorkspace()
    tick = _goal_b_ticks()[700]
    outcome = workspace._conclude(tick, status, 1, np.zeros(N_VARS), 0.0)
    assert (outcome.status is not SolveStatus.FAILED) is answer
    if not answer:
        assert outcome.message == f"osqp status: {status}"
