"""Compiled kernels of the control tick (numba): the tick QP's default parts fused, its
answer checks, and the arm's damped least squares.

A tick of the default controller builds the same QP every time from the same parts — the pose
task and the elastic energy (the objective), the planning limit, the trust region and the joint
limits (the rows) — then verifies the solver's answer against it. In Python that is ~200 calls
on 6-vectors and 6 × 6 matrices, ~1 µs each whatever their size; here each stage is one
compiled call:

- :func:`assemble` — everything :func:`~safe_manip.planning.qp.build_qp` computes from the
  default parts (``P``, ``q``, the stacked rows, the box, the limit's linearisation);
- :func:`scaled_rows` — the variable scaling y = D x and the rows that can bind, as DAQP takes
  them (:class:`~safe_manip.planning.solvers.DaqpWorkspace`);
- :func:`verify` — the answer checks of :mod:`~safe_manip.planning.solvers` (violation, the
  slack standing still needs, the largest feasible scale :meth:`TickQP.safe_scale`);
- :func:`damped_inverse`, :func:`joint_room` — the arm's damped least squares and its uniform
  scaling into the joint limits (:meth:`~safe_manip.arm.Arm.twist_to_qdot`);
- :func:`psd_part`, :func:`rls_update` — K̂'s PSD part and the RLS filter's step;
- :func:`positive_definite` — a Cholesky test, which spares the SVD (σ_min ≥ ε) and the
  eigendecomposition (K_s of a positive-definite symmetric part) on most ticks.

Products and solves of these 6 × 6 and 7 × 7 arrays are written out where a BLAS or LAPACK call
would cost ~1 µs of overhead (not in :func:`rls_update`, whose ill-conditioned recursion is
tested equal to numpy's own products).

The readable parts (:mod:`safe_manip.planning.parts`) stay the reference, and the only path
for user-defined parts (``PlanningConfig.compiled = False`` selects them for the default parts
too); ``tests/test_kernels.py`` checks each kernel against the Python it replaces. numba was
chosen over a C++ extension because it installs from wheels (the project stays pure Python,
the README's two install commands work on a machine with only Python) and compiles the same
numpy code the reference reads like; kernels are cached on disk (``cache=True``), so only the
first process pays the compilation (a few seconds).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = [
    "PARAMS",
    "assemble",
    "damped_inverse",
    "joint_room",
    "positive_definite",
    "psd_part",
    "rls_update",
    "scaled_rows",
    "verify",
]

#: Order of the scalar settings in the ``params`` array :func:`assemble` takes.
PARAMS = (
    "dt",
    "max_linear_speed",
    "max_angular_speed",
    "speed_scale",
    "kappa",
    "regularization",
    "task_gain",
    "slack_weight",
    "wrench_limit",
    "metric_length",
    "w_max",
    "gamma",
    "trust",
    "row_margin",
)

_N_TWIST = 6
_N_VARS = 7


# Small products written out: at these sizes a BLAS or LAPACK call costs ~1 µs of overhead.


@njit(cache=True)
def _matvec(M: np.ndarray, v: np.ndarray) -> np.ndarray:
    out = np.zeros(M.shape[0])
    for i in range(M.shape[0]):
        acc = 0.0
        for j in range(M.shape[1]):
            acc += M[i, j] * v[j]
        out[i] = acc
    return out


@njit(cache=True)
def _dot(a: np.ndarray, b: np.ndarray) -> float:
    acc = 0.0
    for i in range(a.shape[0]):
        acc += a[i] * b[i]
    return acc


@njit(cache=True)
def _cholesky(M: np.ndarray) -> tuple[np.ndarray, bool]:
    """(L, True) with L Lᵀ = M for a symmetric positive-definite M; (·, False) when it is not
    (a pivot <= 0 or NaN). Written out: ~0.2 µs at n = 7."""
    n = M.shape[0]
    L = np.zeros((n, n))
    for j in range(n):
        d = M[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:  # also False for NaN
            return L, False
        L[j, j] = np.sqrt(d)
        for i in range(j + 1, n):
            e = M[i, j]
            for k in range(j):
                e -= L[i, k] * L[j, k]
            L[i, j] = e / L[j, j]
    return L, True


@njit(cache=True)
def _spd_solve(H: np.ndarray, b: np.ndarray) -> np.ndarray:
    """H⁻¹ b for a symmetric positive-definite H (Cholesky; LAPACK's solve when it is not)."""
    L, ok = _cholesky(H)
    if not ok:
        return np.linalg.solve(H, b)
    n = H.shape[0]
    y = np.empty(n)
    for i in range(n):
        acc = b[i]
        for k in range(i):
            acc -= L[i, k] * y[k]
        y[i] = acc / L[i, i]
    x = np.empty(n)
    for i in range(n - 1, -1, -1):
        acc = y[i]
        for k in range(i + 1, n):
            acc -= L[k, i] * x[k]
        x[i] = acc / L[i, i]
    return x


@njit(cache=True)
def assemble(
    pose_error: np.ndarray,
    wrench: np.ndarray,
    stiffness: np.ndarray,
    stiffness_psd: np.ndarray,
    alpha: float,
    twist_limit: np.ndarray,
    excitation: np.ndarray,
    params: np.ndarray,
    velocity_map: np.ndarray,
    q: np.ndarray,
    q_lower: np.ndarray,
    q_upper: np.ndarray,
    v_max: np.ndarray,
) -> tuple[
    np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, float
]:
    """The default tick QP: (P, q, A, lower, upper, lb, ub, limit value).

    Rows in order: the wrench limit (1), the trust region (6), the joint limits (n, none when
    ``velocity_map`` has no rows). ``params`` holds :data:`PARAMS`; ``metric_length`` is the
    planning limit's L (α̂ for the paper's metric). Same formulas, same order of operations as
    the parts (:mod:`safe_manip.planning.parts`, :func:`~safe_manip.planning.qp.build_qp`).
    """
    dt = params[0]
    speed_scale = params[3]
    kappa = params[4]
    reg = params[5]
    # The box: speed bounds within the budget, shrunk around the excitation below full speed.
    bound = np.empty(_N_TWIST)
    for i in range(_N_TWIST):
        speed = params[1] if i < 3 else params[2]
        bound[i] = min(speed, twist_limit[i])
    box = bound.copy()
    if speed_scale < 1.0:
        for i in range(_N_TWIST):
            box[i] = min(bound[i], speed_scale * bound[i] + abs(excitation[i]))

    # Objective: the pose task 2W², −2W²e and κ × the elastic energy κK_s, −κw_e.
    # (Element by element below: at these sizes numpy's array expressions cost their
    # temporaries, ~0.1 µs each.)
    hessian = np.empty((_N_TWIST, _N_TWIST))
    for i in range(_N_TWIST):
        for j in range(_N_TWIST):
            hessian[i, j] = kappa * stiffness_psd[i, j]
    gradient = np.empty(_N_TWIST)
    for i in range(_N_TWIST):
        w2 = 1.0 if i < 3 else alpha * alpha
        hessian[i, i] = 2.0 * w2 + hessian[i, i]
        gradient[i] = -2.0 * w2 * pose_error[i] + (-kappa * wrench[i])
        hessian[i, i] += reg
    H = np.empty((_N_TWIST, _N_TWIST))
    P = np.zeros((_N_VARS, _N_VARS))
    for i in range(_N_TWIST):
        for j in range(_N_TWIST):
            H[i, j] = P[i, j] = 0.5 * (hessian[i, j] + hessian[j, i])
    P[_N_TWIST, _N_TWIST] = reg
    step = min(1.0, params[6] * dt)
    nominal = _spd_solve(H, gradient)
    for i in range(_N_TWIST):
        nominal[i] *= -(step / dt)
    scale = 1.0
    for i in range(_N_TWIST):
        room = min(max(bound[i] - abs(excitation[i]), 0.0), speed_scale * bound[i])
        room *= 1.0 - 1e-3
        if abs(nominal[i]) > 0.0:
            scale = min(scale, room / abs(nominal[i]))
    target = np.empty(_N_TWIST)
    for i in range(_N_TWIST):
        target[i] = min(1.0, scale) * nominal[i] + excitation[i]
    q_cost = np.empty(_N_VARS)
    for i in range(_N_TWIST):
        acc = 0.0
        for j in range(_N_TWIST):
            acc += H[i, j] * target[j]
        q_cost[i] = -acc
    q_cost[_N_TWIST] = params[7]

    # The planning limit's tangent plane at w_e, in its metric.
    length = params[9]
    weighted = np.empty(_N_TWIST)
    inv_length = 1.0 / length
    norm2 = 0.0
    for i in range(_N_TWIST):
        weighted[i] = wrench[i] if i < 3 else wrench[i] * inv_length
        norm2 += weighted[i] * weighted[i]
    norm = np.sqrt(norm2)
    floor = max(norm, 1e-9 * params[10])
    limit_value = params[8] - norm
    n = velocity_map.shape[0]
    m = 1 + _N_TWIST + n
    A = np.zeros((m, _N_VARS))
    lower = np.empty(m)
    upper = np.empty(m)
    for i in range(_N_TWIST):  # the rows Γ₆ K̂ dt
        g_i = 1.0 if i < 3 else inv_length
        for j in range(_N_TWIST):
            A[1 + i, j] = g_i * stiffness[i, j] * dt
    for j in range(_N_TWIST):  # the limit's row: −(Γ₆ K̂ dt)ᵀ n, n = the unit normal
        acc = 0.0
        for i in range(_N_TWIST):
            acc += A[1 + i, j] * (weighted[i] / floor)
        A[0, j] = -acc
    A[0, _N_TWIST] = -1.0
    lower[0] = -np.inf
    upper[0] = params[11] * limit_value
    lower[1 : 1 + _N_TWIST] = -params[12]
    upper[1 : 1 + _N_TWIST] = params[12]

    # Joint position and speed limits through q̇ = M ξ, where they can bind.
    margin = params[13]
    for i in range(n):
        r = 1 + _N_TWIST + i
        hi = min(v_max[i], max((q_upper[i] - q[i]) / dt, 0.0)) - margin
        lo = max(-v_max[i], min((q_lower[i] - q[i]) / dt, 0.0)) + margin
        hi = max(hi, 0.0)
        lo = min(lo, 0.0)
        reach = 0.0
        for j in range(_N_TWIST):
            A[r, j] = velocity_map[i, j]
            reach += abs(velocity_map[i, j]) * box[j]
        if reach < hi and -reach > lo:
            hi, lo = np.inf, -np.inf
        lower[r] = lo
        upper[r] = hi

    lb = np.empty(_N_VARS)
    ub = np.empty(_N_VARS)
    for i in range(_N_TWIST):
        lb[i] = -box[i]
        ub[i] = box[i]
    lb[_N_TWIST] = 0.0
    ub[_N_TWIST] = np.inf
    return P, q_cost, A, lower, upper, lb, ub, limit_value


@njit(cache=True)
def scaled_rows(
    P: np.ndarray,
    q: np.ndarray,
    A: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
    alpha: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The QP in y = D x, D = diag(1, 1, 1, α, α, α, 1), as DAQP takes it.

    Returns (P_y, q_y, rows, upper, lower, d): the rows that can bind this tick (a finite bound
    on at least one side), and the bounds of the box then of those rows, clipped to ±1e30 (DAQP's
    "no bound").
    """
    # (Element by element: numpy's array expressions cost their temporaries at these sizes.)
    d = np.ones(_N_VARS)
    d[3:_N_TWIST] = alpha
    inv = np.empty(_N_VARS)
    for i in range(_N_VARS):
        inv[i] = 1.0 / d[i]
    P_y = np.empty((_N_VARS, _N_VARS))
    q_y = np.empty(_N_VARS)
    for i in range(_N_VARS):
        for j in range(_N_VARS):
            P_y[i, j] = P[i, j] * (inv[i] * inv[j])
        q_y[i] = q[i] * inv[i]
    m = A.shape[0]
    kept = 0
    for r in range(m):
        if np.isfinite(lower[r]) or np.isfinite(upper[r]):
            kept += 1
    n_box = lb.shape[0]
    rows = np.empty((kept, _N_VARS))
    up = np.empty(n_box + kept)
    low = np.empty(n_box + kept)
    for i in range(n_box):
        up[i] = _clip(ub[i] * d[i])
        low[i] = _clip(lb[i] * d[i])
    k = 0
    for r in range(m):
        if np.isfinite(lower[r]) or np.isfinite(upper[r]):
            for j in range(_N_VARS):
                rows[k, j] = A[r, j] * inv[j]
            up[n_box + k] = _clip(upper[r])
            low[n_box + k] = _clip(lower[r])
            k += 1
    return P_y, q_y, rows, up, low, d


@njit(cache=True)
def _clip(value: float) -> float:
    """``np.clip(value, -1e30, 1e30)``, NaN kept (DAQP's "no bound" is ±1e30)."""
    if value > 1e30:
        return 1e30
    if value < -1e30:
        return -1e30
    return value


@njit(cache=True)
def verify(
    A: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
    limit_row: np.ndarray,
    gamma: float,
    limit_value: float,
    x: np.ndarray,
    tol: float,
) -> tuple[float, float, float, float]:
    """The checks of a finite solver answer x (7,): (violation, a·ξ, still, scale).

    violation: the largest violation of the rows and the box (0 if feasible); a·ξ: the
    wrench-limit row's value at ξ = x[:6]; still: the slack ξ = 0 needs, max(0, −γ h(w_e));
    scale: the largest t in [0, 1] with t·ξ feasible without more slack than that
    (:meth:`TickQP.safe_scale`, tolerance ``tol``).
    """
    twist = x[:_N_TWIST]
    values = _matvec(A, x)
    violation = 0.0
    for i in range(values.shape[0]):
        violation = max(violation, values[i] - upper[i], lower[i] - values[i])
    for i in range(_N_VARS):
        violation = max(violation, lb[i] - x[i])
    for i in range(_N_TWIST):
        violation = max(violation, x[i] - ub[i])
    still = max(0.0, 0.0 - gamma * limit_value)
    t = 1.0
    for i in range(_N_TWIST):
        if twist[i] > ub[i] + tol:
            t = min(t, ub[i] / twist[i])
        elif twist[i] < lb[i] - tol:
            t = min(t, lb[i] / twist[i])
    demand = _matvec(A[:, :_N_TWIST], twist)  # row values of ξ, the slack apart
    for i in range(demand.shape[0]):
        base = A[i, _N_TWIST] * still
        if demand[i] + base > upper[i] + tol:
            t = min(t, max(upper[i] - base, 0.0) / demand[i])
        elif demand[i] + base < lower[i] - tol:
            t = min(t, min(lower[i] - base, 0.0) / demand[i])
    return violation, _dot(limit_row, twist), still, max(0.0, t)


# ---------------------------------------------------------------------------- the arm


@njit(cache=True)
def positive_definite(M: np.ndarray) -> bool:
    """Whether the symmetric matrix M (n, n) is positive definite: a Cholesky factorisation
    (~0.2 µs at n = 6, where an eigen- or singular-value decomposition costs ~5 µs)."""
    return _cholesky(M)[1]


@njit(cache=True)
def _inverse(M: np.ndarray) -> np.ndarray:
    """M⁻¹ (n, n) by Gauss–Jordan elimination with partial pivoting, written out (LAPACK's
    ``getrf``/``getri`` through ``np.linalg.inv`` cost ~2 µs at n = 6); LAPACK's inverse when a
    pivot vanishes, so a singular M raises as ``np.linalg.inv`` does."""
    n = M.shape[0]
    a = M.copy()
    inv = np.eye(n)
    for col in range(n):
        pivot = col
        for r in range(col + 1, n):
            if abs(a[r, col]) > abs(a[pivot, col]):
                pivot = r
        if a[pivot, col] == 0.0:
            return np.linalg.inv(M)
        if pivot != col:
            for j in range(n):
                a[col, j], a[pivot, j] = a[pivot, j], a[col, j]
                inv[col, j], inv[pivot, j] = inv[pivot, j], inv[col, j]
        scale = 1.0 / a[col, col]
        for j in range(n):
            a[col, j] *= scale
            inv[col, j] *= scale
        for r in range(n):
            if r != col:
                factor = a[r, col]
                if factor != 0.0:
                    for j in range(n):
                        a[r, j] -= factor * a[col, j]
                        inv[r, j] -= factor * inv[col, j]
    return inv


@njit(cache=True)
def damped_inverse(J_s: np.ndarray, threshold: float, max_damping: float) -> np.ndarray:
    """(n, 6) J_sᵀ (J_s J_sᵀ + λ² I)⁻¹ with the variable damping of
    :meth:`~safe_manip.arm.Arm.twist_to_qdot` (J_s⁻¹ when λ = 0 and n = 6).

    σ_min >= ε is decided first by a Cholesky factorisation of J_s J_sᵀ − ε² I (positive
    definite exactly when σ_min > ε); only near a singularity is the SVD computed.
    """
    n = J_s.shape[1]
    gram = np.empty((6, 6))
    for i in range(6):
        for j in range(6):
            acc = 0.0
            for k in range(n):
                acc += J_s[i, k] * J_s[j, k]
            gram[i, j] = acc
    shifted = gram - threshold * threshold * np.eye(6)
    sigma_min = threshold if positive_definite(shifted) else np.linalg.svd(J_s)[1][-1]
    if sigma_min >= threshold:
        if n == 6:
            return _inverse(J_s)
        lam2 = 0.0
    else:
        lam2 = (1.0 - (sigma_min / threshold) ** 2) * max_damping**2
    return np.ascontiguousarray(J_s.T) @ _inverse(gram + lam2 * np.eye(6))


@njit(cache=True)
def joint_room(
    q: np.ndarray,
    direction: np.ndarray,
    wanted: float,
    dt: float,
    base: np.ndarray,
    q_lower: np.ndarray,
    q_upper: np.ndarray,
    v_max: np.ndarray,
    margin: float,
) -> float:
    """Largest s in [0, wanted] with base + s·direction within the speed limits and, if
    dt > 0, the position limits (less ``margin``) after dt (:meth:`Arm.twist_to_qdot`)."""
    scale = wanted
    for i in range(q.shape[0]):
        d_i = direction[i]
        if d_i == 0.0:  # joints that do not move never limit the scale
            continue
        b_i = base[i]
        room = (v_max[i] - b_i) if d_i > 0.0 else (v_max[i] + b_i)
        if dt > 0.0:
            if d_i > 0.0:
                position = (q_upper[i] - q[i] - margin) / dt - b_i
            else:
                position = (q[i] - q_lower[i] - margin) / dt + b_i
            room = min(room, position)
        scale = min(scale, max(room, 0.0) / max(abs(d_i), 1e-300))
    return scale


# ---------------------------------------------------------------------------- the estimate


@njit(cache=True)
def psd_part(K: np.ndarray) -> np.ndarray:
    """K_s (6, 6): :func:`~safe_manip.spatial.symmetric_psd_part` — the symmetric part with its
    negative eigenvalues clipped to zero."""
    sym = 0.5 * (K + K.T)
    if positive_definite(sym):  # its own PSD part: no eigendecomposition needed
        return sym
    values, vectors = np.linalg.eigh(sym)
    return (vectors * np.maximum(values, 0.0)) @ vectors.T


@njit(cache=True)
def rls_update(
    P: np.ndarray,
    theta: np.ndarray,
    x: np.ndarray,
    residual: np.ndarray,
    forgetting: float,
    p0: float,
) -> None:
    """One step of :class:`~safe_manip.estimation.RlsFilter`, in place on ``P`` and ``theta``:
    g = P x / (λ + xᵀ P x), Θ += g residualᵀ, P = (P − g (P x)ᵀ) / λ symmetrised, trace(P)
    capped at 6 p₀. Written out in place (the products and the symmetrisation through numpy
    cost ~2 µs at n = 6, most of it the temporaries)."""
    n = x.shape[0]
    Px = np.empty(n)
    xPx = 0.0
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += P[i, j] * x[j]
        Px[i] = acc
        xPx += x[i] * acc
    denominator = forgetting + xPx
    gain = np.empty(n)
    for i in range(n):
        gain[i] = Px[i] / denominator
        for j in range(residual.shape[0]):
            theta[i, j] += gain[i] * residual[j]
    trace = 0.0
    for i in range(n):  # (P − g (P x)ᵀ) / λ and its symmetric part, in place, pair by pair
        for j in range(i, n):
            a = (P[i, j] - gain[i] * Px[j]) / forgetting
            b = (P[j, i] - gain[j] * Px[i]) / forgetting
            P[i, j] = P[j, i] = 0.5 * (a + b)
        trace += P[i, i]
    if trace > 6.0 * p0:
        cap = 6.0 * p0 / trace
        for i in range(n):
            for j in range(n):
                P[i, j] *= cap
