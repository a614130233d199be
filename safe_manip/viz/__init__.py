"""See an episode: an interactive 3D replay in the web browser (``safe-manip view``).

The replay is one self-contained HTML page (three.js inlined, no server, works offline): the
arm drawn from its Pinocchio kinematic tree, the grasped object, every element of the
environment coloured by the force it carries, the measured and true wrench as arrows against a
sphere of the limit w_max, the goal frame, the path so far with its stiffness regions labelled,
a time slider with play/pause, and a panel with the status, the wrench ratio and the error of
the stiffness estimate.

.. code-block:: python

    import safe_manip as sm
    from safe_manip import viz

    problem = sm.load_problem("problems/triangle_goal_b.toml")
    episode = sm.simulate(problem)
    viz.view(episode, problem)                    # opens the browser
    viz.write_html(episode, "goal_b.html", problem)  # a page to share

Not imported by ``import safe_manip``; it needs nothing beyond the core (install name
``safe-manip[viz]``). Modules: :mod:`~safe_manip.viz.replay` (the scene),
:mod:`~safe_manip.viz.regions` (stiffness regions along the path),
:mod:`~safe_manip.viz.html` (the page), :mod:`~safe_manip.viz.browser` (opening it),
:mod:`~safe_manip.viz.chromium` (rendering it headless: screenshots and tests).
"""

from __future__ import annotations

from ..exceptions import ReplayError
from .browser import find_problem, view, write_html
from .chromium import dump_dom, find_chromium, screenshot
from .html import THREE_VERSION, render_html, save_html
from .regions import PathRegions, path_regions
from .replay import DEFAULT_MAX_FRAMES, Replay, build_replay, frame_ticks

__all__ = [
    "DEFAULT_MAX_FRAMES",
    "THREE_VERSION",
    "PathRegions",
    "Replay",
    "ReplayError",
    "build_replay",
    "dump_dom",
    "find_chromium",
    "find_problem",
    "frame_ticks",
    "path_regions",
    "render_html",
    "save_html",
    "screenshot",
    "view",
    "write_html",
]
