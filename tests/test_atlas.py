"""StiffnessAtlas (Algorithm 2): regions from a stream of K."""

from __future__ import annotations

import itertools

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import safe_manip as sm
from safe_manip.atlas import StiffnessAtlas, _Eigenspaces, _matches, _ScrewTable, screws_match
from safe_manip.constraints import classify
from safe_manip.eigenscrew import AxisThresholds, invariant_eigenscrews
from safe_manip.spatial import apply_twist, pose_error


def _path(problem: sm.ManipulationProblem, n: int = 200, back: bool = False):
    error = pose_error(pin.SE3.Identity(), problem.goal)
    s = np.linspace(0.0, 1.0, n)
    if back:
        s = np.concatenate([s, s[::-1]])
    for fraction in s:
        pose = apply_twist(pin.SE3.Identity(), error * fraction)
        wrench, K = problem.environment.wrench_and_stiffness(pose)
        yield pose, K, wrench


def test_regions_are_each_discovered_once_with_the_right_label():
    """regions.toml crosses a line spring, a membrane and a flexible hinge (its comments)."""
    problem = sm.load_problem("problems/regions.toml")
    atlas = StiffnessAtlas()
    active = []
    for pose, K, wrench in _path(problem):
        region = atlas.update(pose, K, wrench)
        active.append(None if region is None else region.index)
    assert atlas.labels == ["linear_spring", "membrane", "flexible_hinge"]
    seen = [i for i in active if i is not None]
    assert seen == sorted(seen)  # visited in order, never back
    assert all(len(region.poses) >= 10 for region in atlas.regions)


def test_returning_to_a_region_matches_it_again():
    problem = sm.load_problem("problems/regions.toml")
    atlas = StiffnessAtlas()
    for pose, K, wrench in _path(problem, back=True):
        atlas.update(pose, K, wrench)
    assert atlas.labels == ["linear_spring", "membrane", "flexible_hinge"]
    assert atlas.active is atlas.regions[0]


def test_one_outlier_does_not_open_a_region():
    problem = sm.load_problem("problems/line_spring.toml")
    atlas = StiffnessAtlas(confirm=3)
    stream = list(_path(problem, n=30))
    for i, (pose, K, wrench) in enumerate(stream):
        if i == 15:
            K = np.diag([50.0, 3000.0, 10.0, 1.0, 0.1, 2.0])  # a wild estimate
            wrench = None
        atlas.update(pose, K, wrench)
    assert atlas.labels == ["linear_spring"]


# ------------------------------------------------------------------------------------------
# A region whose K drifts along the path (``follow``) against a step of K (a new region).
# ------------------------------------------------------------------------------------------

_ROTATIONS = np.diag([1.0, 1.0, 1.0, 0.05, 0.05, 0.05])  # moments and rotations in α-ish units
_K0 = _ROTATIONS @ np.diag([900.0, 600.0, 400.0, 700.0, 500.0, 300.0]) @ _ROTATIONS


def _drifting(n: int = 15, step_at: int | None = None, other: np.ndarray | None = None):
    """Poses 1 mm apart along x; K's y stiffness triples smoothly along them (×3^(k/(n−1))),
    or, with ``step_at``, triples between two samples there (or K becomes ``other``)."""
    for k in range(n):
        pose = pin.SE3(np.eye(3), np.array([1e-3 * k, 0.0, 0.0]))
        K = _K0.copy()
        if step_at is None:
            K[1, 1] *= 3.0 ** (k / (n - 1))
        elif k >= step_at:
            K = other.copy() if other is not None else _K0.copy()
            if other is None:
                K[1, 1] *= 3.0
        yield pose, K, np.zeros(6)


def _labels(stream, **kwargs) -> list[str]:
    atlas = StiffnessAtlas(**kwargs)
    for pose, K, wrench in stream:
        atlas.update(pose, K, wrench)
    return atlas.labels


def test_a_k_that_triples_smoothly_along_the_path_is_one_region():
    """Each sample 8 % stiffer along y than the last: inside γ; the running mean alone lags it
    by four samples' worth and loses it (the test tells the two apart)."""
    assert len(_labels(_drifting())) == 1
    assert len(_labels(_drifting(), follow=False)) > 1


