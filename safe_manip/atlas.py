"""``StiffnessAtlas``: stiffness regions discovered from a stream of K (Algorithm 2).

A region Ξ is the set of poses that show the same constraint C = {e₁ … e_n} (Eqs. 12–13). Each
stiffness K of the stream is decomposed frame-invariantly
(:func:`~safe_manip.eigenscrew.invariant_eigenscrews`) and its eigenscrews are compared with
every known region's by Eq. 14,

.. math::

    \\frac{\\| s_i - s_k \\|^2}{\\| s_k \\|^2} < \\gamma^2, \\qquad s = \\lambda e,

with the eigenvector's sign free — and, for a repeated eigenvalue, its basis within the
eigenspace — and s the eigenvalue-scaled unit screw (so that the stiffness along an axis
counts, not only its direction); the normalisation has a floor at the estimate's accuracy (see
:class:`_ScrewTable`). Axes softer than ``gamma_c`` of the largest translational stiffness
(free axes) carry no direction worth comparing and are skipped. A pose matches a region when
every one of the region's eigenscrews has a match; a new region is opened only after
``confirm`` consecutive unmatched poses that match one another, so that one bad estimate (or a
transition between regions) does not create one.
A matched region's constraint is re-estimated from an exponential running mean of its K.

**A region whose K drifts** (``follow``, the default). Algorithm 2 updates a matched region's
constraint by a running combination ^iC_k = f(^iC_{k-1}, {e_k}); the paper leaves f open. The
exponential running mean (``blend``) averages the estimate's noise, but it lags a K that
changes along the path: on a ramp it trails by (1 − blend)/blend samples' worth of change, 4 for
the 0.2 used here. Triangle A's k_θz triples along its path, the membrane's rotational block
falls by 60 %; the atlas fed the *exact* K at its recorded poses opened two regions on triangle
A and three on the membrane, each step between consecutive samples (≤ 0.1 in Eq. 14's relative
distance, once the out-of-plane axes have settled) far inside γ, the distance to the mean not.
A region is a set of poses with the *same constraint*, and a constraint that changes by small
steps is still the same one; a new one is a *step* — regions.toml's contacts change the exact K
between two samples by 1.3 (line spring → membrane) and 15 (→ hinge) in that distance. So with
``follow`` a pose also matches (Eq. 14, the same γ and floor) the region's *recent* K:

- for the region the stream is in (the last pose matched it), K at this pose predicted to first
  order along the path from the region's last two poses,

  .. math::

      \\hat K(\\zeta) = K_l + \\sigma (K_l - K_p), \\qquad
      \\sigma = \\frac{\\langle \\delta_{pl}, \\delta_{l} \\rangle}{\\| \\delta_{pl} \\|^2},

  δ_pl the (length-scaled) twist from the previous pose to the last, δ_l from the last to this
  one, σ clipped to ±:data:`MAX_EXTRAPOLATION` (a pose held still predicts K_l; one moving back
  predicts backwards); the stiffness of a conservative field is a function of the pose, so the
  path, not the time, is what a drift is measured along;
- for any other region (the stream left it), the K of the last pose it was matched at: where
  the stream left it, which is where a path coming back meets it.

A pose matches a region if it matches its mean or its recent K; a region is opened as before,
only by ``confirm`` consecutive poses that match no region's mean nor recent K: a step the drift
does not explain. The mean (not the recent K) is what the constraint is classified from, so the
labels keep the mean's averaging. Measured on the shipped problems' recorded atlas feeds (the
poses and the K the controller classified): the exact K then gives one region on triangle A and
B, the membrane and the UR5 membrane, and regions.toml's three; plain RLS's K̂ gives the same
labels as the mean alone on the single-region problems and regions.toml's three regions where
the mean alone opened the membrane twice (its K̂ steps by 0.5 within the membrane, then
continues from there). With ``follow=False`` it is the mean alone, as before.

**Off the control tick's budget.** One update cost 0.4–2.8 ms of numpy calls on 6 × 6
matrices (the decomposition of up to three K, Eq. 14 against every region, a classification for
a new region and on every tenth pose of one) — more than a 1 kHz tick. The decomposition and
Eq. 14 run compiled (:mod:`~safe_manip.atlas_kernels`: the same numbers to rounding, tested
against numpy's), which takes a match from ~390 to ~105 µs; a classification's decomposition
reads the same compiled axes, its axis reading and rules stay numpy. And
:meth:`StiffnessAtlas.submit` starts an update and :meth:`~StiffnessAtlas.advance` does it one
slice at a time (the decomposition with the match; a mean's decomposition; each of a
classification's three parts), in the same order and with the same result as
:meth:`~StiffnessAtlas.update`, which is the two at once. ``step()`` submits a sample every
``classify_period`` and advances one slice on each tick after it; its
:class:`~safe_manip.manipulator.StepResult` reports the region of the last complete update
(:attr:`~StiffnessAtlas.active_so_far`). Reading ``regions``, ``active`` or ``labels``
completes the pending update first.

What ``follow`` cannot do is tell a lagging estimate's catch-up from a contact change: the
tracking estimator's K̂ on triangle A is 24–37 % off while it moves and catches up with the
tripling k_θz in bursts of 0.3–0.85 (Eq. 14's distance between consecutive samples), as large as
its smeared estimate of regions.toml's line-spring-to-membrane contact (0.5–1.0 over five
samples); any rule that follows the first merges the second.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from . import atlas_kernels
from ._slices import Steps, run
from ._validation import as_matrix, as_positive, as_vector
from .constraints import DEFAULT_LIBRARY, ConstraintEstimate, _classify_steps
from .eigenscrew import AxisThresholds, _invariant_axes
from .exceptions import InvalidArgumentError

_NO_WRENCH = np.zeros(6)
_NO_WRENCH.setflags(write=False)


def _stack_axes(
    K: np.ndarray, wrench: np.ndarray | None, length_scale: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`~safe_manip.eigenscrew.invariant_eigenscrews`' values (B, 6), unit vectors
    (B, 6, 6) and translational stiffness (B,) of each K of a stack (B, 6, 6), without the
    lines: compiled (:func:`atlas_kernels.invariant_axes`), in numpy for a K whose centre of
    stiffness is not unique."""
    # Fresh C-ordered, writable float64 arrays: the one signature the kernel is prepared for.
    stack = np.array(K, dtype=float, order="C")
    w = np.array(_NO_WRENCH if wrench is None else wrench, dtype=float)
    values, vectors, _, _, k_ref, _, _, unique = atlas_kernels.invariant_axes(
        stack, w, wrench is not None, float(length_scale)
    )
    if unique:
        return values, vectors, k_ref
    axes, k_ref = _invariant_axes(stack, wrench, length_scale)
    return np.ascontiguousarray(axes.values), np.ascontiguousarray(axes.vectors), k_ref


