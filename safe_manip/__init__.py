"""safe-manip: safe autonomous manipulation of an object held by an unknown elastic environment.

An implementation of Bhattacharyya & Simaan, "Simultaneous Constraint Exploration and
Manipulation in Flexible Unknown Environments", on a Pinocchio PUMA 560 with a per-tick safe QP
solved by OSQP through qpsolvers.
"""

from .arm import Arm
from .atlas import Region, StiffnessAtlas
from .campaign import CampaignFileError, CampaignReport, run_campaign
from .config import ControllerConfig, SensorConfig
from .constraints import (
    CONSTRAINT_KINDS,
    DEFAULT_LIBRARY,
    ConstraintEstimate,
    LibraryConstraint,
    classify,
)
from .eigenscrew import (
    AxisClass,
    AxisThresholds,
    Eigenscrews,
    Line,
    axis_angle,
    centre_of_stiffness,
    classify_axes,
    eigenscrews,
    invariant_eigenscrews,
    line_distance,
)
from .environment import (
    Box,
    Bushing,
    Element,
    HalfSpace,
    LineSpring,
    Membrane,
    RegionLimited,
    SpringEnvironment,
)
from .estimation import (
    EnergyTracker,
    ProbeEstimator,
    RecursiveLeastSquares,
    StiffnessEstimator,
    make_estimator,
)
from .exceptions import InvalidArgumentError, ProblemError, SafeManipError
from .exploration import PRBS, AxisProbe, Excitation, MultiSine, make_excitation
from .manipulator import BadMeasurementError, SafeManipulator, Status, StepResult
from .planning import TickQP, build_qp, solve_reference
from .problems import Problem, load_problem
from .recording import TickFileError, load_ticks, save_ticks
from .robot import Puma560
from .sensing import ForceSensor
from .simulation import Episode, EpisodeFileError, simulate

__version__ = "0.1.0"

__all__ = [
    "CONSTRAINT_KINDS",
    "DEFAULT_LIBRARY",
    "PRBS",
    "Arm",
    "AxisClass",
    "AxisProbe",
    "AxisThresholds",
    "BadMeasurementError",
    "Box",
    "Bushing",
    "CampaignFileError",
    "CampaignReport",
    "ConstraintEstimate",
    "ControllerConfig",
    "Eigenscrews",
    "Element",
    "EnergyTracker",
    "Episode",
    "EpisodeFileError",
    "Excitation",
    "ForceSensor",
    "HalfSpace",
    "InvalidArgumentError",
    "LibraryConstraint",
    "Line",
    "LineSpring",
    "Membrane",
    "MultiSine",
    "ProbeEstimator",
    "Problem",
    "ProblemError",
    "Puma560",
    "RecursiveLeastSquares",
    "Region",
    "RegionLimited",
    "SafeManipError",
    "SafeManipulator",
    "SensorConfig",
    "SpringEnvironment",
    "Status",
    "StepResult",
    "StiffnessAtlas",
    "StiffnessEstimator",
    "TickFileError",
    "TickQP",
    "__version__",
    "axis_angle",
    "build_qp",
    "centre_of_stiffness",
    "classify",
    "classify_axes",
    "eigenscrews",
    "invariant_eigenscrews",
    "line_distance",
    "load_problem",
    "load_ticks",
    "make_estimator",
    "make_excitation",
    "run_campaign",
    "save_ticks",
    "simulate",
    "solve_reference",
]
