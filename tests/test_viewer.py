"""The 3D replay (safe_manip.viz, ``safe-manip view``): the scene it draws, the page it writes,
its errors, and the page as a person sees it in headless Chromium.

The browser tests need Chromium from the system's packages (``apt-get install chromium``;
``.ci/run`` installs it); without it they are skipped with that message.
"""

from __future__ import annotations

import colorsys
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import safe_manip as sm
from safe_manip.cli import main
from safe_manip.exceptions import ReplayError, SafeManipError
from safe_manip.simulation import EpisodeFileError
from safe_manip.viz import (
    DEFAULT_MAX_FRAMES,
    build_replay,
    dump_dom,
    find_chromium,
    frame_ticks,
    path_regions,
    render_html,
    screenshot,
    view,
    write_html,
)

ROOT = Path(__file__).resolve().parent.parent
PROBLEMS = sorted((ROOT / "problems").glob("*.toml"))
STATIC = ROOT / "safe_manip" / "viz" / "static"
SHORT = 0.25  # [s] of simulation per shipped problem: enough ticks to replay, quick to run


def _page_data(page: str) -> dict:
    match = re.search(r'<script id="sm-data" type="application/json">(.*?)</script>', page, re.S)
    assert match, "the page holds no scene"
    return json.loads(match.group(1))