def test_a_k_that_triples_in_one_step_is_a_new_region():
    assert len(_labels(_drifting(step_at=7))) == 2
    hinge = _K0.copy()
    hinge[2, 2] = 5.0  # a different constraint: z becomes free
    assert len(_labels(_drifting(step_at=7, other=hinge))) == 2


@pytest.mark.parametrize("seed", range(5))
def test_drift_and_step_are_told_apart_through_an_estimates_noise(seed):
    """With 2 % of ‖K̃‖ on every entry (the estimate's noise of the tests above)."""
    assert len(_labels(_noisy(_drifting(), seed))) == 1
    assert len(_labels(_noisy(_drifting(step_at=7), seed))) == 2


@pytest.mark.parametrize("name", ["triangle_goal_a", "triangle_goal_b"])
def test_the_exact_k_along_the_triangle_is_one_region(name):
    """One environment whose k_θz triples along the path (and back): one region; the running
    mean alone opens four."""
    stream = list(_path(sm.load_problem(f"problems/{name}.toml"), n=200, back=True))
    assert len(_labels(stream)) == 1
    assert len(_labels(stream, follow=False)) == 4


def test_a_pose_held_still_predicts_the_last_k():
    """No motion since the last pose: the first-order prediction is the last K (the stream in
    place, as at a goal, is not extrapolated along the path)."""
    atlas = StiffnessAtlas(confirm=2)
    stream = list(_drifting(n=4))
    for pose, K, wrench in stream:
        atlas.update(pose, K, wrench)
    region = atlas.regions[0]
    np.testing.assert_array_equal(atlas._predicted(region, region.poses[-1]), region.recent)
    ahead = pin.SE3(np.eye(3), np.array([4e-3, 0.0, 0.0]))
    np.testing.assert_allclose(
        atlas._predicted(region, ahead), 2.0 * stream[-1][1] - stream[-2][1], rtol=1e-9
    )
    far = pin.SE3(np.eye(3), np.array([1.0, 0.0, 0.0]))  # clipped to two steps ahead
    np.testing.assert_allclose(
        atlas._predicted(region, far), 3.0 * stream[-1][1] - 2.0 * stream[-2][1], rtol=1e-9
    )


def test_follow_must_be_a_bool():
    with pytest.raises(sm.InvalidArgumentError, match="`follow`"):
        StiffnessAtlas(follow=1)  # type: ignore[arg-type]


def test_eq14_match_is_sign_free_and_scale_aware():
    s = np.array([[1.0], [0.0], [0.0], [0.0], [0.0], [0.0]]) * 100.0
    assert screws_match(s, -s, 0.25)
    assert screws_match(s, 1.2 * s, 0.25)
    assert not screws_match(s, 2.0 * s, 0.25)


def test_a_repeated_eigenvalue_matches_in_any_basis_of_its_eigenspace():
    """Two equal stiffnesses (a hinge's 2000, 2000 N/m): an estimate may return any basis of
    their plane; Eq. 14 per vector fails for a basis turned by 30°, the eigenspace form not."""
    turn = pin.exp3(np.array([0.0, 0.0, np.radians(30.0)]))
    region = np.zeros((6, 3))
    region[:3, :3] = np.diag([2000.0, 2000.0, 4000.0])
    local = region.copy()
    local[:3, :2] = turn @ region[:3, :2]
    assert screws_match(region, local, 0.25)
    distinct = region.copy()
    distinct[1, 1] = 1000.0  # no longer repeated: the direction counts again
    turned = distinct.copy()
    turned[:3, :2] = turn @ distinct[:3, :2]
    assert not screws_match(distinct, turned, 0.25)


def test_soft_axes_are_compared_to_the_estimate_accuracy():
    """A 30 N/m axis among 800 N/m ones, off by 30° (an estimate's error of a few % of ‖K‖):
    Eq. 14 as written rejects it; with the accuracy floor (10 % of the stiffest) it matches,
    and a stiff axis off by as much still does not."""
    tilt = pin.exp3(np.array([np.radians(30.0), 0.0, 0.0]))
    turn = pin.exp3(np.array([0.0, 0.0, np.radians(30.0)]))
    region = np.zeros((6, 3))
    region[:3, :3] = np.diag([800.0, 400.0, 30.0])
    soft = region.copy()
    soft[:3, 2] = tilt @ region[:3, 2]
    assert not screws_match(region, soft, 0.25)
    assert screws_match(region, soft, 0.25, floor=0.1)
    stiff = region.copy()
    stiff[:3, 0] = turn @ region[:3, 0]
    assert not screws_match(region, stiff, 0.25, floor=0.1)