def screws_match(region: np.ndarray, local: np.ndarray, gamma: float, floor: float = 0.0) -> bool:
    """Eq. 14: every region screw (column) has a local screw within relative distance γ.

    ``floor`` (a fraction of the stiffest local screw) bounds the normalisation from below,
    see :class:`_ScrewTable`. Any screws (6, n) will do; the atlas' own are one K's
    eigenscrews.
    """
    spaces = _Eigenspaces.of(local, gamma, floor, orthonormal=False)
    table = _ScrewTable([region], width=max(_SLOTS, region.shape[1]))
    return bool(_matches(table.counts, table.all_found(spaces), spaces.empty)[0])


class _Eigenspaces(NamedTuple):
    """The local screws (6, n) grouped by eigenvalue, as Eq. 14 compares a region with them.

    Values within γ of each other (or of the floor, ``floor`` × the largest, for soft ones)
    share a group, so a group's first value λ_k lies at least γ max(λ_k, floor × the largest)
    above the previous group's last. Within a group the eigenvectors are not individually
    defined — an estimate of a repeated eigenvalue (a hinge's two equal translational
    stiffnesses, a membrane's in-plane pair) picks an arbitrary basis of the eigenspace, which a
    different noisy estimate rotates — only their span is, given by an orthonormal basis of the
    group's unit screws.

    Attributes:
        values: (n,) the local screws' norms λ_k, ascending; a group is a run of them.
        basis: (6, n) unit screws, orthonormal within each group, in the order of ``values``.
        group: (n,) the group of each screw, 0, 1, … in the order of ``values``.
        gamma: Eq. 14's γ, by which the groups were formed.
        scale: the floor of the normalisation, ``floor`` × the largest λ_k.
    """

    values: np.ndarray
    basis: np.ndarray
    group: np.ndarray
    gamma: float
    scale: float

    @classmethod
    def of(cls, local: np.ndarray, gamma: float, floor: float, orthonormal: bool) -> _Eigenspaces:
        """Group ``local`` (6, n); a screw of zero norm matches nothing and is left out.

        ``orthonormal``: the screws are one K's eigenscrews (orthogonal), so a group's unit
        screws already are an orthonormal basis of its eigenspace; otherwise each group's is
        made one.
        """
        values, basis, group, scale = atlas_kernels.eigenspaces(
            np.array(local, dtype=float, order="C"), float(gamma), float(floor)
        )
        if not orthonormal:
            for g in range(group[-1] + 1 if group.size else 0):
                columns = np.flatnonzero(group == g)
                if columns.size > 1:
                    basis[:, columns] = np.linalg.qr(basis[:, columns])[0]
        return cls(values, basis, group, gamma, scale)

    @property
    def empty(self) -> bool:
        return self.values.size == 0


