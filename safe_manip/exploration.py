"""Excitation twists: small zero-mean motions that make the stiffness identifiable online.

Every generator returns, for tick k, a twist (6,) [m/s, rad/s] whose integral over time stays
bounded (zero-mean displacement), with translational displacement amplitude ``amplitude`` [m]
and rotational amplitude ``rotation`` [rad]. The controller adds it to the QP's target, so the
wrench limit holds with the excitation included, and scales it down where the margin to the
limit is small or the stiffness is already known well (:func:`adaptive_scale`).
"""

from __future__ import annotations

import abc

import numpy as np

from ._validation import as_positive
from .exceptions import InvalidArgumentError

#: Frequencies [Hz] of the axes (v_x, v_y, v_z, ω_x, ω_y, ω_z) of :class:`MultiSine`. Whole
#: hertz, so the six sines are uncorrelated over any 1 s window (an estimate can settle in
#: well under a second), and clear of the nulls of the paper's 200-sample (0.2 s) moving-average
#: filter at multiples of 5 Hz. The filter attenuates pose and wrench alike, so it costs no
#: signal-to-noise; what sets it is the displacement, hence the rotations, whose moments are
#: the hardest to measure, get the low frequencies where 0.012 rad stays within 0.3 rad/s.
MULTISINE_FREQUENCIES = (6.0, 7.0, 8.0, 2.0, 3.0, 4.0)


class Excitation(abc.ABC):
    """Interface of excitation generators.

    Args:
        amplitude: translational displacement amplitude [m], > 0.
        rotation: rotational displacement amplitude [rad], > 0.
        dt: control period [s].
    """

    def __init__(self, amplitude: float, rotation: float, dt: float) -> None:
        self.amplitude = as_positive(amplitude, "amplitude")
        self.rotation = as_positive(rotation, "rotation")
        self.dt = as_positive(dt, "dt")
        self._displacement = np.array([self.amplitude] * 3 + [self.rotation] * 3)

    @abc.abstractmethod
    def twist(self, tick: int) -> np.ndarray:
        """Excitation twist at tick ``tick`` (6,) [m/s, rad/s], before adaptive scaling."""


class MultiSine(Excitation):
    """A sine per axis, each at its own frequency: every direction excited at once.

    Displacement d_i(t) = a_i sin(2π f_i t), so the twist is a_i 2π f_i cos(2π f_i t).
    """

    def __init__(
        self,
        amplitude: float,
        rotation: float,
        dt: float,
        frequencies: tuple[float, ...] = MULTISINE_FREQUENCIES,
    ) -> None:
        super().__init__(amplitude, rotation, dt)
        if len(frequencies) != 6 or len(set(frequencies)) != 6 or min(frequencies) <= 0:
            raise InvalidArgumentError("frequencies", "must be six distinct positive values [Hz]")
        self._omega = 2.0 * np.pi * np.asarray(frequencies, dtype=float)

    def twist(self, tick: int) -> np.ndarray:
        t = tick * self.dt
        return self._displacement * self._omega * np.cos(self._omega * t)


class PRBS(Excitation):
    """Pseudo-random binary displacement per axis: ±amplitude, switching at random instants.

    Each axis holds its level for a random whole number of ``period`` s (seeded), then moves to
    the other level at constant speed within ``ramp`` s.
    """

    def __init__(
        self,
        amplitude: float,
        rotation: float,
        dt: float,
        period: float = 0.25,
        ramp: float = 0.05,
        seed: int = 0,
    ) -> None:
        super().__init__(amplitude, rotation, dt)
        self._period = max(1, round(as_positive(period, "period") / dt))
        self._ramp = max(1, round(as_positive(ramp, "ramp") / dt))
        if self._ramp >= self._period:
            raise InvalidArgumentError("ramp", "must be shorter than `period`")
        self._rng = np.random.default_rng(seed)
        self._level = np.ones(6)
        self._first = np.ones(6)  # the first ramp starts at 0, not at +amplitude: half way
        self._switch_at = np.zeros(6, dtype=int)
        self._schedule(np.arange(6), 0)

    def _schedule(self, axes: np.ndarray, now: int) -> None:
        self._switch_at[axes] = now + self._period * self._rng.integers(1, 4, size=len(axes))

    def twist(self, tick: int) -> np.ndarray:
        due = np.flatnonzero(self._switch_at <= tick - self._ramp)
        if due.size:  # a finished ramp: flip the level and schedule the next switch
            self._level[due] *= -1.0
            self._first[due] = 0.0
            self._schedule(due, tick)
        ramping = (tick >= self._switch_at) & (tick < self._switch_at + self._ramp)
        speed = (2.0 - self._first) * self._displacement / (self._ramp * self.dt)
        return np.where(ramping, -self._level * speed, 0.0)


class AxisProbe(Excitation):
    """Sequential probes: one axis at a time, out by the amplitude and back (a triangle wave)."""

    def __init__(self, amplitude: float, rotation: float, dt: float, leg: float = 0.1) -> None:
        super().__init__(amplitude, rotation, dt)
        self._leg = max(1, round(as_positive(leg, "leg") / dt))

    def twist(self, tick: int) -> np.ndarray:
        axis = (tick // (2 * self._leg)) % 6
        outward = (tick % (2 * self._leg)) < self._leg
        twist = np.zeros(6)
        twist[axis] = (1.0 if outward else -1.0) * self._displacement[axis] / (self._leg * self.dt)
        return twist


EXCITATIONS: dict[str, type[Excitation]] = {
    "multisine": MultiSine,
    "prbs": PRBS,
    "axis": AxisProbe,
}


def make_excitation(name: str, amplitude: float, rotation: float, dt: float) -> Excitation | None:
    """The generator called ``name`` (one of :data:`EXCITATIONS`, or ``"none"``)."""
    if name == "none":
        return None
    if name not in EXCITATIONS:
        raise InvalidArgumentError(
            "excitation", f"must be one of {[*sorted(EXCITATIONS), 'none']}, got {name!r}"
        )
    return EXCITATIONS[name](amplitude, rotation, dt)


def adaptive_scale(limit_gap: float, band: float, uncertainty: float, floor: float) -> float:
    """Excitation scale in [0, 1]: less near the limit, less where K is known well.

    Args:
        limit_gap: h(w_e) = w_lim − ‖Γ₆ w_e‖ [N]; the scale falls linearly to 0 over the last
            ``band`` newtons before the limit.
        band: width of that band [N], > 0.
        uncertainty: relative uncertainty of the estimate (≈ relative error), >= 0.
        floor: smallest scale kept for a well-known estimate, so that a change of region is
            still noticed, in [0, 1].
    """
    margin = min(1.0, max(0.0, limit_gap / band))
    knowledge = min(1.0, max(floor, uncertainty / 0.1))
    return margin * knowledge
