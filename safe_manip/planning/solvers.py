"""Solving the tick QP: the qpsolvers reference path, the persistent OSQP fast path, fallbacks.

Every answer is verified before use: finite, inside the bounds, satisfying Gx <= h to
:data:`FEASIBILITY_TOL`, and needing no more wrench-limit slack than standing still. A
doubtful answer is shrunk towards zero until it is feasible; a non-finite one, or a solver that
fails, makes the tick hold still. The outcome says which.
"""

from __future__ import annotations

import enum
import time
import warnings
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import qpsolvers
import scipy.sparse as sp
from qpsolvers.warnings import SparseConversionWarning

from ..exceptions import InvalidArgumentError
from .qp import N_TWIST, N_VARS, TickQP

try:  # OSQP is a runtime dependency, but keep the failure actionable.
    import osqp as _osqp
except ImportError:  # pragma: no cover
    _osqp = None

try:  # DAQP (a dual active-set solver) is optional: pip install daqp
    import daqp as _daqp
except ImportError:  # pragma: no cover - optional
    _daqp = None

#: Constraint violation [N or m/s] tolerated after a solve before the answer is shrunk.
FEASIBILITY_TOL = 1e-6

#: OSQP settings. The defaults (1e-3) let a constraint be violated by ~1e-3. Here ADMM stops at
#: 1e-5 and solution polishing (an equality-constrained solve on the detected active set) makes
#: the answer exact to ~1e-10 whenever it succeeds; every answer is verified to 1e-6 anyway, and
#: an unpolished one is re-solved cold. (At 1e-6 the online estimate's changing K̂ cost ~900
#: ADMM iterations per tick on the goal-B replay; at 1e-5, ~275, with the same answers.)
OSQP_SETTINGS: dict[str, Any] = {
    "eps_abs": 1e-5,
    "eps_rel": 1e-5,
    "polishing": True,
    "max_iter": 4000,
    "verbose": False,
}

#: Per-backend settings for the reference path (anything not named: the backend's defaults).
REFERENCE_SETTINGS: dict[str, dict[str, Any]] = {
    # Cold starts need more ADMM iterations near a degenerate active set than warm ones.
    "osqp": {**{k: v for k, v in OSQP_SETTINGS.items() if k != "verbose"}, "max_iter": 50000},
    "scs": {"eps_abs": 1e-7, "eps_rel": 1e-7},
    # Interior point: at the default 1e-8 gap an active bound is approached only to ~1e-5.
    "clarabel": {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10},
    # At its defaults ProxQP fails the 1e-6 feasibility check on ~20 % of recorded ticks.
    "proxqp": {"eps_abs": 1e-9, "eps_rel": 0.0},
    # HiGHS' QP solver can cycle (ERGO-Code/HiGHS #1583, #2489): bound its time [s].
    "highs": {"time_limit": 0.1},
}


class SolveStatus(enum.Enum):
    """What the solve stage did."""

    OPTIMAL = "optimal"  #: the solver's answer, verified feasible
    SHRUNK = "shrunk"  #: the answer was infeasible by more than the tolerance and was scaled
    FAILED = "failed"  #: no usable answer: hold still


@dataclass
class SolveOutcome:
    """Result of the solve stage of one tick.

    Attributes:
        twist: ξ to command (6,) [m/s, rad/s]; zeros when the tick holds still.
        slack: wrench-limit slack s [N] (> 0 while recovering above the limit).
        status: :class:`SolveStatus`.
        solve_time: wall time of the solver call [s].
        limit_active: the wrench-limit row is (numerically) active.
        message: why a fallback was taken, else empty.
    """

    twist: np.ndarray
    slack: float
    status: SolveStatus
    solve_time: float
    limit_active: bool
    message: str = ""


def constraint_violation(tick: TickQP, x: np.ndarray) -> float:
    """Largest violation of Gx <= h and lb <= x <= ub (0 if feasible)."""
    # ndarray.max rather than np.max: the same reduction without the dispatch (~1 µs each).
    rows = float((tick.G @ x - tick.h).max())
    lower = float((tick.lb - x).max())
    upper = float((x[:N_TWIST] - tick.ub[:N_TWIST]).max())
    return max(0.0, rows, lower, upper)


