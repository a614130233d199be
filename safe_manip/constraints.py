"""Constraint library (Algorithm 3) and :func:`classify`: which known constraint a K shows.

Every entry of the library is a :class:`LibraryConstraint` with one ``match`` method: given the
classified axes of one K (:class:`AxisSet`) it returns a :class:`Match` — the kind, the
parameters it recovers (axis, a point of it, stiffnesses, lever arm) and a confidence — or
``None`` when its detection rule fails. :func:`classify` runs the library **in order** and
reports the first entry whose rule holds (Algorithm 3 is a sequence of rules), or ``"unknown"``
with the measured axis classes; the other entries whose rules also held are ``alternatives``.

Two readings of K, both frame-invariant (the same about every point of the grasped body, in any
axes, in any length unit):

- **Table II** on the invariant eigenscrews (:func:`~safe_manip.eigenscrew.invariant_eigenscrews`:
  K about its centre of stiffness, rotations weighted by a length L, each axis classified by
  :func:`~safe_manip.eigenscrew.classify_axes`). Patterns that fix all six axes read it: which
  axes are *rigid* (the directions the constraint holds) and which compliant.
- **Algorithm 3** on the translational and rotational axes (:class:`BlockAxes`: T = eig of the
  translational block, R = eig of the rotational Schur complement — on the paper's data these
  are its printed eigenvalues and axes). Its rules compare the three translations among
  themselves and the three rotations among themselves, so they need no length, and its
  "≫", "≪", "≈", "⊥" are the documented ratios of
  :class:`~safe_manip.eigenscrew.AxisThresholds` (``share``, ``cluster``, ``max_cos``):

  - ``max ≫ avg``: the axis carries at least half of the total stiffness (k_max >= k₁ + k₂);
  - ``min ≪ avg``: the axis takes at least half of the total compliance (1/k_min >= 1/k₁ + 1/k₂);
  - ``≈``: the pair is at least twice as close (in log) to each other as to the third;
  - ``⊥``: within 30° of perpendicular.

The library, in the order its rules run:

========================  ==============================================================
kind                      rule
========================  ==============================================================
``rigid``                 Table II: all six axes rigid
``free``                  Table II: every axis free
``prismatic``             Table II: five rigid; the compliant one a translation (the guide)
``planar``                Table II: the normal translation and two tilts rigid
``flexible_hinge``        Table II: five rigid, the compliant one a rotation about a line;
                          *or* Algorithm 3: min(R) ≪ avg(R) with the other rotations held,
                          min(T) ≪ avg(T) with the two others ≈, the compliant rotation ⊥
                          the compliant translation; lever arm r_min <= r_l <= r_max
``linear_spring``         Algorithm 3: max(T) ≫ avg(T), the two others ≈
``membrane``              Algorithm 3: min(T) ≪ avg(T), the two others ≈
``ball``                  Table II: three rigid translations through one point
========================  ==============================================================

Why this order. The six-axis patterns come first: a planar contact's translations
(one stiff, two soft) or a prismatic guide's (two stiff, one soft) would pass the line spring's
or the membrane's translational rule, but they hold rotations that those constraints leave
free. The hinge comes before the membrane because a measured hinge's translations *are* a
membrane's (the paper's: 1671 ≈ 1142 ≫ 200.3 N/m); only its rotations tell it apart. The line
spring's and the membrane's rules exclude each other. A ball (three rigid translations) comes
last: the paper's line spring has three translations within a factor 2.5 (1617, 789, 650 N/m),
which Table II may call rigid, and Algorithm 3's rule is the finer one.

**Indefinite or asymmetric K.** Only the symmetric part is read (the antisymmetric part is a
preload's geometric term or estimation noise; ``Eigenscrews.asymmetry`` reports its share).
Measured K are often indefinite (the paper's hinge and membrane: −1.78 and −3.27 N·m/rad), which
makes the generalized (Patterson–Lipkin) eigenscrews complex and a literal "min(R) < avg(R)"
meaningless (the hinge's avg(R) = −0.075). Algorithm 3's rules compare magnitudes ``|λ|``, as the
paper writes ``|ᵗe₁| ≈ |ᵗe₂|``: a negative eigenvalue is an axis along which the wrench changes by
``|λ|`` per unit motion, so it is not a compliant direction. Pitches are not relied on for the
measured form: the paper's printed pitches do not follow from its printed eigenvectors.

``classify`` costs one 6 × 6 and a few 3 × 3 symmetric eigendecompositions plus Python
bookkeeping, well under a millisecond (no allocation grows with the stream), so an atlas can run
it on a stream of estimates, decimated if the control tick needs the time.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import ClassVar, NamedTuple

import numpy as np

from . import atlas_kernels
from ._slices import Steps, run
from ._validation import as_matrix, as_vector
from .eigenscrew import (
    AxisClass,
    AxisThresholds,
    Eigenscrews,
    Line,
    classify_axes,
    stiffness_ratios,
)
from .exceptions import InvalidArgumentError

__all__ = [
    "CONSTRAINT_KINDS",
    "DEFAULT_LIBRARY",
    "AxisSet",
    "BallConstraint",
    "BlockAxes",
    "ConstraintEstimate",
    "FlexibleHingeConstraint",
    "FreeConstraint",
    "LibraryConstraint",
    "LinearSpringConstraint",
    "Match",
    "MembraneConstraint",
    "PlanarConstraint",
    "PrismaticConstraint",
    "RigidConstraint",
    "classify",
]

#: Every kind :func:`classify` may report.
CONSTRAINT_KINDS = (
    "flexible_hinge",
    "linear_spring",
    "membrane",
    "rigid",
    "free",
    "prismatic",
    "planar",
    "ball",
    "unknown",
)

_DEFAULT_THRESHOLDS = AxisThresholds()


# --------------------------------------------------------------------------------------------
# What an entry matches against, and what it returns
# --------------------------------------------------------------------------------------------


class BlockAxes(NamedTuple):
    """Algorithm 3's reading of K: three translational and three rotational axes.

    The paper reads its eigenscrews as translational (h ≈ 0, the set T) and rotational (the set
    R) axes (Eqs. 16–25). Its printed eigenvectors are nearly pure, and so are these, which are
    frame-invariant and need no length:

    - **T**: eig of the translational block A (rotations held), in N/m. A is the same about
      every point of the body.
    - **R**: eig of the Schur complement S = D − Bᵀ A⁺ B (translations free to relax), in
      N·m/rad: the rotation a pure couple causes, which is the same about every point. With the
      wrench given, S is taken about the centre of stiffness with the preload term, so it is
      exact under a move of the reference point.

    On the paper's rebuilt K these are the printed eigenvalues to 0.7 % (S: −1.784, 0.344,
    1.211 for the hinge against the printed −1.779, 0.344, 1.211) and the printed directions
    (the hinge's compliant rotation (0.656, 0.008, 0.755), the xz diagonal).

    Indefinite or asymmetric K: only the symmetric part is read (as everywhere in
    :mod:`~safe_manip.eigenscrew`); the rules compare *magnitudes* ``|λ|`` — Algorithm 3 writes
    ``|ᵗe₁| ≈ |ᵗe₂|`` — so a negative eigenvalue (a destabilising preload, or estimation error)
    counts as an axis whose wrench changes by ``|λ|`` per unit motion: it is not a free direction.
    This is what makes the paper's hinge a hinge: its most compliant rotation is the printed
    0.344 N·m/rad, not the −1.78.

    Attributes:
        t_values: (3,) eigenvalues of A [N per K's length unit], ascending.
        t_directions: (3, 3) unit force directions, one per row.
        t_points: (3, 3) the point of each force line nearest K's reference point: the line of
            the wrench a pure translation along the axis causes (K's length unit).
        r_values: (3,) eigenvalues of S [N·unit/rad], ascending.
        r_directions: (3, 3) unit rotation axes, one per row.
        r_points: (3, 3) the point of each rotation line nearest K's reference point: the axis
            of the twist [−A⁺ B u; u] (the rotation with translations relaxed).
        r_pitches: (3,) twist pitch of each rotation [K's length unit].
    """

    t_values: np.ndarray
    t_directions: np.ndarray
    t_points: np.ndarray
    r_values: np.ndarray
    r_directions: np.ndarray
    r_points: np.ndarray
    r_pitches: np.ndarray

    @classmethod
    def from_stiffness(cls, K_centre: np.ndarray, centre: np.ndarray) -> BlockAxes:
        """Read K about its centre of stiffness (``K_centre``, symmetric) at ``centre``."""
        A = K_centre[:3, :3]
        B = K_centre[:3, 3:]
        D = K_centre[3:, 3:]
        tv, tu = np.linalg.eigh(A)
        a_top = max(float(np.max(np.abs(tv))), 1e-300)
        keep = np.abs(tv) > 1e-9 * a_top
        inv = np.zeros(3)
        inv[keep] = 1.0 / tv[keep]
        A_pinv = (tu * inv) @ tu.T
        S = D - B.T @ A_pinv @ B
        rv, ru = np.linalg.eigh(0.5 * (S + S.T))
        # Both sets of axes at once: np.cross and the orientation cost per call, not per axis.
        directions = _oriented_rows(np.concatenate([tu.T, ru.T]))
        t_dirs, r_dirs = directions[:3], directions[3:]
        moments = [B.T @ d for d in t_dirs]  # of the wrench [λ d; Bᵀ d] a translation d causes
        deltas = [-A_pinv @ (B @ u) for u in r_dirs]  # translations relax: A δ + B u = 0
        crossed = np.cross(directions, np.array(moments + deltas))
        # A translation's force line: d × m / λ from the centre; a rotation's axis: u × δ.
        offsets = crossed[:3] / np.where(keep, tv, 1.0)[:, None]
        offsets[~keep] = 0.0
        r_pitches = np.array([u @ delta for u, delta in zip(r_dirs, deltas, strict=True)])
        arrays = (
            tv,
            t_dirs,
            _feet(t_dirs, centre + offsets),
            rv,
            r_dirs,
            _feet(r_dirs, centre + crossed[3:]),
            r_pitches,
        )
        for arr in arrays:
            arr.setflags(write=False)
        return cls(*arrays)


def _feet(directions: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Each line's point nearest the reference point (rows)."""
    return points - np.einsum("ij,ij->i", points, directions)[:, None] * directions


@dataclass(frozen=True, eq=False)
class AxisSet:
    """The classified invariant eigenscrews of one K: what every library entry reads.

    Attributes:
        screws: the invariant decomposition.
        classes: Table II class of each axis.
        ratios: (6,) stiffness ratios r = λ / k_ref.
        thresholds: the thresholds the classes came from.
        blocks: Algorithm 3's reading (translational and rotational axes), if computed.
        rigid: indices of the rigid axes.
        compliant: indices of the spring and free axes.
    """

    screws: Eigenscrews
    classes: tuple[AxisClass, ...]
    ratios: np.ndarray
    thresholds: AxisThresholds
    blocks: BlockAxes | None = None
    rigid: tuple[int, ...] = field(init=False)
    compliant: tuple[int, ...] = field(init=False)

    def __post_init__(self) -> None:
        rigid = tuple(i for i, c in enumerate(self.classes) if c.compliance == "rigid")
        object.__setattr__(self, "rigid", rigid)
        object.__setattr__(
            self, "compliant", tuple(i for i in range(len(self.classes)) if i not in rigid)
        )

    @classmethod
    def from_screws(
        cls,
        screws: Eigenscrews,
        thresholds: AxisThresholds,
        blocks: BlockAxes | None = None,
    ) -> AxisSet:
        """Classify ``screws`` (from :func:`invariant_eigenscrews`) with ``thresholds``."""
        ratios = stiffness_ratios(screws, thresholds)
        ratios.setflags(write=False)
        return cls(screws, classify_axes(screws, thresholds), ratios, thresholds, blocks)

    def motions(self, indices: Sequence[int]) -> list[str]:
        """Motion class of each listed axis."""
        return [self.classes[i].motion for i in indices]

    def of_motion(self, indices: Sequence[int], motion: str) -> list[int]:
        """The listed axes whose motion class is ``motion``."""
        return [i for i in indices if self.classes[i].motion == motion]

    # Confidence terms, each in [0, 1] ------------------------------------------------------

    def contrast(self) -> float:
        """How clearly the rigid axes stand above the compliant ones.

        log(min r_rigid / max r_compliant) / log(``contrast``), clipped to [0, 1]: 1 when the
        softest held direction is a decade stiffer than the stiffest compliant one.
        """
        th = self.thresholds
        if not self.rigid:
            return 1.0
        stiff = float(min(self.ratios[i] for i in self.rigid))
        if not self.compliant:  # all rigid: the margin above γ_r instead
            return _log_score(stiff / th.gamma_r, 1.0 / th.gamma_r)
        soft = max(float(max(self.ratios[i] for i in self.compliant)), 1e-12)
        return _log_score(stiff / soft, th.contrast)

    def purity(self, i: int) -> float:
        """How pure a translation or rotation axis i is: ``1 − |pitch| / threshold``, in [0, 1]."""
        th = self.thresholds
        s = self.screws
        L = s.length_scale
        if s.translational[i]:
            pitch, limit = abs(s.pitches[i]), th.gamma_x * L
        else:
            pitch, limit = abs(s.twist_pitches[i]), th.gamma_theta * L
        return float(min(1.0, max(0.0, 1.0 - pitch / limit)))

    def similarity(self, i: int, j: int) -> float:
        """Algorithm 3's "≈" between axes i and j as a score in [0, 1] (0: not similar)."""
        th = self.thresholds
        lo, hi = sorted((float(self.ratios[i]), float(self.ratios[j])))
        x = (max(lo, 0.0) + th.gamma_c) / (max(hi, 0.0) + th.gamma_c)
        return _log_score(x / th.similar, 1.0 / th.similar)

    @property
    def translational_block(self) -> np.ndarray:
        """K's translational block (3, 3) in K's units, rebuilt from the decomposition
        (the block does not depend on the reference point)."""
        s = self.screws
        try:
            K = (s.vectors * s.values) @ np.linalg.inv(s.vectors)
        except np.linalg.LinAlgError:  # defective: fall back to the symmetric reading
            K = (s.vectors * s.values) @ s.vectors.T
        block = np.real(K[:3, :3])
        return 0.5 * (block + block.T)

    def stiffness_along(self, i: int) -> float:
        """Stiffness of axis i in SI: [N/m] for a translational, [N·m/rad] for a rotational axis.

        The axis' unit twist t has tᵀ K t = λ; divided by ``|δ|²`` (translational axis) or ``|θ|²``
        (rotational axis), then converted from K's length unit.
        """
        s = self.screws
        v = s.vectors[:, i]
        if s.translational[i]:
            return self.si_stiffness(float(s.values[i] / (v[:3] @ v[:3])), True)
        return self.si_stiffness(float(s.values[i] * s.length_scale**2 / (v[3:] @ v[3:])), False)

    @property
    def reference_stiffness(self) -> float:
        """k_ref, the largest translational stiffness [N/m]."""
        return self.si_stiffness(self.screws.translational_stiffness, True)

    def si_stiffness(self, k: float, translational: bool) -> float:
        """A stiffness in K's units (N/unit or N·unit/rad) → SI (N/m or N·m/rad)."""
        u = self.thresholds.length_unit
        return k / u if translational else k * u

    def length_in_metres(self, x: float) -> float:
        """A length in K's unit → metres."""
        return x * self.thresholds.length_unit


def _log_score(x: float, full: float) -> float:
    """log(x) / log(full) clipped to [0, 1]: 0 at x <= 1, 1 at x >= full."""
    if not x > 1.0:
        return 0.0
    if math.isinf(x):
        return 1.0
    return min(1.0, math.log(x) / math.log(full))


def _oriented(v: np.ndarray) -> np.ndarray:
    """Unit vector with its largest-magnitude component positive (axes are undirected)."""
    return _oriented_rows(np.asarray(v)[None])[0]


def _oriented_rows(vectors: np.ndarray) -> np.ndarray:
    """:func:`_oriented` of each row (k, 3)."""
    u = np.array(vectors, dtype=float, order="C")  # rows contiguous, as np.linalg.norm sums
    u /= np.array([math.sqrt(row @ row) for row in u])[:, None]  # = np.linalg.norm(row)
    flip = u[np.arange(len(u)), np.argmax(np.abs(u), axis=1)] < 0.0
    u[flip] = -u[flip]
    return u


def _closest_point(lines: Sequence[Line]) -> np.ndarray:
    """Least-squares point nearest to all ``lines`` (their intersection if they meet).

    Solves Σ Pᵢ p = Σ Pᵢ pᵢ, Pᵢ = I − dᵢ dᵢᵀ, with a pseudo-inverse (parallel lines: the
    solution nearest the reference point).
    """
    D = np.array([line.direction for line in lines])  # (k, 3)
    Q = np.array([line.point for line in lines])
    P = len(lines) * np.eye(3) - D.T @ D
    # The points are feet of perpendiculars (pᵢ ⊥ dᵢ), so Pᵢ pᵢ = pᵢ.
    w, U = np.linalg.eigh(P)
    keep = w > 1e-9 * float(w[-1])
    inv = np.zeros(3)
    inv[keep] = 1.0 / w[keep]
    return np.asarray(U @ (inv * (U.T @ Q.sum(axis=0))), dtype=float)


class Match(NamedTuple):
    """What one library entry recovered from one K.

    Attributes:
        kind: the entry's kind, e.g. ``"flexible_hinge"``.
        confidence: in [0, 1].
        axis: (3,) unit direction in K's axes, or ``None`` if the kind has no axis.
        point: (3,) a point of the axis (or the kind's centre) relative to K's reference point,
            in K's length unit, or ``None``.
        parameters: recovered numbers in SI, whatever K's length unit: lengths [m],
            ``bending_stiffness`` and ``tilt_stiffness`` [N·m/rad], other ``*stiffness`` [N/m].
    """

    kind: str
    confidence: float
    axis: np.ndarray | None
    point: np.ndarray | None
    parameters: Mapping[str, float]


class LibraryConstraint(abc.ABC):
    """One known constraint of the library (Algorithm 3): a detection rule and its parameters."""

    #: The kind this entry reports.
    kind: ClassVar[str]

    @abc.abstractmethod
    def match(self, axes: AxisSet) -> Match | None:
        """The constraint recovered from ``axes``, or ``None`` if the rule does not hold."""

    def _match(
        self,
        confidence: float,
        axis: np.ndarray | None = None,
        point: np.ndarray | None = None,
        **parameters: float,
    ) -> Match:
        for arr in (axis, point):
            if arr is not None:
                arr.setflags(write=False)
        params = MappingProxyType({k: float(v) for k, v in parameters.items()})
        return Match(self.kind, float(min(1.0, max(0.0, confidence))), axis, point, params)

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


# --------------------------------------------------------------------------------------------
# The library
# --------------------------------------------------------------------------------------------


class RigidConstraint(LibraryConstraint):
    """Every axis rigid: the object is held in all six directions with comparable stiffness.

    Relative thresholds cannot tell a rigid fixture from a uniformly stiff spring; "rigid" here
    means *no compliant direction*.
    """

    kind = "rigid"

    def match(self, axes: AxisSet) -> Match | None:
        if len(axes.rigid) != 6:
            return None
        trans = axes.of_motion(axes.rigid, "translation")
        k = min(axes.stiffness_along(i) for i in trans) if trans else axes.reference_stiffness
        return self._match(axes.contrast(), min_translational_stiffness=k)


class FreeConstraint(LibraryConstraint):
    """Every axis free: nothing holds the object (K below ``free_stiffness``)."""

    kind = "free"

    def match(self, axes: AxisSet) -> Match | None:
        if any(c.compliance != "free" for c in axes.classes):
            return None
        floor = axes.thresholds.free_stiffness_in_unit
        top = float(np.max(axes.screws.values))
        # 1 when K vanishes, falling to 0 as its stiffest axis nears the free floor.
        confidence = 1.0 if top <= 0.0 else _log_score(floor / top, axes.thresholds.contrast)
        return self._match(confidence, max_stiffness=axes.si_stiffness(max(top, 0.0), True))


#: Stiffnesses below this fraction of their block's largest are zero but for round-off (a K
#: assembled, shifted or rotated in double precision carries errors of ~1e-13 of its norm) and
#: count as equal: their ratio, which the frame decides, must decide no rule. Physical ratios
#: within a block are many decades above it (the softest shipped: 0.04).
ROUND_OFF = 1e-10


def _shares(values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Magnitudes |k| (3,), floored at :data:`ROUND_OFF` of the largest, and each axis' share
    of the total stiffness and compliance."""
    mags = np.abs(np.asarray(values, dtype=float))
    mags = np.maximum(mags, ROUND_OFF * float(mags.max()))
    total = float(mags.sum())
    stiff = mags / total if total > 0.0 else np.full(3, 1.0 / 3.0)
    if (mags <= 1e-300).any():  # a vanishing axis takes all the compliance
        compliant = (mags <= 1e-300).astype(float)
        compliant /= compliant.sum()
    else:
        inv = 1.0 / mags
        compliant = inv / float(inv.sum())
    return mags, stiff, compliant


def _cluster(a: float, b: float, odd: float, th: AxisThresholds) -> bool:
    """Algorithm 3's "≈": a and b are closer (in log) to each other than ``cluster`` × their
    gap to ``odd`` (see :class:`~safe_manip.eigenscrew.AxisThresholds`)."""
    tiny = 1e-300
    la, lb, lo = (math.log(max(x, tiny)) for x in (a, b, odd))
    return abs(la - lb) <= th.cluster * min(abs(la - lo), abs(lb - lo))


def _dominant(values: np.ndarray, th: AxisThresholds) -> tuple[int, int, int] | None:
    """``max ≫ avg`` with the two others ``≈``: (stiff, pair, pair) indices, or ``None``."""
    mags, stiff, _ = _shares(values)
    lo, mid, hi = (int(i) for i in np.argsort(mags))
    if stiff[hi] < th.share or not _cluster(mags[lo], mags[mid], mags[hi], th):
        return None
    return hi, mid, lo


def _weak(values: np.ndarray, th: AxisThresholds, pair: bool = True) -> tuple[int, int, int] | None:
    """``min ≪ avg`` (the two others ``≈`` if ``pair``): (soft, next, stiffest), or ``None``."""
    mags, _, compliant = _shares(values)
    lo, mid, hi = (int(i) for i in np.argsort(mags))
    if compliant[lo] < th.share:
        return None
    if pair and not _cluster(mags[mid], mags[hi], mags[lo], th):
        return None
    return lo, mid, hi


def _gap_score(stiff: float, soft: float, th: AxisThresholds) -> float:
    """How clearly ``stiff`` stands above ``soft``: 1 at a decade (``contrast``)."""
    return _log_score(abs(stiff) / max(abs(soft), 1e-300), th.contrast)


class LinearSpringConstraint(LibraryConstraint):
    """A spring along one line (Algorithm 3): ``max(T) ≫ avg(T)``, the two others ``≈``.

    Read on the translational axes T (:class:`BlockAxes`), so it needs no length: the stiff
    axis carries at least ``share`` of the translational stiffness and the two others are a
    cluster (:class:`~safe_manip.eigenscrew.AxisThresholds`). Recovers the spring's line (the
    line of the force a translation along it causes), its stiffness and the mean stiffness
    across it. Confidence: the stiff axis against the stiffer transverse one, 1 at a decade.
    """

    kind = "linear_spring"

    def match(self, axes: AxisSet) -> Match | None:
        b = axes.blocks
        if b is None:
            return None
        found = _dominant(b.t_values, axes.thresholds)
        if found is None:
            return None
        hi, mid, lo = found
        confidence = _gap_score(b.t_values[hi], b.t_values[mid], axes.thresholds)
        if confidence <= 0.0:
            return None
        point = np.array(b.t_points[hi])
        return self._match(
            confidence,
            np.array(b.t_directions[hi]),
            point,
            stiffness=axes.si_stiffness(float(b.t_values[hi]), True),
            transverse_stiffness=axes.si_stiffness(
                0.5 * float(b.t_values[mid] + b.t_values[lo]), True
            ),
            lever_arm=axes.length_in_metres(float(np.linalg.norm(point))),
        )


class MembraneConstraint(LibraryConstraint):
    """A sheet touched at one point (Algorithm 3): ``min(T) ≪ avg(T)``, the two others ``≈``.

    Read on the translational axes T (:class:`BlockAxes`): the soft axis (the sheet's normal)
    takes at least ``share`` of the translational compliance and the two in-plane ones are a
    cluster. Recovers the normal, the contact point (where the two in-plane force lines meet)
    and the normal and in-plane stiffnesses. ``point`` is the contact point. Confidence: the
    softer in-plane axis against the normal, 1 at a decade.
    """

    kind = "membrane"

    def match(self, axes: AxisSet) -> Match | None:
        b = axes.blocks
        if b is None:
            return None
        found = _weak(b.t_values, axes.thresholds)
        if found is None:
            return None
        lo, mid, hi = found
        confidence = _gap_score(b.t_values[mid], b.t_values[lo], axes.thresholds)
        if confidence <= 0.0:
            return None
        lines = [Line(b.t_directions[i], b.t_points[i]) for i in (mid, hi)]
        contact = _closest_point(lines)
        return self._match(
            confidence,
            np.array(b.t_directions[lo]),
            contact,
            normal_stiffness=axes.si_stiffness(float(b.t_values[lo]), True),
            in_plane_stiffness=axes.si_stiffness(
                0.5 * float(b.t_values[mid] + b.t_values[hi]), True
            ),
            lever_arm=axes.length_in_metres(float(np.linalg.norm(contact))),
        )


class BallConstraint(LibraryConstraint):
    """A ball joint: three rigid translations through one point, rotations compliant.

    ``point`` is the ball's centre (least-squares meeting point of the three force lines);
    there is no axis.
    """

    kind = "ball"

    def match(self, axes: AxisSet) -> Match | None:
        if len(axes.rigid) != 3 or axes.motions(axes.rigid) != ["translation"] * 3:
            return None
        confidence = min([axes.contrast()] + [axes.purity(i) for i in axes.rigid])
        if confidence <= 0.0:
            return None
        centre = _closest_point([axes.screws.lines[i] for i in axes.rigid])
        return self._match(
            confidence,
            None,
            centre,
            stiffness=float(np.mean([axes.stiffness_along(i) for i in axes.rigid])),
        )


class PlanarConstraint(LibraryConstraint):
    """Sliding on a plane: the normal translation and the two tilts rigid, the rest compliant.

    Recovers the normal (the rigid translation) and its force line's point (on the contact's
    normal), the normal and tilting stiffnesses.
    """

    kind = "planar"

    def match(self, axes: AxisSet) -> Match | None:
        if len(axes.rigid) != 3:
            return None
        trans = axes.of_motion(axes.rigid, "translation")
        rots = axes.of_motion(axes.rigid, "rotation")
        if len(trans) != 1 or len(rots) != 2:
            return None
        lines = axes.screws.lines
        n = lines[trans[0]].direction
        # The tilts turn about axes in the plane, ⊥ to the normal (|cos| < 0.5: within 60°).
        tilt = 1.0 - max(abs(float(n @ lines[r].direction)) for r in rots) / 0.5
        confidence = min([axes.contrast(), tilt] + [axes.purity(i) for i in axes.rigid])
        if confidence <= 0.0:
            return None
        return self._match(
            confidence,
            _oriented(n),
            np.array(lines[trans[0]].point),
            normal_stiffness=axes.stiffness_along(trans[0]),
            tilt_stiffness=float(np.mean([axes.stiffness_along(r) for r in rots])),
        )


class PrismaticConstraint(LibraryConstraint):
    """A prismatic guide: five rigid axes, the compliant one a translation along the guide.

    ``point`` is on the guide's line through the centre of stiffness.
    """

    kind = "prismatic"

    def match(self, axes: AxisSet) -> Match | None:
        if len(axes.rigid) != 5 or axes.motions(axes.compliant) != ["translation"]:
            return None
        i = axes.compliant[0]
        confidence = min(axes.contrast(), axes.purity(i))
        if confidence <= 0.0:
            return None
        line = axes.screws.lines[i]
        return self._match(
            confidence,
            _oriented(line.direction),
            np.array(line.point),
            stiffness=axes.stiffness_along(i),
        )


class FlexibleHingeConstraint(LibraryConstraint):
    """A flexible hinge: a compliant rotation about a line, everything else held.

    Two readings of one constraint, tried in this order:

    1. **About the centre of stiffness** (Table II): five rigid axes, the compliant one a
       rotation about a line (the hinge line). This is how a hinge whose translations are
       stiff (a flexure modelled as a bushing) looks: its compliant translation at the gripper
       (the paper's 200 N/m) appears only when the rotation is free, so it is the rotation
       about the hinge line itself that shows, and its distance from K's reference point is
       the lever arm.
    2. **Algorithm 3** on :class:`BlockAxes` (the measured form, the paper's Eqs. 20–22):
       ``min(R) ≪ avg(R)`` (the compliant rotation takes at least ``share`` of the rotational
       compliance) while the other rotations are held (the stiffest ``|R|`` at least a decade above
       Table II's free row, ``contrast · γ_c · k_ref · L²``: a membrane's rotations about its
       contact point are free, and their estimates are noise); ``min(T) ≪ avg(T)`` with the two
       stiff translations ``≈``; and the compliant rotation ``⊥`` the compliant translation.

    Recovers the hinge line (axis, and ``point``: its point nearest K's reference point), the
    lever arm ``r_l = |point|`` [m], the bending stiffness [N·m/rad] and the translational
    stiffness that bending shows at the reference point, k / r_l² [N/m] (the paper's "compliant
    translational axis", Eq. 21: 200 N/m); reading 2 also reports the compliant translational
    stiffness it measured (``translational_stiffness``).

    Args:
        min_lever: smallest accepted lever arm r_min [m] (default 0: a hinge through the gripper
            is still a hinge).
        max_lever: largest accepted lever arm r_max [m] (default inf).
    """

    kind = "flexible_hinge"

    def __init__(self, min_lever: float = 0.0, max_lever: float = math.inf) -> None:
        if not (0.0 <= min_lever < max_lever) or math.isnan(max_lever):
            raise InvalidArgumentError(
                "min_lever",
                f"must satisfy 0 <= min_lever < max_lever, got {min_lever}, {max_lever}",
            )
        self.min_lever = float(min_lever)
        self.max_lever = float(max_lever)

    def match(self, axes: AxisSet) -> Match | None:
        if len(axes.rigid) == 5 and axes.motions(axes.compliant) == ["rotation"]:
            return self._about_centre(axes)
        return self._measured(axes)

    def _about_centre(self, axes: AxisSet) -> Match | None:
        i = axes.compliant[0]
        line = axes.screws.lines[i]
        lever = axes.length_in_metres(float(np.linalg.norm(line.point)))
        if not self.min_lever <= lever <= self.max_lever:
            return None
        confidence = min(axes.contrast(), axes.purity(i))
        if confidence <= 0.0:
            return None
        k = axes.stiffness_along(i)
        params = {"bending_stiffness": k, "lever_arm": lever}
        if lever > 0.0:
            params["stiffness_at_reference"] = k / (lever * lever)
        return self._match(confidence, _oriented(line.direction), np.array(line.point), **params)

    def _measured(self, axes: AxisSet) -> Match | None:
        b = axes.blocks
        th = axes.thresholds
        if b is None:
            return None
        rot = _weak(b.r_values, th, pair=False)
        trans = _weak(b.t_values, th)
        if rot is None or trans is None:
            return None
        r_lo, r_mid, r_hi = rot
        t_lo, t_mid, _ = trans
        k_ref = float(np.max(np.abs(b.t_values)))
        held = th.contrast * th.gamma_c * k_ref * th.length_scale_in_unit**2
        if not abs(float(b.r_values[r_hi])) > held:
            return None
        if abs(float(b.r_directions[r_lo] @ b.t_directions[t_lo])) > th.max_cos:
            return None
        point = np.array(b.r_points[r_lo])
        lever = axes.length_in_metres(float(np.linalg.norm(point)))
        if not self.min_lever <= lever <= self.max_lever:
            return None
        confidence = min(
            _gap_score(b.t_values[t_mid], b.t_values[t_lo], th),
            _gap_score(b.r_values[r_mid], b.r_values[r_lo], th),
        )
        if confidence <= 0.0:
            return None
        k = axes.si_stiffness(float(b.r_values[r_lo]), False)
        params = {
            "bending_stiffness": k,
            "lever_arm": lever,
            "translational_stiffness": axes.si_stiffness(float(b.t_values[t_lo]), True),
        }
        if lever > 0.0:
            params["stiffness_at_reference"] = k / (lever * lever)
        return self._match(confidence, np.array(b.r_directions[r_lo]), point, **params)

    def __repr__(self) -> str:
        return f"FlexibleHingeConstraint(min_lever={self.min_lever}, max_lever={self.max_lever})"


#: The library :func:`classify` uses by default, one entry per constraint, in the order the
#: rules run (the first that holds is the answer; see the module docstring for why this order).
DEFAULT_LIBRARY: tuple[LibraryConstraint, ...] = (
    RigidConstraint(),
    FreeConstraint(),
    PrismaticConstraint(),
    PlanarConstraint(),
    FlexibleHingeConstraint(),
    LinearSpringConstraint(),
    MembraneConstraint(),
    BallConstraint(),
)


# --------------------------------------------------------------------------------------------
# classify
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ConstraintEstimate:
    """The constraint recognised in one K.

    Attributes:
        kind: one of :data:`CONSTRAINT_KINDS`.
        axis: (3,) unit direction in K's axes (hinge line, spring line, membrane normal, guide,
            plane normal), or ``None`` for kinds without an axis (rigid, free, ball, unknown).
        point: (3,) relative to K's reference point, in K's length unit: a point of the axis
            (for a line: the point nearest the reference, so ``|point|`` is the lever arm), the
            membrane's contact point, the ball's centre; ``None`` if the kind has none.
        confidence: in [0, 1]; 0 for "unknown". How clearly the rule holds: the stiffness
            contrast between held and compliant axes (1 at a decade), and for Table II rules
            also the purity of the axes the rule relies on.
        axis_classes: Table II class of each invariant eigenscrew (same order as ``screws``).
        parameters: numbers the entry recovered (see each entry).
        screws: the invariant decomposition everything above was read from.
        alternatives: other entries whose rule also held, as (kind, confidence).
    """

    kind: str
    axis: np.ndarray | None
    point: np.ndarray | None
    confidence: float
    axis_classes: tuple[AxisClass, ...]
    parameters: Mapping[str, float]
    screws: Eigenscrews
    alternatives: tuple[tuple[str, float], ...] = ()

    @property
    def line(self) -> Line | None:
        """The axis as a :class:`~safe_manip.eigenscrew.Line`, if the kind has one."""
        if self.axis is None or self.point is None:
            return None
        foot = self.point - (self.point @ self.axis) * self.axis
        return Line(self.axis, foot)

    @property
    def axis_labels(self) -> tuple[str, ...]:
        """Table II names of the axis classes."""
        return tuple(c.label for c in self.axis_classes)


def classify(
    K: np.ndarray,
    wrench: np.ndarray | None = None,
    *,
    thresholds: AxisThresholds | None = None,
    library: Sequence[LibraryConstraint] | None = None,
) -> ConstraintEstimate:
    """Recognise the constraint a stiffness K shows (Algorithm 3).

    Decomposes K frame-invariantly (:func:`~safe_manip.eigenscrew.invariant_eigenscrews`),
    classifies each axis (Table II, :func:`~safe_manip.eigenscrew.classify_axes`), reads its
    translational and rotational axes (:class:`BlockAxes`), runs every library entry and
    returns the first in library order whose rule holds (the others are ``alternatives``), or
    ``"unknown"`` with the axis classes when no rule holds. Kinds and world-frame axes do not
    change with the reference point of K, its axes, or (with ``thresholds.length_unit``) its
    length unit.

    Args:
        K: stiffness (6, 6), δw = −K δξ, about its reference point (the gripper), e.g. the true
            ``env.stiffness(pose)`` or an estimate; need not be symmetric.
        wrench: the wrench (6,) about the same point at this pose, if known: makes the move to
            the centre of stiffness exact under load.
        thresholds: Table II thresholds, L and units; default ``AxisThresholds()``.
        library: the entries to try; default :data:`DEFAULT_LIBRARY`.

    Returns:
        :class:`ConstraintEstimate`.

    Raises:
        InvalidArgumentError: ``K`` (or ``wrench``) is not finite or has the wrong shape.
    """
    th = _DEFAULT_THRESHOLDS if thresholds is None else thresholds
    if not isinstance(th, AxisThresholds):
        raise InvalidArgumentError(
            "thresholds", f"must be an AxisThresholds, got {type(th).__name__}"
        )
    entries = DEFAULT_LIBRARY if library is None else tuple(library)
    for n, entry in enumerate(entries):
        if not isinstance(entry, LibraryConstraint):
            raise InvalidArgumentError(
                f"library[{n}]", f"must be a LibraryConstraint, got {type(entry).__name__}"
            )
    K = as_matrix(K, "K", (6, 6))
    w = None if wrench is None else as_vector(wrench, "wrench", 6)
    return run(_classify_steps(K, w, th, entries))


def _classify_steps(
    K: np.ndarray,
    wrench: np.ndarray | None,
    thresholds: AxisThresholds,
    library: Sequence[LibraryConstraint],
) -> Steps[ConstraintEstimate]:
    """:func:`classify` on validated arguments, in three slices (see :mod:`._slices`): the
    decomposition (its axes compiled, :func:`~safe_manip.atlas_kernels.invariant_eigenscrews`),
    the translational and rotational axes, the rules. (Not finer: inside a control loop a
    slice's tick pays ~0.1 ms of cold caches besides its own work, so more, smaller slices make
    more slow ticks — measured with a slice per rule.)"""
    th = thresholds
    screws, K_centre = atlas_kernels.invariant_eigenscrews(K, wrench, th.length_scale_in_unit)
    yield
    blocks = BlockAxes.from_stiffness(K_centre, np.asarray(screws.center))
    yield
    axes = AxisSet.from_screws(screws, th, blocks)
    matches = [m for m in (entry.match(axes) for entry in library) if m is not None]
    if not matches:
        return ConstraintEstimate(
            "unknown", None, None, 0.0, axes.classes, MappingProxyType({}), screws
        )
    best = matches[0]  # the rules run in library order (Algorithm 3 is a sequence of ifs)
    others = tuple((m.kind, m.confidence) for m in matches if m is not best)
    return ConstraintEstimate(
        best.kind,
        best.axis,
        best.point,
        best.confidence,
        axes.classes,
        best.parameters,
        screws,
        others,
    )
