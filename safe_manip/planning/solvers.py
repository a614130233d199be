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
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np
import qpsolvers
import scipy.sparse as sp
from qpsolvers.warnings import SparseConversionWarning

from .. import kernels
from ..exceptions import InvalidArgumentError
from . import osqp_native
from .qp import N_TWIST, N_VARS, TickQP, one_sided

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
#: 1e-6 and solution polishing (an equality-constrained solve on the detected active set) makes
#: the answer exact to ~1e-10 whenever it succeeds; every answer is verified to 1e-6 anyway, and
#: an unpolished one is re-solved cold. OSQP's own Ruiz equilibration is off (``scaling = 0``):
#: the variable scaling D (:func:`variable_scale`) already makes the task Hessian ~2I, and on
#: top of it the equilibration of the trust-region and limit rows (entries ~K̂·dt) slowed ADMM
#: at the limit's degenerate active set. Measured on 2000 goal-B replay ticks against DAQP:
#: scaling 10 (OSQP's default) with 1e-5: 8 failed solves, 4 answers off by > 1e-6, ~4.3× the
#: time; scaling 0 with 1e-6: none failed, none off by > 1e-6, every answer polished. ADMM's
#: step ρ starts at 1 rather than 0.1 and adapts every 200 iterations rather than every 50
#: (OSQP's defaults): on goal B's 3,728 warm-started tick QPs OSQP's own time falls from a
#: median 140 to 95 µs (p95 299 → 163); in the closed loop of every shipped problem the
#: trajectories are bit for bit the same (the polish solves the same active sets exactly); in the
#: 1000-trial campaign the solves that fail (the tick holds still) fall from 11,363 to 5,449
#: ticks (DAQP's exact solve: 5,367), and the largest wrench is DAQP's 0.980 w_max (trial 223)
#: rather than 0.9797; every other summary figure is unchanged.
OSQP_SETTINGS: dict[str, Any] = {
    "eps_abs": 1e-6,
    "eps_rel": 1e-6,
    "scaling": 0,
    "polishing": True,
    "max_iter": 4000,
    "rho": 1.0,
    "adaptive_rho_interval": 200,
    "verbose": False,
}
#: The warm-started workspace's ρ schedule (not the reference path's cold solves).
_WARM_ONLY = ("rho", "adaptive_rho_interval")

