"""Elastic elements that hold the grasped object.

Every element is defined in the **task frame**. Its methods take ``pose``, the object (gripper)
pose in that frame, and report, about the gripper point and in task-frame axes:

- the wrench w = [f; m] (6,) that the element exerts on the object [N, N·m];
- the true stiffness K (6, 6), δw = −K δξ, including the geometric stiffness of preload, so K is
  asymmetric when the element is loaded;
- the stored elastic energy [J] and a scalar force magnitude [N].

Each element computes its force and stiffness at its own attachment point, where they are
simplest, and :func:`safe_manip.spatial.shift_wrench` and
:func:`~safe_manip.spatial.shift_stiffness` (Pinocchio's screw shift) carry them to the gripper
point.
"""

from __future__ import annotations

import abc
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from .._validation import as_positive, as_se3, as_unit_vector, as_vector
from ..exceptions import InvalidArgumentError
from ..spatial import rotate_screw, rotate_stiffness, shift_stiffness, shift_wrench

_EYE3 = np.eye(3)
_EYE3.setflags(write=False)

#: Bumped by every assignment to a parameter of a shipped element or region (and so by every
#: construction of one): an environment's packed parameters (:meth:`SpringEnvironment.packed
#: <safe_manip.environment.SpringEnvironment.packed>`) are current while it is unchanged.
_generation = 0


def generation() -> int:
    """The parameter generation: changes whenever a shipped element or region is changed."""
    return _generation


class _Parameters:
    """Parameters of a shipped element or region: every assignment is tracked (see
    :func:`generation`), and an array assigned is stored as a read-only copy, so that what
    the compiled evaluation packed cannot change behind its back. (A ``pinocchio.SE3`` is
    stored as given: change a bushing's frame by assigning a new one.)"""

    def __setattr__(self, name: str, value: object) -> None:
        global _generation
        if isinstance(value, np.ndarray):
            stored = value.copy()
            stored.setflags(write=False)
            value = stored
        _generation += 1
        object.__setattr__(self, name, value)


class ElementState(NamedTuple):
    """What one element does to the object at one pose (gripper point, task-frame axes)."""

    wrench: np.ndarray  # (6,) [N, N·m]
    stiffness: np.ndarray  # (6, 6), δw = −K δξ
    energy: float  # [J]
    force: float  # magnitude of the element's force [N]


class Element(abc.ABC):
    """Base class of elastic elements."""

    @abc.abstractmethod
    def state(self, pose: pin.SE3) -> ElementState:
        """Wrench, stiffness, energy and force magnitude at the object pose ``pose``."""

    def is_active(self, pose: pin.SE3) -> bool:
        """Whether the element acts at ``pose`` (always, unless limited to a region)."""
        return True