def _finish(tick: TickQP, x: np.ndarray | None, solve_time: float, why: str) -> SolveOutcome:
    """Verify a solver answer and apply the fallback chain."""
    if x is None or x.shape != (N_VARS,) or not np.isfinite(x).all():
        return SolveOutcome(
            np.zeros(N_TWIST),
            tick.required_slack(np.zeros(N_TWIST)),
            SolveStatus.FAILED,
            solve_time,
            False,
            why or "solver returned no finite solution",
        )
    twist = x[:N_TWIST].copy()
    violation = constraint_violation(tick, x)
    # The least slack a tick needs is what standing still needs (ξ = 0 is feasible): an answer
    # that needs more asks for more wrench than standing still, whatever slack it reports.
    excess = tick.required_slack(twist) - tick.required_slack(np.zeros(N_TWIST))
    if violation <= FEASIBILITY_TOL and excess <= FEASIBILITY_TOL:
        slack = max(float(x[N_TWIST]), tick.required_slack(twist))
        active = abs(float(tick.limit_row @ twist) - slack - tick.gamma * tick.limit_value) < 1e-6
        return SolveOutcome(twist, slack, SolveStatus.OPTIMAL, solve_time, active)
    scale = tick.safe_scale(twist)
    shrunk = scale * twist
    why = (
        f"answer violated constraints by {violation:.3g}"
        if violation > FEASIBILITY_TOL
        else f"answer needs {excess:.3g} N more slack than standing still"
    )
    return SolveOutcome(
        shrunk,
        tick.required_slack(shrunk),
        SolveStatus.SHRUNK if scale > 0.0 else SolveStatus.FAILED,
        solve_time,
        True,
        f"{why}; scaled by {scale:.3g}",
    )


def variable_scale(tick: TickQP) -> np.ndarray:
    """D = diag(1, 1, 1, α, α, α, 1) (7,): the solvers work on y = D x.

    In y the rotational twist is an equivalent linear speed α·ω, so the task Hessian is ~2I
    instead of diag(2, 2, 2, 2α², 2α², 2α²) (α ~ 0.02–0.1 m): first-order solvers such as
    OSQP converge in tens of iterations instead of thousands, and every backend sees the same,
    better conditioned problem. Answers are mapped back to x = D⁻¹ y.
    """
    d = np.ones(N_VARS)
    d[3:N_TWIST] = tick.alpha
    return d


class ScaledQP(NamedTuple):
    """The tick QP in y = D x (arrays as in ``qpsolvers.Problem``) and the scale d (7,)."""

    P: np.ndarray
    q: np.ndarray
    G: np.ndarray
    h: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    d: np.ndarray


def scaled_qp(tick: TickQP) -> ScaledQP:
    """The tick QP in the scaled variable y = D x (see :func:`variable_scale`)."""
    d = variable_scale(tick)
    inv = 1.0 / d
    return ScaledQP(
        tick.P * (inv[:, None] * inv),  # np.outer(inv, inv)
        tick.q * inv,
        tick.G * inv,
        tick.h,
        tick.lb * d,
        tick.ub * d,
        d,
    )


def solve_reference(tick: TickQP, solver: str = "osqp", **settings: Any) -> SolveOutcome:
    """Solve ``tick`` through ``qpsolvers.solve_problem`` with backend ``solver``.

    Args:
        tick: the tick's QP.
        solver: any installed qpsolvers backend (``qpsolvers.available_solvers``).
        settings: passed to the backend; defaults from :data:`REFERENCE_SETTINGS`.

    Raises:
        InvalidArgumentError: if ``solver`` is not installed.
    """
    if solver not in qpsolvers.available_solvers:
        raise InvalidArgumentError(
            "solver",
            f"{solver!r} is not an installed qpsolvers backend; installed: "
            f"{sorted(qpsolvers.available_solvers)} (pip install qpsolvers[{solver}])",
        )
    options = {**REFERENCE_SETTINGS.get(solver, {}), **settings}
    start = time.perf_counter()
    try:
        with warnings.catch_warnings():
            # qpsolvers converts the dense matrices to CSC for sparse backends: expected here.
            warnings.simplefilter("ignore", SparseConversionWarning)
            warnings.simplefilter("ignore", PendingDeprecationWarning)  # osqp's raise_error
            scaled = scaled_qp(tick)
            problem = qpsolvers.Problem(*scaled[:4], lb=scaled.lb, ub=scaled.ub)
            solution = qpsolvers.solve_problem(problem, solver=solver, **options)
    except Exception as exc:  # a backend crash must not reach the control loop
        return _finish(tick, None, time.perf_counter() - start, f"{solver} raised {exc!r}")
    elapsed = time.perf_counter() - start
    x = solution.x / scaled.d if solution.found and solution.x is not None else None
    return _finish(tick, x, elapsed, "" if solution.found else f"{solver} found no solution")