# Issue 5's acceptance (paper section VI.B) on the online estimate in closed loop, each
# problem's default sensor noise and filter.
@pytest.mark.parametrize(
    ("name", "labels"),
    [
        # Issue 11's regression (the membrane opened twice: its K̂ steps by 0.5 in Eq. 14's
        # distance within the membrane) is gone with the region's recent K (``follow``).
        ("regions", ["linear_spring", "membrane", "flexible_hinge"]),
        ("line_spring", ["linear_spring"]),
        ("flexible_hinge", ["flexible_hinge"]),
        ("membrane", ["membrane"]),
    ],
)
def test_the_online_atlas_finds_each_region_once(name, labels):
    episode = sm.simulate(sm.load_problem(f"problems/{name}.toml"))
    assert episode.reached_goal
    assert episode.atlas.labels == labels


def test_bad_stiffness_is_named():
    with pytest.raises(sm.InvalidArgumentError, match="`stiffness`"):
        StiffnessAtlas().update(pin.SE3.Identity(), np.full((6, 6), np.nan))


def test_manipulator_exposes_the_atlas_and_the_constraint():
    problem = sm.load_problem("problems/flexible_hinge.toml")
    robot = sm.Puma560(tool=problem.tool)
    task = problem.task_frame(robot)
    config = problem.controller.replace(estimator={"kind": "probe", "filter_window": 1})
    manip = sm.SafeManipulator(robot, task * problem.goal, config)
    q = problem.q0.copy()
    result = None
    for _ in range(3200):
        pose = task.actInv(robot.fk(q))
        wrench = sm.spatial.rotate_screw(problem.environment.wrench(pose), task.rotation)
        result = manip.step(q, wrench)
        if result.status is sm.Status.GOAL_REACHED:
            break
        q = q + result.qdot * config.dt
    assert manip.atlas.labels == ["flexible_hinge"]
    assert result is not None
    assert result.constraint is None or result.constraint.kind == "flexible_hinge"


# ------------------------------------------------------------------------------------------
# The fast path against a straightforward reference (regions kept side by side, two K per
# decomposition, only the two eigenspaces around each λ tested): the same decisions.
# ------------------------------------------------------------------------------------------


def _reference_match(
    region: np.ndarray,
    local: np.ndarray,
    gamma: float,
    floor: float,
    margins: list[float] | None = None,
) -> bool:
    """Eq. 14 with the eigenvector free within its eigenspace, as the atlas documents it, one
    region screw and one local eigenspace at a time: QR for each eigenspace's basis, every
    eigenspace tried with its value nearest λ_i (the smaller on a tie). ``margins`` collects
    how far each comparison was from its threshold (relative), to leave out round-off ties."""
    margins = [] if margins is None else margins
    local = local[:, np.einsum("ij,ij->j", local, local) > 0.0]
    if local.shape[1] == 0 or region.shape[1] == 0:
        return local.shape[1] == region.shape[1] == 0
    values = np.linalg.norm(local, axis=0)
    scale = floor * values.max()
    order = list(np.argsort(values))
    groups = [[order[0]]]
    for previous, current in itertools.pairwise(order):
        limit = gamma * max(values[current], scale)
        margins.append(abs(values[current] - values[previous] - limit) / limit)
        if values[current] - values[previous] < limit:
            groups[-1].append(current)
        else:
            groups.append([current])
    matched = True
    for s in region.T:
        value = np.linalg.norm(s)
        unit = s / value if value > 0.0 else s
        found = False
        for members in groups:
            basis = np.linalg.qr(local[:, members] / values[members])[0]
            group_values = values[members]
            nearest = group_values[np.argmin(np.abs(group_values - value))]
            alignment = np.linalg.norm(basis.T @ unit)
            distance = value**2 + nearest**2 - 2.0 * value * nearest * alignment
            threshold = (gamma * max(nearest, scale)) ** 2
            margins.append(abs(distance - threshold) / threshold)
            found |= bool(distance < threshold)
        matched &= found
    return matched


def _clear(region: np.ndarray, local: np.ndarray, gamma: float, floor: float) -> bool:
    """No comparison of the reference within round-off of its threshold."""
    margins: list[float] = []
    _reference_match(region, local, gamma, floor, margins)
    return min(margins, default=1.0) > 1e-9