# The first-order prediction of a region's K goes at most this many of its last steps beyond its
# last K (forward or back): a pose far from the last two (after a gap in the stream) is not
# extrapolated to.
MAX_EXTRAPOLATION = 2.0

# A twist between two poses shorter than this (length-scaled) [m] gives no direction to predict
# along: the prediction is the last K.
_STILL = 1e-9

# A K has six axes, so an atlas' set has at most six screws.
_SLOTS = 6


class _ScrewTable:
    """Sets of screws side by side (each region's, in the atlas), as Eq. 14 reads them.

    Set r owns ``width`` columns from ``width × r``: its unit screws e_i and their λ_i (the
    screw's norm), the unused columns marked. A set's columns change only when its screws do,
    so matching a local set against every region is a few array operations over all columns.

    Eq. 14 with the eigenvector free within its eigenspace: a region screw s_i = λ_i e_i is
    compared, in each group of (nearly) equal local eigenvalues (:class:`_Eigenspaces`), with
    the best local screw of that eigenspace, λ_k Π e_i / ‖Π e_i‖ (Π the group's projector, λ_k
    its eigenvalue nearest λ_i). For a group of one this is Eq. 14 with the sign free,
    |s_i ∓ s_k|² / |s_k|² < γ²; for a repeated eigenvalue it does not depend on which basis of
    the eigenspace the estimate happened to return (with per-vector Eq. 14, consecutive
    estimates of a hinge matched in only a third of the poses). The normalisation |s_k|² is
    bounded below by (``floor`` × the stiffest local screw)²: an estimate's error is about
    uniform in size across its axes (a fraction of ‖K‖), so relative to a soft axis it is
    large — two estimates of a membrane's 30 N/m normal among 800 N/m in-plane axes differ by
    far more than 25 % of 30 N/m in direction. ``floor`` = 0 is Eq. 14 as the paper writes it.
    A set without screws: see :func:`_matches`.
    """

    def __init__(self, screws: Sequence[np.ndarray] = (), width: int = _SLOTS) -> None:
        capacity = max(1, len(screws))
        self._width = width  # the most screws a set may have
        self._slots = np.arange(width)
        self._units = np.zeros((6, width * capacity))
        self._values = np.zeros(width * capacity)
        self._unused = np.ones(width * capacity, dtype=bool)
        self._counts = np.zeros(capacity, dtype=int)
        self._size = 0
        for s in screws:
            self.append(s)

    def __len__(self) -> int:
        return self._size

    def append(self, screws: np.ndarray) -> None:
        """A new set of screws (6, n), the last."""
        if self._size == self._counts.size:  # full: double the capacity
            self._units = np.concatenate([self._units, np.zeros_like(self._units)], axis=1)
            self._values = np.concatenate([self._values, np.zeros_like(self._values)])
            self._unused = np.concatenate([self._unused, np.ones_like(self._unused)])
            self._counts = np.concatenate([self._counts, np.zeros_like(self._counts)])
        self._size += 1
        self.set(self._size - 1, screws)

    def set(self, index: int, screws: np.ndarray) -> None:
        """Set ``index``'s screws (6, n), n <= ``width``, are now ``screws``."""
        n = screws.shape[1]
        first = self._width * index
        value = np.sqrt(np.einsum("ij,ij->j", screws, screws))  # λ_i
        # The unused columns keep what they held: they are masked.
        self._units[:, first : first + n] = screws / np.where(value > 0.0, value, 1.0)
        self._values[first : first + n] = value
        self._unused[first : first + self._width] = self._slots >= n
        self._counts[index] = n

    @property
    def counts(self) -> np.ndarray:
        """How many screws each set has (S,)."""
        return self._counts[: self._size]

    def all_found(self, local: _Eigenspaces) -> np.ndarray:
        """Whether each set's every screw has a match in ``local`` (S,) bool: vacuously true
        for a set without screws, false for every set if ``local`` is empty (see
        :func:`_matches`)."""
        if local.empty:
            return np.zeros(self._size, dtype=bool)
        return atlas_kernels.all_found(
            self._units, self._values, self._unused, self._size, self._width,
            local.values, local.basis, local.group, float(local.gamma), float(local.scale),
        )  # fmt: skip


