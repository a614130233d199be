"""Work done in slices: a generator that yields between its expensive steps.

A control tick has a budget (1 ms at the paper's 1 kHz); Algorithm 2's update of the atlas
costs ~0.4–2.8 ms in numpy, once every ``classify_period``. Written as a generator that yields
after each of its costly steps (a decomposition, a classification's parts), the same
computation can run to its end at once (:func:`run`) or one step a tick
(:meth:`~safe_manip.atlas.StiffnessAtlas.advance`), in the same order with the same results.
"""

from __future__ import annotations

from collections.abc import Generator
from typing import TypeVar

T = TypeVar("T")

#: A computation in slices: yields None between steps, returns its result.
Steps = Generator[None, None, T]


def run(steps: Steps[T]) -> T:
    """Every remaining step at once; the computation's result."""
    while True:
        try:
            next(steps)
        except StopIteration as end:
            return end.value