def _screws_of_one_k(rng: np.random.Generator, n: int) -> np.ndarray:
    """λ-scaled eigenscrews of one random K (6, n), with clusters of near-equal λ."""
    basis = np.linalg.qr(rng.normal(size=(6, 6)))[0][:, :n]
    centres = 10.0 ** rng.uniform(1.0, 3.5, size=3)
    values = centres[rng.integers(0, 3, size=n)] * (1.0 + rng.uniform(-0.2, 0.2, size=n))
    return basis * values


def _near(rng: np.random.Generator, screws: np.ndarray) -> np.ndarray:
    """Screws like ``screws``: turned within 2-D planes, rescaled, signs flipped, some dropped."""
    out = screws.copy()
    if out.shape[1] >= 2 and rng.random() < 0.5:
        i, j = rng.choice(out.shape[1], size=2, replace=False)
        angle = rng.uniform(-0.6, 0.6)
        c, s = np.cos(angle), np.sin(angle)
        out[:, [i, j]] = out[:, [i, j]] @ np.array([[c, -s], [s, c]])
    out *= rng.choice([-1.0, 1.0], size=out.shape[1]) * rng.uniform(0.7, 1.35, out.shape[1])
    keep = rng.random(out.shape[1]) < 0.85
    return out[:, keep] if keep.any() else out[:, :1]


@settings(max_examples=300, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.integers(1, 6),
    st.integers(1, 12),
    st.sampled_from([0.0, 0.1]),
    st.sampled_from([0.1, 0.25, 0.6]),
)
def test_matching_equals_the_straightforward_eq14(seed, n_local, n_regions, floor, gamma):
    rng = np.random.default_rng(seed)
    local = _screws_of_one_k(rng, n_local)
    regions = [
        _near(rng, local) if rng.random() < 0.6 else _screws_of_one_k(rng, int(rng.integers(1, 7)))
        for _ in range(n_regions)
    ]
    assume(all(_clear(r, local, gamma, floor) for r in regions))  # no round-off ties
    expected = [_reference_match(r, local, gamma, floor) for r in regions]
    # The atlas' own path: local screws orthonormal, every region in one table.
    spaces = _Eigenspaces.of(local, gamma, floor, orthonormal=True)
    table = _ScrewTable(regions)
    assert list(_matches(table.counts, table.all_found(spaces), spaces.empty)) == expected
    # The public one: any screws (hand-made ones get their eigenspaces orthonormalised).
    assert [screws_match(r, local, gamma, floor) for r in regions] == expected
    skewed = local.copy()
    skewed[:, 0] += 0.3 * skewed[:, -1] * np.linalg.norm(local[:, 0]) / np.linalg.norm(local[:, -1])
    assume(all(_clear(r, skewed, gamma, floor) for r in regions))
    assert [screws_match(r, skewed, gamma, floor) for r in regions] == [
        _reference_match(r, skewed, gamma, floor) for r in regions
    ]


