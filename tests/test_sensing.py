"""The force/torque sensor model: its ring-buffer filter reads bit for bit what the deque
filter it replaced read, for every setting and seed (recorded episodes must not change)."""

from __future__ import annotations

from collections import deque

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from safe_manip.config import SensorConfig
from safe_manip.sensing import ForceSensor


class _DequeSensor:
    """The sensor as it was before the ring buffer (same draws, a deque of samples)."""

    def __init__(self, config: SensorConfig, seed: int) -> None:
        self.config = config
        self._rng = np.random.default_rng(seed)
        c = config
        self._noise = np.array([c.force_noise] * 3 + [c.torque_noise] * 3)
        self._bias = np.array([c.force_bias] * 3 + [c.torque_bias] * 3)
        self._spike = c.spike_magnitude * np.array([1.0, 1.0, 1.0, 0.05, 0.05, 0.05])
        self._window: deque[np.ndarray] = deque(maxlen=c.filter_window)
        self._sum = np.zeros(6)
        self._last = np.full(6, np.nan)

    def measure(self, wrench: np.ndarray) -> np.ndarray:
        c = self.config
        sample = wrench + self._bias
        if c.force_noise or c.torque_noise:
            sample = sample + self._noise * self._rng.standard_normal(6)
        if c.spike_probability and self._rng.random() < c.spike_probability:
            sample = sample + self._spike * self._rng.choice([-1.0, 1.0], 6)
        if len(self._window) == self._window.maxlen:
            self._sum -= self._window[0]
        self._window.append(sample)
        self._sum += sample
        reading = self._sum / len(self._window)
        if c.stale_probability and self._rng.random() < c.stale_probability:
            return self._last.copy()
        if c.dropout_probability and self._rng.random() < c.dropout_probability:
            return np.full(6, np.nan)
        self._last = reading
        return reading.copy()


configs = st.builds(
    SensorConfig,
    force_noise=st.sampled_from([0.0, 0.05, 1.0]),
    torque_noise=st.sampled_from([0.0, 0.0025]),
    force_bias=st.sampled_from([0.0, -0.3]),
    torque_bias=st.sampled_from([0.0, 0.01]),
    filter_window=st.sampled_from([1, 2, 7, 200]),
    dropout_probability=st.sampled_from([0.0, 0.1]),
    stale_probability=st.sampled_from([0.0, 0.2]),
    spike_probability=st.sampled_from([0.0, 0.05]),
    spike_magnitude=st.sampled_from([0.0, 20.0]),
)


@settings(max_examples=40, deadline=None)
@given(configs, st.integers(0, 2**32 - 1))
def test_readings_are_bit_identical_to_the_deque_filter(config, seed):
    new, old = ForceSensor(config, seed=seed), _DequeSensor(config, seed)
    rng = np.random.default_rng(seed)
    for _ in range(600):  # past two windows of the longest filter, two noise blocks
        wrench = rng.normal(size=6) * 10.0
        got, expected = new.measure(wrench), old.measure(wrench)
        assert np.array_equal(got, expected, equal_nan=True)


def test_moving_average_of_the_last_window_samples():
    sensor = ForceSensor(SensorConfig(filter_window=3))
    readings = [sensor.measure(np.full(6, float(v)))[0] for v in (3, 6, 9, 12)]
    assert readings == [3.0, 4.5, 6.0, 9.0]


def test_noise_drawn_in_blocks_is_the_per_tick_stream():
    """The files' default sensor (noise only, the 200-sample filter) over several blocks."""
    config = SensorConfig(force_noise=0.05, torque_noise=0.0025, filter_window=200)
    new, old = ForceSensor(config, seed=3), _DequeSensor(config, 3)
    for k in range(1100):
        wrench = np.full(6, 0.01 * k)
        assert np.array_equal(new.measure(wrench), old.measure(wrench))
