"""OSQP's C solver, set up, updated and solved from compiled code (no Python in between).

The persistent workspace (:class:`~safe_manip.planning.solvers.OsqpWorkspace`) calls
``osqp.OSQP.update`` and ``solve`` from Python every tick: ~20–30 µs of argument parsing, array
conversion, the result's namespace and its arrays around a C solve. This module calls OSQP's
public C API (``osqp_api_functions.h``) instead, from inside compiled kernels::

    OSQPInt osqp_setup(OSQPSolver **solverp, const OSQPCscMatrix *P, const OSQPFloat *q,
                       const OSQPCscMatrix *A, const OSQPFloat *l, const OSQPFloat *u,
                       OSQPInt m, OSQPInt n, const OSQPSettings *settings);
    OSQPInt osqp_update_data_vec(OSQPSolver *solver, const OSQPFloat *q_new,
                                 const OSQPFloat *l_new, const OSQPFloat *u_new);
    OSQPInt osqp_update_data_mat(OSQPSolver *solver, const OSQPFloat *Px_new,
                                 const OSQPInt *Px_new_idx, OSQPInt P_new_n,
                                 const OSQPFloat *Ax_new, const OSQPInt *Ax_new_idx,
                                 OSQPInt A_new_n);
    OSQPInt osqp_update_rho(OSQPSolver *solver, OSQPFloat rho_new);
    OSQPInt osqp_solve(OSQPSolver *solver);
    OSQPInt osqp_cleanup(OSQPSolver *solver);

The functions are the ones the osqp Python package's extension module (``osqp.ext_builtin``) is
built from and exports; :mod:`ctypes` finds them and the kernels call them at their addresses,
held in each solver's :attr:`NativeOsqp.handle` (:func:`~safe_manip.planning.native.c_function`:
a kernel reading a ctypes pointer from a global could not be cached on disk). The kernels make
exactly the calls ``osqp.OSQP`` makes — ``setup`` then ``update_rho`` if ρ is given; ``update``
as ``osqp_update_data_vec`` then ``osqp_update_data_mat`` with ``Px`` left out when it did not
change; the bounds clipped to ±``OSQP_INFTY`` — so the answers are OSQP's bit for bit
(``tests/test_osqp_native.py``). One difference: a failed update (``l > u``) is an error here,
where ``osqp.OSQP.update`` ignores the code and solves the previous data.

**What is mirrored.** The C structs ``OSQPCscMatrix``, ``OSQPSettings``, ``OSQPInfo``,
``OSQPSolution`` and ``OSQPSolver`` of OSQP's C library v1.0.0 (``osqp_api_types.h``), with
``OSQPInt`` = ``int`` and ``OSQPFloat`` = ``double``, as :mod:`ctypes` structures (their numpy
record dtypes are what the kernels read and write). Every osqp Python release 1.0.0–1.1.3 builds
that C library (``GIT_TAG v1.0.0``, ``OSQP_USE_LONG`` off, the settings not packed, allocation
through ``PyMem_Raw*``, which needs no GIL). The mirror is used only when the package's version
is in :data:`LAYOUT_VERSIONS`, ``osqp_version()`` is in :data:`C_VERSIONS`, the extension says
``OSQP_USE_LONG = OSQP_USE_FLOAT = 0``, every function is exported and ``osqp_set_default_settings``
fills the mirrored settings with the defaults the extension's own settings object shows, touching
nothing past its end. Otherwise :data:`AVAILABLE` is ``False`` and the workspace calls
``osqp.OSQP`` from Python as before.
"""

from __future__ import annotations

import ctypes
import importlib.metadata
import weakref
from typing import Any

import numpy as np
import scipy.sparse as sp
from numba import njit

from .native import MEMMOVE, c_function, memmove

__all__ = [
    "AVAILABLE",
    "CSC",
    "C_ERROR",
    "C_VERSIONS",
    "INFO",
    "LAYOUT_VERSIONS",
    "MISFIT",
    "NOT_SET_UP",
    "SETTINGS",
    "NativeOsqp",
    "cleanup",
    "setup",
    "solve",
    "solve_warm",
]