def _matches(counts: np.ndarray, all_found: np.ndarray, local_empty: bool) -> np.ndarray:
    """Eq. 14's answer for sets compared together, from their screw ``counts`` and
    :meth:`_ScrewTable.all_found` (ignored when ``local_empty``) (n,) bool.

    A set with screws matches when each of its screws has a match. A set without screws matches
    a local set without screws; among sets compared together it also matches any local set as
    soon as another of them has screws (Eq. 14 over no screws holds vacuously) — the rule the
    atlas has always applied to its regions.
    """
    if local_empty or not counts.any():
        return (counts == 0) & local_empty
    return (counts == 0) | all_found


@dataclass
class Region:
    """One stiffness region Ξ and its constraint C.

    Attributes:
        index: 0, 1, …, in order of discovery.
        constraint: the recognised constraint, from the running mean of the region's K.
        poses: the gripper poses (world) at which the region was seen.
        stiffness: running (exponential) mean of the K seen in the region (6, 6).
        screws: λ-scaled significant eigenscrews of the running mean, which the region is
            matched by (6, n).
        recent: the K of the last pose the region was matched at (6, 6), which (with
            ``follow``) it is matched by too, predicted along the path while the stream is in it.

    The atlas writes these (and keeps the screws of all its regions side by side for
    matching): read them, do not assign them.
    """

    index: int
    constraint: ConstraintEstimate
    poses: list[pin.SE3] = field(default_factory=list)
    stiffness: np.ndarray = field(default_factory=lambda: np.zeros((6, 6)))
    screws: np.ndarray = field(default_factory=lambda: np.zeros((6, 0)))
    recent: np.ndarray = field(default_factory=lambda: np.zeros((6, 6)))
    # The recent K's screws, and the K and pose before it while the stream stayed in the region
    # (None if it had just entered it): what the first-order prediction is made from.
    _recent_screws: np.ndarray = field(default_factory=lambda: np.zeros((6, 0)), repr=False)
    _previous: tuple[np.ndarray, pin.SE3] | None = field(default=None, repr=False)

    @property
    def label(self) -> str:
        return self.constraint.kind


