"""The paper's measured stiffnesses (section VI-B, Eqs. 16–25), rebuilt from the printed data.

``tests/data/paper_stiffness.toml`` holds the printed eigenvectors, eigenvalues and pitches;
:func:`paper_stiffness` rebuilds K = V Λ V⁻¹ (the printed eigenvectors are not orthogonal to
their printed precision, so V⁻¹, not Vᵀ).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

PAPER_DATA = Path(__file__).parent / "data" / "paper_stiffness.toml"
#: The three constraints, as :func:`safe_manip.classify` names them.
PAPER_KINDS = ("linear_spring", "flexible_hinge", "membrane")


def paper_record(kind: str) -> dict[str, Any]:
    """The printed data of one constraint (its TOML table)."""
    with PAPER_DATA.open("rb") as f:
        return dict(tomllib.load(f)[kind])


def paper_stiffness(kind: str) -> np.ndarray:
    """K (6, 6) = V Λ V⁻¹ from the printed eigenvectors V (columns) and eigenvalues Λ."""
    record = paper_record(kind)
    V = np.array(record["vectors"], dtype=float)
    return np.asarray(V @ np.diag(record["values"]) @ np.linalg.inv(V))
