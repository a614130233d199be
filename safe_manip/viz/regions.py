"""Stiffness regions (Algorithm 2) along a recorded path: which region each tick was in.

An :class:`~safe_manip.Episode` fresh from :func:`~safe_manip.simulate` carries the
controller's :class:`~safe_manip.StiffnessAtlas`, whose regions list the gripper poses
(world) at which the controller assigned them; each is found among the recorded ticks. A saved
episode does not carry it (``Episode.save`` writes per-tick arrays only, not which region each
tick was in), so for it the regions are re-derived: a fresh atlas is run on the recorded
stream of stiffness estimates K̂, on the ticks where the controller updates its own
(``EstimatorConfig.classify_period``, counted over the ticks that plan). The controller also
skips estimates that have not settled, a test it does not record; the replay skips the ticks
whose status says the limit binds or the robot recovers (where the excitation that settles K̂
is scaled down). On every shipped problem the two agree tick for tick; a replay is labelled
``"replayed"`` all the same.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from ..atlas import StiffnessAtlas
from ..manipulator import Status
from ..simulation import Episode

__all__ = ["PathRegions", "path_regions"]

#: Where the regions came from (``PathRegions.source``).
CONTROLLER = "controller"
REPLAYED = "replayed"


@dataclass(frozen=True)
class PathRegions:
    """The stiffness regions met along an episode's path.

    Attributes:
        labels: the constraint kind of each region (its final classification), in order of
            discovery; region ``i`` is ``labels[i]``.
        per_tick: (N,) index of the region each tick was in, −1 where none was known yet
            (read-only).
        source: ``"controller"`` (the episode's own atlas) or ``"replayed"`` (re-derived from
            the recorded K̂ stream, see the module docstring).
    """

    labels: tuple[str, ...]
    per_tick: np.ndarray
    source: str


def _world_poses(episode: Episode, task_frame: pin.SE3) -> np.ndarray:
    """(N, 4, 4) gripper poses in world: task frame · pose in the task frame."""
    return np.einsum("ij,njk->nik", task_frame.homogeneous, episode.pose)


def _assign(events: list[tuple[int, int]], n: int) -> np.ndarray:
    """Region per tick from (tick, region) events: the region of the latest event at or before
    the tick, −1 before the first. A region's first poses are those that confirmed it, so a
    tick belongs to the region it turned out to be in (in hindsight), not to ``None`` as
    ``StiffnessAtlas.active`` reads while a new region is being confirmed."""
    per_tick = np.full(n, -1, dtype=int)
    for tick, region in sorted(events):
        per_tick[tick:] = region
    return per_tick


def _from_atlas(atlas: Any, world: np.ndarray) -> PathRegions:
    """Map each region's recorded poses to the ticks where the gripper was at them."""
    positions = world[:, :3, 3]
    rotations = world[:, :3, :3]
    events: list[tuple[int, int]] = []
    for region in atlas.regions:
        for pose in region.poses:
            close = np.max(np.abs(positions - pose.translation), axis=1) < 1e-7
            candidates = np.flatnonzero(close)
            if len(candidates) == 0:
                continue
            turn = np.max(np.abs(rotations[candidates] - pose.rotation), axis=(1, 2))
            candidates = candidates[turn < 1e-7]
            if len(candidates):
                # A gripper holding still repeats a pose: the first tick there is the update.
                events.append((int(candidates[0]), int(region.index)))
    labels = tuple(str(region.label) for region in atlas.regions)
    return PathRegions(labels, _readonly(_assign(events, len(world))), CONTROLLER)


#: Ticks on which the controller does not run Algorithm 2's counter (no planning: it probes
#: or holds), and the statuses on which its estimate may be settled enough to be classified.
_NOT_PLANNING = frozenset(
    s.value
    for s in (
        Status.PROBING,
        Status.HOLD_BAD_MEASUREMENT,
        Status.HOLD_SOLVER_FAILURE,
        Status.ASSUMPTION_FAILED,
    )
)
_SETTLED = frozenset(s.value for s in (Status.NORMAL, Status.EXPLORING, Status.GOAL_REACHED))


def _replayed(episode: Episode, world: np.ndarray, every: int) -> PathRegions:
    """Run a fresh atlas on the recorded K̂ stream as the controller does: on every
    ``every``-th planning tick, if the estimate may be settled (the controller's own test is
    not recorded: ticks where the limit binds or the robot recovers are left out, as the
    excitation is scaled down there)."""
    atlas = StiffnessAtlas()
    planning = 0
    for k in range(len(episode)):
        wrench = episode.wrench[k]
        if episode.status[k] in _NOT_PLANNING or not np.all(np.isfinite(wrench)):
            continue
        planning += 1
        if planning % every or episode.status[k] not in _SETTLED:
            continue
        atlas.update(
            pin.SE3(world[k, :3, :3], world[k, :3, 3]), episode.stiffness_estimate[k], wrench
        )
    regions = _from_atlas(atlas, world)
    return PathRegions(regions.labels, regions.per_tick, REPLAYED)


def _readonly(values: np.ndarray) -> np.ndarray:
    values.setflags(write=False)
    return values


def path_regions(episode: Episode, task_frame: pin.SE3, classify_every: int) -> PathRegions:
    """Which stiffness region each tick of ``episode`` was in.

    Args:
        episode: the recorded run.
        task_frame: the task frame in world (the object's initial pose), to put the recorded
            poses (task frame) in world as the atlas saw them.
        classify_every: ticks between two atlas updates (the controller's
            ``classify_period / dt``), used when the regions must be re-derived.

    Returns:
        The regions from the episode's own atlas when it has one, otherwise re-derived from
        its K̂ stream (see the module docstring).
    """
    world = _world_poses(episode, task_frame)
    if episode.atlas is not None and getattr(episode.atlas, "regions", None) is not None:
        return _from_atlas(episode.atlas, world)
    return _replayed(episode, world, max(1, int(classify_every)))