#: osqp Python releases (major.minor) whose C library the mirror below is checked against.
LAYOUT_VERSIONS = ("1.0", "1.1")
#: ``osqp_version()`` of the C library the mirror is of.
C_VERSIONS = ("1.0.0",)
#: OSQP's "no bound" (``OSQP_INFTY``, osqp_api_constants.h).
INFTY = 1e30
#: :func:`solve`'s and :func:`setup`'s code when the arrays do not fit (C would read past them).
MISFIT = -100
#: :func:`solve`'s status when an OSQP call returned an error (the code is the third value).
C_ERROR = -101
#: :func:`solve`'s status when no solver is set up.
NOT_SET_UP = -102


class _Csc(ctypes.Structure):
    """``OSQPCscMatrix``."""

    _fields_ = [
        ("m", ctypes.c_int),
        ("n", ctypes.c_int),
        ("p", ctypes.c_void_p),  # column pointers (n + 1)
        ("i", ctypes.c_void_p),  # row indices (nzmax)
        ("x", ctypes.c_void_p),  # values (nzmax)
        ("nzmax", ctypes.c_int),
        ("nz", ctypes.c_int),  # -1: CSC
        ("owned", ctypes.c_int),  # 0: the arrays are the caller's
    ]


class _Settings(ctypes.Structure):
    """``OSQPSettings`` (not packed: ``OSQP_PACK_SETTINGS`` off)."""

    _fields_ = [
        ("device", ctypes.c_int),
        ("linsys_solver", ctypes.c_int),  # enum osqp_linsys_solver_type
        ("allocate_solution", ctypes.c_int),
        ("verbose", ctypes.c_int),
        ("profiler_level", ctypes.c_int),
        ("warm_starting", ctypes.c_int),
        ("scaling", ctypes.c_int),
        ("polishing", ctypes.c_int),
        ("rho", ctypes.c_double),
        ("rho_is_vec", ctypes.c_int),
        ("sigma", ctypes.c_double),
        ("alpha", ctypes.c_double),
        ("cg_max_iter", ctypes.c_int),
        ("cg_tol_reduction", ctypes.c_int),
        ("cg_tol_fraction", ctypes.c_double),
        ("cg_precond", ctypes.c_int),  # enum osqp_precond_type
        ("adaptive_rho", ctypes.c_int),
        ("adaptive_rho_interval", ctypes.c_int),
        ("adaptive_rho_fraction", ctypes.c_double),
        ("adaptive_rho_tolerance", ctypes.c_double),
        ("max_iter", ctypes.c_int),
        ("eps_abs", ctypes.c_double),
        ("eps_rel", ctypes.c_double),
        ("eps_prim_inf", ctypes.c_double),
        ("eps_dual_inf", ctypes.c_double),
        ("scaled_termination", ctypes.c_int),
        ("check_termination", ctypes.c_int),
        ("check_dualgap", ctypes.c_int),
        ("time_limit", ctypes.c_double),
        ("delta", ctypes.c_double),
        ("polish_refine_iter", ctypes.c_int),
    ]


class _Info(ctypes.Structure):
    """``OSQPInfo``."""

    _fields_ = [
        ("status", ctypes.c_char * 32),
        ("status_val", ctypes.c_int),
        ("status_polish", ctypes.c_int),
        ("obj_val", ctypes.c_double),
        ("dual_obj_val", ctypes.c_double),
        ("prim_res", ctypes.c_double),
        ("dual_res", ctypes.c_double),
        ("duality_gap", ctypes.c_double),
        ("iter", ctypes.c_int),
        ("rho_updates", ctypes.c_int),
        ("rho_estimate", ctypes.c_double),
        ("setup_time", ctypes.c_double),
        ("solve_time", ctypes.c_double),
        ("update_time", ctypes.c_double),
        ("polish_time", ctypes.c_double),
        ("run_time", ctypes.c_double),
        ("primdual_int", ctypes.c_double),
        ("rel_kkt_error", ctypes.c_double),
    ]


class _Solution(ctypes.Structure):
    """``OSQPSolution``."""

    _fields_ = [
        ("x", ctypes.c_void_p),
        ("y", ctypes.c_void_p),
        ("prim_inf_cert", ctypes.c_void_p),
        ("dual_inf_cert", ctypes.c_void_p),
    ]


class _Solver(ctypes.Structure):
    """``OSQPSolver``."""

    _fields_ = [
        ("settings", ctypes.c_void_p),
        ("solution", ctypes.c_void_p),
        ("info", ctypes.c_void_p),
        ("work", ctypes.c_void_p),
    ]


