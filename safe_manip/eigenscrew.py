"""Eigenscrew decomposition of a stiffness, screw axes as lines, and Table II axis classes.

Paper section IV-C: a local stiffness K is decomposed into eigenscrews (Eq. 13); each one is a
spring along a screw axis with a pitch (Eq. 15) and is classified by its stiffness λ and pitch h
(Table II). Two decompositions are offered:

- :func:`eigenscrews` is the paper's: eig(K) as given (K's units, about K's reference point),
  laid out as Eqs. 16–18. It mixes N/m with N·m/rad, so it changes with the length unit and the
  reference point; it is what the paper printed, and what ``safe-manip classify`` shows first.
- :func:`invariant_eigenscrews` is the frame-invariant variant the classification uses: K moved
  to its centre of stiffness and rotations weighted by a characteristic length L. Its eigenvalues
  (all in N/m) and its axes as lines do not depend on the reference point, the axes or the
  length unit of K.

Conventions (DESIGN.md section 3): K is (6, 6) with δw = −K δξ, twist ξ = [δ; θ], wrench
w = [f; m] about K's reference point, in K's axes. An eigenvector e = [a; b] of a symmetric K is
a twist and, through K e = λ e, the wrench it causes. Its **pitch** is read as the paper's
results read it (DESIGN.md): as a wrench, ``h = f·m / |f|²``, so h ≈ 0 is a translational (force)
axis and large ``|h|`` a rotational one; a pure moment (f = 0) has h = ±inf. Table II's column
headings (h < γ_θ "rotation", h > γ_x "translation") contradict that text: they hold for the
*twist* pitch ``δ·θ / |θ|²``. Both pitches are kept; :func:`classify_axes` documents which one
decides what.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
import pinocchio as pin

from ._validation import as_matrix, as_positive, as_vector
from .exceptions import InvalidArgumentError
from .spatial import shift_stiffness, shift_twist, shift_wrench

__all__ = [
    "DEFAULT_LENGTH_SCALE",
    "AxisClass",
    "AxisThresholds",
    "Eigenscrews",
    "Line",
    "axis_angle",
    "centre_of_stiffness",
    "classify_axes",
    "eigenscrews",
    "invariant_eigenscrews",
    "line_distance",
    "stiffness_ratios",
]

#: Default characteristic length L [m] that weighs rotations against translations: a rotation
#: θ counts like a displacement L θ. 5 cm, between the equivalent lever arms sqrt(k_θ / k_x) of
#: the environments that leave rotations free (line springs, membranes: 1–2 cm) and of those that
#: hold them (the flexure's twisting and in-plane bending: 7–12 cm).
DEFAULT_LENGTH_SCALE = 0.05  # [m]

# A unit screw vector whose force (moment) part is below this is a pure moment (force).
_PURE = 1e-9
_COLUMNS = np.arange(6)
# Eigenvalues closer than this (relative to the largest |λ|) are one degenerate eigenspace.
_DEGENERATE_RTOL = 1e-9
_EYE3 = np.eye(3)
_EYE3.setflags(write=False)


# --------------------------------------------------------------------------------------------
# Lines
# --------------------------------------------------------------------------------------------


class Line(NamedTuple):
    """A directed line: unit direction and its point closest to the reference point.

    Attributes:
        direction: (3,) unit vector.
        point: (3,) point of the line nearest the reference point (the foot of the
            perpendicular), so ``|point|`` is the line's distance from it (its lever arm)
            [length unit of K].
    """

    direction: np.ndarray
    point: np.ndarray

    @property
    def moment(self) -> np.ndarray:
        """Plücker moment m = p × l (3,)."""
        return self.plucker[3:]

    @property
    def plucker(self) -> np.ndarray:
        """Plücker coordinates [l; m] (6,) about the reference point.

        The unit force along the line, carried from its point p to the reference point.
        """
        return shift_wrench(np.concatenate([self.direction, np.zeros(3)]), self.point)

    def moved(self, rotation: np.ndarray | None = None, offset: np.ndarray | None = None) -> Line:
        """The same line in other coordinates: p ↦ R p + offset (old → new frame)."""
        R = np.eye(3) if rotation is None else np.asarray(rotation, dtype=float)
        t = np.zeros(3) if offset is None else np.asarray(offset, dtype=float)
        return _line(R @ self.direction, R @ self.point + t)


def _line(direction: np.ndarray, point: np.ndarray) -> Line:
    d = direction / np.linalg.norm(direction)
    foot = point - (point @ d) * d
    d.setflags(write=False)
    foot.setflags(write=False)
    return Line(d, foot)


def axis_angle(u: np.ndarray, v: np.ndarray) -> float:
    """Angle between two undirected axes, ``acos(|u·v|)`` [rad] in [0, π/2] (ScrewNet's metric)."""
    a = np.asarray(u, dtype=float)
    b = np.asarray(v, dtype=float)
    c = abs(float(a @ b)) / (float(np.linalg.norm(a)) * float(np.linalg.norm(b)))
    return math.acos(min(1.0, c))


def line_distance(a: Line, b: Line, parallel_tol: float = 1e-9) -> float:
    """Distance between two lines from their Plücker coordinates [length unit].

    .. math::

        d = \\frac{|l_1 \\cdot m_2 + l_2 \\cdot m_1|}{|l_1 \\times l_2|}

    Parallel lines (``|l₁ × l₂| <= parallel_tol``) have no unique closest pair: their constant
    distance ``|l₁ × (p₂ − p₁)|`` is returned.
    """
    s = float(np.linalg.norm(pin.skew(a.direction) @ b.direction))
    if s <= parallel_tol:
        return float(np.linalg.norm(pin.skew(a.direction) @ (b.point - a.point)))
    return abs(float(a.direction @ b.moment + b.direction @ a.moment)) / s


# --------------------------------------------------------------------------------------------
# Decomposition
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Eigenscrews:
    """Eigenscrews of a stiffness, from :func:`eigenscrews` or :func:`invariant_eigenscrews`.

    The n = 6 axes are laid out as in the paper's results (Eqs. 16–17, 20–21, 23–24): the
    translational (force-dominated) axes first, stiffest first, then the rotational ones,
    stiffest first. Arrays are read-only.

    Coordinates: ``vectors`` are unit 6-vectors [f; m / L] = [δ; L θ] about ``center`` (a point
    given relative to K's reference point, in K's axes and length unit). For the paper's
    decomposition ``center`` = 0 and L = 1 (K's own units), so ``vectors`` are plain eigenvectors.

    Attributes:
        values: (6,) eigenvalues of the symmetric part. Paper's decomposition: K's units
            (N/m for translational, N·m/rad for rotational axes); invariant one: all in N/m
            (a rotational axis' k_θ / L²). Negative values mean the load destabilises that axis.
        vectors: (6, 6) unit eigenvectors as columns, sign chosen so that the largest-magnitude
            entry is positive. Within a degenerate eigenspace (a repeated or a zero eigenvalue,
            any basis is an eigenbasis) the basis of purest translations and rotations is chosen,
            so the result does not depend on round-off.
        pitches: (6,) wrench pitch ``h = f·m / |f|²`` [length]; ±inf for a pure moment.
        twist_pitches: (6,) twist pitch ``δ·θ / |θ|²`` [length]; ±inf for a pure translation.
        translational: (6,) bool, the axis is force-dominated, ``|f| >= |m| / L`` (read as a
            wrench: its line is the force's line of action); otherwise it is moment-dominated
            (read as a twist: its line is the rotation axis).
        lines: the six axes as lines, relative to K's reference point (see :class:`Line`).
        center: (3,) the point the vectors are taken about, relative to K's reference point.
        length_scale: L [length], the weight of rotations.
        translational_stiffness: largest eigenvalue of the translational block of the
            symmetric part [N/m per K's length unit]: the same about every point, the reference
            of the relative thresholds.
        asymmetry: ‖K − Kᵀ‖ / (2 ‖K‖) in [0, 1]. Only the symmetric part is decomposed (see
            :func:`eigenscrews`); this says how much was set aside.
        invariant: whether this is the frame-invariant decomposition.
    """

    values: np.ndarray
    vectors: np.ndarray
    pitches: np.ndarray
    twist_pitches: np.ndarray
    translational: np.ndarray
    lines: tuple[Line, ...]
    center: np.ndarray
    length_scale: float
    translational_stiffness: float
    asymmetry: float
    invariant: bool

    def __len__(self) -> int:
        return int(self.values.shape[0])

    @property
    def directions(self) -> np.ndarray:
        """(6, 3) unit direction of each axis (force direction or rotation axis)."""
        return np.array([line.direction for line in self.lines])

    @property
    def points(self) -> np.ndarray:
        """(6, 3) point of each axis nearest K's reference point."""
        return np.array([line.point for line in self.lines])

    def twist(self, i: int) -> np.ndarray:
        """The i-th axis as a twist [δ; θ] (6,) about K's reference point, K's units."""
        a, b = self.vectors[:3, i], self.vectors[3:, i] / self.length_scale
        # A twist about `center` seen from the reference point r: δ_r = δ_c + θ × (r − c).
        return shift_twist(np.concatenate([a, b]), -self.center)

    def wrench(self, i: int) -> np.ndarray:
        """The i-th axis as a wrench [f; m] (6,) about K's reference point, K's units."""
        f, m = self.vectors[:3, i], self.vectors[3:, i] * self.length_scale
        # m_r = m_c + (c − r) × f.
        return shift_wrench(np.concatenate([f, m]), self.center)


def _symmetric_part(K: np.ndarray) -> tuple[np.ndarray, float]:
    Ks = 0.5 * (K + K.T)
    norm = float(np.linalg.norm(K))
    asym = 0.0 if norm == 0.0 else 0.5 * float(np.linalg.norm(K - K.T)) / norm
    return Ks, min(1.0, asym)


def _pitches(uu: np.ndarray, uv: np.ndarray, scale: float) -> np.ndarray:
    """scale · u·v / |u|² per column from |u|² and u·v (n,); ±inf where u vanishes (a pure v)."""
    pure = uu <= _PURE * _PURE
    if not pure.any():
        return scale * uv / uu
    h = scale * uv / np.where(pure, 1.0, uu)
    # Pure: +inf, or the sign of u·v when that is more than round-off.
    h[pure] = np.where(np.abs(uv[pure]) > _PURE, np.copysign(np.inf, uv[pure]), np.inf)
    return h


def _cross_columns(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a_j × b_j (3, n) of the columns of two (3, n) arrays, as [a_j]× b_j (``pin.skew``)."""
    return np.array([pin.skew(u) @ v for u, v in zip(a.T, b.T, strict=True)]).T


def _purest_basis(values: np.ndarray, vectors: np.ndarray, Kt: np.ndarray) -> np.ndarray:
    """Within each degenerate eigenspace, rotate the basis to pure translations/rotations."""
    vals = values.tolist()
    tol = _DEGENERATE_RTOL * max(abs(vals[0]), abs(vals[-1]), 1e-300)
    start = 0
    n = len(vals)
    for i in range(1, n + 1):
        if i < n and vals[i] - vals[i - 1] <= tol:
            continue
        if i - start > 1:
            V = vectors[:, start:i]
            top = V[:3]
            _, U = np.linalg.eigh(top.T @ top)  # principal translational content
            V = V @ U
            vectors[:, start:i] = V
            values[start:i] = np.einsum("ij,ij->j", V, Kt @ V)
        start = i
    return values


class _Axes(NamedTuple):
    """The six axes of each K̃ = W K_s W of a stack (B, 6, 6), before they are read as lines
    (see :class:`Eigenscrews`).

    Attributes:
        values: (B, 6) eigenvalues, in the paper's layout.
        vectors: (B, 6, 6) unit eigenvectors as columns, same order, signs fixed.
        trans_share: (B, 6) ``|f|²`` of each unit vector (its translational content).
        translational: (B, 6) bool, ``trans_share >= ½``.
    """

    values: np.ndarray
    vectors: np.ndarray
    trans_share: np.ndarray
    translational: np.ndarray


@functools.lru_cache(maxsize=16)
def _weights(length_scale: float) -> np.ndarray:
    """W W (6, 6) elementwise, W = diag(1, 1, 1, 1/L, 1/L, 1/L): K̃ = W K W = K ∘ (w wᵀ)."""
    L = length_scale
    w = np.array([1.0, 1.0, 1.0, 1.0 / L, 1.0 / L, 1.0 / L])
    ww = np.outer(w, w)
    ww.setflags(write=False)
    return ww


def _axes(Ks: np.ndarray, length_scale: float) -> _Axes:
    """Eigen-decomposition of each weighted symmetric stiffness of a stack (B, 6, 6), in the
    paper's layout."""
    Kt = Ks * _weights(length_scale)  # [f; m/L] = K̃ [δ; L θ]
    values, vectors = np.linalg.eigh(Kt)
    for k in range(Kt.shape[0]):  # views: rotated in place
        _purest_basis(values[k], vectors[k], Kt[k])
    trans_share = np.einsum("kij,kij->kj", vectors[:, :3], vectors[:, :3])
    translational = trans_share >= 0.5
    # Layout of the paper: translational first, then rotational; each stiffest first.
    order = np.lexsort((-values, ~translational), axis=-1)
    # Sign: largest-magnitude entry positive (deterministic, comparable between poses). Done
    # on the columns as rows, so that each vectors[k] is column-major, as a (6, 6) array's
    # columns picked by index are (a sum over its entries then adds them in the same order).
    stack = np.arange(Kt.shape[0])[:, None]
    columns = vectors.transpose(0, 2, 1)[stack, order]
    largest = columns[stack, _COLUMNS, np.argmax(np.abs(columns), axis=2)]
    columns = columns * np.where(largest < 0.0, -1.0, 1.0)[:, :, None]
    return _Axes(
        values[stack, order],
        columns.transpose(0, 2, 1),
        trans_share[stack, order],
        translational[stack, order],
    )


def _axes_of(Ks: np.ndarray, length_scale: float) -> _Axes:
    """:func:`_axes` of one weighted symmetric stiffness (6, 6)."""
    return _Axes(*(a[0] for a in _axes(Ks[None], length_scale)))


def _eigenscrews_of(
    axes: _Axes,
    length_scale: float,
    center: np.ndarray,
    translational_stiffness: float,
    asymmetry: float,
    invariant: bool,
) -> Eigenscrews:
    """The :class:`Eigenscrews` of one K's axes (values (6,), vectors (6, 6), …): the lines."""
    L = length_scale
    values, vectors, trans_share, translational = axes
    f = vectors[:3]
    r = vectors[3:]  # m / L (as a wrench) = L θ (as a twist)
    ff = trans_share
    rr = 1.0 - trans_share
    fr = np.einsum("ij,ij->j", f, r)
    pitches = _pitches(ff, fr, L)
    twist_pitches = _pitches(rr, fr, L)
    # Force-dominated: the force's line of action, p = f × m / |f|². Moment-dominated: the
    # rotation axis, p = θ × δ / |θ|². Both are ±L (f × r) / |·|², and the dominant part has
    # |·|² >= ½.
    sign = np.where(translational, 1.0, -1.0)
    norm2 = np.where(translational, ff, rr)
    directions = np.where(translational, f, r) / np.sqrt(norm2)
    points = center[:, None] + _cross_columns(f, r) * (L * sign / norm2)
    feet = points - np.einsum("ij,ij->j", points, directions) * directions
    directions = np.ascontiguousarray(directions.T)  # (6, 3): one row per line
    feet = np.ascontiguousarray(feet.T)
    directions.setflags(write=False)
    feet.setflags(write=False)
    lines = [Line(directions[i], feet[i]) for i in range(6)]
    for arr in (values, vectors, pitches, twist_pitches, translational, center):
        arr.setflags(write=False)
    return Eigenscrews(
        values=values,
        vectors=vectors,
        pitches=pitches,
        twist_pitches=twist_pitches,
        translational=translational,
        lines=tuple(lines),
        center=center,
        length_scale=L,
        translational_stiffness=translational_stiffness,
        asymmetry=asymmetry,
        invariant=invariant,
    )


def _translational_stiffness(Ks: np.ndarray) -> np.ndarray:
    """The largest eigenvalue of each translational block of a stack (B, 6, 6), floored at 0
    (B,)."""
    return np.maximum(0.0, np.linalg.eigvalsh(Ks[:, :3, :3])[:, -1])


def eigenscrews(K: np.ndarray) -> Eigenscrews:
    """The paper's eigenscrew decomposition of K (Eqs. 13, 15; layout of Eqs. 16–18).

    Solves λ e = K_s e for the symmetric part K_s = (K + Kᵀ)/2 in K's own units about K's own
    reference point, normalises the eigenvectors and reads each as a wrench [f; m] with pitch
    ``h = f·m / |f|²`` (DESIGN.md). Axes are ordered translational first (force part
    ``|f|² >= ½`` of the unit eigenvector), stiffest first, then rotational, stiffest first —
    the order of the paper's Eqs. 16–17.

    **Asymmetric K.** Under preload the Cartesian stiffness is asymmetric and eig(K) may return
    complex pairs, which have no screw meaning. Only the symmetric part is decomposed:
    it is the energy's curvature, always has a real orthonormal eigenbasis, and the antisymmetric
    part it drops is the preload's geometric term (fixed by the wrench, not by the constraint) or,
    for an estimate, mostly noise. Nothing is hidden: ``asymmetry`` reports the share set aside.

    **Degeneracy.** Repeated and zero eigenvalues (free axes, rank-deficient K) are returned
    like any other; within a degenerate eigenspace the basis of purest translations and rotations
    is chosen (see :class:`Eigenscrews`). A pure moment has pitch +inf or −inf (sign of f·m,
    +inf when it is zero).

    This decomposition depends on the length unit and the reference point (it compares N/m with
    N·m/rad); classification uses :func:`invariant_eigenscrews`.

    Args:
        K: stiffness (6, 6), δw = −K δξ, about its reference point.

    Returns:
        :class:`Eigenscrews` with ``center`` = 0, ``length_scale`` = 1, ``invariant`` = False.

    Raises:
        InvalidArgumentError: ``K`` is not a finite (6, 6) array.
    """
    K = as_matrix(K, "K", (6, 6))
    Ks, asym = _symmetric_part(K)
    k_ref = float(_translational_stiffness(Ks[None])[0])
    return _eigenscrews_of(_axes_of(Ks, 1.0), 1.0, np.zeros(3), k_ref, asym, False)


def centre_of_stiffness(K: np.ndarray, wrench: np.ndarray | None = None) -> np.ndarray:
    """The point c about which K's force–rotation coupling is least (3,), relative to K's point.

    Minimises ‖B_c‖_F, the Frobenius norm of the coupling block K[:3, 3:] of the symmetric part
    once moved to c (B_c = B − A [r − c]×, linear in c: a 9 × 3 least-squares problem, solved in
    closed form). A flexure or bushing has its centre on its own frame, springs through one point
    at that point. The minimiser is unique unless the translational block has rank <= 1 (a
    single untensioned spring: any point of its line); then, among the minimisers, the point of
    least rotational stiffness ‖D_c‖_F is taken, and where even that leaves a choice (K is then
    the same about all of them) the one nearest K's reference point. So c is a property of K,
    not of the point K is expressed about.

    Args:
        K: stiffness (6, 6) about its reference point.
        wrench: the wrench (6,) about the same point, for the preload term of ``D_c``.

    Returns:
        c (3,) [length unit of K], in K's axes.

    Raises:
        InvalidArgumentError: ``K`` or ``wrench`` is invalid.
    """
    K = as_matrix(K, "K", (6, 6))
    w = None if wrench is None else as_vector(wrench, "wrench", 6)
    return _centres((0.5 * (K + K.T))[None], K[None], w)[0]


def _centres(Ks: np.ndarray, K: np.ndarray, wrench: np.ndarray | None) -> np.ndarray:
    """The centre of stiffness (B, 3) of each K of a stack (B, 6, 6), Ks the symmetric parts;
    ``wrench`` (6,) or None, the same for all."""
    # Minimise ‖B − A [o]×‖²_F = oᵀ G o − 2 gᵀ o + ‖B‖² over o = r − c (r = 0):
    # G = tr(A²) I − A² (A symmetric), g = vee(A B − (A B)ᵀ): the normal equations of the
    # 9 × 3 least-squares problem in closed form.
    A = Ks[:, :3, :3]
    A2 = A @ A
    G = A2.trace(axis1=1, axis2=2)[:, None, None] * _EYE3 - A2
    C = A @ Ks[:, :3, 3:]
    g = 2.0 * np.array([pin.unSkew(c) for c in C])[:, :, None]  # vee(C − Cᵀ) (B, 3, 1)
    w, U = np.linalg.eigh(G)
    floor = 1e-12 * np.maximum(w[:, -1], 1e-300)
    invertible = w[:, 0] > floor  # (w ascending) the minimiser is unique
    Ut_g = U.transpose(0, 2, 1) @ g
    if invertible.all():
        return -(U @ ((1.0 / w)[:, :, None] * Ut_g))[:, :, 0]
    c = -(U @ ((1.0 / np.where(invertible[:, None], w, 1.0))[:, :, None] * Ut_g))[:, :, 0]
    for k in np.flatnonzero(~invertible).tolist():
        c[k] = _centre_of_rank_one(K[k], wrench, w[k], U[k], Ut_g[k, :, 0], floor[k])
    return c


def _centre_of_rank_one(
    K: np.ndarray,
    wrench: np.ndarray | None,
    w: np.ndarray,
    U: np.ndarray,
    Ut_g: np.ndarray,
    floor: float,
) -> np.ndarray:
    """The centre when G is singular (rank(A) <= 1), from G's eigen-decomposition (w, U)."""
    keep = w > floor
    inv = np.zeros(3)
    inv[keep] = 1.0 / w[keep]
    c = -(U @ (inv * Ut_g))
    # rank(A) <= 1: B_c is the same along the null directions N of G (A [n]× = 0 there), and
    # D_c is affine in the step t along them; take the t of least ‖sym D_c‖_F.
    N = U[:, ~keep]
    K0 = shift_stiffness(K, -c, wrench)
    w0 = None if wrench is None else shift_wrench(wrench, -c)
    D0 = _sym3(K0[3:, 3:])
    E = np.stack([(_sym3(shift_stiffness(K0, -u, w0)[3:, 3:]) - D0).ravel() for u in N.T], axis=1)
    t = np.linalg.lstsq(E, -D0.ravel(), rcond=1e-10)[0]
    return np.asarray(c + N @ t, dtype=float)


def _sym3(M: np.ndarray) -> np.ndarray:
    return 0.5 * (M + M.T)


def invariant_eigenscrews(
    K: np.ndarray,
    wrench: np.ndarray | None = None,
    *,
    length_scale: float = DEFAULT_LENGTH_SCALE,
) -> Eigenscrews:
    """Frame-invariant eigenscrews: K about its centre of stiffness, rotations weighted by L.

    1. Move K to its centre of stiffness c (:func:`centre_of_stiffness`), the point where the
       force–rotation coupling is least — with the preload term when ``wrench`` is given.
    2. Weigh rotations by the characteristic length L: twists [δ; L θ] and wrenches [f; m / L],
       so every entry of K̃ = W K_c W, W = diag(1, 1, 1, 1/L, 1/L, 1/L), is in N/m.
    3. Decompose K̃ as :func:`eigenscrews` does, and give each axis as a line relative to K's
       reference point.

    **Why this and not** the generalized problem K t = λ Δ t (Patterson & Lipkin 1993): that one
    is invariant too, but its eigenvalues are ±sqrt(k_x k_θ) pairs that mix a translational with a
    rotational stiffness, and it is blind exactly where this library looks: for a line spring or a
    membrane (zero-pitch forces, Δ-isotropic) Δ K is nilpotent and every eigenvalue is 0. Table II
    needs stiffness along and about axes, which this variant keeps.

    **Why it is invariant.** c is a geometric point defined by K alone: moving K's reference
    point by r changes the coupling by −A [r]× and the minimiser by r, so K_c is the same (exactly
    with ``wrench``; without it, up to the preload term ``shift_stiffness`` adds, ``|f| |r|``).
    Rotating K's axes rotates c, the eigenvectors and lines, and leaves the eigenvalues. In another
    length unit (mm) pass L in that unit too (50 mm): K̃ is then K̃_SI divided by 1000, with the
    same eigenvectors. The paper's α = sqrt(k_θ/k_x) (Eq. 8) gives the unit invariance as well but
    not this one: it changes with the reference point, and where rotations are free (a membrane
    touched at one point, a ball joint) it tends to zero, which would make a negligible rotational
    stiffness look as stiff as the translations. L is a property of the task (the size over which
    a rotation matters), so it is a setting, not estimated from K.

    Args:
        K: stiffness (6, 6), δw = −K δξ, about its reference point.
        wrench: the wrench [f; m] (6,) about K's reference point at this pose; only used for the
            preload term of the move to c (see :func:`safe_manip.spatial.shift_stiffness`).
        length_scale: L > 0 [length unit of K], default 0.05 m.

    Returns:
        :class:`Eigenscrews` with ``invariant`` = True; ``values`` in N/m (per K's length unit).

    Raises:
        InvalidArgumentError: ``K`` (or ``wrench``, ``length_scale``) is invalid.
    """
    K = as_matrix(K, "K", (6, 6))
    w = None if wrench is None else as_vector(wrench, "wrench", 6)
    L = as_positive(length_scale, "length_scale")
    return _invariant_eigenscrews(K, w, L)[0]


def _invariant_eigenscrews(
    K: np.ndarray, wrench: np.ndarray | None, length_scale: float
) -> tuple[Eigenscrews, np.ndarray]:
    """:func:`invariant_eigenscrews` (arguments valid already), and the symmetric part of K
    about its centre (6, 6), which the constraint library reads too."""
    Ks, asym = _symmetric_part(K)
    c, Kc = _about_centres(Ks[None], K[None], wrench)
    k_ref = float(_translational_stiffness(Ks[None])[0])
    axes = _axes_of(Kc[0], length_scale)
    return _eigenscrews_of(axes, length_scale, c[0], k_ref, asym, True), Kc[0]


def _about_centres(
    Ks: np.ndarray, K: np.ndarray, wrench: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """Each K's centre of stiffness c (B, 3) and its symmetric part moved there (B, 6, 6)."""
    c = _centres(Ks, K, wrench)
    Kc = np.array([shift_stiffness(k, -ck, wrench) for k, ck in zip(K, c, strict=True)])
    return c, 0.5 * (Kc + Kc.transpose(0, 2, 1))


def _invariant_axes(
    K: np.ndarray, wrench: np.ndarray | None, length_scale: float
) -> tuple[_Axes, np.ndarray]:
    """:func:`invariant_eigenscrews` of a stack (B, 6, 6) without the lines: each K's axes
    and translational stiffness (B,), for callers that compare eigenscrews and never read a
    line (the atlas, which decomposes two K at once: numpy's cost is per call, not per K).

    ``K`` and ``wrench`` (6,) or None (the same for all) must be valid already; the values and
    vectors are those of :func:`invariant_eigenscrews`, bit for bit.
    """
    Ks = 0.5 * (K + K.transpose(0, 2, 1))
    _, Kc = _about_centres(Ks, K, wrench)
    return _axes(Kc, length_scale), _translational_stiffness(Ks)


# --------------------------------------------------------------------------------------------
# Table II
# --------------------------------------------------------------------------------------------

Compliance = Literal["free", "spring", "rigid"]
Motion = Literal["rotation", "screw", "translation"]

_TABLE_II = {
    ("free", "rotation"): "free rotation",
    ("free", "screw"): "free screw",
    ("free", "translation"): "free translation",
    ("spring", "rotation"): "torsion spring",
    ("spring", "screw"): "screw spring",
    ("spring", "translation"): "linear spring",
    ("rigid", "rotation"): "rigid rotation",
    ("rigid", "screw"): "rigid screw",
    ("rigid", "translation"): "rigid translation",
}


class AxisClass(NamedTuple):
    """The Table II class of one eigenscrew axis.

    Attributes:
        compliance: "free", "spring" or "rigid" (the table's rows).
        motion: "rotation", "screw" or "translation" (the table's columns).
    """

    compliance: Compliance
    motion: Motion

    @property
    def label(self) -> str:
        """Table II's name of the class, e.g. ``"torsion spring"``."""
        return _TABLE_II[(self.compliance, self.motion)]


@dataclass(frozen=True)
class AxisThresholds:
    """Thresholds of Table II and Algorithm 3, relative so that they hold in any unit.

    Two kinds of thresholds. **Table II** (γ_c, γ_r, γ_x, γ_θ) classifies each invariant axis by
    its stiffness ratio r = λ / k_ref against the largest translational stiffness k_ref
    (``Eigenscrews.translational_stiffness``) and by its pitch against the characteristic length
    L; the library patterns that fix all six axes (rigid, prismatic, planar, ball, the hinge
    about its centre of stiffness) read those classes. **Algorithm 3** ("≫", "≪", "≈", "⊥") compares
    the three translational stiffnesses among themselves and the three rotational ones among
    themselves (:class:`~safe_manip.constraints.BlockAxes`), never a translation with a
    rotation, so it needs no length; the line spring, the membrane and the hinge's measured form
    are decided by it.

    Attributes:
        gamma_c: r <= γ_c is **free** (negligible next to the stiffest translation: 1 %).
        gamma_r: r > γ_r is **rigid** (the same order as the stiffest translation); in between
            a **spring**. Only the six-axis patterns read it (no Algorithm 3 rule does), so the
            paper's three constraints do not depend on it; 0.4 keeps a flexure's shear
            (2000 / 4000 = 0.5) rigid and its bending seen about the hinge line (800 / 4000) a
            spring.
        gamma_x: a force-dominated axis is a **translation** when its wrench pitch
            ``|f·m| / |f|² <= γ_x L`` (the paper's "translational, h ≈ 0"), else a screw.
        gamma_theta: a moment-dominated axis is a **rotation** when its twist pitch
            ``|δ·θ| / |θ|² <= γ_θ L`` (a rotation about a line, Table II's h < γ_θ), else a screw.
        length_scale: L [m], see :data:`DEFAULT_LENGTH_SCALE`.
        free_stiffness: absolute floor [N/m]: axes (and a whole K) below it are free whatever
            the ratios — relative thresholds alone cannot tell "nothing" from "uniform".
        length_unit: metres per length unit of the K being classified (1e-3 for mm); L,
            ``free_stiffness`` and returned points are converted accordingly.
        contrast: stiffness ratio between a constraint's stiff and compliant axes at which the
            confidence of a match saturates at 1 (a decade).
        similar: Table II's "≈" (:meth:`~safe_manip.constraints.AxisSet.similarity`): two
            stiffness ratios r₁ <= r₂ are similar when (r₁ + γ_c) / (r₂ + γ_c) >= ``similar``.
        share: Algorithm 3's "≫" and "≪" against the average of three stiffnesses k₁, k₂, k₃.
            ``max ≫ avg``: the axis carries at least this share of the total stiffness,
            k_max / Σ k >= share (springs in parallel share a push by stiffness); ``min ≪ avg``:
            it takes at least this share of the total compliance, (1/k_min) / Σ (1/k) >= share
            (springs in series share a deflection by compliance). ½ is a majority: the one axis
            outweighs the two others together, i.e. k_max >= k₁ + k₂ (k_max / avg >= 1.5 — the
            paper's line spring has 1.59) or 1/k_min >= 1/k₁ + 1/k₂ (the paper's membrane: 1.48×
            that). An isotropic K gives ⅓ and never passes; the two rules cannot both hold with
            their "≈" (see ``cluster``).
        cluster: Algorithm 3's "≈", always said of the two axes that the third is "≪" or "≫"
            of: the pair is a cluster when its spread is at most this fraction of its gap to
            the third, ``|log(k₁/k₂)| <= cluster · min |log(kᵢ/k_odd)|``. ½: the pair is at
            least twice as close to each other (in log) as to the third. The paper's pairs:
            0.27 (line spring, 789/650 against 1617), 0.17 (membrane), 0.22 (the hinge's stiff
            translations 1671/1142 against 200 — so the hinge rule must run before the
            membrane's). A line spring's and a membrane's clusters exclude each other.
        max_cos: Algorithm 3's "⊥": two axes are perpendicular when ``|cos| <= max_cos``;
            ½ = within 30° of perpendicular, nearer perpendicular than the 45° that separates
            "rather ⊥" from "rather ∥" by 15°. The paper's hinge: 82°; its membrane's compliant
            rotation and compliant translation: 41°.
    """

    gamma_c: float = 0.01
    gamma_r: float = 0.4
    gamma_x: float = 0.3
    gamma_theta: float = 0.3
    length_scale: float = DEFAULT_LENGTH_SCALE  # [m]
    free_stiffness: float = 1.0  # [N/m]
    length_unit: float = 1.0  # [m per unit]
    contrast: float = 10.0
    similar: float = 0.5
    share: float = 0.5
    cluster: float = 0.5
    max_cos: float = 0.5

    def __post_init__(self) -> None:
        for name in ("gamma_c", "gamma_r", "gamma_x", "gamma_theta"):
            as_positive(getattr(self, name), name)
        if not self.gamma_c < self.gamma_r:
            raise InvalidArgumentError(
                "gamma_c", f"must be < `gamma_r` = {self.gamma_r}, got {self.gamma_c}"
            )
        as_positive(self.length_scale, "length_scale")
        as_positive(self.free_stiffness, "free_stiffness", allow_zero=True)
        as_positive(self.length_unit, "length_unit")
        if not as_positive(self.contrast, "contrast") > 1.0:
            raise InvalidArgumentError("contrast", f"must be > 1, got {self.contrast}")
        for name in ("similar", "share", "cluster", "max_cos"):
            value = as_positive(getattr(self, name), name)
            if not 0.0 < value < 1.0:
                raise InvalidArgumentError(name, f"must be in (0, 1), got {value}")

    @property
    def length_scale_in_unit(self) -> float:
        """L in K's length unit."""
        return self.length_scale / self.length_unit

    @property
    def free_stiffness_in_unit(self) -> float:
        """The free floor in N per K's length unit."""
        return self.free_stiffness * self.length_unit


def stiffness_ratios(screws: Eigenscrews, thresholds: AxisThresholds) -> np.ndarray:
    """r = λ / k_ref (6,) for the relative thresholds; k_ref as in :class:`AxisThresholds`.

    Without translational stiffness (a pure torsion spring) the largest eigenvalue is the
    reference; for a (numerically) zero K every ratio is 0.
    """
    ref = screws.translational_stiffness
    if ref <= thresholds.free_stiffness_in_unit:
        ref = float(np.max(screws.values))
    if ref <= thresholds.free_stiffness_in_unit:
        return np.zeros(len(screws))
    return screws.values / ref


def classify_axes(
    screws: Eigenscrews, thresholds: AxisThresholds | None = None
) -> tuple[AxisClass, ...]:
    """Table II class of each axis of an invariant decomposition.

    Rows (compliance) from the stiffness ratio r (:func:`stiffness_ratios`): free if
    r <= γ_c or λ <= ``free_stiffness`` (negative λ, a destabilising load, is free too), rigid if
    r > γ_r, else spring. Columns (motion) from the reading of the axis: a force-dominated axis
    is a translation when its wrench pitch is small (``|h| <= γ_x L``); a moment-dominated axis is a
    rotation when its twist pitch is small (``|δ·θ|/|θ|² <= γ_θ L``) — this second test, not the
    wrench pitch, is what recognises a rotation about a line away from the reference point, whose
    wrench reading is a force far away with h = 0. Everything else is a screw.

    Args:
        screws: from :func:`invariant_eigenscrews` (the paper's decomposition works too, but its
            ratios compare N·m/rad with N/m).
        thresholds: defaults to ``AxisThresholds()``.

    Returns:
        Six :class:`AxisClass`, in the order of ``screws``.
    """
    th = AxisThresholds() if thresholds is None else thresholds
    return _classify_axes(screws, th, stiffness_ratios(screws, th))


def _classify_axes(
    screws: Eigenscrews, th: AxisThresholds, ratios: np.ndarray
) -> tuple[AxisClass, ...]:
    floor = th.free_stiffness_in_unit
    x_limit = th.gamma_x * screws.length_scale
    theta_limit = th.gamma_theta * screws.length_scale
    classes = []
    for r, value, translational, h, h_twist in zip(
        ratios.tolist(),
        screws.values.tolist(),
        screws.translational.tolist(),
        screws.pitches.tolist(),
        screws.twist_pitches.tolist(),
        strict=True,
    ):
        compliance: Compliance
        if r <= th.gamma_c or value <= floor:
            compliance = "free"
        elif r > th.gamma_r:
            compliance = "rigid"
        else:
            compliance = "spring"
        motion: Motion
        if translational:
            motion = "translation" if abs(h) <= x_limit else "screw"
        else:
            motion = "rotation" if abs(h_twist) <= theta_limit else "screw"
        classes.append(AxisClass(compliance, motion))
    return tuple(classes)
