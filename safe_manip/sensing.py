"""Simulated 6-axis force/torque sensor: what the controller sees of the true wrench."""

from __future__ import annotations

import numpy as np
from numba import njit

from .config import SensorConfig

_ZERO6 = np.zeros(6)
_ZERO6.setflags(write=False)

_NOISE_BLOCK = 256  # ticks of noise drawn at once


@njit(cache=True)
def _filtered(
    wrench: np.ndarray,
    bias: np.ndarray,
    noise: np.ndarray,
    normal: np.ndarray,
    spike: np.ndarray,
    window: np.ndarray,
    total: np.ndarray,
    row: int,
    full: bool,
    reading: np.ndarray,
) -> None:
    """The sample wrench + bias + noise · normal + spike (6,) into row ``row`` of the ring
    buffer ``window`` (W, 6) and the running sum ``total`` (6,) (the row's old sample leaves
    the sum when the window is ``full``); the window's mean into ``reading`` (6,). The same
    operations in the same order as the numpy steps it replaces, so bit for bit the same
    reading."""
    count = window.shape[0] if full else row + 1
    for i in range(6):
        sample = ((wrench[i] + bias[i]) + noise[i] * normal[i]) + spike[i]
        if full:
            total[i] -= window[row, i]
        window[row, i] = sample
        total[i] += sample
        reading[i] = total[i] / count


class ForceSensor:
    """A seeded, reproducible model of a 6-axis F/T sensor after gravity compensation.

    Each :meth:`measure` takes the true wrench and returns a reading: true wrench + bias + white
    noise, occasionally a spike, through a moving-average filter of ``filter_window`` samples;
    a stale sample repeats the previous reading; a dropout returns NaN (the controller must then
    hold still).

    The filter keeps its window in a ring buffer with a running sum (the oldest sample
    subtracted, the new one added); for a given seed the random draws come in a fixed order
    (noise, spike, its signs, stale, dropout), so a run's readings are reproducible bit for bit
    (and the same as with one draw per tick when the noise is drawn in blocks).

    Args:
        config: noise, bias, filter and fault settings.
        seed: seed of the sensor's random generator.
    """

    def __init__(self, config: SensorConfig | None = None, seed: int = 0) -> None:
        self.config = SensorConfig() if config is None else config
        self._rng = np.random.default_rng(seed)
        c = self.config
        self._noise = np.array([c.force_noise] * 3 + [c.torque_noise] * 3)
        self._bias = np.array([c.force_bias] * 3 + [c.torque_bias] * 3)
        self._spike = c.spike_magnitude * np.array([1.0, 1.0, 1.0, 0.05, 0.05, 0.05])
        self._window = np.zeros((c.filter_window, 6))  # ring buffer of samples [N, N·m]
        self._oldest = 0  # row of the oldest sample once the window is full
        self._count = 0  # samples in the window
        self._sum = np.zeros(6)
        self._last = np.full(6, np.nan)
        # With noise the only draw, the normals are drawn a block of ticks at a time: the same
        # stream in the same order as one draw of 6 per tick.
        self._noisy = bool(c.force_noise or c.torque_noise)
        only_noise = not (c.spike_probability or c.stale_probability or c.dropout_probability)
        self._block = _NOISE_BLOCK if self._noisy and only_noise else 0
        self._normals = np.zeros((0, 6))
        self._next_normal = 0

    def measure(self, wrench: np.ndarray) -> np.ndarray:
        """Reading (6,) [N, N·m] for the true wrench ``wrench`` (6,)."""
        c = self.config
        normal = _ZERO6
        if self._block:
            if self._next_normal == len(self._normals):
                self._normals = self._rng.standard_normal((self._block, 6))
                self._next_normal = 0
            normal = self._normals[self._next_normal]
            self._next_normal += 1
        elif self._noisy:
            normal = self._rng.standard_normal(6)
        spike = _ZERO6
        if c.spike_probability and self._rng.random() < c.spike_probability:
            spike = self._spike * self._rng.choice([-1.0, 1.0], 6)
        full = self._count == len(self._window)
        if full:
            row = self._oldest
            self._oldest = (row + 1) % len(self._window)
        else:  # filling: the window's rows in order, the oldest at 0
            row = self._count
            self._count += 1
        reading = np.empty(6)
        _filtered(
            wrench if type(wrench) is np.ndarray else np.asarray(wrench, dtype=float),
            self._bias,
            self._noise,
            normal,
            spike,
            self._window,
            self._sum,
            row,
            full,
            reading,
        )
        if c.stale_probability and self._rng.random() < c.stale_probability:
            return self._last.copy()
        if c.dropout_probability and self._rng.random() < c.dropout_probability:
            return np.full(6, np.nan)
        self._last = reading
        return reading.copy()
