"""Eq. 14 compiled: the atlas' decomposition and match of one sample, inside a control tick.

:class:`~safe_manip.atlas.StiffnessAtlas` matches every sample of the stream by the
frame-invariant decomposition (:func:`~safe_manip.eigenscrew.invariant_eigenscrews`, without
the lines) of K and of its region's next mean and predicted K, the eigenspaces of the sample's
screws and Eq. 14 against every region. In numpy that is ~100 calls on 6 × 6 arrays: 0.3–0.5
ms, and up to 1 ms inside a control loop whose caches the ticks between two samples have filled
— a tick of the 1 kHz loop spent on a part the control does not need. Here the same
arithmetic is a few compiled calls (numba, cached on disk), tens of microseconds.

The numbers are those of the numpy functions to rounding, not bit for bit: LAPACK's ``syevd``
is called through numba's bindings rather than numpy's, and sums run in loops rather than
BLAS. The decisions (which screws are significant, which groups, which regions match) are
thresholds on those numbers and agree but for a sample within rounding of a threshold
(``tests/test_atlas_kernels.py`` checks the numbers to 1e-9; ``tests/test_atlas.py`` the match
against the straightforward Eq. 14 and the atlas against a reference Algorithm 2 along shipped
paths, exact and noisy). The one case the kernels leave to numpy is a K whose centre of
stiffness is not unique (a translational block of rank ≤ 1, ``_centre_of_rank_one``):
:func:`invariant_axes` then reports it and the caller decomposes in numpy.

Algorithm 3's first slice, the classification's decomposition (:func:`invariant_eigenscrews`,
for :func:`~safe_manip.constraints.classify`), takes the same compiled axes and reads their lines
in numpy.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .eigenscrew import (
    Eigenscrews,
    _Axes,
    _eigenscrews_of,
    _invariant_eigenscrews,
    _symmetric_part,
)

# The thresholds of safe_manip.eigenscrew and safe_manip.atlas, mirrored (DEGENERATE_RTOL is
# tested equal to its named original; the other two are literals there).
CENTRE_FLOOR = 1e-12  # G's smallest eigenvalue over its largest below which c is not unique
DEGENERATE_RTOL = 1e-9  # eigenvalues closer than this (relative) share an eigenspace
SCREW_FLOOR = 1e-12  # the significance threshold's floor on the translational stiffness [N/m]


@njit(cache=True)
def _centre(Ks: np.ndarray) -> tuple[np.ndarray, bool]:
    """The centre of stiffness c (3,) of a symmetric part Ks (6, 6) (eigenscrew._centres) and
    whether it is unique."""
    A = np.ascontiguousarray(Ks[:3, :3])
    A2 = A @ A
    trace = A2[0, 0] + A2[1, 1] + A2[2, 2]
    G = -A2
    for i in range(3):
        G[i, i] += trace
    C = A @ np.ascontiguousarray(Ks[:3, 3:])
    g = np.empty(3)  # 2 vee(C − Cᵀ) = 2 unSkew(C)
    g[0] = C[2, 1] - C[1, 2]
    g[1] = C[0, 2] - C[2, 0]
    g[2] = C[1, 0] - C[0, 1]
    w, U = np.linalg.eigh(G)
    if not w[0] > CENTRE_FLOOR * max(w[2], 1e-300):
        return np.zeros(3), False
    Ut_g = U.T @ g
    return -(U @ (Ut_g / w)), True


@njit(cache=True)
def _skew(v: np.ndarray) -> np.ndarray:
    """[v]× (3, 3), as ``pin.skew``."""
    S = np.zeros((3, 3))
    S[0, 1], S[0, 2], S[1, 2] = -v[2], v[1], -v[0]
    S[1, 0], S[2, 0], S[2, 1] = v[2], -v[1], v[0]
    return S


@njit(cache=True)
def _about(K: np.ndarray, c: np.ndarray, wrench: np.ndarray, has_wrench: bool) -> np.ndarray:
    """The symmetric part of K moved to the point c (spatial.shift_stiffness by −c)."""
    # X* = [[I, 0], [[o]×, I]], X⁻¹ = [[I, −[o]×], [0, I]] with o = −c.
    S = _skew(-c)
    X_dual = np.eye(6)
    X_dual[3:, :3] = S
    X_inv = np.eye(6)
    X_inv[:3, 3:] = -S
    Kb = X_dual @ np.ascontiguousarray(K) @ X_inv
    if has_wrench:
        Kb[3:, 3:] -= _skew(wrench[:3]) @ S
    return 0.5 * (Kb + Kb.T)


@njit(cache=True)
def _purest_basis(values: np.ndarray, vectors: np.ndarray, Kt: np.ndarray) -> None:
    """Within each degenerate eigenspace, the basis turned to pure translations/rotations
    (eigenscrew._purest_basis), in place."""
    tol = DEGENERATE_RTOL * max(abs(values[0]), abs(values[5]), 1e-300)
    start = 0
    for i in range(1, 7):
        if i < 6 and values[i] - values[i - 1] <= tol:
            continue
        if i - start > 1:
            V = np.ascontiguousarray(vectors[:, start:i])
            top = np.ascontiguousarray(V[:3])
            _, U = np.linalg.eigh(top.T @ top)
            V = V @ U
            vectors[:, start:i] = V
            KV = Kt @ V
            for j in range(i - start):
                values[start + j] = np.sum(V[:, j] * KV[:, j])
        start = i


@njit(cache=True)
def invariant_axes(
    K: np.ndarray, wrench: np.ndarray, has_wrench: bool, length_scale: float
) -> tuple[
    np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool
]:
    """eigenscrew._invariant_axes of a stack K (B, 6, 6), in the paper's layout: the axes'
    values (B, 6), unit vectors (B, 6, 6, columns), translational shares ``|f|²`` (B, 6) and flags
    (B, 6), each K's translational stiffness (B,), centre of stiffness (B, 3) and symmetric part
    moved there (B, 6, 6); and False (the rest unset) if a centre is not unique."""
    B = K.shape[0]
    values = np.zeros((B, 6))
    vectors = np.zeros((B, 6, 6))
    shares = np.zeros((B, 6))
    translational = np.zeros((B, 6), dtype=np.bool_)
    k_ref = np.zeros(B)
    centres = np.zeros((B, 3))
    moved = np.zeros((B, 6, 6))
    inv_L = 1.0 / length_scale
    weights = np.array([1.0, 1.0, 1.0, inv_L, inv_L, inv_L])
    for b in range(B):
        Kb = np.ascontiguousarray(K[b])
        Ks = 0.5 * (Kb + Kb.T)
        k_ref[b] = max(0.0, np.linalg.eigvalsh(np.ascontiguousarray(Ks[:3, :3]))[2])
        c, unique = _centre(Ks)
        if not unique:
            return values, vectors, shares, translational, k_ref, centres, moved, False
        Kc = _about(Kb, c, wrench, has_wrench)
        centres[b] = c
        moved[b] = Kc
        Kt = Kc * np.outer(weights, weights)
        lam, V = np.linalg.eigh(Kt)
        lam = lam.copy()
        V = np.asfortranarray(V).copy()
        _purest_basis(lam, V, Kt)
        share = np.zeros(6)
        for j in range(6):
            share[j] = V[0, j] ** 2 + V[1, j] ** 2 + V[2, j] ** 2
        # The paper's layout: translational first, then rotational, each stiffest first (a
        # stable sort on (rotational, −λ), as numpy's lexsort).
        order = np.arange(6)
        for i in range(1, 6):
            j = i
            while j > 0:
                a, z = order[j - 1], order[j]
                rot_a, rot_z = share[a] < 0.5, share[z] < 0.5
                if (rot_z < rot_a) or (rot_z == rot_a and lam[z] > lam[a]):
                    order[j - 1], order[j] = z, a
                    j -= 1
                else:
                    break
        for j in range(6):
            col = V[:, order[j]]
            largest = 0
            for i in range(1, 6):
                if abs(col[i]) > abs(col[largest]):
                    largest = i
            sign = -1.0 if col[largest] < 0.0 else 1.0
            vectors[b, :, j] = sign * col
            values[b, j] = lam[order[j]]
            shares[b, j] = share[order[j]]
            translational[b, j] = share[order[j]] >= 0.5
    return values, vectors, shares, translational, k_ref, centres, moved, True


@njit(cache=True)
def scaled_screws(
    values: np.ndarray, vectors: np.ndarray, k_ref: float, gamma_c: float
) -> np.ndarray:
    """λ-scaled eigenscrews (6, n) of the significant (non-free) axes (atlas._scaled_screws)."""
    threshold = gamma_c * max(k_ref, SCREW_FLOOR)
    n = 0
    for j in range(6):
        n += values[j] >= threshold
    screws = np.empty((6, n))
    k = 0
    for j in range(6):
        if values[j] >= threshold:
            screws[:, k] = vectors[:, j] * values[j]
            k += 1
    return screws


@njit(cache=True)
def eigenspaces(
    local: np.ndarray, gamma: float, floor: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """atlas._Eigenspaces.of for one K's (orthogonal) screws (6, n): values ascending, unit
    basis (6, m), the group of each (0, 1, …), the normalisation's floor."""
    n = local.shape[1]
    norms = np.zeros(n)
    for j in range(n):
        norms[j] = np.sum(local[:, j] * local[:, j])
    kept = np.flatnonzero(norms > 0.0)
    values = np.sqrt(norms[kept])
    order = np.argsort(values, kind="mergesort")
    values = values[order]
    m = values.size
    basis = np.empty((6, m))
    for j in range(m):
        basis[:, j] = local[:, kept[order[j]]] / values[j]
    scale = floor * values[m - 1] if m else 0.0
    group = np.zeros(m, dtype=np.int64)
    g = 0
    for k in range(1, m):
        if not values[k] - values[k - 1] < gamma * max(values[k], scale):
            g += 1
        group[k] = g
    return values, basis, group, scale


