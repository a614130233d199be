"""Open a replay: read the episode, find its problem, write the page, show it in a browser.

An episode file records what happened tick by tick, not the problem it was run on (the arm, the
environment's geometry, the goal); it does record the problem's name. Unless a problem is given,
:func:`find_problem` looks for ``<name>.toml`` next to the episode, in ``./problems/`` and in
the ``problems/`` directory of the safe-manip source tree (where the shipped problems live).
"""

from __future__ import annotations

import os
import tempfile
import webbrowser
import zipfile
from pathlib import Path

from ..exceptions import InvalidArgumentError, ReplayError
from ..problems import ManipulationProblem, load_problem
from ..simulation import Episode, EpisodeFileError
from .html import save_html
from .replay import DEFAULT_MAX_FRAMES, build_replay

__all__ = ["find_problem", "view", "write_html"]

EpisodeLike = Episode | str | os.PathLike[str]
ProblemLike = ManipulationProblem | str | os.PathLike[str] | None


def _problem_dirs(near: Path | None) -> list[Path]:
    dirs = []
    if near is not None:
        dirs += [near, near / "problems", near.parent / "problems"]
    dirs += [Path.cwd() / "problems", Path(__file__).resolve().parents[2] / "problems"]
    unique: list[Path] = []
    for d in dirs:
        if d not in unique:
            unique.append(d)
    return unique


def find_problem(name: str, near: str | os.PathLike[str] | None = None) -> Path:
    """The problem file ``<name>.toml`` for an episode of problem ``name``.

    Args:
        name: the episode's problem name (``Episode.name``).
        near: the episode file's directory, searched first (with its ``problems/`` and its
            parent's).

    Returns:
        The first existing ``<name>.toml`` among those directories, then ``./problems/`` and
        the source tree's ``problems/``.

    Raises:
        ReplayError: if none exists; the message lists where it looked.
    """
    directory = None if near is None else Path(near)
    tried = [d / f"{name}.toml" for d in _problem_dirs(directory)]
    for path in tried:
        if path.is_file():
            return path
    where = ", ".join(str(p) for p in tried)
    raise ReplayError(
        f"episode {name!r}",
        "",
        f"no problem file {name}.toml found (looked for {where}); give the problem it was "
        "recorded on (`safe-manip view EPISODE --problem FILE`, or `problem=` in Python)",
    )


def _episode(episode: EpisodeLike) -> tuple[Episode, str, Path | None]:
    """The episode, how errors name it, and the directory it was read from."""
    if isinstance(episode, Episode):
        return episode, f"episode {episode.name!r}", None
    if isinstance(episode, str | os.PathLike):
        path = Path(episode)
        if path.suffix == ".toml":
            raise EpisodeFileError(
                f"{path}: is a problem file, not an episode; run it first "
                f"(`safe-manip run {path}` writes out/<name>_qp.npz) and view that"
            )
        if path.is_file() and not zipfile.is_zipfile(path):
            raise EpisodeFileError(
                f"{path}: not an episode .npz (not a zip archive of arrays, as Episode.save writes)"
            )
        return Episode.load(path), str(path), path.resolve().parent
    raise InvalidArgumentError(
        "episode",
        f"must be an Episode or the path of an episode .npz, got {type(episode).__name__}",
    )


def _problem(problem: ProblemLike, episode: Episode, near: Path | None) -> ManipulationProblem:
    if problem is None:
        return load_problem(find_problem(episode.name, near))
    if isinstance(problem, ManipulationProblem):
        return problem
    if isinstance(problem, str | os.PathLike):
        return load_problem(problem)
    raise InvalidArgumentError(
        "problem",
        f"must be a ManipulationProblem, a problem .toml path or None, got "
        f"{type(problem).__name__}",
    )


def write_html(
    episode: EpisodeLike,
    path: str | os.PathLike[str],
    problem: ProblemLike = None,
    *,
    max_frames: int = DEFAULT_MAX_FRAMES,
) -> Path:
    """Write the self-contained replay page of ``episode`` to ``path``.

    Args:
        episode: an :class:`~safe_manip.Episode`, or the path of one saved by
            :meth:`~safe_manip.Episode.save`.
        path: the ``.html`` file to write (parent directories are created).
        problem: the problem the episode was recorded on (a problem or its ``.toml``);
            ``None`` finds it by the episode's name (:func:`find_problem`).
        max_frames: how many evenly spaced ticks the page keeps (>= 2).

    Returns:
        The path written.

    Raises:
        EpisodeFileError: if the episode file is missing or not an episode ``.npz``.
        InvalidProblemError: if the problem file is missing or invalid.
        ReplayError: if no problem is found, or the problem does not reproduce the episode.
        InvalidArgumentError: for an argument of the wrong type or value.
    """
    run, label, near = _episode(episode)
    replay = build_replay(run, _problem(problem, run, near), max_frames=max_frames, label=label)
    return save_html(replay, path)


def view(
    episode: EpisodeLike,
    problem: ProblemLike = None,
    *,
    html: str | os.PathLike[str] | None = None,
    open_browser: bool = True,
    max_frames: int = DEFAULT_MAX_FRAMES,
) -> Path:
    """Replay ``episode`` in the web browser: the arm, the object, the environment's elements
    coloured by force, the wrench against its limit, the goal, the path and its stiffness
    regions, with a time slider and a panel.

    The page is the self-contained file of :func:`write_html`, opened from disk: nothing is
    served and nothing keeps running once it is open.

    Args:
        episode: an :class:`~safe_manip.Episode`, or the path of a saved one.
        problem: the problem it was recorded on; ``None`` finds it (:func:`find_problem`).
        html: where to write the page; ``None``: a new temporary directory.
        open_browser: open the page with :func:`webbrowser.open` (the system's browser).
        max_frames: how many evenly spaced ticks the page keeps (>= 2).

    Returns:
        The page's path.

    Raises:
        As :func:`write_html`.
    """
    if html is None:
        stem = episode.name if isinstance(episode, Episode) else Path(episode).stem
        html = Path(tempfile.mkdtemp(prefix="safe-manip-view-")) / f"{stem or 'episode'}.html"
    path = write_html(episode, html, problem, max_frames=max_frames)
    if open_browser:
        webbrowser.open(path.resolve().as_uri())
    return path
