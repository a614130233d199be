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
:func:`_matching_regions`). Axes softer than ``gamma_c`` of the largest translational stiffness
(free axes) carry no direction worth comparing and are skipped. A pose matches a region when
every one of the region's eigenscrews has a match; a new region is opened only after
``confirm`` consecutive unmatched poses that match one another, so that one bad estimate (or a
transition between regions) does not create one.
A matched region's constraint is re-estimated from an exponential running mean of its K.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from ._validation import as_matrix, as_positive
from .constraints import ConstraintEstimate, classify
from .eigenscrew import AxisThresholds, Eigenscrews, invariant_eigenscrews
from .exceptions import InvalidArgumentError


def _scaled_screws(screws: Eigenscrews, gamma_c: float) -> np.ndarray:
    """λ-scaled eigenscrews (6, n) of the significant (non-free) axes."""
    keep = screws.values >= gamma_c * max(screws.translational_stiffness, 1e-12)
    return screws.vectors[:, keep] * screws.values[keep]


def screws_match(region: np.ndarray, local: np.ndarray, gamma: float, floor: float = 0.0) -> bool:
    """Eq. 14: every region screw (column) has a local screw within relative distance γ.

    ``floor`` (a fraction of the stiffest local screw) bounds the normalisation from below,
    see :func:`_matching_regions`.
    """
    return bool(_matching_regions([region], local, gamma, floor)[0])