#: Per-backend settings for the reference path (anything not named: the backend's defaults).
REFERENCE_SETTINGS: dict[str, dict[str, Any]] = {
    # Cold starts need more ADMM iterations near a degenerate active set than warm ones, and
    # a tighter tolerance for polishing to find the active set (at 1e-6 one of the 200
    # committed goal-B ticks stays unpolished, 6.5e-4 m/s off; at 1e-8 all agree with DAQP to
    # 1e-12 but one that runs out of iterations).
    "osqp": {
        **{k: v for k, v in OSQP_SETTINGS.items() if k != "verbose" and k not in _WARM_ONLY},
        "eps_abs": 1e-8,
        "eps_rel": 1e-8,
        "max_iter": 50000,
    },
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
    """Largest violation of the rows (lower <= Ax <= upper) and lb <= x <= ub (0 if feasible)."""
    A, row_lower, row_upper = tick.rows
    values = A @ x
    # ndarray.max rather than np.max: the same reduction without the dispatch (~1 µs each).
    rows = float(np.maximum(values - row_upper, row_lower - values).max(initial=0.0))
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
    # One compiled call for the checks: constraint_violation(tick, x), the wrench-limit row at
    # ξ, the slack standing still needs, and tick.safe_scale(ξ) (tested equal to those).
    A, lower, upper = tick.rows
    violation, row_value, still, scale = kernels.verify(
        A, lower, upper, tick.lb, tick.ub, tick.limit_row, tick.gamma, tick.limit_value, x, 1e-9
    )
    bound = tick.gamma * tick.limit_value
    required = max(0.0, row_value - bound)
    # The least slack a tick needs is what standing still needs (ξ = 0 is feasible): an answer
    # that needs more asks for more wrench than standing still, whatever slack it reports.
    excess = required - still
    if violation <= FEASIBILITY_TOL and excess <= FEASIBILITY_TOL:
        slack = max(float(x[N_TWIST]), required)
        active = abs(row_value - slack - bound) < 1e-6
        return SolveOutcome(twist, slack, SolveStatus.OPTIMAL, solve_time, active)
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
    """The tick QP in y = D x and the scale d (7,).

    ``A``, ``lower``, ``upper`` are the two-sided rows; :attr:`G`, :attr:`h` the same rows
    one-sided (:func:`~safe_manip.planning.qp.one_sided`).
    """

    P: np.ndarray
    q: np.ndarray
    A: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    d: np.ndarray

    @property
    def G(self) -> np.ndarray:  # noqa: N802 - qpsolvers' name
        """The rows one-sided, as ``qpsolvers.Problem`` takes them (with :attr:`h`)."""
        return one_sided(self.A, self.lower, self.upper)[0]

    @property
    def h(self) -> np.ndarray:
        """Right-hand side of :attr:`G`."""
        return one_sided(self.A, self.lower, self.upper)[1]


def scaled_qp(tick: TickQP) -> ScaledQP:
    """The tick QP in the scaled variable y = D x (see :func:`variable_scale`)."""
    d = variable_scale(tick)
    inv = 1.0 / d
    A, lower, upper = tick.rows
    return ScaledQP(
        tick.P * (inv[:, None] * inv),  # np.outer(inv, inv)
        tick.q * inv,
        A * inv,
        lower,
        upper,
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
            problem = qpsolvers.Problem(
                scaled.P, scaled.q, scaled.G, scaled.h, lb=scaled.lb, ub=scaled.ub
            )
            solution = qpsolvers.solve_problem(problem, solver=solver, **options)
    except Exception as exc:  # a backend crash must not reach the control loop
        return _finish(tick, None, time.perf_counter() - start, f"{solver} raised {exc!r}")
    elapsed = time.perf_counter() - start
    x = solution.x / scaled.d if solution.found and solution.x is not None else None
    return _finish(tick, x, elapsed, "" if solution.found else f"{solver} found no solution")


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

    The problem is sent to OSQP as l <= Ax <= u with A = [the parts' rows; I] (the rows keep
    their two sides, the identity carries the bounds), on dense sparsity patterns so that an
    update always applies. The pattern is fixed by the number of rows the parts give (each part
    always gives the same number); a tick with another number sets the workspace up afresh.
    Each solve warm-starts from the previous one.

    Where OSQP's C API can be called from compiled code (:data:`osqp_native.AVAILABLE
    <safe_manip.planning.osqp_native.AVAILABLE>`) the workspace drives its own C solver
    (:class:`~safe_manip.planning.osqp_native.NativeOsqp`) — the same calls ``osqp.OSQP``
    makes, the same answers bit for bit, without the Python around them; else, or with
    ``native = False``, it calls ``osqp.OSQP``.

    Args:
        settings: OSQP settings on top of :data:`OSQP_SETTINGS`.
        native: call OSQP's C API from compiled code where available (settings the C struct
            does not have, such as ``solver_type``, make it call ``osqp.OSQP``).
    """

    def __init__(self, settings: dict[str, Any] | None = None, native: bool = True) -> None:
        if _osqp is None:  # pragma: no cover
            raise InvalidArgumentError("solver", "osqp is not installed (pip install osqp)")
        self.settings = {**OSQP_SETTINGS, **(settings or {})}
        fields = {name for name, *_ in osqp_native._Settings._fields_}
        #: whether the workspace drives OSQP's C API from compiled code (``self.native``)
        self.is_native = native and osqp_native.AVAILABLE and set(self.settings) <= fields
        self.native: osqp_native.NativeOsqp | None = None
        self._solver: Any = None
        self._n_rows = -1
        self._P = _dense_csc((N_VARS, N_VARS), upper=True)
        self._P_rows, self._P_cols = self._pattern(self._P)
        self._scale = np.ones(N_VARS)
        self._last_Px: np.ndarray | None = None
        self.polished = True  # whether the last answer was polished (exact on its active set)

    @staticmethod
    def _pattern(matrix: sp.csc_matrix) -> tuple[np.ndarray, np.ndarray]:
        cols = np.repeat(np.arange(matrix.shape[1]), np.diff(matrix.indptr))
        return matrix.indices.copy(), cols

    def _shape(self, n_rows: int) -> None:
        """Dense patterns for ``n_rows`` rows (plus the bounds); the next solve sets up OSQP."""
        total = n_rows + N_VARS
        self._n_rows = n_rows
        self._A = _dense_csc((total, N_VARS))
        self._A_dense = np.zeros((total, N_VARS))
        self._A_dense[n_rows:] = np.eye(N_VARS)
        self._l = np.zeros(total)
        self._u = np.zeros(total)
        self._drop()
        if self.is_native:  # (the previous C solver is freed with its owner)
            self.native = osqp_native.NativeOsqp(N_VARS, total, self.settings)

    @property
    def _set_up(self) -> bool:
        """Whether a solver is set up (the next solve warm-starts)."""
        if self.is_native:
            return self.native is not None and bool(self.native.handle[osqp_native.H_SOLVER])
        return self._solver is not None

    def _drop(self) -> None:
        """Forget the solver: the next solve sets up afresh, cold."""
        self._solver = None
        self._last_Px = None
        if self.native is not None:
            osqp_native.cleanup(self.native.handle)
            self.native.handle[osqp_native.H_LAST_P] = 0

    def _fill(self, tick: TickQP) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Values of P and A (in pattern order) and q for OSQP, in y = D x; sets l, u."""
        p = scaled_qp(tick)
        m = p.A.shape[0]
        if m != self._n_rows:
            self._shape(m)
        self._scale = p.d
        self._A_dense[:m] = p.A
        self._l[:m] = p.lower
        self._u[:m] = p.upper
        self._l[m:] = p.lb
        self._u[m:] = p.ub
        # Dense column-major patterns: the CSC data of A is A in Fortran order.
        return p.P[self._P_rows, self._P_cols], self._A_dense.ravel(order="F"), p.q

    def solve(self, tick: TickQP) -> SolveOutcome:
        """Update the workspace with ``tick`` and solve it (warm-started).

        If the warm-started solve does not converge or its polishing fails (ADMM can stall near
        a degenerate active set when it starts from the previous tick's iterate; unpolished, the
        twist is only accurate to ~eps/‖P‖), the workspace is set up afresh and the tick solved
        once more, cold, before the fallbacks of :func:`_finish` apply.
        """
        outcome = self._solve(tick)
        if (outcome.status is SolveStatus.FAILED or not self.polished) and self._set_up:
            self._drop()
            retry = self._solve(tick)
            retry.solve_time += outcome.solve_time
            retry.message = retry.message or f"warm start failed ({outcome.message}); solved cold"
            return retry
        return outcome

    def _solve(self, tick: TickQP) -> SolveOutcome:
        if self.is_native:
            return self._solve_native(tick)
        Px, Ax, q = self._fill(tick)
        start = time.perf_counter()
        try:
            if self._solver is None:
                self._P.data[:] = Px
                self._A.data[:] = Ax
                self._solver = _osqp.OSQP()
                self._solver.setup(self._P, q, self._A, self._l, self._u, **self.settings)
            elif self._last_Px is not None and np.array_equal(Px, self._last_Px):
                self._solver.update(q=q, l=self._l, u=self._u, Ax=Ax)
            else:
                self._solver.update(q=q, l=self._l, u=self._u, Px=Px, Ax=Ax)
            self._last_Px = Px
            result = self._solver.solve(raise_error=False)
            info, x = result.info, result.x
        except Exception as exc:  # never let a backend error reach the control loop
            self._solver = None  # rebuild next tick
            self._last_Px = None
            return _finish(tick, None, time.perf_counter() - start, f"osqp raised {exc!r}")
        elapsed = time.perf_counter() - start
        return self._conclude(tick, str(info.status), int(info.status_polish), x, elapsed)

    def _solve_native(self, tick: TickQP) -> SolveOutcome:
        Px, Ax, q = self._fill(tick)
        b = self.native
        assert b is not None  # (made by _fill's _shape)
        start = time.perf_counter()
        status, polish, _, _ = osqp_native.solve_warm(
            b.handle, b.csc, b.settings, Px, b.last_Px, Ax, q, self._l, self._u, b.bounds,
            b.x, b.y, b.info,
        )  # fmt: skip
        elapsed = time.perf_counter() - start
        if status in (osqp_native.C_ERROR, osqp_native.MISFIT):  # (the solver is dropped)
            return _finish(tick, None, elapsed, f"osqp's C API failed (code {polish})")
        return self._conclude(tick, b.status, polish, b.x, elapsed)

    def _conclude(
        self, tick: TickQP, status: str, polish: int, x: Any, elapsed: float
    ) -> SolveOutcome:
        """The outcome of a solve that returned: its status, polishing, the verified answer."""
        if status != "solved":  # (not "solved inaccurate", nor "unsolved")
            return _finish(tick, None, elapsed, f"osqp status: {status}")
        outcome = _finish(tick, np.asarray(x, dtype=float) / self._scale, elapsed, "")
        self.polished = polish == 1
        if not self.polished:
            outcome.message = outcome.message or "osqp: polishing failed, ADMM answer used"
        return outcome


class DaqpWorkspace:
    """The tick QP solved exactly by DAQP's dual active-set method, called directly.

    ``PlanningConfig(solver="daqp")`` with ``fast_path``: on this 7-variable QP an
    active-set solve is exact and takes a bounded number of iterations, where ADMM needs
    hundreds at the wrench limit's degenerate active set (solve ~11 µs against OSQP's ~135 µs
    on the goal-B replay, the same twists to 1e-15). The same variable scaling and the same
    verification and fallbacks as :class:`OsqpWorkspace` apply. Simple bounds go to DAQP as
    such, and every part's row with both its bounds (rows that cannot bind this tick are left
    out).

    Raises:
        InvalidArgumentError: if daqp is not installed.
    """

    def __init__(self, **settings: Any) -> None:
        if _daqp is None:  # pragma: no cover - optional dependency
            raise InvalidArgumentError("solver", "daqp is not installed (pip install daqp)")
        self.settings = settings

    def solve(self, tick: TickQP) -> SolveOutcome:
        A, lower, upper = tick.rows
        # scaled_qp(tick), the rows that can bind this tick, clipped to DAQP's ±1e30 "no bound"
        P, q, rows, upper, lower, d = kernels.scaled_rows(
            tick.P, tick.q, A, lower, upper, tick.lb, tick.ub, tick.alpha
        )
        start = time.perf_counter()
        try:
            x, _, flag, _ = _daqp.solve(P, q, rows, upper, lower, **self.settings)
        except Exception as exc:  # never let a backend error reach the control loop
            return _finish(tick, None, time.perf_counter() - start, f"daqp raised {exc!r}")
        elapsed = time.perf_counter() - start
        if flag < 1:
            return _finish(tick, None, elapsed, f"daqp exit flag {flag}")
        return _finish(tick, np.asarray(x, dtype=float) / d, elapsed, "")


# ---------------------------------------------------------------------------- the registry


@runtime_checkable
class TickSolver(Protocol):
    """Anything that solves a tick QP into a verified :class:`SolveOutcome`."""

    def solve(self, tick: TickQP) -> SolveOutcome:
        """Solve ``tick``; never raise (a failure is ``SolveStatus.FAILED``)."""
        ...


class ReferenceSolver:
    """Any installed qpsolvers backend through :func:`solve_reference` (set up every tick).

    Args:
        solver: the backend's name (``qpsolvers.available_solvers``).
        settings: passed to the backend.

    Raises:
        InvalidArgumentError: if ``solver`` is not installed.
    """

    def __init__(self, solver: str = "osqp", **settings: Any) -> None:
        if solver not in qpsolvers.available_solvers:
            raise InvalidArgumentError(
                "solver",
                f"{solver!r} is not an installed qpsolvers backend; installed: "
                f"{sorted(qpsolvers.available_solvers)} (pip install qpsolvers[{solver}])",
            )
        self.solver = solver
        self.settings = settings

    def solve(self, tick: TickQP) -> SolveOutcome:
        return solve_reference(tick, self.solver, **self.settings)


class FallbackSolver:
    """Tick solvers tried in turn: the first answer that is not ``FAILED`` is used.

    An opt-in fallback chain (the default fast paths hold still on a failure): e.g.
    ``FallbackSolver(OsqpWorkspace(), DaqpWorkspace())`` answers the rare degenerate ticks on which
    ADMM runs out of iterations with DAQP's exact active-set solve. Every answer is verified by
    its own solver as usual; the outcome's message names the fallback used and why.

    Args:
        solvers: the chain, first choice first (at least one).
    """

    def __init__(self, *solvers: TickSolver) -> None:
        if not solvers or not all(isinstance(s, TickSolver) for s in solvers):
            raise InvalidArgumentError("solvers", "must be one or more tick solvers")
        self.solvers = solvers

    def solve(self, tick: TickQP) -> SolveOutcome:
        outcome = self.solvers[0].solve(tick)
        spent = outcome.solve_time
        for i, solver in enumerate(self.solvers[1:], start=1):
            if outcome.status is not SolveStatus.FAILED:
                break
            why = outcome.message
            outcome = solver.solve(tick)
            spent += outcome.solve_time
            outcome.solve_time = spent
            outcome.message = outcome.message or f"fallback {i} ({type(solver).__name__}): {why}"
        return outcome


#: Fast tick solvers by backend name: persistent workspaces or direct calls.
FAST_SOLVERS: dict[str, Callable[[], TickSolver]] = {"osqp": OsqpWorkspace}
if _daqp is not None:
    FAST_SOLVERS["daqp"] = DaqpWorkspace


def make_tick_solver(solver: str, fast_path: bool = True) -> TickSolver:
    """The tick solver for backend ``solver``: its fast path if it has one (and ``fast_path``),
    else the qpsolvers reference path.

    Raises:
        InvalidArgumentError: if ``solver`` is not an installed qpsolvers backend.
    """
    if fast_path and solver in FAST_SOLVERS:
        return FAST_SOLVERS[solver]()
    return ReferenceSolver(solver)