@pytest.fixture(scope="module")
def short_episodes(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A short saved episode of every shipped problem (its file name is the problem's name)."""
    out = tmp_path_factory.mktemp("episodes")
    paths = {}
    for path in PROBLEMS:
        problem = sm.load_problem(path).replace(duration=SHORT)
        paths[path.stem] = sm.simulate(problem).save(out / f"{path.stem}.npz")
    return paths


@pytest.fixture(scope="module")
def goal_b() -> tuple[sm.ManipulationProblem, sm.Episode]:
    """Triangle goal B up to 2 s: the probe (to 1.32 s), then the move towards the goal."""
    problem = sm.load_problem(ROOT / "problems" / "triangle_goal_b.toml").replace(duration=2.0)
    return problem, sm.simulate(problem)


# ------------------------------------------------------------------ the core does not import it


def test_import_safe_manip_does_not_import_the_viewer() -> None:
    code = (
        "import sys, safe_manip, safe_manip.cli; "
        "print(sorted(m for m in sys.modules if m.startswith('safe_manip.viz')))"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120
    )
    assert done.stdout.strip() == "[]"


# ------------------------------------------------------------------ every shipped problem


@pytest.mark.parametrize("name", [p.stem for p in PROBLEMS])
def test_view_writes_a_self_contained_page_for_every_problem(
    name: str, short_episodes: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    page = tmp_path / f"{name}.html"
    assert main(["view", str(short_episodes[name]), "--html", str(page)]) == 0
    assert "self-contained" in capsys.readouterr().out
    text = page.read_text(encoding="utf-8")
    # Self-contained: no script, style or module is fetched from anywhere.
    assert not re.search(r"<script[^>]+src=|<link[^>]+href=|import\s*\(\s*['\"]http", text)
    assert 'const t="170"' in text  # three.js r170 inlined
    data = _page_data(text)
    episode = sm.Episode.load(short_episodes[name])
    problem = sm.load_problem(ROOT / "problems" / f"{name}.toml")
    frames = data["frames"]
    assert frames["tick"][0] == 0
    assert frames["tick"][-1] == len(episode) - 1
    assert len(data["elements"]) == len(problem.environment)
    assert all(e["kind"] in ("line_spring", "membrane", "bushing") for e in data["elements"])
    arm = problem.make_robot()
    assert len(data["arm"]["points"]) == arm.n_joints + 3  # base, joints, flange, tool
    assert len(data["arm"]["links"]) >= 3
    # The skeleton's last point is the tool: FK of the recorded joint angles, in world.
    for f in (0, -1):
        tool = arm.fk(episode.q[frames["tick"][f]]).translation
        np.testing.assert_allclose(frames["points"][f][-1], tool, atol=1e-5)
        np.testing.assert_allclose(frames["object"][f][:3], tool, atol=1e-5)


def test_the_page_of_goal_b_is_small(goal_b: tuple, tmp_path: Path) -> None:
    problem, episode = goal_b
    page = write_html(episode, tmp_path / "b.html", problem)
    size = page.stat().st_size
    assert size < 1.2e6, f"{size / 1e6:.2f} MB"  # three.js is 0.69 MB of it


# ------------------------------------------------------------------ the scene


def test_frame_ticks_keep_the_ends_and_the_peak(goal_b: tuple) -> None:
    _, episode = goal_b
    ticks = frame_ticks(episode, 50)
    assert ticks[0] == 0
    assert ticks[-1] == len(episode) - 1
    assert int(np.argmax(episode.wrench_ratio)) in ticks
    assert len(ticks) <= 51
    assert np.all(np.diff(ticks) > 0)
    assert len(frame_ticks(episode)) <= DEFAULT_MAX_FRAMES + 1
    with pytest.raises(sm.InvalidArgumentError, match="max_frames"):
        frame_ticks(episode, 1)


def test_replay_draws_the_recorded_state(goal_b: tuple) -> None:
    problem, episode = goal_b
    replay = build_replay(episode, problem, max_frames=20)
    data = replay.data
    frames = data["frames"]
    k = int(replay.ticks[-1])
    np.testing.assert_allclose(frames["wrench_true"][-1], episode.wrench_true[k], atol=1e-3)
    np.testing.assert_allclose(frames["element_force"][-1], episode.element_forces[k], atol=1e-3)
    np.testing.assert_allclose(frames["wrench_ratio"][-1], episode.wrench_ratio[k], atol=1e-4)
    assert data["meta"]["statuses"][frames["status"][-1]] == episode.status[k]
    arm = problem.make_robot()
    goal = problem.goal_in_world(arm).translation
    np.testing.assert_allclose(data["goal"]["position"], goal, atol=1e-5)
    # The grasped triangle: the gripper point and its three vertices, one flat sheet.
    assert len(data["object"]["points"]) == 4
    assert len(data["object"]["triangles"]) >= 1
    assert json.loads(replay.to_json()) == data


def test_regions_of_a_saved_episode_match_the_controllers(tmp_path: Path) -> None:
    """A saved episode has no atlas: its regions, re-derived from the recorded K̂, are those the
    controller found (the flexible hinge's, confirmed at ~1.42 s)."""
    problem = sm.load_problem(ROOT / "problems" / "flexible_hinge.toml").replace(duration=1.6)
    episode = sm.simulate(problem)
    assert episode.atlas.labels, "the run must be long enough to find a region"
    saved = sm.Episode.load(episode.save(tmp_path / "hinge.npz"))
    task_frame = problem.task_frame(problem.make_robot())
    live = path_regions(episode, task_frame, 50)
    replayed = path_regions(saved, task_frame, 50)
    assert (live.source, replayed.source) == ("controller", "replayed")
    assert live.labels == replayed.labels == ("flexible_hinge",)
    np.testing.assert_array_equal(live.per_tick, replayed.per_tick)
    assert live.per_tick[0] == -1
    assert live.per_tick[-1] == 0


def test_text_of_the_episode_cannot_break_the_page(goal_b: tuple) -> None:
    problem, episode = goal_b
    nasty = "</script><!-- @@THREE@@ <b>"
    page = render_html(build_replay(episode, problem.replace(description=nasty), max_frames=5))
    assert nasty not in page
    assert page.count("</script>") == 4  # data, three.js, viewer, loader: nothing else closes
    assert _page_data(page)["meta"]["description"] == nasty


def test_the_vendored_files_are_inlinable_and_licensed() -> None:
    for name in ("three.module.min.js", "viewer.js"):
        text = (STATIC / name).read_text(encoding="utf-8").lower()
        assert "</script" not in text, name
        assert "<!--" not in text, name
    assert "MIT License" in (STATIC / "three.LICENSE").read_text(encoding="utf-8")


# ------------------------------------------------------------------ opening and bad input


def test_view_opens_the_page_in_the_browser(
    short_episodes: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr("tempfile.tempdir", str(tmp_path))  # the page's temporary directory
    opened: list[str] = []
    monkeypatch.setattr("webbrowser.open", lambda url: opened.append(url) or True)
    path = view(short_episodes["membrane"])
    assert path.is_file()
    assert path.suffix == ".html"
    assert opened == [path.resolve().as_uri()]
    assert main(["view", str(short_episodes["membrane"]), "--no-open"]) == 0
    assert len(opened) == 1


def test_bad_input_is_named(
    short_episodes: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(EpisodeFileError, match="no such file"):
        write_html(tmp_path / "missing.npz", tmp_path / "x.html")
    junk = tmp_path / "junk.npz"
    junk.write_text("not an episode")
    with pytest.raises(EpisodeFileError, match=r"not an episode \.npz"):
        write_html(junk, tmp_path / "x.html")
    with pytest.raises(EpisodeFileError, match="is a problem file"):
        write_html(PROBLEMS[0], tmp_path / "x.html")
    hinge = short_episodes["flexible_hinge"]
    with pytest.raises(ReplayError, match="1 element forces per tick, the problem's environment"):
        write_html(hinge, tmp_path / "x.html", ROOT / "problems" / "regions.toml")
    with pytest.raises(ReplayError, match="does not reproduce the recorded element forces"):
        write_html(hinge, tmp_path / "x.html", ROOT / "problems" / "membrane.toml")
    with pytest.raises(ReplayError, match="6 joint angles per tick, the problem's arm has 7"):
        write_html(hinge, tmp_path / "x.html", ROOT / "problems" / "panda_hinge.toml")
    elsewhere = sm.load_problem(ROOT / "problems" / "flexible_hinge.toml")
    elsewhere = elsewhere.replace(q0=elsewhere.q0 + 0.05)  # the same arm, started elsewhere
    with pytest.raises(ReplayError, match="do not reproduce the recorded pose of tick 0"):
        write_html(hinge, tmp_path / "x.html", elsewhere)
    lost = sm.Episode.load(hinge)
    lost.name = "no_such_problem"
    with pytest.raises(ReplayError, match=r"no problem file no_such_problem\.toml"):
        write_html(lost, tmp_path / "x.html")
    with pytest.raises(sm.InvalidArgumentError, match="episode"):
        write_html(42, tmp_path / "x.html")  # type: ignore[arg-type]
    # The command exits non-zero with the message.
    assert main(["view", str(junk), "--html", str(tmp_path / "x.html")]) == 2
    assert "not an episode .npz" in capsys.readouterr().err
    assert not (tmp_path / "x.html").exists()
    assert issubclass(ReplayError, SafeManipError)


# ------------------------------------------------------------------ seen in a browser

CHROMIUM = find_chromium()
NO_BROWSER = (
    "no Chromium: `apt-get install chromium` (or set SAFE_MANIP_CHROMIUM) to render the replay "
    "page in a headless browser"
)
# Skipped on a machine without a browser, but not in CI, which installs one (.ci/run).
needs_browser = pytest.mark.skipif(CHROMIUM is None and not os.environ.get("CI"), reason=NO_BROWSER)
WINDOW = (1000, 640)  # the 3D view is the window less the panel (330 px) and the timeline (56 px)
VIEW = (0, 0, WINDOW[0] - 330, WINDOW[1] - 56)


def _view_pixels(png: Path) -> np.ndarray:
    from PIL import Image

    with Image.open(png) as image:
        assert image.size == WINDOW
        return np.asarray(image.convert("RGB").crop(VIEW), dtype=float) / 255.0


def _arm_fraction(rgb: np.ndarray) -> float:
    """Fraction of pixels in the arm's orange (#e8833a, hue 25°) under any shading."""
    hsv = np.array([colorsys.rgb_to_hsv(*p) for p in rgb.reshape(-1, 3)[::7]])
    hue = hsv[:, 0] * 360.0
    return float(np.mean((hue > 14) & (hue < 40) & (hsv[:, 1] > 0.45) & (hsv[:, 2] > 0.25)))


@needs_browser
def test_the_page_renders_the_arm_and_follows_the_slider(goal_b: tuple, tmp_path: Path) -> None:
    assert CHROMIUM is not None, NO_BROWSER
    problem, episode = goal_b
    page = write_html(episode, tmp_path / "goal_b.html", problem)
    end = float(episode.t[-1])
    start_png = screenshot(page, tmp_path / "start.png", size=WINDOW, fragment="t=0&view=all")
    end_png = screenshot(page, tmp_path / "end.png", size=WINDOW, fragment=f"t={end}&view=all")
    start, final = _view_pixels(start_png), _view_pixels(end_png)
    # Not blank: WebGL drew a scene (a blank canvas is one flat colour).
    assert start.std() > 0.05
    assert final.std() > 0.05
    assert len(np.unique((start * 255).astype(int).reshape(-1, 3), axis=0)) > 200
    # The arm is drawn: its orange covers a plausible part of the view (the whole arm framed).
    assert 0.005 < _arm_fraction(start) < 0.5
    # Another slider time is another picture: the arm moved, the springs changed colour.
    changed = np.abs(final - start).max(axis=2) > 0.1
    assert changed.mean() > 0.002, f"only {changed.mean():.4%} of the view changed"
    # The panel says what happened then, and the page reported no error.
    dom = dump_dom(page, size=WINDOW, fragment=f"t={end}")
    assert 'data-ready="1"' in dom
    assert re.search(r'id="sm-error"[^>]*hidden', dom), "the viewer showed an error"
    status = str(episode.status[-1]).replace("_", " ")
    assert re.search(rf'id="sm-status"[^>]*>{status}<', dom), f"status {status!r} not shown"
    assert re.search(r'id="sm-ratio">0\.\d{3}<', dom)


def test_the_readme_shows_the_goal_b_screenshot() -> None:
    image = ROOT / "docs" / "images" / "viewer_triangle_goal_b.png"
    assert image.is_file(), "regenerate: python scripts/viewer_screenshot.py"
    assert "docs/images/viewer_triangle_goal_b.png" in (ROOT / "README.md").read_text()
