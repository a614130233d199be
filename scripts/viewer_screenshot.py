"""Regenerate the README's viewer screenshot ``docs/images/viewer_triangle_goal_b.png``.

Run from the repository root, with the package importable (installed, or ``PYTHONPATH=.``) and
Chromium installed (``apt-get install chromium``)::

    python scripts/viewer_screenshot.py                  # the README's image
    python scripts/viewer_screenshot.py --html out/triangle_goal_b.html   # also keep the page

It runs the paper's triangle goal B (``problems/triangle_goal_b.toml``, default controller,
sensor seed 0: the goal needs more than the limit, so the robot stops short of it with the
wrench at the limit), writes the replay page (:func:`safe_manip.viz.write_html`) and renders it
in headless Chromium (:func:`safe_manip.viz.screenshot`) at the tick of the largest wrench
ratio. It prints the page's size.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import safe_manip as sm
from safe_manip import viz

ROOT = Path(__file__).resolve().parent.parent
PROBLEM = ROOT / "problems" / "triangle_goal_b.toml"
IMAGE = ROOT / "docs" / "images" / "viewer_triangle_goal_b.png"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=IMAGE, help="the PNG to write")
    parser.add_argument("--html", type=Path, default=None, help="keep the page here")
    parser.add_argument("--size", type=int, nargs=2, default=(1400, 820), metavar=("W", "H"))
    args = parser.parse_args()

    problem = sm.load_problem(PROBLEM)
    episode = sm.simulate(problem)
    with tempfile.TemporaryDirectory() as tmp:
        page = args.html or Path(tmp) / "triangle_goal_b.html"
        viz.write_html(episode, page, problem)
        print(f"page: {page.stat().st_size / 1e6:.2f} MB ({len(episode)} ticks)")
        peak = episode.t[episode.wrench_ratio.argmax()]
        viz.screenshot(page, args.out, size=tuple(args.size), fragment=f"t={peak:.4f}")
    print(f"screenshot: {args.out} (t = {peak:.3f} s, wrench ratio {episode.max_wrench_ratio:.3f})")


if __name__ == "__main__":
    main()