CSC = np.dtype(_Csc, align=True)
SETTINGS = np.dtype(_Settings, align=True)


def _info_dtype() -> np.dtype:
    """OSQPInfo's record dtype, the status string as 32 bytes (numba reads no byte strings)."""
    names: list[str] = []
    formats: list[Any] = []
    offsets: list[int] = []
    for field in _Info._fields_:
        name, kind = field[0], field[1]
        names.append(name)
        offsets.append(getattr(_Info, name).offset)
        if kind is ctypes.c_int:
            formats.append(np.dtype(np.int32))
        elif kind is ctypes.c_double:
            formats.append(np.dtype(np.float64))
        else:  # char[32]
            formats.append(np.dtype((np.uint8, (32,))))
    spec: dict[str, Any] = {
        "names": names,
        "formats": formats,
        "offsets": offsets,
        "itemsize": ctypes.sizeof(_Info),
    }
    return np.dtype(spec)  # type: ignore[call-overload]


INFO = _info_dtype()
_SOLVER_BYTES = ctypes.sizeof(_Solver)
_SOLUTION_BYTES = ctypes.sizeof(_Solution)

# The C functions' signatures (native.c_function's codes).
_SIGNATURES = {
    "osqp_setup": "i:ppppppiip",
    "osqp_solve": "i:p",
    "osqp_update_data_vec": "i:pppp",
    "osqp_update_data_mat": "i:pppippi",
    "osqp_update_rho": "i:pd",
    "osqp_cleanup": "i:p",
}
_CTYPES = {"p": ctypes.c_void_p, "i": ctypes.c_int, "d": ctypes.c_double}

_c_setup = c_function(_SIGNATURES["osqp_setup"])
_c_solve = c_function(_SIGNATURES["osqp_solve"])
_c_update_vec = c_function(_SIGNATURES["osqp_update_data_vec"])
_c_update_mat = c_function(_SIGNATURES["osqp_update_data_mat"])
_c_update_rho = c_function(_SIGNATURES["osqp_update_rho"])
_c_cleanup = c_function(_SIGNATURES["osqp_cleanup"])

# The handle's slots (int64): the C functions' addresses, then one solver's state.
(
    H_SETUP,
    H_SOLVE,
    H_UPDATE_VEC,
    H_UPDATE_MAT,
    H_UPDATE_RHO,
    H_CLEANUP,
    H_MEMMOVE,
    H_SOLVER,  # OSQPSolver * (0: none set up)
    H_INFO,  # its OSQPInfo *
    H_X,  # its solution's x, y (OSQPFloat *)
    H_Y,
    H_N,
    H_M,
    H_NNZ_P,
    H_NNZ_A,
    H_RHO,  # 1: osqp_update_rho(settings.rho) after each setup (as osqp.OSQP.setup does)
    H_SETUPS,  # setups so far
    H_LAST_P,  # 1: NativeOsqp.last_Px holds the P values last sent (solve_warm)
) = range(18)
N_HANDLE = 18


def _declare(library: Any, name: str) -> Any:
    function = getattr(library, name)
    codes = _SIGNATURES[name].split(":")[1]
    function.argtypes = [_CTYPES[c] for c in codes]
    function.restype = ctypes.c_int
    return function


def _library() -> Any:
    """The extension module as a ctypes library, or ``None`` where the mirror may not fit."""
    try:
        import osqp.ext_builtin as ext
    except ImportError:
        return None
    try:
        version = importlib.metadata.version("osqp")
    except importlib.metadata.PackageNotFoundError:  # pragma: no cover - a source checkout
        return None
    if ".".join(version.split(".")[:2]) not in LAYOUT_VERSIONS:
        return None
    if getattr(ext, "OSQP_USE_LONG", 1) != 0 or getattr(ext, "OSQP_USE_FLOAT", 1) != 0:
        return None
    try:
        # PyDLL: the GIL stays held during the setup calls from Python (OSQP prints through
        # Python's own functions), as it does in the compiled kernels.
        library = ctypes.PyDLL(ext.__file__)
        c_version = library.osqp_version
        c_version.restype = ctypes.c_char_p
        c_version.argtypes = []
        defaults = library.osqp_set_default_settings
        defaults.restype = None
        defaults.argtypes = [ctypes.c_void_p]
        for name in _SIGNATURES:
            _declare(library, name)
    except (OSError, AttributeError):  # pragma: no cover - a build that hides its C symbols
        return None
    if (c_version() or b"").decode() not in C_VERSIONS:
        return None
    if not _defaults_fit(defaults, ext):
        return None
    return library


