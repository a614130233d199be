"""DAQP's C function called from compiled code (safe_manip.planning.daqp_native) against
``daqp.solve``: the same answer bit for bit, on the tick's own QPs and on random ones."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import safe_manip as sm
from safe_manip import kernels
from safe_manip.planning import daqp_native

daqp = pytest.importorskip("daqp")
pytestmark = pytest.mark.skipif(
    not daqp_native.AVAILABLE, reason="this daqp's C structs are not mirrored"
)

PROBLEMS = Path(__file__).resolve().parent.parent / "problems"


def _both(H, f, A, upper, lower):
    """(the compiled call's x, flag, λ; daqp.solve's x, flag, λ), checking the inputs untouched."""
    inputs = [a.copy() for a in (H, f, A, upper, lower)]
    buffers = daqp_native.NativeDaqp(H.shape[0], A.shape[0])
    flag, seconds = daqp_native.solve(
        daqp_native.ADDRESS,
        H,
        f,
        A,
        upper,
        lower,
        buffers.problem,
        buffers.result,
        buffers.x,
        buffers.lam,
        buffers.sense,
    )
    for before, after in zip(inputs, (H, f, A, upper, lower), strict=True):
        np.testing.assert_array_equal(before, after)
    assert seconds >= 0.0
    x, _, flag_py, info = daqp.solve(H, f, A, upper, lower)
    return (buffers.x.copy(), flag, buffers.lam.copy()), (x, flag_py, info["lam"])


def test_equal_to_daqp_solve_on_the_tick_qps() -> None:
    """Every tick QP of a goal-B run (the limit active for most of it), scaled as the fused tick
    hands it to DAQP: the same twist, flag and multipliers, bit for bit."""
    problem = sm.load_problem(PROBLEMS / "triangle_goal_b.toml")
    episode = sm.simulate(problem, record_qp=True)
    assert len(episode.qp) > 500
    active = 0
    for tick in episode.qp:
        A, lower, upper = tick.rows
        P, q, rows, up, low, _ = kernels.scaled_rows(
            tick.P, tick.q, A, lower, upper, tick.lb, tick.ub, tick.alpha
        )
        (x, flag, lam), (x_py, flag_py, lam_py) = _both(P, q, rows, up, low)
        assert flag == flag_py >= 1
        np.testing.assert_array_equal(x, x_py)
        np.testing.assert_array_equal(lam, lam_py)
        active += bool(np.any(lam != 0.0))
    assert active > 100  # the comparison covers solves with active constraints


@settings(max_examples=200, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 8),
    rows=st.integers(0, 12),
    width=st.floats(-1.0, 2.0),
)
def test_equal_to_daqp_solve_on_random_qps(seed: int, n: int, rows: int, width: float) -> None:
    """Random strictly convex QPs, feasible or not (a negative width makes the box empty): the
    same flag always, the same x and λ when solved."""
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(n, n))
    H = M @ M.T + 0.1 * np.eye(n)
    f = rng.normal(size=n)
    A = rng.normal(size=(rows, n))
    centre = rng.normal(size=n + rows)
    upper = centre + width
    lower = centre - abs(width) * rng.uniform(0.0, 1.0, n + rows)
    (x, flag, lam), (x_py, flag_py, lam_py) = _both(H, f, A, upper, lower)
    assert flag == flag_py
    if flag >= 1:
        np.testing.assert_array_equal(x, x_py)
        np.testing.assert_array_equal(lam, lam_py)


def test_unsupported_version_is_not_mirrored(monkeypatch: pytest.MonkeyPatch) -> None:
    """Another daqp release (whose structs may differ) is not called from compiled code."""
    monkeypatch.setattr(daqp_native.importlib.metadata, "version", lambda name: "0.12.0")
    assert daqp_native._quadprog() is None
    monkeypatch.setattr(daqp_native.importlib.metadata, "version", lambda name: "0.11.3")
    assert daqp_native._quadprog() is not None


def test_arrays_that_do_not_fit_are_not_handed_to_c() -> None:
    """Buffers too small, shapes that disagree or a strided array: DAQP is not called (its C
    code would read or write past them), the flag says so."""
    rng = np.random.default_rng(3)
    H, f, A = np.eye(3), rng.normal(size=3), rng.normal(size=(2, 3))
    upper, lower = np.ones(5), -np.ones(5)
    fits = daqp_native.NativeDaqp(3, 2)
    small = daqp_native.NativeDaqp(3, 1)
    cases = [
        (H, f, A, upper, lower, small),  # λ and the senses one short
        (H, f, A, upper[:4], lower[:4], fits),  # bounds for 4 of 5 rows
        (H, f, np.asfortranarray(rng.normal(size=(3, 3)))[:2], upper, lower, fits),  # strided
    ]
    for H_, f_, A_, up, low, b in cases:
        flag, _ = daqp_native.solve(
            daqp_native.ADDRESS, H_, f_, A_, up, low, b.problem, b.result, b.x, b.lam, b.sense
        )
        assert flag == daqp_native.MISFIT
    flag, _ = daqp_native.solve(
        daqp_native.ADDRESS,
        H,
        f,
        A,
        upper,
        lower,
        fits.problem,
        fits.result,
        fits.x,
        fits.lam,
        fits.sense,
    )
    assert flag >= 1