def _eigenspaces(
    local: np.ndarray, gamma: float, floor: float
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Group the local screws (6, n) by eigenvalue: values within γ of each other (or of the
    floor, ``floor`` × the largest, for soft ones) share one.

    Returns, per group, its eigenvalues and the orthogonal projector (6, 6) onto the span of
    its unit screws. Within a group the eigenvectors are not individually defined — an
    estimate of a repeated eigenvalue (a hinge's two equal translational stiffnesses, a
    membrane's in-plane pair) picks an arbitrary basis of the eigenspace, which a different
    noisy estimate rotates — only their span is.
    """
    values = np.sqrt(np.einsum("ij,ij->j", local, local))
    scale = floor * float(values.max())
    order = np.argsort(values)
    groups: list[list[int]] = [[int(order[0])]]
    for previous, current in itertools.pairwise(order):
        if values[current] - values[previous] < gamma * max(values[current], scale):
            groups[-1].append(int(current))
        else:
            groups.append([int(current)])
    group_values, projectors = [], []
    for members in groups:
        basis, _ = np.linalg.qr(local[:, members] / values[members])
        group_values.append(values[members])
        projectors.append(basis @ basis.T)
    return group_values, projectors


def _matching_regions(
    regions: Sequence[np.ndarray], local: np.ndarray, gamma: float, floor: float = 0.0
) -> np.ndarray:
    """:func:`screws_match` of each region's screws (6, n_r) against ``local`` (6, n) (R,) bool.

    Eq. 14 with the eigenvector free within its eigenspace: a region screw s_i = λ_i e_i is
    compared, in each group of (nearly) equal local eigenvalues, with the best local screw of
    that eigenspace, λ_k Π e_i / ‖Π e_i‖ (Π the group's projector, λ_k its eigenvalue nearest
    λ_i). For a group of one this is Eq. 14 with the sign free, |s_i ∓ s_k|² / |s_k|² < γ²;
    for a repeated eigenvalue it does not depend on which basis of the eigenspace the estimate
    happened to return (with per-vector Eq. 14, consecutive estimates of a hinge matched in
    only a third of the poses). The normalisation |s_k|² is bounded below by (``floor`` × the
    stiffest local screw)²: an estimate's error is about uniform in size across its axes (a
    fraction of ‖K‖), so relative to a soft axis it is large — two estimates of a membrane's
    30 N/m normal among 800 N/m in-plane axes differ by far more than 25 % of 30 N/m in
    direction. ``floor`` = 0 is Eq. 14 as the paper writes it. All the regions at once, so that
    an atlas of many regions costs little more than one of a few. A region without screws
    matches exactly a local set without screws.
    """
    counts = np.array([screws.shape[1] for screws in regions], dtype=int)
    matched = counts == 0
    norms = np.einsum("ij,ij->j", local, local)
    local = local[:, norms > 0.0]  # a screw of zero norm matches nothing
    if local.shape[1] == 0 or not counts.any():
        return matched & (local.shape[1] == 0)
    stacked = np.concatenate(regions, axis=1)  # (6, M): every region screw s_i
    value = np.sqrt(np.einsum("ij,ij->j", stacked, stacked))  # λ_i (M,)
    unit = stacked / np.where(value > 0.0, value, 1.0)
    found = np.zeros(stacked.shape[1], dtype=bool)
    scale = floor * float(np.sqrt(np.einsum("ij,ij->j", local, local)).max())
    for group_values, projector in zip(*_eigenspaces(local, gamma, floor), strict=True):
        nearest = group_values[np.argmin(np.abs(group_values[:, None] - value), axis=0)]
        # e_i · (Π e_i / ‖Π e_i‖) = ‖Π e_i‖, so |s_i − λ_k Πe_i/‖Πe_i‖|² expands to:
        alignment = np.linalg.norm(projector @ unit, axis=0)
        distance = value**2 + nearest**2 - 2.0 * value * nearest * alignment
        found |= distance < (gamma * np.maximum(nearest, scale)) ** 2
    owner = np.repeat(np.arange(len(regions)), counts)
    missing = np.bincount(owner, weights=~found, minlength=len(regions))
    return matched | ((counts > 0) & (missing == 0))


@dataclass
class Region:
    """One stiffness region Ξ and its constraint C.

    Attributes:
        index: 0, 1, …, in order of discovery.
        constraint: the recognised constraint, from the running mean of the region's K.
        poses: the gripper poses (world) at which the region was seen.
        stiffness: running (exponential) mean of the K seen in the region (6, 6).
        screws: λ-scaled significant eigenscrews the region is matched by (6, n).
    """

    index: int
    constraint: ConstraintEstimate
    poses: list[pin.SE3] = field(default_factory=list)
    stiffness: np.ndarray = field(default_factory=lambda: np.zeros((6, 6)))
    screws: np.ndarray = field(default_factory=lambda: np.zeros((6, 0)))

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
            the floor of Eq. 14's normalisation (see :func:`_matching_regions`); 0 for the
            paper's Eq. 14 on exact K, 0.1 (issue 4's 10 %) for online estimates.
    """

    def __init__(
        self,
        gamma: float = 0.25,
        confirm: int = 3,
        thresholds: AxisThresholds | None = None,
        blend: float = 0.2,
        accuracy: float = 0.1,
    ) -> None:
        self.gamma = as_positive(gamma, "gamma")
        self.accuracy = as_positive(accuracy, "accuracy", allow_zero=True)
        if not isinstance(confirm, int) or confirm < 1:
            raise InvalidArgumentError("confirm", f"must be an integer >= 1, got {confirm!r}")
        self.confirm = confirm
        self.blend = as_positive(blend, "blend")
        if self.blend > 1.0:
            raise InvalidArgumentError("blend", f"must be in (0, 1], got {blend!r}")
        self.thresholds = AxisThresholds() if thresholds is None else thresholds
        self.regions: list[Region] = []
        self.active: Region | None = None
        self._unmatched: list[tuple[pin.SE3, np.ndarray, np.ndarray | None]] = []
        self._pending_screws = np.zeros((6, 0))

    def _screws(self, K: np.ndarray, wrench: np.ndarray | None) -> np.ndarray:
        screws = invariant_eigenscrews(K, wrench, length_scale=self.thresholds.length_scale)
        return _scaled_screws(screws, self.thresholds.gamma_c)

    def update(
        self, pose: pin.SE3, stiffness: np.ndarray, wrench: np.ndarray | None = None
    ) -> Region | None:
        """Take one K of the stream (world axes, about the gripper at ``pose``).

        Returns:
            The active region after this pose, or None while a new one is being confirmed.
        """
        K = as_matrix(stiffness, "stiffness", (6, 6))
        local = self._screws(K, wrench)
        if self.regions:  # Eq. 14 against every region at once; the first match wins
            matches = np.flatnonzero(
                _matching_regions(
                    [r.screws for r in self.regions], local, self.gamma, self.accuracy
                )
            )
            if len(matches):
                region = self.regions[int(matches[0])]
                self._join(region, pose, K, wrench)
                self._unmatched.clear()
                self.active = region
                return region
        if self._unmatched and not screws_match(
            self._pending_screws, local, self.gamma, self.accuracy
        ):
            self._unmatched.clear()  # the unmatched poses must agree among themselves
        self._unmatched.append((pose.copy(), K, wrench))
        self._pending_screws = local
        if len(self._unmatched) < self.confirm:
            self.active = None
            return None
        # Enough consecutive poses agree on something new: a new region.
        poses, Ks, wrenches = zip(*self._unmatched, strict=True)
        mean = np.mean(Ks, axis=0)
        last_wrench = wrenches[-1]
        region = Region(
            index=len(self.regions),
            constraint=classify(mean, last_wrench, thresholds=self.thresholds),
            poses=list(poses),
            stiffness=mean,
            screws=self._screws(mean, last_wrench),
        )
        self.regions.append(region)
        self._unmatched.clear()
        self.active = region
        return region

    def _join(
        self, region: Region, pose: pin.SE3, K: np.ndarray, wrench: np.ndarray | None
    ) -> None:
        region.poses.append(pose.copy())
        # The running combination ^iC_k = f(^iC_{k-1}, e_k): an exponential mean, so that a
        # region whose K drifts along the path (geometry, preload) keeps matching itself.
        region.stiffness = region.stiffness + self.blend * (K - region.stiffness)
        region.screws = self._screws(region.stiffness, wrench)
        if len(region.poses) % 10 == 0:  # re-classify, decimated
            region.constraint = classify(region.stiffness, wrench, thresholds=self.thresholds)

    @property
    def labels(self) -> list[str]:
        """The label of every region, in order of discovery."""
        return [region.label for region in self.regions]
