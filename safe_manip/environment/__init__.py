"""Spring-environment simulator: elastic elements and their sum."""

from .elements import (
    Box,
    Bushing,
    Element,
    ElementState,
    HalfSpace,
    LineSpring,
    Membrane,
    Region,
    RegionLimited,
)
from .spring_environment import EnvironmentState, SpringEnvironment

__all__ = [
    "Box",
    "Bushing",
    "Element",
    "ElementState",
    "EnvironmentState",
    "HalfSpace",
    "LineSpring",
    "Membrane",
    "Region",
    "RegionLimited",
    "SpringEnvironment",
]
