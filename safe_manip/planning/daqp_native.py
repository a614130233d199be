"""DAQP's C solver, called from compiled code (the fused tick's solve, no Python in between).

``daqp.solve`` is a Python call: ~7 µs on the tick QP, of which the C solve is ~2 µs, the rest
is argument parsing and the result's arrays. The fused tick (:mod:`safe_manip.fused`) calls
DAQP's public C function instead, from inside its compiled kernel::

    void daqp_quadprog(DAQPResult *res, DAQPProblem *qp, DAQPSettings *settings);

(DAQP's ``api.h``; ``settings = NULL`` selects DAQP's defaults, the settings ``daqp.solve``
passes when called without keywords). The function is the one the daqp Python package's
extension module is built from and exports; :mod:`ctypes` finds it and the kernel calls it at
its **address, an argument** (:data:`call_c`, an intrinsic through numba's public extension
API, :mod:`~safe_manip.planning.native`): numba cannot cache a kernel that reads a ctypes
pointer from a global — a kernel compiled again in every process would cost seconds per
process — and a ctypes function passed as an argument costs ~2.5 µs per call to type.

The C structs ``DAQPProblem`` and ``DAQPResult`` are mirrored below as :mod:`ctypes`
structures (their numpy record dtypes are what the kernel writes). Their layout is DAQP's and
has changed between its versions (``DAQPResult`` gained fields in 2025): the mirror is checked
against the headers of daqp 0.10.0 and 0.11.0, and for any other version — or a build that does
not export the symbol — :data:`AVAILABLE` is ``False`` and the fused tick calls ``daqp.solve``
from Python as before. ``tests/test_daqp_native.py`` checks the compiled call against
``daqp.solve``, bit for bit, on recorded tick QPs and random ones.
"""

from __future__ import annotations

import ctypes
import importlib.metadata
from typing import Any

import numpy as np
from numba import njit

from .native import c_function

__all__ = ["ADDRESS", "AVAILABLE", "LAYOUT_VERSIONS", "MISFIT", "NativeDaqp", "call_c", "solve"]

#: daqp releases (major.minor) whose C structs match the mirror below.
LAYOUT_VERSIONS = ("0.10", "0.11")
#: :func:`solve`'s exit flag when its arrays do not fit (DAQP's own flags are > −100).
MISFIT = -100


class _Problem(ctypes.Structure):
    """``DAQPProblem`` (types.h): min ½ xᵀHx + fᵀx, blower ≤ [x_s; A x] ≤ bupper."""

    _fields_ = [
        ("n", ctypes.c_int),
        ("m", ctypes.c_int),  # rows of bupper: ms simple bounds, then the rows of A
        ("ms", ctypes.c_int),
        ("H", ctypes.c_void_p),
        ("f", ctypes.c_void_p),
        ("A", ctypes.c_void_p),
        ("bupper", ctypes.c_void_p),
        ("blower", ctypes.c_void_p),
        ("sense", ctypes.c_void_p),
        ("break_points", ctypes.c_void_p),
        ("nh", ctypes.c_int),
        ("problem_type", ctypes.c_int),
    ]


class _Result(ctypes.Structure):
    """``DAQPResult`` (api.h)."""

    _fields_ = [
        ("x", ctypes.c_void_p),
        ("lam", ctypes.c_void_p),
        ("fval", ctypes.c_double),
        ("soft_slack", ctypes.c_double),
        ("exitflag", ctypes.c_int),
        ("iter", ctypes.c_int),
        ("nodes", ctypes.c_int),
        ("solve_time", ctypes.c_double),
        ("setup_time", ctypes.c_double),
    ]


PROBLEM = np.dtype(_Problem, align=True)
RESULT = np.dtype(_Result, align=True)