@njit(cache=True)
def all_found(
    units: np.ndarray,
    screw_values: np.ndarray,
    unused: np.ndarray,
    sets: int,
    width: int,
    values: np.ndarray,
    basis: np.ndarray,
    group: np.ndarray,
    gamma: float,
    scale: float,
) -> np.ndarray:
    """atlas._ScrewTable.all_found: whether each of ``sets`` sets' every screw has a match in
    the eigenspaces (values, basis, group) of :func:`eigenspaces`."""
    found = np.zeros(sets, dtype=np.bool_)
    m = values.size
    if m == 0:
        return found
    for r in range(sets):
        every = True
        for i in range(r * width, (r + 1) * width):
            if unused[i]:
                continue
            v = screw_values[i]
            # Only the two local values ranked around λ_i, and their groups, can pass: the
            # groups lie at least γ max(λ, scale) apart (see _Eigenspaces), so any other
            # group's nearest value λ_k is further than γ max(λ_k, scale) from λ_i, and as the
            # alignment is at most 1 its distance is at least (λ_i − λ_k)².
            rank = np.searchsorted(values, v)
            below, above = min(max(rank - 1, 0), m - 1), min(rank, m - 1)
            # In one group only its value nearer λ_i is its nearest (the smaller on a tie).
            one_group = group[below] == group[above]
            above_nearer = abs(values[above] - v) < abs(values[below] - v)
            hit = False
            for candidate, is_above in ((below, False), (above, True)):
                if one_group and above_nearer != is_above:
                    continue
                # e_i · (Π e_i / ‖Π e_i‖) = ‖Π e_i‖ = ‖Bᵀ e_i‖ (B the group's orthonormal
                # basis), so |s_i − λ_k Π e_i / ‖Π e_i‖|² expands to the distance below.
                aligned = 0.0
                for k in range(m):
                    if group[k] == group[candidate]:
                        p = np.sum(basis[:, k] * units[:, i])
                        aligned += p * p
                nearest = values[candidate]
                distance = v * v + nearest * nearest - 2.0 * v * nearest * np.sqrt(aligned)
                if distance < (gamma * max(nearest, scale)) ** 2:
                    hit = True
                    break
            if not hit:
                every = False
                break
        found[r] = every
    return found


