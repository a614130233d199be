"""Exceptions of safe-manip: one root, subclasses that carry diagnostics."""

from __future__ import annotations


class SafeManipError(Exception):
    """Root of every error raised by safe-manip."""


class InvalidArgumentError(SafeManipError, ValueError):
    """An argument has the wrong shape, type or value.

    Attributes:
        argument: Name of the offending argument.
    """

    def __init__(self, argument: str, message: str) -> None:
        super().__init__(f"`{argument}` {message}")
        self.argument = argument


class InvalidProblemError(SafeManipError, ValueError):
    """A problem file (or problem definition) is invalid.

    Attributes:
        path: File the problem came from (or ``"<python>"``).
        key: Dotted key path of the offending entry, e.g. ``"environment.elements[2].stiffness"``.
    """

    def __init__(self, path: str, key: str, message: str) -> None:
        super().__init__(f"{path}: `{key}`: {message}")
        self.path = path
        self.key = key


class ReplayError(SafeManipError):
    """A recorded episode cannot be replayed (drawn) with the problem given or found for it.

    Raised by :mod:`safe_manip.viz` when no problem file can be found for an episode, or the
    problem's arm and task frame do not reproduce the episode's recorded poses.

    Attributes:
        episode: what the episode is (its file, or its name when it was not read from a file).
        problem: the problem file tried (``""`` when none was found).
    """

    def __init__(self, episode: str, problem: str, message: str) -> None:
        where = f"{episode} with {problem}" if problem else episode
        super().__init__(f"{where}: {message}")
        self.episode = episode
        self.problem = problem


class BrowserError(SafeManipError):
    """No headless browser could be found or run (to take a screenshot of a replay).

    Attributes:
        browser: the executable tried (``""`` when none was found).
    """

    def __init__(self, browser: str, message: str) -> None:
        super().__init__(f"{browser}: {message}" if browser else message)
        self.browser = browser