def _defaults_fit(defaults: Any, ext: Any) -> bool:
    """Whether ``osqp_set_default_settings`` writes the mirrored struct as the extension's own
    settings object reads it, and nothing past its end."""
    size = ctypes.sizeof(_Settings)
    canary = 0x5A
    buffer = (ctypes.c_ubyte * (size + 64))(*([canary] * (size + 64)))
    defaults(ctypes.addressof(buffer))
    if any(b != canary for b in bytes(buffer)[size:]):
        return False
    mine = _Settings.from_buffer(buffer)
    theirs = ext.OSQPSettings()
    ext.osqp_set_default_settings(theirs)
    shown = [name for name, *_ in _Settings._fields_ if hasattr(theirs, name)]
    if len(shown) < 25:  # pragma: no cover - an extension that shows few of the settings
        return False
    for name in shown:
        value = getattr(theirs, name)
        value = int(value.value) if hasattr(value, "value") else value  # pybind enums
        if getattr(mine, name) != value:
            return False
    return mine.allocate_solution == 1 and mine.profiler_level == 0


_LIBRARY = _library()
#: Whether the OSQP workspace and the fused tick can call OSQP's C API from compiled code.
AVAILABLE = _LIBRARY is not None
#: The C functions' addresses (empty if unavailable).
ADDRESSES: dict[str, int] = (
    {name: ctypes.cast(getattr(_LIBRARY, name), ctypes.c_void_p).value or 0 for name in _SIGNATURES}
    if AVAILABLE
    else {}
)


def _dense_pattern(rows: int, cols: int, upper: bool) -> tuple[np.ndarray, np.ndarray]:
    """(column pointers, row indices) of a CSC pattern holding every entry (or the upper
    triangle), int32 — ``solvers._dense_csc``'s pattern."""
    indices: list[int] = []
    indptr = [0]
    for j in range(cols):
        indices.extend(range(j + 1) if upper else range(rows))
        indptr.append(len(indices))
    return np.array(indptr, dtype=np.int32), np.array(indices, dtype=np.int32)