def invariant_eigenscrews(
    K: np.ndarray, wrench: np.ndarray | None, length_scale: float
) -> tuple[Eigenscrews, np.ndarray]:
    """eigenscrew._invariant_eigenscrews (arguments valid already) with the axes compiled: the
    screws, and the symmetric part of K about its centre (6, 6), which the constraint library
    reads too; in numpy if the centre is not unique."""
    _, asymmetry = _symmetric_part(K)
    w = np.zeros(6) if wrench is None else np.array(wrench, dtype=float)
    values, vectors, shares, translational, k_ref, centres, moved, unique = invariant_axes(
        np.array(K, dtype=float, order="C")[None], w, wrench is not None, float(length_scale)
    )
    if not unique:
        return _invariant_eigenscrews(K, wrench, length_scale)
    axes = _Axes(values[0], vectors[0], shares[0], translational[0])
    screws = _eigenscrews_of(axes, length_scale, centres[0], float(k_ref[0]), asymmetry, True)
    return screws, moved[0]


_PREPARED: list[bool] = []


def prepare() -> None:
    """Load (or compile) the kernels for the types the atlas gives them, once per process: a
    control tick's first atlas slice would otherwise stall on it (~10–100 ms from numba's
    disk cache, seconds compiling)."""
    if _PREPARED:
        return
    K = np.eye(6)[None] * np.array([1.0, 2.0, 3.0, 0.1, 0.2, 0.3])
    values, vectors, _, _, k_ref, _, _, _ = invariant_axes(K, np.zeros(6), False, 0.05)
    screws = scaled_screws(values[0], vectors[0], float(k_ref[0]), 0.1)
    local, basis, group, scale = eigenspaces(np.ascontiguousarray(screws), 0.25, 0.1)
    units, unused = np.zeros((6, 6)), np.ones(6, dtype=np.bool_)
    all_found(units, np.zeros(6), unused, 1, 6, local, basis, group, 0.25, float(scale))
    _PREPARED.append(True)
