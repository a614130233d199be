"""Reading the atlas: the stiffness regions the controller found along its path (Algorithm 2).

``problems/regions.toml`` holds the object in two regions of different stiffness. During the run
the controller classifies its settled estimates and groups the poses into regions, each labelled
with the constraint it recognised (Algorithm 3); ``SafeManipulator.atlas`` (or
``Episode.atlas``) keeps them.

Run: ``python examples/read_atlas.py``
"""

from pathlib import Path

import numpy as np

import safe_manip as sm

PROBLEMS = Path(__file__).resolve().parent.parent / "problems"


def main() -> None:
    problem = sm.load_problem(PROBLEMS / "regions.toml")
    episode = sm.simulate(problem)
    atlas = episode.atlas
    print(f"{len(atlas.regions)} regions found over {episode.t[-1]:.2f} s:")
    for region in atlas.regions:
        at = np.array([pose.translation for pose in region.poses])
        c = region.constraint
        axis = "" if c.axis is None else f", axis {np.round(c.axis, 2)}"
        print(
            f"  region {region.index}: {c.kind} (confidence {c.confidence:.2f}{axis}), "
            f"{len(region.poses)} poses, x from {1000 * at[:, 0].min():.1f} to "
            f"{1000 * at[:, 0].max():.1f} mm (world)"
        )
    assert atlas.regions, "no region was found"


if __name__ == "__main__":
    main()
