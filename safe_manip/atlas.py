"""``StiffnessAtlas``: stiffness regions discovered from a stream of K (Algorithm 2).

A region Ξ is the set of poses that show the same constraint C = {e₁ … e_n} (Eqs. 12–13). Each
stiffness K of the stream is decomposed frame-invariantly
(:func:`~safe_manip.eigenscrew.invariant_eigenscrews`) and its eigenscrews are compared with
every known region's by Eq. 14,

.. math::

    \\frac{\\| s_i - s_k \\|^2}{\\| s_k \\|^2} < \\gamma^2, \\qquad s = \\lambda e,

with the eigenvector's sign free and s the eigenvalue-scaled unit screw (so that the stiffness
along an axis counts, not only its direction). Axes softer than ``gamma_c`` of the largest
translational stiffness (free axes) carry no direction worth comparing and are skipped. A pose
matches a region when every one of the region's eigenscrews has a match; a new region is opened
only after ``confirm`` consecutive unmatched poses that match one another, so that one bad
estimate (or a transition between regions) does not create one.
A matched region's constraint is re-estimated from an exponential running mean of its K.
"""

from __future__ import annotations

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


def screws_match(region: np.ndarray, local: np.ndarray, gamma: float) -> bool:
    """Eq. 14: every region screw (column) has a local screw within relative distance γ."""
    return bool(_matching_regions([region], local, gamma)[0])


def _matching_regions(regions: Sequence[np.ndarray], local: np.ndarray, gamma: float) -> np.ndarray:
    """:func:`screws_match` of each region's screws (6, n_r) against ``local`` (6, n) (R,) bool.

    All the regions at once: one array expression over every (region screw, local screw)
    pair instead of a Python loop per region, so that an atlas of many regions costs little
    more than one of a few. A local screw of zero norm matches nothing; a region without
    screws matches exactly a local set without screws.
    """
    counts = np.array([screws.shape[1] for screws in regions], dtype=int)
    matched = counts == 0
    if local.shape[1] == 0 or not counts.any():
        return matched & (local.shape[1] == 0)
    stacked = np.concatenate(regions, axis=1)  # (6, M): every region screw s_i
    norm = np.einsum("ij,ij->j", local, local)  # |s_k|² (n,)
    # min(|s_i − s_k|², |s_i + s_k|²) = |s_i|² + |s_k|² − 2|s_i·s_k| (the sign of s_k is free):
    # an (M, n) product instead of (6, M, n) differences.
    distance = (
        np.einsum("ij,ij->j", stacked, stacked)[:, None] + norm - 2.0 * np.abs(stacked.T @ local)
    )
    usable = norm > 0.0
    relative = distance[:, usable] / norm[usable]
    found = (relative < gamma**2).any(axis=1)  # (M,): s_i has a match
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
    """

    def __init__(
        self,
        gamma: float = 0.25,
        confirm: int = 3,
        thresholds: AxisThresholds | None = None,
        blend: float = 0.2,
    ) -> None:
        self.gamma = as_positive(gamma, "gamma")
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
                _matching_regions([r.screws for r in self.regions], local, self.gamma)
            )
            if len(matches):
                region = self.regions[int(matches[0])]
                self._join(region, pose, K, wrench)
                self._unmatched.clear()
                self.active = region
                return region
        if self._unmatched and not screws_match(self._pending_screws, local, self.gamma):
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
