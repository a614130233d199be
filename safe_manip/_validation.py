"""Argument checks shared by every public entry point (private)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pinocchio as pin

from .exceptions import InvalidArgumentError

_EYE3 = np.eye(3)
_EYE3.setflags(write=False)


def as_vector(value: Any, name: str, size: int) -> np.ndarray:
    """Return ``value`` as a finite float vector of length ``size`` or raise naming ``name``."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidArgumentError(name, f"must be a numeric array of shape ({size},)") from exc
    if arr.shape != (size,):
        raise InvalidArgumentError(name, f"must have shape ({size},), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise InvalidArgumentError(name, f"must be finite, got {arr}")
    return arr


def as_matrix(value: Any, name: str, shape: tuple[int, int]) -> np.ndarray:
    """Return ``value`` as a finite float matrix of ``shape`` or raise naming ``name``."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidArgumentError(name, f"must be a numeric array of shape {shape}") from exc
    if arr.shape != shape:
        raise InvalidArgumentError(name, f"must have shape {shape}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise InvalidArgumentError(name, "must be finite (contains NaN or inf)")
    return arr


def as_unit_vector(value: Any, name: str) -> np.ndarray:
    """Return ``value`` normalised to unit length or raise (zero, non-finite or overflowing)."""
    v = as_vector(value, name, 3)
    scale = float(np.max(np.abs(v)))
    if scale == 0.0:
        raise InvalidArgumentError(name, "must be a non-zero vector")
    v = v / scale  # avoids overflow of the norm for huge entries
    return v / np.linalg.norm(v)


def as_positive(value: Any, name: str, *, allow_zero: bool = False) -> float:
    """Return ``value`` as a finite float > 0 (or >= 0) or raise naming ``name``."""
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise InvalidArgumentError(name, f"must be a number, got {value!r}") from exc
    if not np.isfinite(x) or x < 0.0 or (x == 0.0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise InvalidArgumentError(name, f"must be finite and {bound}, got {value!r}")
    return x


def _det3(R: np.ndarray) -> float:
    """det R (3, 3) by cofactors: a sixth of ``np.linalg.det``'s cost on one 3 × 3."""
    (a, b, c), (d, e, f), (g, h, i) = R.tolist()
    return float(a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g))


def as_rotation(value: Any, name: str, tol: float = 1e-6) -> np.ndarray:
    """Return ``value`` as a proper rotation matrix (orthonormal, det +1) or raise."""
    R = as_matrix(value, name, (3, 3))
    # = np.allclose(RᵀR, I, atol=tol) (its rtol 1e-5 included) at a third of the cost
    deviation = np.abs(R.T @ R - _EYE3)
    if not (deviation <= tol + 1e-5 * _EYE3).all() or _det3(R) < 0.0:
        raise InvalidArgumentError(name, "must be a rotation matrix (orthonormal, det = +1)")
    return R


def as_se3(value: Any, name: str) -> pin.SE3:
    """Return ``value`` as a valid ``pinocchio.SE3`` or raise naming ``name``."""
    if not isinstance(value, pin.SE3):
        raise InvalidArgumentError(name, f"must be a pinocchio.SE3, got {type(value).__name__}")
    as_rotation(value.rotation, f"{name}.rotation")
    as_vector(value.translation, f"{name}.translation", 3)
    return value