def _quadprog() -> Any:
    """DAQP's ``daqp_quadprog`` as a ctypes function, or ``None`` where the mirror may not fit."""
    try:
        import daqp
    except ImportError:
        return None
    try:
        version = importlib.metadata.version("daqp")
    except importlib.metadata.PackageNotFoundError:  # pragma: no cover - a source checkout
        return None
    if ".".join(version.split(".")[:2]) not in LAYOUT_VERSIONS:
        return None
    try:
        function = ctypes.CDLL(daqp.__file__).daqp_quadprog
    except (OSError, AttributeError):  # pragma: no cover - a build that hides its C symbols
        return None
    function.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
    function.restype = None
    return function


_QUADPROG = _quadprog()
#: Whether the fused tick can solve with DAQP's C function.
AVAILABLE = _QUADPROG is not None
#: The address of ``daqp_quadprog`` for the compiled kernels (0 if unavailable).
ADDRESS: int = (ctypes.cast(_QUADPROG, ctypes.c_void_p).value or 0) if AVAILABLE else 0


#: ``void f(void *a, void *b, void *c)`` at ``address`` (integers), from compiled code.
call_c = c_function("v:ppp")


class NativeDaqp:
    """The buffers one controller's compiled solves write: the C structs, x, λ, the senses.

    Args:
        n: variables; rows: the most rows of A a tick can have (simple bounds: n of them).
    """

    def __init__(self, n: int, rows: int) -> None:
        self.problem = np.zeros(1, dtype=PROBLEM)
        self.result = np.zeros(1, dtype=RESULT)
        self.x = np.zeros(n)
        self.lam = np.zeros(n + rows)
        self.sense = np.zeros(n + rows, dtype=np.intc)  # 0: an inequality, inactive at start


@njit(cache=True)
def solve(
    address: int,
    H: np.ndarray,
    f: np.ndarray,
    A: np.ndarray,
    upper: np.ndarray,
    lower: np.ndarray,
    problem: np.ndarray,
    result: np.ndarray,
    x: np.ndarray,
    lam: np.ndarray,
    sense: np.ndarray,
) -> tuple[int, float]:
    """``daqp.solve(H, f, A, upper, lower)`` from compiled code, into ``x`` (and ``lam``).

    Args:
        address: :data:`ADDRESS`.
        H: the cost's Hessian (n, n).
        f: its linear part (n,).
        A: the rows (k, n).
        upper: the bounds from above (n + k,): the first n simple bounds on x, then the rows'.
        lower: the bounds from below (n + k,), likewise.
        problem: a :class:`NativeDaqp`'s buffers, as are ``result``, ``x``, ``lam`` and
            ``sense``. All arrays C-contiguous float64 (``sense`` int32).

    Returns:
        (DAQP's exit flag — ≥ 1 solved —, its setup + solve time [s]); :data:`MISFIT` without
        calling DAQP if the arrays do not fit each other or the buffers (C code would read or
        write past them).
    """
    n, m = H.shape[0], upper.shape[0]
    if not (
        H.shape[1] == n
        and f.shape[0] == n
        and A.shape[1] == n
        and lower.shape[0] == m
        and m == n + A.shape[0]
        and x.shape[0] >= n
        and lam.shape[0] >= m
        and sense.shape[0] >= m
        and H.flags.c_contiguous
        and f.flags.c_contiguous
        and A.flags.c_contiguous
        and upper.flags.c_contiguous
        and lower.flags.c_contiguous
    ):
        return MISFIT, 0.0
    p = problem[0]
    p.n = n
    p.m = m
    p.ms = m - A.shape[0]
    p.H = H.ctypes.data
    p.f = f.ctypes.data
    p.A = A.ctypes.data
    p.bupper = upper.ctypes.data
    p.blower = lower.ctypes.data
    p.sense = sense.ctypes.data
    p.break_points = 0
    p.nh = 0
    p.problem_type = 0
    r = result[0]
    r.x = x.ctypes.data
    r.lam = lam.ctypes.data
    r.exitflag = 0
    sense[:m] = 0  # DAQP marks the active set in it
    # settings NULL: DAQP's defaults
    call_c(address, result.ctypes.data, problem.ctypes.data, 0)
    r = result[0]
    return r.exitflag, r.setup_time + r.solve_time