def _at_gripper(
    offset: np.ndarray,
    wrench_at_attachment: np.ndarray,
    stiffness_at_attachment: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Carry a wrench and stiffness from the attachment point to the gripper point.

    ``offset`` is attachment − gripper (3,) [m], world axes.
    """
    wrench = shift_wrench(wrench_at_attachment, offset)
    stiffness = shift_stiffness(stiffness_at_attachment, offset, wrench_at_attachment)
    return wrench, stiffness


class LineSpring(_Parameters, Element):
    """A linear spring from a fixed point to a point of the object.

    Args:
        anchor: fixed end, task frame (3,) [m].
        attachment: end on the object, object frame (3,) [m].
        stiffness: axial stiffness k [N/m], > 0.
        rest_length: free length L₀ [m], >= 0. ``None`` takes the installed length at the task
            frame's origin (the object's initial pose), i.e. no pretension there. A rest length
            shorter than the installed length gives pretension.

    The force on the object is f = k (L − L₀) u with u the unit vector from the attachment to
    the anchor and L their distance; the energy is ½ k (L − L₀)².
    """

    def __init__(
        self,
        anchor: np.ndarray,
        attachment: np.ndarray,
        stiffness: float,
        rest_length: float | None = None,
    ) -> None:
        self.anchor = as_vector(anchor, "anchor", 3)
        self.attachment = as_vector(attachment, "attachment", 3)
        self.stiffness = as_positive(stiffness, "stiffness")
        installed = float(np.linalg.norm(self.anchor - self.attachment))
        if rest_length is None:
            rest_length = installed
        self.rest_length = as_positive(rest_length, "rest_length", allow_zero=True)
        if installed < 1e-9 and self.rest_length > 0.0:
            raise InvalidArgumentError(
                "attachment", "coincides with `anchor` while `rest_length` > 0: direction undefined"
            )

    def state(self, pose: pin.SE3) -> ElementState:
        return line_spring_states([self], pose)[0]


class _AtAttachments(NamedTuple):
    """Line springs at their attachment points, one row per spring (world axes)."""

    offset: np.ndarray  # (n, 3) attachment − gripper [m]
    wrench: np.ndarray  # (n, 6) the pure force [f; 0] at the attachment point [N]
    stiffness: np.ndarray  # (n, 6, 6) [[K_d, 0], [0, 0]], δf = −K_d δx
    energy: np.ndarray  # (n,) [J]
    force: np.ndarray  # (n,) |f| [N]


def _line_springs_at_attachments(springs: Sequence[LineSpring], pose: pin.SE3) -> _AtAttachments:
    """Force, stiffness and energy of each spring at its attachment point, vectorised."""
    n = len(springs)
    anchors = np.array([spring.anchor for spring in springs])  # (n, 3) [m], task frame
    attachments = np.array([spring.attachment for spring in springs])  # (n, 3), object frame
    k = np.array([spring.stiffness for spring in springs])  # (n,) [N/m]
    rest = np.array([spring.rest_length for spring in springs])  # (n,) [m]
    p = pose.translation
    x = p + attachments @ pose.rotation.T  # attachment points, world axes
    d = anchors - x
    length = np.sqrt(np.einsum("ij,ij->i", d, d))
    # Only reachable with rest_length == 0: a zero-length spring has no direction.
    degenerate = length < 1e-12
    any_degenerate = bool(degenerate.any())
    safe_length = np.where(degenerate, 1.0, length) if any_degenerate else length
    u = d / safe_length[:, None]
    ratio = 1.0 - rest / safe_length
    if any_degenerate:
        u[degenerate] = 0.0
        ratio[degenerate] = 1.0
    force = (k * ratio)[:, None] * d  # on the object, towards the anchor when stretched
    # ∂f/∂d: axial stiffness plus the transverse stiffness of the tension (geometric term).
    uu = u[:, :, None] * u[:, None, :]
    K_d = k[:, None, None] * (uu + ratio[:, None, None] * (_EYE3 - uu))  # δf = −K_d δx
    wrench = np.zeros((n, 6))
    wrench[:, :3] = force
    stiffness = np.zeros((n, 6, 6))
    stiffness[:, :3, :3] = K_d
    return _AtAttachments(
        offset=x - p,
        wrench=wrench,
        stiffness=stiffness,
        energy=0.5 * k * (length - rest) ** 2,
        force=np.sqrt(np.einsum("ij,ij->i", force, force)),
    )


def line_spring_states(springs: Sequence[LineSpring], pose: pin.SE3) -> list[ElementState]:
    """:meth:`LineSpring.state` of several springs at once.

    The springs' physics at their attachment points (force, 3 × 3 stiffness, energy) is
    vectorised over the springs. Every spring is a pure force f at its attachment point x,
    carried to the gripper point p one spring at a time by :func:`_at_gripper` (the screw
    shift of :mod:`safe_manip.spatial`, as for every element). With S = [x − p]× and
    K_d = ∂f/∂d, the congruence with X = [[I, −S], [0, I]] and the preload term −[f]× S of
    :func:`~safe_manip.spatial.shift_stiffness` give

    .. math::

        K = \\begin{bmatrix} K_d & -K_d S \\\\ S K_d & -S K_d S - [f]_\\times S \\end{bmatrix}.

    The springs' parameters are read on every call, so an element changed after the
    environment was built is still evaluated as it now is.

    Args:
        springs: the springs (n >= 1).
        pose: object (gripper) pose in the task frame.

    Returns:
        One :class:`ElementState` per spring, in order.
    """
    a = _line_springs_at_attachments(springs, pose)
    return [
        ElementState(*_at_gripper(o, w, K), e, f)
        for o, w, K, e, f in zip(
            a.offset, a.wrench, a.stiffness, a.energy.tolist(), a.force.tolist(), strict=True
        )
    ]


class Bushing(_Parameters, Element):
    """A 6-DoF spring between a fixed frame and a frame of the object that coincide at rest.

    Args:
        anchor: fixed frame, task frame (``pinocchio.SE3``).
        attachment: frame on the object, object frame (``pinocchio.SE3``). The bushing is
            relaxed at the object pose where ``attachment`` coincides with ``anchor`` (usually
            the task-frame origin, i.e. the object's initial pose).
        k_translation: stiffness along the anchor's x, y, z axes (3,) [N/m], >= 0.
        k_rotation: stiffness about the anchor's x, y, z axes (3,) [N·m/rad], >= 0.

    One soft rotation gives a flexible hinge; soft translations a prismatic guide or a planar
    constraint. Energy: ½ e_pᵀ K_t e_p + ½ e_rᵀ K_r e_r with e_p the attachment origin's
    displacement in anchor axes and e_r = vee(R − Rᵀ)/2 = sin θ · n for the relative rotation R
    = exp(θ n). e_r equals the rotation vector to second order, so at rest the stiffness is
    exactly diag(K_t, K_r); it is a smooth elastic potential for ``|θ| < 90°``, which covers the
    small deflections a flexure is meant for.
    """

    def __init__(
        self,
        anchor: pin.SE3,
        attachment: pin.SE3,
        k_translation: np.ndarray,
        k_rotation: np.ndarray,
    ) -> None:
        self.anchor = as_se3(anchor, "anchor").copy()
        self.attachment = as_se3(attachment, "attachment").copy()
        self.k_translation = as_vector(k_translation, "k_translation", 3)
        self.k_rotation = as_vector(k_rotation, "k_rotation", 3)
        for name, k in (("k_translation", self.k_translation), ("k_rotation", self.k_rotation)):
            if np.any(k < 0.0):
                raise InvalidArgumentError(name, f"must be >= 0, got {k}")

    def state(self, pose: pin.SE3) -> ElementState:
        Ra = self.anchor.rotation
        lever = pose.rotation @ self.attachment.translation
        x = pose.translation + lever
        e_p = Ra.T @ (x - self.anchor.translation)
        R_rel = Ra.T @ pose.rotation @ self.attachment.rotation
        e_r = pin.unSkew(R_rel)  # vee(R − Rᵀ) / 2
        Kt = np.diag(self.k_translation)
        Kr = np.diag(self.k_rotation)
        # de_r = M φ for a rotation φ applied on the left in anchor axes.
        M = 0.5 * (np.trace(R_rel) * np.eye(3) - R_rel)
        torque_r = Kr @ e_r
        # Wrench and stiffness about the attachment point in anchor axes, then in task axes.
        wrench_anchor = -np.concatenate([Kt @ e_p, M.T @ torque_r])
        K_anchor = np.zeros((6, 6))
        K_anchor[:3, :3] = Kt
        K_anchor[3:, 3:] = (
            M.T @ Kr @ M - np.outer(torque_r, e_r) - 0.5 * R_rel.T @ pin.skew(torque_r)
        )
        w_att = rotate_screw(wrench_anchor, Ra)
        wrench, K = _at_gripper(x - pose.translation, w_att, rotate_stiffness(K_anchor, Ra))
        energy = 0.5 * float(e_p @ Kt @ e_p + e_r @ Kr @ e_r)
        return ElementState(wrench, K, energy, float(np.linalg.norm(w_att[:3])))


class Membrane(_Parameters, Element):
    """A pretensioned elastic sheet pressed at one point (the paper's Fig. 1).

    Modelled as a ring of ``n_springs`` pretensioned line springs in the sheet's plane, from
    anchors on a circle of radius ``radius`` about ``center`` to the contact point on the object.
    At the centre the ring is in equilibrium; the sheet is stiff in its plane (stretching), soft
    along its normal (only the tension resists, k_n = n T / radius) and, since every spring meets
    at one point, has no rotational stiffness about the contact point.

    Args:
        center: centre of the sheet, task frame (3,) [m].
        normal: normal of the sheet's plane, task frame (3,) (normalised here).
        normal_stiffness: stiffness along the normal at the centre [N/m], > 0.
        in_plane_stiffness: stiffness along any in-plane direction at the centre [N/m];
            at least ``normal_stiffness`` (a stretched sheet is stiffer in its plane).
        radius: radius of the ring of anchors [m], > 0.
        attachment: contact point, object frame (3,) [m]; default the gripper point.
        n_springs: number of ring springs, >= 3.

    Energy is measured from the flat, pretensioned sheet (contact at the centre), so a membrane
    that engages there (see :class:`RegionLimited`) starts at zero energy and zero force.
    """

    def __init__(
        self,
        center: np.ndarray,
        normal: np.ndarray,
        normal_stiffness: float,
        in_plane_stiffness: float,
        radius: float = 0.1,
        attachment: np.ndarray | None = None,
        n_springs: int = 8,
    ) -> None:
        self.center = as_vector(center, "center", 3)
        self.normal = as_unit_vector(normal, "normal")
        self.normal_stiffness = as_positive(normal_stiffness, "normal_stiffness")
        self.in_plane_stiffness = as_positive(in_plane_stiffness, "in_plane_stiffness")
        self.radius = as_positive(radius, "radius")
        if self.radius > 1e3:
            raise InvalidArgumentError("radius", f"must be <= 1000 m, got {radius!r}")
        if not isinstance(n_springs, int | np.integer) or n_springs < 3:
            raise InvalidArgumentError("n_springs", f"must be an integer >= 3, got {n_springs!r}")
        attach = np.zeros(3) if attachment is None else as_vector(attachment, "attachment", 3)
        # Ring: k_n = n T / R; k_in = n k / 2 + n T / (2 R) (axial plus transverse share).
        tension = self.normal_stiffness * self.radius / n_springs  # [N]
        k = 2.0 * (self.in_plane_stiffness - 0.5 * self.normal_stiffness) / n_springs
        # The ring springs' rest length R − T/k must not be negative: k_in >= k_n.
        if k <= 0.0 or tension / k > self.radius:
            raise InvalidArgumentError(
                "in_plane_stiffness",
                f"must be at least normal_stiffness = {self.normal_stiffness} N/m, "
                f"got {self.in_plane_stiffness}",
            )
        self.tension = tension
        ex = np.cross(self.normal, [1.0, 0.0, 0.0])
        if np.linalg.norm(ex) < 1e-6:
            ex = np.cross(self.normal, [0.0, 1.0, 0.0])
        ex /= np.linalg.norm(ex)
        ey = np.cross(self.normal, ex)
        rest = self.radius - tension / k
        angles = 2.0 * np.pi * np.arange(n_springs) / n_springs
        # The ring is in equilibrium when the contact point (`attachment`) is at `center`.
        self.springs: tuple[LineSpring, ...] = tuple(
            LineSpring(
                self.center + self.radius * (np.cos(a) * ex + np.sin(a) * ey),
                attach,
                k,
                rest,
            )
            for a in angles
        )
        self._flat_energy = n_springs * 0.5 * k * (self.radius - rest) ** 2

    def state(self, pose: pin.SE3) -> ElementState:
        a = _line_springs_at_attachments(self.springs, pose)
        energy = -self._flat_energy
        for e in a.energy.tolist():
            energy += e
        if np.all(a.offset == a.offset[0]):
            # The ring meets at the contact point: add the springs there, carry the sum once.
            wrench, K = _at_gripper(a.offset[0], a.wrench.sum(axis=0), a.stiffness.sum(axis=0))
        else:  # a spring was moved off the contact point after construction
            wrench = np.zeros(6)
            K = np.zeros((6, 6))
            for o, w_i, K_i in zip(a.offset, a.wrench, a.stiffness, strict=True):
                w_g, K_g = _at_gripper(o, w_i, K_i)
                wrench += w_g
                K += K_g
        return ElementState(wrench, K, energy, float(np.linalg.norm(wrench[:3])))


class HalfSpace(_Parameters):
    """The region {p : (p − point)·normal >= 0} of gripper positions (task frame).

    Args:
        point: a point on the boundary plane (3,) [m].
        normal: points into the region (3,).
    """

    def __init__(self, point: np.ndarray, normal: np.ndarray) -> None:
        self.point = as_vector(point, "point", 3)
        self.normal = as_unit_vector(normal, "normal")

    def contains(self, position: np.ndarray) -> bool:
        return bool((position - self.point) @ self.normal >= 0.0)


class Box(_Parameters):
    """The axis-aligned box lower <= p <= upper of gripper positions (task frame) [m]."""

    def __init__(self, lower: np.ndarray, upper: np.ndarray) -> None:
        self.lower = as_vector(lower, "lower", 3)
        self.upper = as_vector(upper, "upper", 3)
        if np.any(self.lower > self.upper):
            raise InvalidArgumentError("lower", f"must be <= `upper` {self.upper}")

    def contains(self, position: np.ndarray) -> bool:
        return bool(np.all(position >= self.lower) and np.all(position <= self.upper))


Region = HalfSpace | Box


class RegionLimited(_Parameters, Element):
    """An element that acts only while the gripper point is inside ``region``.

    This is how an environment gets distinct stiffness regions (Algorithm 2): e.g. a membrane
    that engages only below its plane. Outside the region the element exerts nothing and
    stores no energy.
    """

    def __init__(self, element: Element, region: Region) -> None:
        if not isinstance(element, Element):
            raise InvalidArgumentError("element", f"must be an Element, got {type(element)}")
        if not isinstance(region, HalfSpace | Box):
            raise InvalidArgumentError("region", f"must be a HalfSpace or Box, got {region!r}")
        self.element = element
        self.region = region

    def is_active(self, pose: pin.SE3) -> bool:
        return self.region.contains(pose.translation)

    def state(self, pose: pin.SE3) -> ElementState:
        if self.is_active(pose):
            return self.element.state(pose)
        return ElementState(np.zeros(6), np.zeros((6, 6)), 0.0, 0.0)