def _compiled(solver: Any) -> Any:
    """The compiled solver inside an ``osqp.OSQP`` (osqp 1.x keeps it as ``_solver``), or None.

    ``osqp.OSQP.update`` and ``solve`` wrap it in per-call bookkeeping (constants looked up by
    name, a namespace copy of every info field, a cache for derivatives) that costs ~20 µs per
    tick, as much as the ADMM iterations of an easy tick. The workspace makes the same calls on
    the compiled solver directly, with the same arguments, when it exposes them; otherwise it
    goes through the public wrapper.
    """
    ext = getattr(solver, "_solver", None)
    calls = ("update_data_vec", "update_data_mat", "solve")
    if ext is None or not all(callable(getattr(ext, name, None)) for name in calls):
        return None
    if not (hasattr(ext, "info") and hasattr(ext, "solution")):
        return None
    return ext


def _dense_csc(shape: tuple[int, int], upper: bool = False) -> sp.csc_matrix:
    """A CSC matrix whose pattern holds every entry (or the upper triangle), data zeros.

    OSQP's ``update(Px=, Ax=)`` keeps the sparsity pattern of ``setup``; a dense pattern means
    an entry of K̂ that happens to be zero at setup can still change later.
    """
    rows, cols = shape
    indices: list[int] = []
    indptr = [0]
    for j in range(cols):
        column = range(j + 1) if upper else range(rows)
        indices.extend(column)
        indptr.append(len(indices))
    data = np.zeros(len(indices))
    return sp.csc_matrix((data, np.array(indices), np.array(indptr)), shape=shape)


class OsqpWorkspace:
    """Persistent OSQP workspace for the tick QP: set up once, updated every tick.

    The problem is sent to OSQP as l <= Ax <= u with A = [a, −1; Γ₆K̂dt, 0; I] (the
    wrench-limit row, the two-sided trust region, the bounds), on dense sparsity patterns so
    that ``update`` always applies. Each solve warm-starts from the previous one.
    """

    def __init__(self, settings: dict[str, Any] | None = None) -> None:
        if _osqp is None:  # pragma: no cover
            raise InvalidArgumentError("solver", "osqp is not installed (pip install osqp)")
        self.settings = {**OSQP_SETTINGS, **(settings or {})}
        self._solver: Any = None
        n_rows = 1 + N_TWIST + N_VARS
        self._P = _dense_csc((N_VARS, N_VARS), upper=True)
        self._A = _dense_csc((n_rows, N_VARS))
        self._P_rows, self._P_cols = self._pattern(self._P)
        self._l = np.zeros(n_rows)
        self._u = np.zeros(n_rows)
        self._q = np.zeros(N_VARS)
        self._scale = np.ones(N_VARS)
        self._A_dense = np.zeros((n_rows, N_VARS))
        self._A_dense[1 + N_TWIST :] = np.eye(N_VARS)
        self._last_Px: np.ndarray | None = None
        self._compiled: Any = None  # see _compiled
        self._infinity = np.inf  # OSQP_INFTY, read at setup
        self.polished = True  # whether the last answer was polished (exact on its active set)

    @staticmethod
    def _pattern(matrix: sp.csc_matrix) -> tuple[np.ndarray, np.ndarray]:
        cols = np.repeat(np.arange(matrix.shape[1]), np.diff(matrix.indptr))
        return matrix.indices.copy(), cols

    def _fill(self, tick: TickQP) -> tuple[np.ndarray, np.ndarray]:
        """Values of P and A (in pattern order), q, l, u for OSQP, in y = D x."""
        p = scaled_qp(tick)
        self._scale = p.d
        self._q = p.q
        A = self._A_dense
        A[: 1 + N_TWIST] = p.G[: 1 + N_TWIST]
        self._l[0] = -np.inf
        self._u[0] = p.h[0]
        self._u[1 : 1 + N_TWIST] = p.h[1 : 1 + N_TWIST]
        self._l[1 : 1 + N_TWIST] = -p.h[1 + N_TWIST :]
        self._l[1 + N_TWIST :] = p.lb
        self._u[1 + N_TWIST :] = p.ub
        # Dense column-major patterns: the CSC data of A is A in Fortran order.
        return p.P[self._P_rows, self._P_cols], A.ravel(order="F")

    def solve(self, tick: TickQP) -> SolveOutcome:
        """Update the workspace with ``tick`` and solve it (warm-started).

        If the warm-started solve does not converge or its polishing fails (ADMM can stall near
        a degenerate active set when it starts from the previous tick's iterate; unpolished, the
        twist is only accurate to ~eps/‖P‖), the workspace is set up afresh and the tick solved
        once more, cold, before the fallbacks of :func:`_finish` apply.
        """
        outcome = self._solve(tick)
        if (outcome.status is SolveStatus.FAILED or not self.polished) and self._solver is not None:
            self._solver = None
            retry = self._solve(tick)
            retry.solve_time += outcome.solve_time
            retry.message = retry.message or f"warm start failed ({outcome.message}); solved cold"
            return retry
        return outcome

    def _update(self, q: np.ndarray, Px: np.ndarray | None, Ax: np.ndarray) -> None:
        """New q, l, u and matrix values (P only if given), as ``osqp.OSQP.update`` sends them."""
        if self._compiled is None:
            if Px is None:
                self._solver.update(q=q, l=self._l, u=self._u, Ax=Ax)
            else:
                self._solver.update(q=q, l=self._l, u=self._u, Px=Px, Ax=Ax)
            return
        # osqp.OSQP.update clips the bounds to ±OSQP_INFTY, then makes these two calls.
        lower = np.maximum(self._l, -self._infinity)
        upper = np.minimum(self._u, self._infinity)
        self._compiled.update_data_vec(q=q, l=lower, u=upper)
        self._compiled.update_data_mat(P_x=Px, P_i=None, A_x=Ax, A_i=None)

    def _solve(self, tick: TickQP) -> SolveOutcome:
        Px, Ax = self._fill(tick)
        q = self._q
        start = time.perf_counter()
        try:
            if self._solver is None:
                self._P.data[:] = Px
                self._A.data[:] = Ax
                self._solver = _osqp.OSQP()
                self._solver.setup(self._P, q, self._A, self._l, self._u, **self.settings)
                self._compiled = _compiled(self._solver)
                self._infinity = float(self._solver.constant("OSQP_INFTY"))
            else:
                same_P = self._last_Px is not None and np.array_equal(Px, self._last_Px)
                self._update(q, Px=None if same_P else Px, Ax=Ax)
            self._last_Px = Px
            if self._compiled is not None:
                self._compiled.solve()
                info, x = self._compiled.info, self._compiled.solution.x
            else:
                result = self._solver.solve(raise_error=False)
                info, x = result.info, result.x
        except Exception as exc:  # never let a backend error reach the control loop
            self._solver = None  # rebuild next tick
            self._last_Px = None
            return _finish(tick, None, time.perf_counter() - start, f"osqp raised {exc!r}")
        elapsed = time.perf_counter() - start
        status = str(info.status)
        if "solved" not in status or "inaccurate" in status:
            return _finish(tick, None, elapsed, f"osqp status: {status}")
        outcome = _finish(tick, np.asarray(x, dtype=float) / self._scale, elapsed, "")
        self.polished = info.status_polish == 1
        if not self.polished:
            outcome.message = outcome.message or "osqp: polishing failed, ADMM answer used"
        return outcome