class StiffnessAtlas:
    """Stiffness regions discovered online (Algorithm 2).

    Args:
        gamma: Eq. 14's threshold (the paper's 25 %).
        confirm: consecutive unmatched poses before a new region is opened.
        thresholds: Table II thresholds used for decomposition and classification.
        blend: weight of a new K in its region's running mean, in (0, 1].
        accuracy: relative accuracy of the K stream (a fraction of its stiffest eigenscrew),
            the floor of Eq. 14's normalisation (see :class:`_ScrewTable`); 0 for the
            paper's Eq. 14 on exact K, 0.1 (issue 4's 10 %) for online estimates.
        follow: a pose also matches a region by its recent K, predicted along the path while
            the stream is in it, so that a K that drifts along the path stays one region and
            only a step opens a new one (see the module's docstring); False: by its running
            mean alone.
    """

    def __init__(
        self,
        gamma: float = 0.25,
        confirm: int = 3,
        thresholds: AxisThresholds | None = None,
        blend: float = 0.2,
        accuracy: float = 0.1,
        follow: bool = True,
    ) -> None:
        self.gamma = as_positive(gamma, "gamma")
        self.accuracy = as_positive(accuracy, "accuracy", allow_zero=True)
        if not isinstance(confirm, int) or confirm < 1:
            raise InvalidArgumentError("confirm", f"must be an integer >= 1, got {confirm!r}")
        self.confirm = confirm
        self.blend = as_positive(blend, "blend")
        if self.blend > 1.0:
            raise InvalidArgumentError("blend", f"must be in (0, 1], got {blend!r}")
        if not isinstance(follow, bool):
            raise InvalidArgumentError("follow", f"must be True or False, got {follow!r}")
        self.follow = follow
        self.thresholds = AxisThresholds() if thresholds is None else thresholds
        self._regions: list[Region] = []
        self._active: Region | None = None
        self._pending: Steps[Region | None] | None = None  # an update in slices (submit)
        self._unmatched: list[tuple[pin.SE3, np.ndarray, np.ndarray | None]] = []
        self._pending_screws = np.zeros((6, 0))  # the latest unmatched pose's
        # The screw sets a pose is compared with, all in one pass: the latest unmatched pose's
        # (set 0, read while a new region is being confirmed) and every region's mean's (set
        # 1 + index); and, with ``follow``, every region's recent K's (set index).
        self._sets = _ScrewTable([self._pending_screws])
        self._recent = _ScrewTable()
        atlas_kernels.prepare()

    def _screws(self, K: np.ndarray, wrench: np.ndarray | None) -> list[np.ndarray]:
        """The screws Eq. 14 compares of each K of a stack (B, 6, 6) (finite; ``wrench``
        valid): those of :func:`invariant_eigenscrews`, without their lines."""
        values, vectors, k_ref = _stack_axes(K, wrench, self.thresholds.length_scale)
        gamma_c = float(self.thresholds.gamma_c)
        return [
            atlas_kernels.scaled_screws(values[k], vectors[k], float(k_ref[k]), gamma_c)
            for k in range(K.shape[0])
        ]

    def _blended(self, stiffness: np.ndarray, K: np.ndarray) -> np.ndarray:
        # The running combination ^iC_k = f(^iC_{k-1}, e_k): an exponential mean, so that a
        # region whose K drifts along the path (geometry, preload) keeps matching itself.
        return stiffness + self.blend * (K - stiffness)

    def _screw_sets(self) -> _ScrewTable:
        if len(self._sets) != 1 + len(self._regions):  # `regions` was changed from outside
            screws = [self._pending_screws] + [region.screws for region in self._regions]
            self._sets = _ScrewTable(screws)
            self._recent = _ScrewTable([region._recent_screws for region in self._regions])
        return self._sets

    def _predicted(self, region: Region, pose: pin.SE3) -> np.ndarray:
        """The region's K at ``pose``, to first order along the path from its last two poses
        (the module's docstring); its last K when there is no previous one or no motion."""
        if region._previous is None:
            return region.recent
        K_previous, pose_previous = region._previous
        last = region.poses[-1]
        step = self._twist(pose_previous, last)
        norm = float(step @ step)
        if norm < _STILL**2:
            return region.recent
        sigma = float(step @ self._twist(last, pose)) / norm
        sigma = min(max(sigma, -MAX_EXTRAPOLATION), MAX_EXTRAPOLATION)
        return region.recent + sigma * (region.recent - K_previous)

    def _twist(self, start: pin.SE3, end: pin.SE3) -> np.ndarray:
        """The twist from ``start`` to ``end`` (6,), rotations scaled to length [m]."""
        twist = pin.log6(start.actInv(end)).vector.copy()
        twist[3:] *= self.thresholds.length_scale
        return twist

    @property
    def regions(self) -> list[Region]:
        """The regions found, in order of discovery, after every pose given (pending work
        done first)."""
        self.finish()
        return self._regions

    @regions.setter
    def regions(self, regions: list[Region]) -> None:
        self.finish()
        self._regions = regions

    @property
    def active(self) -> Region | None:
        """The region of the last pose given (pending work done first), None while a new one
        is being confirmed."""
        self.finish()
        return self._active

    @property
    def active_so_far(self) -> Region | None:
        """The region of the last pose whose update is complete, without doing pending work:
        what a control tick can report while the update is spread over ticks (:meth:`submit`)."""
        return self._active

    @property
    def pending(self) -> bool:
        """Whether an update given to :meth:`submit` is not complete yet."""
        return self._pending is not None

    def update(
        self, pose: pin.SE3, stiffness: np.ndarray, wrench: np.ndarray | None = None
    ) -> Region | None:
        """Take one K of the stream (world axes, about the gripper at ``pose``).

        Returns:
            The active region after this pose, or None while a new one is being confirmed.
        """
        self.submit(pose, stiffness, wrench)
        self.finish()
        return self._active

    def submit(
        self, pose: pin.SE3, stiffness: np.ndarray, wrench: np.ndarray | None = None
    ) -> None:
        """Start :meth:`update` on one K, to be done by :meth:`advance` one slice at a time
        (the decomposition with the match, 40–140 µs; a mean's decomposition; a
        classification's three parts, 0.15–0.3 ms each; up to twice that in a control loop,
        whose caches the ticks between two samples have filled with other things) — Algorithm
        2 spread over the control ticks after a sample rather than 0.4–2.8 ms on one.

        An update still pending is completed first, so the poses are taken in order, and the
        arguments are validated here, not in a later slice. Reading :attr:`regions`,
        :attr:`active` or :attr:`labels` completes the pending work; :attr:`active_so_far`
        does not.
        """
        self.finish()
        # Copies: the caller may reuse its arrays before the last slice reads them.
        K = as_matrix(stiffness, "stiffness", (6, 6)).copy()
        w = None if wrench is None else as_vector(wrench, "wrench", 6).copy()
        self._pending = self._update_steps(pose.copy(), K, w)

    def advance(self) -> bool:
        """One slice of the pending update; whether it is complete (True when none was
        pending)."""
        if self._pending is None:
            return True
        try:
            next(self._pending)
        except StopIteration:
            self._pending = None
            return True
        return False

    def finish(self) -> None:
        """Complete the pending update, if any."""
        pending, self._pending = self._pending, None
        if pending is not None:
            run(pending)

    def _update_steps(
        self, pose: pin.SE3, K: np.ndarray, wrench: np.ndarray | None
    ) -> Steps[Region | None]:
        """:meth:`update` in slices, on validated arguments; :attr:`active_so_far` changes at
        its end only."""
        # A pose most often joins the region it was last in: that region's next running mean
        # is decomposed with K in one call (numpy's cost is per call, not per matrix); if the
        # pose joins another region, that one's is decomposed when it does.
        guess = self._active
        guess_mean = None if guess is None else self._blended(guess.stiffness, K)
        if guess_mean is not None and not np.isfinite(guess_mean).all():
            guess_mean = None  # then the join says so, as it would without the guess
        stack = [K] if guess_mean is None else [K, guess_mean]
        # The region the stream is in is matched by its K predicted at this pose (decomposed
        # in the same call); it was left with its last K's screws, which it is matched by again
        # if the pose joins none.
        predicted = None
        if self.follow and guess is not None:
            predicted = self._predicted(guess, pose)
            if np.isfinite(predicted).all():
                stack.append(predicted)
            else:
                predicted = None
        screws = self._screws(np.array(stack), wrench)
        local = screws[0]
        spaces = _Eigenspaces.of(local, self.gamma, self.accuracy, orthonormal=True)
        sets = self._screw_sets()
        # Eq. 14 against every set at once, answered for the regions and the pending pose apart.
        counts = sets.counts
        found = sets.all_found(spaces)
        matched = _matches(counts[1:], found[1:], spaces.empty)
        if self.follow and len(self._regions):
            recent = self._recent
            if predicted is not None and guess is not None:
                recent.set(guess.index, screws[-1])
            matched = matched | _matches(recent.counts, recent.all_found(spaces), spaces.empty)
            if predicted is not None and guess is not None:
                recent.set(guess.index, guess._recent_screws)
        matches = np.flatnonzero(matched)
        if len(matches):  # the first region that matches wins
            region = self._regions[int(matches[0])]
            if region is guess and guess_mean is not None:
                mean, mean_screws = guess_mean, screws[1]
            else:
                yield
                mean = as_matrix(self._blended(region.stiffness, K), "K", (6, 6))
                mean_screws = self._screws(mean[None], wrench)[0]
            yield from self._join(region, pose, mean, mean_screws, K, local, wrench)
            self._unmatched.clear()
            self._active = region
            return region
        if self._unmatched and not _matches(counts[:1], found[:1], spaces.empty)[0]:
            self._unmatched.clear()  # the unmatched poses must agree among themselves
        self._unmatched.append((pose, K, wrench))
        self._pending_screws = local
        sets.set(0, local)
        if len(self._unmatched) < self.confirm:
            self._active = None
            return None
        # Enough consecutive poses agree on something new: a new region.
        poses, Ks, wrenches = zip(*self._unmatched, strict=True)
        mean = np.mean(Ks, axis=0)
        last_wrench = wrenches[-1]
        yield
        constraint = yield from _classify_steps(
            as_matrix(mean, "K", (6, 6)), last_wrench, self.thresholds, DEFAULT_LIBRARY
        )
        yield
        mean_screws = self._screws(as_matrix(mean, "K", (6, 6))[None], last_wrench)[0]
        region = Region(
            index=len(self._regions),
            constraint=constraint,
            poses=list(poses),
            stiffness=mean,
            screws=mean_screws,
            recent=K,
            _recent_screws=local,
            _previous=(Ks[-2], poses[-2]) if len(Ks) > 1 else None,
        )
        self._screw_sets().append(region.screws)
        self._recent.append(region._recent_screws)
        self._regions.append(region)
        self._unmatched.clear()
        self._active = region
        return region

    def _join(
        self,
        region: Region,
        pose: pin.SE3,
        stiffness: np.ndarray,
        screws: np.ndarray,
        K: np.ndarray,
        local: np.ndarray,
        wrench: np.ndarray | None,
    ) -> Steps[None]:
        """``region`` takes the pose: its running mean is now ``stiffness``, with ``screws``; its
        recent K is ``K``, with ``local``."""
        # The previous K, to predict from, only if the stream was in the region just before.
        region._previous = (region.recent, region.poses[-1]) if region is self._active else None
        region.poses.append(pose)
        region.stiffness = stiffness
        region.screws = screws
        region.recent = K
        region._recent_screws = local
        self._screw_sets().set(1 + region.index, region.screws)
        self._recent.set(region.index, local)
        if len(region.poses) % 10 == 0:  # re-classify, decimated
            yield
            region.constraint = yield from _classify_steps(
                as_matrix(region.stiffness, "K", (6, 6)), wrench, self.thresholds, DEFAULT_LIBRARY
            )

    @property
    def labels(self) -> list[str]:
        """The label of every region, in order of discovery."""
        return [region.label for region in self.regions]