class _ReferenceAtlas:
    """Algorithm 2 as StiffnessAtlas documents it, written plainly: each region compared
    alone (:func:`_reference_match`), every K decomposed by the public
    :func:`~safe_manip.eigenscrew.invariant_eigenscrews` when it is needed."""

    def __init__(
        self, gamma: float = 0.25, confirm: int = 3, accuracy: float = 0.1, follow: bool = True
    ) -> None:
        self.gamma, self.confirm, self.accuracy, self.follow = gamma, confirm, accuracy, follow
        self.th = AxisThresholds()
        self.regions: list[dict] = []
        self.unmatched: list[tuple[np.ndarray, np.ndarray | None, pin.SE3]] = []
        self.pending = np.zeros((6, 0))
        self.active: int | None = None

    def twist(self, start: pin.SE3, end: pin.SE3) -> np.ndarray:
        v = pin.log6(start.actInv(end)).vector.copy()
        v[3:] *= self.th.length_scale
        return v

    def predicted(self, region: dict, pose: pin.SE3) -> np.ndarray:
        """K_l + σ (K_l − K_p), σ the new step's projection on the last one, within ±2."""
        if region["previous"] is None:
            return region["recent"]
        K_previous, pose_previous = region["previous"]
        step = self.twist(pose_previous, region["pose"])
        if step @ step < 1e-18:
            return region["recent"]
        sigma = np.clip(step @ self.twist(region["pose"], pose) / (step @ step), -2.0, 2.0)
        return region["recent"] + sigma * (region["recent"] - K_previous)

    def screws(self, K: np.ndarray, wrench: np.ndarray | None) -> np.ndarray:
        s = invariant_eigenscrews(K, wrench, length_scale=self.th.length_scale)
        keep = s.values >= self.th.gamma_c * max(s.translational_stiffness, 1e-12)
        return s.vectors[:, keep] * s.values[keep]

    def update(self, K: np.ndarray, wrench: np.ndarray | None, pose: pin.SE3) -> int | None:
        local = self.screws(K, wrench)
        for index, region in enumerate(self.regions):
            sets = [region["screws"]]
            if self.follow:  # the recent K, predicted along the path in the region the stream is in
                recent = self.predicted(region, pose) if index == self.active else region["recent"]
                sets.append(self.screws(recent, wrench))
            if any(_reference_match(s, local, self.gamma, self.accuracy) for s in sets):
                region["n"] += 1
                region["stiffness"] = region["stiffness"] + 0.2 * (K - region["stiffness"])
                region["screws"] = self.screws(region["stiffness"], wrench)
                if region["n"] % 10 == 0:
                    region["constraint"] = classify(region["stiffness"], wrench)
                consecutive = index == self.active
                region["previous"] = (region["recent"], region["pose"]) if consecutive else None
                region["recent"], region["pose"] = K, pose
                self.unmatched.clear()
                self.active = index
                return index
        if self.unmatched and not _reference_match(self.pending, local, self.gamma, self.accuracy):
            self.unmatched.clear()
        self.unmatched.append((K, wrench, pose))
        self.pending = local
        if len(self.unmatched) < self.confirm:
            self.active = None
            return None
        mean = np.mean([k for k, _, _ in self.unmatched], axis=0)
        wrench = self.unmatched[-1][1]
        previous = self.unmatched[-2] if len(self.unmatched) > 1 else None
        self.regions.append(
            {
                "n": len(self.unmatched),
                "stiffness": mean,
                "screws": self.screws(mean, wrench),
                "constraint": classify(mean, wrench),
                "recent": K,
                "pose": pose,
                "previous": None if previous is None else (previous[0], previous[2]),
            }
        )
        self.unmatched.clear()
        self.active = len(self.regions) - 1
        return self.active


def _noisy(stream, seed: int, level: float = 0.02):
    """An estimate's error: ``level`` of ‖K̃‖ on each entry of K̃ (rotations weighted by L)."""
    rng = np.random.default_rng(seed)
    lengths = np.array([1.0, 1.0, 1.0, 0.05, 0.05, 0.05])  # W⁻¹ [1, m]
    for pose, K, wrench in stream:
        K_tilde = K / np.outer(lengths, lengths)
        noise = rng.normal(size=(6, 6)) * level * np.linalg.norm(K_tilde) / 6.0
        yield pose, K + noise * np.outer(lengths, lengths), wrench + rng.normal(size=6) * 0.1


def _assert_same_screws(actual: np.ndarray, expected: np.ndarray) -> None:
    """The same λ-scaled screws (6, n) to rounding: each screw where its λ is single, the span
    of the screws sharing a λ where it is repeated (the basis there is LAPACK's choice)."""
    assert actual.shape == expected.shape
    scale = float(np.abs(expected).max())
    norms = np.linalg.norm(expected, axis=0)
    np.testing.assert_allclose(np.linalg.norm(actual, axis=0), norms, rtol=1e-9, atol=0)
    for j in range(norms.size):
        same = np.flatnonzero(np.abs(norms - norms[j]) <= 1e-9 * scale)
        if same.size == 1:
            np.testing.assert_allclose(actual[:, j], expected[:, j], rtol=0, atol=1e-9 * scale)
        else:
            units, expected_units = actual[:, same] / norms[same], expected[:, same] / norms[same]
            np.testing.assert_allclose(
                units @ units.T, expected_units @ expected_units.T, rtol=0, atol=1e-9
            )