class DaqpWorkspace:
    """The tick QP solved exactly by DAQP's dual active-set method, called directly.

    ``ControllerConfig(solver="daqp")`` with ``fast_path``: on this 7-variable QP an
    active-set solve is exact and takes a bounded number of iterations, where ADMM needs
    hundreds at the wrench limit's degenerate active set (solve ~11 µs against OSQP's ~135 µs
    on the goal-B replay, the same twists to 1e-15). The same variable scaling and the same
    verification and fallbacks as :class:`OsqpWorkspace` apply. Simple bounds go to DAQP as
    such; of the two-sided trust region only one side is a row, with both bounds.

    Raises:
        InvalidArgumentError: if daqp is not installed.
    """

    def __init__(self, **settings: Any) -> None:
        if _daqp is None:  # pragma: no cover - optional dependency
            raise InvalidArgumentError("solver", "daqp is not installed (pip install daqp)")
        self.settings = settings

    def solve(self, tick: TickQP) -> SolveOutcome:
        p = scaled_qp(tick)
        rows = np.ascontiguousarray(p.G[: 1 + N_TWIST])  # the limit row, Γ₆K̂dt (upper side)
        upper = np.concatenate([p.ub, p.h[: 1 + N_TWIST]])
        lower = np.concatenate([p.lb, [-np.inf], -p.h[1 + N_TWIST :]])
        np.clip(upper, -1e30, 1e30, out=upper)  # DAQP takes ±1e30 as "no bound"
        np.clip(lower, -1e30, 1e30, out=lower)
        start = time.perf_counter()
        try:
            x, _, flag, _ = _daqp.solve(p.P, p.q, rows, upper, lower, **self.settings)
        except Exception as exc:  # never let a backend error reach the control loop
            return _finish(tick, None, time.perf_counter() - start, f"daqp raised {exc!r}")
        elapsed = time.perf_counter() - start
        if flag < 1:
            return _finish(tick, None, elapsed, f"daqp exit flag {flag}")
        return _finish(tick, np.asarray(x, dtype=float) / p.d, elapsed, "")
