"""The replay as one self-contained HTML file: three.js, the viewer and the scene inlined.

The page needs no server and no network: open it from disk (``file://``), attach it to an
issue, embed it in a notebook. It holds, inline:

- three.js r170 (``three.module.min.js`` of the npm package ``three@0.170.0``, MIT licence,
  shipped as package data in ``safe_manip/viz/static/`` with its ``three.LICENSE``); it is an
  ES module, loaded from a Blob URL made from the inlined text;
- the viewer (``static/viewer.js``, ``viewer.css``, ``viewer.html``: the page, the controls,
  the panel), written for safe-manip;
- the scene (:class:`~safe_manip.viz.replay.Replay`) as JSON.

Why a vendored three.js rather than a Python package's bundle: a pinned copy of the upstream
build (the last release shipping one minified single-file module; later releases split it in
two or ship it unminified) costs 0.7 MB and no dependency, and the viewer draws exactly what an
episode holds (per-tick colours, arrows, regions, the panel). meshcat-python's bundled viewer
(three.js r132, last released 2021) would bring ipython, pyzmq, tornado, pyngrok and Pillow to
serve a file, and a user interface of its own to work around.

The page's address may select what it shows: ``#t=2.5`` (a time [s], paused), ``#frame=10``,
``#view=all`` (the whole arm; default the environment), ``#play``.
"""

from __future__ import annotations

import html
import os
import re
from importlib import resources
from pathlib import Path

from .._files import atomic_write
from .replay import Replay

__all__ = ["THREE_VERSION", "render_html", "save_html"]

#: The vendored three.js release (npm ``three``).
THREE_VERSION = "0.170.0"

_MARKER = re.compile(r"@@[A-Z]+@@")


def _static(name: str) -> str:
    return (resources.files(__package__) / "static" / name).read_text(encoding="utf-8")


def _script_text(text: str, name: str) -> str:
    """``text`` checked to be inlinable in a ``<script>`` element unchanged."""
    lowered = text.lower()
    for bad in ("</script", "<!--"):
        if bad in lowered:  # pragma: no cover - a property of the shipped files, tested
            raise RuntimeError(f"{name} contains {bad!r}: it cannot be inlined in a <script>")
    return text


def render_html(replay: Replay) -> str:
    """The self-contained page of ``replay`` (see the module docstring)."""
    # JSON in a <script>: escape "<" so that no "</script>" or "<!--" can end it early.
    data = replay.to_json().replace("<", "\\u003c")
    parts = {
        "@@TITLE@@": html.escape(str(replay.data["meta"]["name"])),
        "@@CSS@@": _static("viewer.css"),
        "@@DATA@@": data,
        "@@THREE@@": _script_text(_static("three.module.min.js"), "three.module.min.js"),
        "@@VIEWER@@": _script_text(_static("viewer.js"), "viewer.js"),
    }
    template = _static("viewer.html")
    missing = [marker for marker in parts if marker not in template]
    if missing:  # pragma: no cover - the shipped template has every marker
        raise RuntimeError(f"viewer.html lacks the markers {missing}")
    # One pass: what is inserted (the episode's own text included) is never scanned again.
    return _MARKER.sub(lambda match: parts[match.group(0)], template)


def save_html(replay: Replay, path: str | os.PathLike[str]) -> Path:
    """Write :func:`render_html` of ``replay`` to ``path`` atomically (temp file + rename);
    parent directories are created.

    Returns:
        The path written.
    """
    path = Path(path)
    with atomic_write(path, "w") as handle:
        handle.write(render_html(replay))
    return path