@pytest.mark.parametrize("follow", [True, False])
@pytest.mark.parametrize(
    ("name", "noise"),
    [("regions", None), ("regions", 1), ("triangle_goal_a", 2), ("flexible_hinge", 3)],
)
def test_the_atlas_decides_as_the_straightforward_algorithm_2(name, noise, follow):
    """Along a shipped problem's path and back, exact or with an estimate's noise: every update
    returns the same region, and the regions end with the same mean (bit for bit), screws (to
    rounding: the atlas decomposes with its compiled kernels, the reference with numpy) and
    constraint."""
    stream = list(_path(sm.load_problem(f"problems/{name}.toml"), n=120, back=True))
    if noise is not None:
        stream = list(_noisy(stream, noise))
    atlas, reference = StiffnessAtlas(follow=follow), _ReferenceAtlas(follow=follow)
    for pose, K, wrench in stream:
        region = atlas.update(pose, K, wrench)
        assert (None if region is None else region.index) == reference.update(K, wrench, pose)
    assert len(atlas.regions) == len(reference.regions) >= 1
    for region, expected in zip(atlas.regions, reference.regions, strict=True):
        assert expected["screws"].shape[1] > 0  # (a region without screws is a special case)
        assert len(region.poses) == expected["n"]
        np.testing.assert_array_equal(region.stiffness, expected["stiffness"])
        _assert_same_screws(region.screws, expected["screws"])
        assert region.constraint.kind == expected["constraint"].kind
        assert region.constraint.axis_classes == expected["constraint"].axis_classes
        for field in ("axis", "point"):
            mine, theirs = getattr(region.constraint, field), getattr(expected["constraint"], field)
            assert (mine is None) == (theirs is None)
            if mine is not None:
                np.testing.assert_array_equal(mine, theirs)


@settings(max_examples=500, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.floats(1.05, 1.3),
    st.floats(0.0, 1.0),
    st.floats(0.17, 0.27),  # [rad]: where the nearer value can fail and the farther pass
)
def test_in_an_eigenspace_only_its_value_nearest_lambda_counts(seed, spread, where, tilt):
    """A region screw between the two values of one local eigenspace, tilted out of it: its
    nearer value decides, even where the farther one (with its larger threshold) would pass."""
    rng = np.random.default_rng(seed)
    basis = np.linalg.qr(rng.normal(size=(6, 6)))[0]
    low = 10.0 ** rng.uniform(1.0, 3.0)
    local = basis[:, :3] * np.array([low, low * spread, low * 20.0])  # one pair, one apart
    value = low * (1.0 + where * (spread - 1.0))
    in_plane = basis[:, :2] @ rng.normal(size=2)
    direction = np.cos(tilt) * in_plane / np.linalg.norm(in_plane) + np.sin(tilt) * basis[:, 3]
    region = value * direction[:, None]
    assume(_clear(region, local, 0.25, 0.0))
    expected = _reference_match(region, local, 0.25, 0.0)
    spaces = _Eigenspaces.of(local, 0.25, 0.0, orthonormal=True)
    table = _ScrewTable([region])
    assert _matches(table.counts, table.all_found(spaces), spaces.empty)[0] == expected


# ------------------------------------------------------------------------------------------
# Algorithm 2 in slices (submit / advance): the same atlas, never more than one costly step a
# slice, so that step() spreads an update over the ticks after its sample.
# ------------------------------------------------------------------------------------------


def _count_costly(monkeypatch) -> list[int]:
    """Count in ``calls[0]`` the atlas' costly steps: a decomposition (of the stack a pose is
    matched with, of a mean), and a classification's three parts — its decomposition, its
    reading of the translational and rotational axes, its rules."""
    from safe_manip import atlas, atlas_kernels, constraints

    calls = [0]

    def counting(original):
        def counted(*args, **kwargs):
            calls[0] += 1
            return original(*args, **kwargs)

        return counted

    monkeypatch.setattr(atlas, "_stack_axes", counting(atlas._stack_axes))
    monkeypatch.setattr(
        atlas_kernels, "invariant_eigenscrews", counting(atlas_kernels.invariant_eigenscrews)
    )
    for owner, name in (
        (constraints.BlockAxes, "from_stiffness"),
        (constraints.AxisSet, "from_screws"),
    ):
        bound = counting(getattr(owner, name))  # bound to the class already
        monkeypatch.setattr(owner, name, staticmethod(bound))
    return calls


def _regions_state(atlas: StiffnessAtlas):
    return [
        (r.index, len(r.poses), r.stiffness.tobytes(), r.screws.tobytes(), r.constraint.kind)
        for r in atlas.regions
    ]