class NativeOsqp:
    """One OSQP solver of n variables and m rows (l <= Ax <= u) on dense patterns — P's upper
    triangle and all of A, column by column as :class:`~scipy.sparse.csc_matrix` stores them —
    driven through OSQP's C API by :func:`setup` and :func:`solve`, with the buffers they use.

    Nothing is set up until :func:`setup` is called; the C solver is freed by :func:`cleanup`,
    by the next :func:`setup`, or when this object is collected.

    Args:
        n: variables; m: rows.
        settings: OSQP settings by their C names (``eps_abs``, ``polishing``, …; ``rho``, as
            with ``osqp.OSQP.setup``, is also applied by ``osqp_update_rho`` after each setup),
            on top of OSQP's defaults.

    Raises:
        RuntimeError: if :data:`AVAILABLE` is ``False``.
        ValueError: for a setting the C struct does not have.
    """

    def __init__(self, n: int, m: int, settings: dict[str, Any]) -> None:
        if _LIBRARY is None:
            raise RuntimeError("OSQP's C API is not available to compiled code (see AVAILABLE)")
        names = {name for name, *_ in _Settings._fields_}
        unknown = sorted(set(settings) - names)
        if unknown:
            raise ValueError(f"OSQP settings {unknown} are not fields of OSQPSettings")
        self.n, self.m = n, m
        #: OSQPSettings: OSQP's defaults, then ``settings``
        self.settings = np.zeros(1, dtype=SETTINGS)
        _LIBRARY.osqp_set_default_settings(self.settings.ctypes.data)
        for name, value in settings.items():
            self.settings[0][name] = value
        self.P_pointers, self.P_indices = _dense_pattern(n, n, upper=True)
        self.A_pointers, self.A_indices = _dense_pattern(m, n, upper=False)
        nnz_P, nnz_A = self.P_indices.shape[0], self.A_indices.shape[0]
        #: the two OSQPCscMatrix (P, A); :func:`setup` points their values at its arrays
        self.csc = np.zeros(2, dtype=CSC)
        for k, (rows, pointers, indices) in enumerate(
            ((n, self.P_pointers, self.P_indices), (m, self.A_pointers, self.A_indices))
        ):
            self.csc[k]["m"], self.csc[k]["n"] = rows, n
            self.csc[k]["p"], self.csc[k]["i"] = pointers.ctypes.data, indices.ctypes.data
            self.csc[k]["nzmax"], self.csc[k]["nz"] = indices.shape[0], -1
        #: the C functions' addresses and the solver's state (``H_*`` slots)
        self.handle = np.zeros(N_HANDLE, dtype=np.int64)
        for slot, name in (
            (H_SETUP, "osqp_setup"),
            (H_SOLVE, "osqp_solve"),
            (H_UPDATE_VEC, "osqp_update_data_vec"),
            (H_UPDATE_MAT, "osqp_update_data_mat"),
            (H_UPDATE_RHO, "osqp_update_rho"),
            (H_CLEANUP, "osqp_cleanup"),
        ):
            self.handle[slot] = ADDRESSES[name]
        self.handle[H_MEMMOVE] = MEMMOVE
        self.handle[H_N], self.handle[H_M] = n, m
        self.handle[H_NNZ_P], self.handle[H_NNZ_A] = nnz_P, nnz_A
        self.handle[H_RHO] = "rho" in settings
        #: the bounds as OSQP gets them, clipped to ±OSQP_INFTY (rows l, u)
        self.bounds = np.zeros((2, m))
        #: the last solve's OSQPInfo, primal x (n) and dual y (m)
        self.info = np.zeros(1, dtype=INFO)
        self.x = np.zeros(n)
        self.y = np.zeros(m)
        #: P's values as last sent to OSQP (:func:`solve_warm`: valid if ``handle[H_LAST_P]``)
        self.last_Px = np.zeros(nnz_P)
        self._finalizer = weakref.finalize(self, _free, self.handle, _LIBRARY.osqp_cleanup)

    def pattern(self) -> tuple[sp.csc_matrix, sp.csc_matrix]:
        """P's and A's patterns as scipy matrices (values zero), for ``osqp.OSQP.setup``."""
        n, m = self.n, self.m
        P = sp.csc_matrix(
            (np.zeros(self.P_indices.shape[0]), self.P_indices, self.P_pointers), shape=(n, n)
        )
        A = sp.csc_matrix(
            (np.zeros(self.A_indices.shape[0]), self.A_indices, self.A_pointers), shape=(m, n)
        )
        return P, A

    @property
    def status(self) -> str:
        """The last solve's status string (``OSQPInfo.status``, e.g. ``"solved"``)."""
        return bytes(self.info[0]["status"]).split(b"\0")[0].decode(errors="replace")

    def close(self) -> None:
        """Free the C solver now (nothing is set up afterwards)."""
        _free(self.handle, _LIBRARY.osqp_cleanup)


def _free(handle: np.ndarray, osqp_cleanup: Any) -> None:
    solver = int(handle[H_SOLVER])
    handle[H_SOLVER] = handle[H_INFO] = handle[H_X] = handle[H_Y] = 0
    if solver:
        osqp_cleanup(solver)


@njit(cache=True)
def _clip_bounds(lower: np.ndarray, upper: np.ndarray, bounds: np.ndarray) -> None:
    """``np.maximum(l, -OSQP_INFTY)``, ``np.minimum(u, OSQP_INFTY)`` (NaN stays NaN)."""
    for i in range(lower.shape[0]):
        low, up = lower[i], upper[i]
        bounds[0, i] = -INFTY if low < -INFTY else low
        bounds[1, i] = INFTY if up > INFTY else up


@njit(cache=True)
def cleanup(handle: np.ndarray) -> int:
    """``osqp_cleanup`` of the handle's solver (if any); returns its code."""
    solver = handle[H_SOLVER]
    handle[H_SOLVER] = 0
    handle[H_INFO] = handle[H_X] = handle[H_Y] = 0
    if solver == 0:
        return 0
    return _c_cleanup(handle[H_CLEANUP], solver)


