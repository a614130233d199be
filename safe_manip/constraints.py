"""Constraint library (Algorithm 3) and :func:`classify`: which known constraint a K shows.

Every entry of the library is a :class:`LibraryConstraint` with one ``match`` method: given the
classified invariant eigenscrews of one K (:class:`AxisSet`) it returns a :class:`Match` — the
kind, the parameters it recovers (axis, a point of it, stiffnesses, lever arm) and a confidence —
or ``None`` when its detection rule fails. :func:`classify` runs the library and keeps the most
confident match, or reports ``"unknown"`` with the measured axis classes.

The rules are the paper's (Algorithm 3) restated on frame-invariant axes
(:func:`~safe_manip.eigenscrew.invariant_eigenscrews`): K about its centre of stiffness,
rotations weighted by a length L, each axis classified by Table II
(:func:`~safe_manip.eigenscrew.classify_axes`). In those terms every constraint is a pattern of
*rigid* axes (the directions it holds) and *compliant* ones (spring or free):

========================  ==============================================================
kind                      rigid axes (all other axes compliant)
========================  ==============================================================
``rigid``                 all six
``free``                  none, and every axis free
``linear_spring``         one translation (the spring's line); the two other translations
                          similar (Algorithm 3: max(T) ≫ avg(T), ``|e₁| ≈ |e₂|``)
``membrane``              two similar translations (in the sheet); the normal one compliant
                          (Algorithm 3: min(T) ≪ avg(T), ``|e₁| ≈ |e₂|``), rotations compliant
``ball``                  three translations through one point
``planar``                one translation (the normal) and two rotations about axes ⊥ to it
``prismatic``             five; the compliant one a translation (the guide)
``flexible_hinge``        five; the compliant one a rotation about a line (the hinge line)
========================  ==============================================================

The paper's hinge rule — a compliant rotation and a compliant translation ⊥ to it, with a lever
arm r_min < r_l < r_max — is how one compliant rotation about a line away from the gripper looks
at the gripper. About the centre of stiffness it is that rotation itself, whose line is the
hinge line and whose distance from K's reference point is the lever arm; the lever arm is a
recovered parameter and, optionally, a condition (:class:`FlexibleHingeConstraint`).

``classify`` costs one 6 × 6 and two 3 × 3 symmetric eigendecompositions plus Python
bookkeeping, about 0.2 ms on a loaded 2-core machine (no allocation grows with the stream), so an
atlas can run it on a stream of estimates, decimated if the control tick needs the time.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import ClassVar, NamedTuple

import numpy as np

from .eigenscrew import (
    AxisClass,
    AxisThresholds,
    Eigenscrews,
    Line,
    classify_axes,
    invariant_eigenscrews,
    stiffness_ratios,
)
from .exceptions import InvalidArgumentError

__all__ = [
    "CONSTRAINT_KINDS",
    "DEFAULT_LIBRARY",
    "AxisSet",
    "BallConstraint",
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


@dataclass(frozen=True, eq=False)
class AxisSet:
    """The classified invariant eigenscrews of one K: what every library entry reads.

    Attributes:
        screws: the invariant decomposition.
        classes: Table II class of each axis.
        ratios: (6,) stiffness ratios r = λ / k_ref.
        thresholds: the thresholds the classes came from.
        rigid: indices of the rigid axes.
        compliant: indices of the spring and free axes.
    """

    screws: Eigenscrews
    classes: tuple[AxisClass, ...]
    ratios: np.ndarray
    thresholds: AxisThresholds
    rigid: tuple[int, ...] = field(init=False)
    compliant: tuple[int, ...] = field(init=False)

    def __post_init__(self) -> None:
        rigid = tuple(i for i, c in enumerate(self.classes) if c.compliance == "rigid")
        object.__setattr__(self, "rigid", rigid)
        object.__setattr__(
            self, "compliant", tuple(i for i in range(len(self.classes)) if i not in rigid)
        )

    @classmethod
    def from_screws(cls, screws: Eigenscrews, thresholds: AxisThresholds) -> AxisSet:
        """Classify ``screws`` (from :func:`invariant_eigenscrews`) with ``thresholds``."""
        ratios = stiffness_ratios(screws, thresholds)
        ratios.setflags(write=False)
        return cls(screws, classify_axes(screws, thresholds), ratios, thresholds)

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
    u = np.array(v, dtype=float)
    u /= np.linalg.norm(u)
    if u[np.argmax(np.abs(u))] < 0.0:
        u = -u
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


class LinearSpringConstraint(LibraryConstraint):
    """A spring along one line: one rigid translation, everything else compliant.

    Algorithm 3: max(T) ≫ avg(T) and the two other translations similar. Recovers the line
    (axis and its point nearest the reference), the stiffness along it and across it.
    """

    kind = "linear_spring"

    def match(self, axes: AxisSet) -> Match | None:
        if len(axes.rigid) != 1 or axes.motions(axes.rigid) != ["translation"]:
            return None
        i = axes.rigid[0]
        confidence = min(axes.contrast(), axes.purity(i))
        across = axes.of_motion(axes.compliant, "translation")
        if len(across) >= 2:
            a, b = sorted(across, key=lambda j: -axes.ratios[j])[:2]
            confidence = min(confidence, axes.similarity(a, b))
        if confidence <= 0.0:
            return None
        line = axes.screws.lines[i]
        # Across the line from K's translational block, not from the compliant axes: when the
        # transverse stiffness is close to a rotational one (line spring: 80 N/m against
        # 0.19 N·m/rad / L²), an estimate's eigenvectors mix the two into "screw" axes.
        plane = np.eye(3) - np.outer(line.direction, line.direction)
        across_k = axes.si_stiffness(0.5 * float(np.trace(plane @ axes.translational_block)), True)
        return self._match(
            confidence,
            _oriented(line.direction),
            np.array(line.point),
            stiffness=axes.stiffness_along(i),
            transverse_stiffness=across_k,
            lever_arm=axes.length_in_metres(float(np.linalg.norm(line.point))),
        )


class MembraneConstraint(LibraryConstraint):
    """A sheet touched at one point: two similar rigid in-plane translations, the rest compliant.

    Algorithm 3: min(T) ≪ avg(T) and the two others similar. Recovers the normal (⊥ to both
    rigid force lines), the contact point (where those lines meet) and the normal and in-plane
    stiffnesses. ``point`` is the contact point.
    """

    kind = "membrane"

    def match(self, axes: AxisSet) -> Match | None:
        if len(axes.rigid) != 2 or axes.motions(axes.rigid) != ["translation"] * 2:
            return None
        i, j = axes.rigid
        lines = axes.screws.lines
        d1, d2 = lines[i].direction, lines[j].direction
        normal = np.array(
            [
                d1[1] * d2[2] - d1[2] * d2[1],
                d1[2] * d2[0] - d1[0] * d2[2],
                d1[0] * d2[1] - d1[1] * d2[0],
            ]
        )
        if np.linalg.norm(normal) < 0.5:  # in-plane directions must span the plane
            return None
        normal = _oriented(normal)
        confidence = min(axes.contrast(), axes.purity(i), axes.purity(j), axes.similarity(i, j))
        if confidence <= 0.0:
            return None
        A = _translational_block(axes)
        contact = _closest_point([lines[i], lines[j]])
        return self._match(
            confidence,
            normal,
            contact,
            normal_stiffness=axes.si_stiffness(float(normal @ A @ normal), True),
            in_plane_stiffness=0.5 * (axes.stiffness_along(i) + axes.stiffness_along(j)),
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
    """A flexible hinge: five rigid axes, the compliant one a rotation about the hinge line.

    Algorithm 3 (see the module docstring for how its rule reads about the centre of stiffness).
    Recovers the hinge line (axis, and ``point``: its point nearest K's reference point), the
    lever arm ``r_l = |point|`` [m], the bending stiffness [N·m/rad] and the translational stiffness
    that bending shows at the reference point, k / r_l² [N/m] (the paper's "compliant translational
    axis", Eq. 21: 200 N/m).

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
        if len(axes.rigid) != 5 or axes.motions(axes.compliant) != ["rotation"]:
            return None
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

    def __repr__(self) -> str:
        return f"FlexibleHingeConstraint(min_lever={self.min_lever}, max_lever={self.max_lever})"


def _translational_block(axes: AxisSet) -> np.ndarray:
    """K̃'s translational block, rebuilt from the decomposition (the same about every point)."""
    s = axes.screws
    Kt = (s.vectors * s.values) @ s.vectors.T
    return np.asarray(Kt[:3, :3])


#: The library :func:`classify` uses by default, one entry per constraint.
DEFAULT_LIBRARY: tuple[LibraryConstraint, ...] = (
    RigidConstraint(),
    FreeConstraint(),
    FlexibleHingeConstraint(),
    LinearSpringConstraint(),
    MembraneConstraint(),
    PrismaticConstraint(),
    PlanarConstraint(),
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
        confidence: in [0, 1]; 0 for "unknown". The smallest of: the stiffness contrast between
            held and compliant axes (1 at a decade), the purity of the axes the rule relies on
            and Algorithm 3's "≈" tests.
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
    classifies each axis (Table II, :func:`~safe_manip.eigenscrew.classify_axes`), runs every
    library entry and returns the most confident match (ties: library order), or ``"unknown"``
    with the axis classes when no rule holds. Kinds and world-frame axes do not change with the
    reference point of K, its axes, or (with ``thresholds.length_unit``) its length unit.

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
    screws = invariant_eigenscrews(K, wrench, length_scale=th.length_scale_in_unit)
    axes = AxisSet.from_screws(screws, th)
    matches = [m for m in (entry.match(axes) for entry in entries) if m is not None]
    if not matches:
        return ConstraintEstimate(
            "unknown", None, None, 0.0, axes.classes, MappingProxyType({}), screws
        )
    best = max(matches, key=lambda m: m.confidence)  # first of equals: library order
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