@pytest.mark.parametrize(("name", "noise"), [("regions", None), ("regions", 1), ("membrane", 2)])
def test_an_update_in_slices_is_the_update_at_once(name, noise, monkeypatch):
    """Along a path and back (new regions, joins, re-classifications): submit + advance, one
    slice at a time, ends every pose where update does, bit for bit; no slice does more than
    one costly step, and what a tick reports (``active_so_far``) is the last complete
    update's."""
    stream = list(_path(sm.load_problem(f"problems/{name}.toml"), n=120, back=True))
    if noise is not None:
        stream = list(_noisy(stream, noise))
    at_once, sliced = StiffnessAtlas(), StiffnessAtlas()
    calls = _count_costly(monkeypatch)
    most, slices = 0, []
    for pose, K, wrench in stream:
        before = at_once.active
        expected = at_once.update(pose, K, wrench)
        sliced.submit(pose, K, wrench)
        n = 0
        while True:
            calls[0] = 0
            done = sliced.advance()
            most = max(most, calls[0])
            n += 1
            if done:
                break
            reported = sliced.active_so_far
            assert (reported and reported.index) == (before and before.index)
        slices.append(n)
        assert (sliced.active_so_far and sliced.active_so_far.index) == (
            expected and expected.index
        )
    assert most == 1  # every costly step in a slice of its own
    assert max(slices) >= 5  # some updates classified (3 slices) besides matching
    assert _regions_state(sliced) == _regions_state(at_once)
    assert sliced.labels == at_once.labels


def test_reading_the_atlas_completes_the_pending_update():
    problem = sm.load_problem("problems/regions.toml")
    stream = list(_path(problem, n=60))
    reference, atlas = StiffnessAtlas(), StiffnessAtlas()
    for pose, K, wrench in stream:
        reference.update(pose, K, wrench)
    for pose, K, wrench in stream:
        atlas.submit(pose, K, wrench)  # the previous update completed first
        K[:] = np.nan  # the atlas copied its arguments: the caller may reuse them
        wrench[:] = np.nan
    assert atlas.pending
    assert atlas.active is not None
    assert not atlas.pending
    assert _regions_state(atlas) == _regions_state(reference)
    pose, K, wrench = next(_path(problem, n=2))  # (the stream's arrays were overwritten)
    atlas.submit(pose, K, wrench)
    assert atlas.pending
    assert atlas.labels
    assert not atlas.pending


def test_a_bad_stiffness_is_refused_when_submitted_not_in_a_later_slice():
    atlas = StiffnessAtlas()
    with pytest.raises(sm.InvalidArgumentError, match="`stiffness`"):
        atlas.submit(pin.SE3.Identity(), np.full((6, 6), np.inf))
    with pytest.raises(sm.InvalidArgumentError, match="`wrench`"):
        atlas.submit(pin.SE3.Identity(), np.eye(6), np.full(6, np.nan))
    assert not atlas.pending
    assert atlas.advance()


@pytest.mark.parametrize("fused", [True, False])
def test_no_tick_of_a_run_does_more_than_one_costly_atlas_step(fused, monkeypatch):
    """Closed loop on regions.toml (three regions found, each classified): Algorithm 2 never
    does more than one decomposition or classification part inside one step() — it used to
    do all of an update on one tick (up to ~2.8 ms) — and still finds the three regions."""
    problem = sm.load_problem("problems/regions.toml")
    robot = problem.make_robot()
    task = problem.task_frame(robot)
    manip = sm.SafeManipulator(robot, task * problem.goal, problem.controller)
    if not fused:
        manip.fused = None
    calls = _count_costly(monkeypatch)
    q, most, classified = problem.q0.copy(), 0, 0
    for _ in range(6000):
        pose = task.actInv(robot.fk(q))
        wrench = sm.spatial.rotate_screw(problem.environment.wrench(pose), task.rotation)
        calls[0] = 0
        result = manip.step(q, wrench)
        most = max(most, calls[0])
        classified += calls[0]
        if result.status is sm.Status.GOAL_REACHED:
            break
        q = q + result.qdot * problem.controller.dt
    assert result.status is sm.Status.GOAL_REACHED
    assert (manip.fused is not None) == fused
    assert classified > 20
    assert most == 1
    assert manip.atlas.labels == ["linear_spring", "membrane", "flexible_hinge"]