@njit(cache=True)
def _fits(
    handle: np.ndarray,
    Px: np.ndarray,
    Ax: np.ndarray,
    q: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    bounds: np.ndarray,
) -> bool:
    n, m = handle[H_N], handle[H_M]
    return (
        Px.shape[0] == handle[H_NNZ_P]
        and Ax.shape[0] == handle[H_NNZ_A]
        and q.shape[0] == n
        and lower.shape[0] == m
        and upper.shape[0] == m
        and bounds.shape[0] == 2
        and bounds.shape[1] == m
        and Px.flags.c_contiguous
        and Ax.flags.c_contiguous
        and q.flags.c_contiguous
        and bounds.flags.c_contiguous
    )


@njit(cache=True)
def setup(
    handle: np.ndarray,
    csc: np.ndarray,
    settings: np.ndarray,
    Px: np.ndarray,
    Ax: np.ndarray,
    q: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    bounds: np.ndarray,
) -> int:
    """Set the solver up afresh (the previous one freed): ``osqp.OSQP().setup(P, q, A, l, u,
    **settings)`` on the handle's patterns.

    Args:
        handle, csc, settings, bounds: a :class:`NativeOsqp`'s arrays.
        Px: P's upper triangle in pattern order; ``Ax`` A in pattern order (column by
            column); ``q`` (n,), ``lower`` and ``upper`` (m,) the rest of the QP (l, u). All
            C-contiguous float64.

    Returns:
        0, OSQP's error code (nothing set up), or :data:`MISFIT` (nothing called).
    """
    if not (
        _fits(handle, Px, Ax, q, lower, upper, bounds)
        and csc.shape[0] == 2
        and settings.shape[0] == 1
    ):
        return MISFIT
    cleanup(handle)
    _clip_bounds(lower, upper, bounds)
    csc[0].x = Px.ctypes.data
    csc[1].x = Ax.ctypes.data
    row = csc.ctypes.data + csc.itemsize  # &csc[1]
    flag = _c_setup(
        handle[H_SETUP],
        handle.ctypes.data + 8 * H_SOLVER,  # OSQPSolver **: written into the handle
        csc.ctypes.data,
        q.ctypes.data,
        row,
        bounds.ctypes.data,
        bounds.ctypes.data + 8 * bounds.shape[1],
        handle[H_M],
        handle[H_N],
        settings.ctypes.data,
    )
    csc[0].x = 0  # (OSQP copied the values; the arrays need not outlive the call)
    csc[1].x = 0
    if flag != 0:
        handle[H_SOLVER] = 0  # (osqp_setup frees what it allocated on failure)
        return flag
    handle[H_SETUPS] += 1
    pointers = np.zeros(4, dtype=np.int64)  # OSQPSolver: settings, solution, info, work
    memmove(handle[H_MEMMOVE], pointers.ctypes.data, handle[H_SOLVER], 32)
    handle[H_INFO] = pointers[2]
    if pointers[1] == 0:  # no solution allocated (allocate_solution = 0): nothing to read
        cleanup(handle)
        return MISFIT
    memmove(handle[H_MEMMOVE], pointers.ctypes.data, pointers[1], 32)
    handle[H_X] = pointers[0]
    handle[H_Y] = pointers[1]
    if handle[H_RHO] != 0:
        flag = _c_update_rho(handle[H_UPDATE_RHO], handle[H_SOLVER], settings[0].rho)
        if flag != 0:
            cleanup(handle)
            return flag
    return 0


