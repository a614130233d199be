"""Moving anchors: an element's fixed side displaced along a path in time.

A problem file gives an element an ``anchor_path``: the anchor's displacement [m] (task frame)
at times [s], linear in between, held before the first and after the last point. The loop
(:class:`~safe_manip.loop.MovingAnchors`) rebuilds the element displaced each tick. What moves
is the element's fixed side: a line spring's anchor, a bushing's anchor frame, a membrane's
centre (its rim moves with it); a region-limited element's region stays where it is.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from ..exceptions import InvalidArgumentError
from .elements import Bushing, Element, LineSpring, Membrane, RegionLimited

__all__ = ["AnchorPath", "displaced"]


@dataclass(frozen=True, eq=False)
class AnchorPath:
    """A piecewise-linear path of an anchor's displacement.

    Attributes:
        times: (m,) strictly increasing times [s], >= 0.
        offsets: (m, 3) displacement of the anchor at each time [m], task frame.
    """

    times: np.ndarray
    offsets: np.ndarray

    def __post_init__(self) -> None:
        times = np.array(self.times, dtype=float)
        offsets = np.array(self.offsets, dtype=float)
        if times.ndim != 1 or len(times) < 1 or not np.all(np.isfinite(times)):
            raise InvalidArgumentError("times", f"must be a finite (m,) array, got {self.times!r}")
        if np.any(times < 0.0) or np.any(np.diff(times) <= 0.0):
            raise InvalidArgumentError("times", f"must be >= 0 and strictly increasing: {times}")
        if offsets.shape != (len(times), 3) or not np.all(np.isfinite(offsets)):
            raise InvalidArgumentError(
                "offsets", f"must be a finite ({len(times)}, 3) array, got shape {offsets.shape}"
            )
        times.setflags(write=False)
        offsets.setflags(write=False)
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "offsets", offsets)

    def offset(self, t: float) -> np.ndarray:
        """Displacement (3,) [m] at time ``t`` [s]."""
        return np.array([np.interp(t, self.times, self.offsets[:, i]) for i in range(3)])

    @property
    def max_speed(self) -> float:
        """Largest speed along the path [m/s] (0 for a single point)."""
        if len(self.times) < 2:
            return 0.0
        steps = np.linalg.norm(np.diff(self.offsets, axis=0), axis=1)
        return float(np.max(steps / np.diff(self.times)))


def displaced(element: Element, offset: Any) -> Element:
    """``element`` with its fixed side moved by ``offset`` (3,) [m], task frame.

    Raises:
        InvalidArgumentError: for an element kind that has no anchor to move.
    """
    offset = np.asarray(offset, dtype=float)
    if not np.any(offset):
        return element
    if isinstance(element, RegionLimited):
        return RegionLimited(displaced(element.element, offset), element.region)
    moved = copy.copy(element)
    if isinstance(element, LineSpring):
        moved.anchor = element.anchor + offset  # type: ignore[attr-defined]
    elif isinstance(element, Bushing):
        moved.anchor = pin.SE3(element.anchor.rotation, element.anchor.translation + offset)  # type: ignore[attr-defined]
    elif isinstance(element, Membrane):
        moved.center = element.center + offset  # type: ignore[attr-defined]
        moved.springs = tuple(displaced(s, offset) for s in element.springs)  # type: ignore[attr-defined]
    else:
        raise InvalidArgumentError(
            "element", f"{type(element).__name__} has no anchor that an anchor_path can move"
        )
    return moved
