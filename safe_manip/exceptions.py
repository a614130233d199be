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