@njit(cache=True)
def solve(
    handle: np.ndarray,
    update: int,
    Px: np.ndarray,
    Ax: np.ndarray,
    q: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    bounds: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    info: np.ndarray,
) -> tuple[int, int, int, float]:
    """Update the set-up solver and solve (``osqp.OSQP.update`` then ``solve``), warm-started
    from its last iterate if the settings say so; x and y copied into ``x``, ``y``, OSQPInfo
    into ``info``.

    Args:
        handle, bounds, info: a :class:`NativeOsqp`'s arrays; x (≥ n), y (≥ m) buffers.
        update: 0 — nothing (solve what :func:`setup` set up); 1 — q, l, u and A's values;
            2 — and P's.
        Px: and ``Ax``, ``q``, ``lower``, ``upper``: as for :func:`setup` (only read as
            ``update`` says).

    Returns:
        (OSQP's status value — 1 solved, see ``osqp_api_constants.h`` —, its polishing status
        — 1 polished —, its iterations, its own time for the update and solve [s]);
        :data:`MISFIT` (nothing called), :data:`NOT_SET_UP`, or :data:`C_ERROR` with OSQP's
        error code as the second value.
    """
    if not (
        _fits(handle, Px, Ax, q, lower, upper, bounds)
        and x.shape[0] >= handle[H_N]
        and y.shape[0] >= handle[H_M]
        and info.shape[0] == 1
    ):
        return MISFIT, 0, 0, 0.0
    solver = handle[H_SOLVER]
    if solver == 0:
        return NOT_SET_UP, 0, 0, 0.0
    if update > 0:
        _clip_bounds(lower, upper, bounds)
        flag = _c_update_vec(
            handle[H_UPDATE_VEC],
            solver,
            q.ctypes.data,
            bounds.ctypes.data,
            bounds.ctypes.data + 8 * bounds.shape[1],
        )
        if flag != 0:
            return C_ERROR, flag, 0, 0.0
        flag = _c_update_mat(
            handle[H_UPDATE_MAT],
            solver,
            Px.ctypes.data if update > 1 else np.uint64(0),  # (one integer type: an address)
            0,
            handle[H_NNZ_P] if update > 1 else 0,  # (0 with no values, as osqp.OSQP passes)
            Ax.ctypes.data,
            0,
            handle[H_NNZ_A],
        )
        if flag != 0:
            return C_ERROR, flag, 0, 0.0
    flag = _c_solve(handle[H_SOLVE], solver)
    memmove(handle[H_MEMMOVE], info.ctypes.data, handle[H_INFO], info.itemsize)
    n, m = handle[H_N], handle[H_M]
    memmove(handle[H_MEMMOVE], x.ctypes.data, handle[H_X], 8 * n)
    memmove(handle[H_MEMMOVE], y.ctypes.data, handle[H_Y], 8 * m)
    if flag != 0:
        return C_ERROR, flag, 0, 0.0
    r = info[0]
    return r.status_val, r.status_polish, r.iter, r.run_time


@njit(cache=True)
def _same(a: np.ndarray, b: np.ndarray) -> bool:
    """``np.array_equal(a, b)`` (a NaN is never equal)."""
    if a.shape[0] != b.shape[0]:
        return False
    for i in range(a.shape[0]):  # noqa: SIM110 - a loop numba compiles
        if a[i] != b[i]:  # (True for a NaN)
            return False
    return True


@njit(cache=True)
def solve_warm(
    handle: np.ndarray,
    csc: np.ndarray,
    settings: np.ndarray,
    Px: np.ndarray,
    last_Px: np.ndarray,
    Ax: np.ndarray,
    q: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    bounds: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    info: np.ndarray,
) -> tuple[int, int, int, float]:
    """One tick of the persistent workspace (``OsqpWorkspace._solve``'s calls): set up if no
    solver is (a first tick, after a row-count change or a failure), else update — P's values
    only if they changed since the last call — and solve, warm-started.

    Args:
        handle, csc, settings, last_Px, bounds, info: a :class:`NativeOsqp`'s arrays.
        Px: and ``Ax``, ``q``, ``lower``, ``upper``, ``x``, ``y``: as for :func:`setup` and
            :func:`solve`.

    Returns:
        :func:`solve`'s answer; :data:`C_ERROR` with the code if the setup failed. After an
        error the solver is freed (the next call sets up afresh), as after ``osqp.OSQP``
        raising.
    """
    if handle[H_SOLVER] == 0:
        flag = setup(handle, csc, settings, Px, Ax, q, lower, upper, bounds)
        if flag != 0:
            handle[H_LAST_P] = 0
            return (MISFIT if flag == MISFIT else C_ERROR), flag, 0, 0.0
        update = 0
    elif handle[H_LAST_P] != 0 and _same(Px, last_Px):
        update = 1
    else:
        update = 2
    answer = solve(handle, update, Px, Ax, q, lower, upper, bounds, x, y, info)
    if answer[0] in (MISFIT, C_ERROR, NOT_SET_UP):
        cleanup(handle)
        handle[H_LAST_P] = 0
        return answer
    if last_Px.shape[0] == Px.shape[0]:
        last_Px[:] = Px
        handle[H_LAST_P] = 1
    return answer
