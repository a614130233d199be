"""safe-manip: safe autonomous manipulation of an object held by an unknown elastic environment.

An implementation of Bhattacharyya & Simaan, "Simultaneous Constraint Exploration and
Manipulation in Flexible Unknown Environments", on any Pinocchio arm (the PUMA 560 built in)
with a per-tick safe QP solved by OSQP through qpsolvers.

The names here are what a user of the controller needs (DESIGN.md §4). The rest lives in its
subpackages: :mod:`safe_manip.config` (the settings' component records),
:mod:`safe_manip.planning` (the tick QP, its parts, solvers and planners),
:mod:`safe_manip.estimation`, :mod:`safe_manip.exploration`, :mod:`safe_manip.eigenscrew`,
:mod:`safe_manip.constraints`, :mod:`safe_manip.safety`, :mod:`safe_manip.loop`,
:mod:`safe_manip.recording`, :mod:`safe_manip.sensing`, :mod:`safe_manip.validation` (the
safety campaign).
"""

from . import (
    atlas,
    config,
    constraints,
    eigenscrew,
    environment,
    estimation,
    exploration,
    loop,
    planning,
    recording,
    robots,
    safety,
    sensing,
    simulation,
    spatial,
    validation,
)
from .arm import Arm
from .atlas import StiffnessAtlas
from .config import ControllerConfig, SensorConfig
from .constraints import ConstraintEstimate, classify
from .eigenscrew import eigenscrews
from .environment import (
    Box,
    Bushing,
    HalfSpace,
    LineSpring,
    Membrane,
    RegionLimited,
    SpringEnvironment,
)
from .exceptions import InvalidArgumentError, InvalidProblemError, SafeManipError
from .manipulator import SafeManipulator, Status, StepResult
from .problems import ManipulationProblem, load_problem
from .robot import Puma560
from .simulation import Episode, simulate

__version__ = "0.1.0"

__all__ = [
    "Arm",
    "Box",
    "Bushing",
    "ConstraintEstimate",
    "ControllerConfig",
    "Episode",
    "HalfSpace",
    "InvalidArgumentError",
    "InvalidProblemError",
    "LineSpring",
    "ManipulationProblem",
    "Membrane",
    "Puma560",
    "RegionLimited",
    "SafeManipError",
    "SafeManipulator",
    "SensorConfig",
    "SpringEnvironment",
    "Status",
    "StepResult",
    "StiffnessAtlas",
    "__version__",
    "atlas",
    "classify",
    "config",
    "constraints",
    "eigenscrew",
    "eigenscrews",
    "environment",
    "estimation",
    "exploration",
    "load_problem",
    "loop",
    "planning",
    "recording",
    "robots",
    "safety",
    "sensing",
    "simulate",
    "simulation",
    "spatial",
    "validation",
]
