"""Recorded tick QPs on disk: a list of :class:`~safe_manip.planning.TickQP` ↔ one ``.npz`` file.

A recording keeps each tick's QP in a form any ``qpsolvers`` backend can re-solve
(``qpsolvers.solve_problem(tick, solver=...)``), together with what the tick was built from, so
that solvers, tolerances and alternative formulations of the wrench limit can be compared offline
on the very problems the controller met.

**What is stored: the physical QP.** The arrays are the tick exactly as :func:`build_qp` returns
it, over x = [ξ; s] (twist [m/s, rad/s] in world axes, slack [N]): ½xᵀPx + qᵀx subject to
Gx <= h, lb <= x <= ub. They are *not* the variable-scaled form y = D x,
D = diag(1, 1, 1, α, α, α, 1), that the solvers of :mod:`safe_manip.planning.solvers` hand to
the backends; that form is recomputed from the stored α by
:func:`~safe_manip.planning.solvers.scaled_qp`.

**File format (version 2).** A plain ``.npz`` (a zip of ``.npy`` members, read with
``allow_pickle=False``), one array per field with the ticks stacked along the first axis:

=================  =================  ==========================================================
array              shape              meaning
=================  =================  ==========================================================
``format``         ()                 ``"safe_manip.ticks"``
``version``        ()                 ``2`` (``1`` still loads)
``kind``           ()                 ``"tick"`` (TickQP, with the extras) or ``"problem"``
``metadata``       ()                 JSON object (str): provenance, free form
``P``, ``q``       (N, n, n), (N, n)  cost
``G``, ``h``       (N, m, n), (N, m)  inequalities (``"problem"`` only; optional: absent for
                                      every tick or none)
``A``, ``b``       (N, p, n), (N, p)  equalities (``"problem"`` only; optional, as ``G``, ``h``)
``lb``, ``ub``     (N, n)             bounds (optional; may hold ±inf)
=================  =================  ==========================================================

With ``kind == "tick"`` (n = 7) the file holds the TickQP's two-sided rows instead of G, h —
``rows_A`` (N, m, 7), ``rows_lower`` (N, m), ``rows_upper`` (N, m) (±inf allowed: a row that
cannot bind; its one-sided G, h then differ in size from tick to tick) — and the
:class:`TickQP` extras: ``alpha`` (N,), ``pose_error`` (N, 6), ``wrench`` (N, 6),
``wrench_limit`` (N,), ``limit_value`` (N,), ``limit_row`` (N, 6), ``wrench_rate`` (N, 6, 6) =
Γ₆K̂dt, ``trust`` (N,), ``gamma`` (N,). With ``wrench`` and ``wrench_rate`` the predicted
weighted wrench after the tick is Γ₆w⁺ = Γ₆w_e − (Γ₆K̂dt) ξ, which is what an exact
(second-order-cone) form of the limit needs. Version 1 tick files stored G, h (one-sided rows);
they load as rows with lower bound −inf.

Files are written atomically (temporary file in the same directory, then ``os.replace``) and
byte-for-byte deterministically (fixed zip timestamps, sorted members), so a regenerated dataset
differs from the committed one only if its contents do.
"""

from __future__ import annotations

import json
import os
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import qpsolvers

from ._files import atomic_write
from .exceptions import InvalidArgumentError, SafeManipError
from .planning.parts import Rows
from .planning.qp import N_TWIST, N_VARS, TickQP

__all__ = ["FORMAT", "FORMAT_VERSION", "TickFileError", "load_metadata", "load_ticks", "save_ticks"]

#: Value of the ``format`` array of a tick file.
FORMAT = "safe_manip.ticks"
#: Version of the layout described in the module docstring (version 1 files still load).
FORMAT_VERSION = 2
_READABLE_VERSIONS = (1, 2)

_HEADER = ("format", "version", "kind", "metadata")
_REQUIRED = ("P", "q")
_OPTIONAL_PAIRS = (("G", "h"), ("A", "b"))
_OPTIONAL_BOUNDS = ("lb", "ub")
#: TickQP extras: name -> shape of one tick's value.
_EXTRAS: dict[str, tuple[int, ...]] = {
    "alpha": (),
    "pose_error": (N_TWIST,),
    "wrench": (N_TWIST,),
    "wrench_limit": (),
    "limit_value": (),
    "limit_row": (N_TWIST,),
    "wrench_rate": (N_TWIST, N_TWIST),
    "trust": (),
    "gamma": (),
}
#: A TickQP's two-sided rows (version 2): the constraint parts' rows stacked.
_TICK_ROWS = ("rows_A", "rows_lower", "rows_upper")
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)  # fixed member timestamps: deterministic bytes


class TickFileError(SafeManipError):
    """A tick file is missing, unreadable, or not a valid recording.

    Attributes:
        path: the file.
        key: the offending array (``""`` when the file as a whole is at fault).
    """

    def __init__(self, path: str | os.PathLike[str], key: str, message: str) -> None:
        where = f"{path}: `{key}`: " if key else f"{path}: "
        super().__init__(where + message)
        self.path = str(path)
        self.key = key


# ---------------------------------------------------------------------- save


def _dense(value: Any) -> np.ndarray:
    """A problem matrix as a dense float array (qpsolvers also allows scipy sparse)."""
    if hasattr(value, "toarray"):
        value = value.toarray()
    return np.asarray(value, dtype=float)


def _stack(ticks: Sequence[qpsolvers.Problem], name: str) -> np.ndarray:
    try:
        return np.stack([_dense(getattr(tick, name)) for tick in ticks])
    except ValueError as exc:  # shapes differ between ticks
        shapes = sorted({np.shape(_dense(getattr(t, name))) for t in ticks})
        raise InvalidArgumentError(
            "ticks", f"`{name}` must have the same shape in every tick, got {shapes}"
        ) from exc


def _collect(ticks: Sequence[qpsolvers.Problem]) -> dict[str, np.ndarray]:
    """The stacked arrays of ``ticks`` (validated), without the header."""
    if isinstance(ticks, qpsolvers.Problem) or not isinstance(ticks, Sequence):
        raise InvalidArgumentError(
            "ticks", f"must be a sequence of qpsolvers.Problem, got {type(ticks).__name__}"
        )
    if len(ticks) == 0:
        raise InvalidArgumentError("ticks", "must hold at least one problem, got none")
    for i, tick in enumerate(ticks):
        if not isinstance(tick, qpsolvers.Problem):
            raise InvalidArgumentError(
                "ticks", f"[{i}] must be a qpsolvers.Problem, got {type(tick).__name__}"
            )
    n_tick = sum(isinstance(tick, TickQP) for tick in ticks)
    if 0 < n_tick < len(ticks):
        raise InvalidArgumentError(
            "ticks",
            f"mixes {n_tick} TickQP with {len(ticks) - n_tick} plain qpsolvers.Problem; save "
            "`[t.problem for t in ticks]` to store them all as plain problems",
        )
    arrays = {name: _stack(ticks, name) for name in _REQUIRED}
    pairs = _OPTIONAL_PAIRS[1:] if n_tick else _OPTIONAL_PAIRS  # a TickQP stores its rows
    for names in (*pairs, *((name,) for name in _OPTIONAL_BOUNDS)):
        present = [all(getattr(t, name) is not None for t in ticks) for name in names]
        absent = [all(getattr(t, name) is None for t in ticks) for name in names]
        if all(present):
            arrays.update({name: _stack(ticks, name) for name in names})
        elif not all(absent):
            raise InvalidArgumentError(
                "ticks", f"{' and '.join(names)} must be set in every tick or in none"
            )
    if n_tick:
        rows = [t.rows for t in ticks]  # type: ignore[attr-defined]
        for name, values in zip(_TICK_ROWS, zip(*rows, strict=True), strict=True):
            try:
                arrays[name] = np.stack(values)
            except ValueError as exc:
                raise InvalidArgumentError(
                    "ticks", f"TickQP.rows must have the same shape in every tick ({exc})"
                ) from exc
        for name, shape in _EXTRAS.items():
            arrays[name] = np.array([np.asarray(getattr(t, name), dtype=float) for t in ticks])
            if arrays[name].shape[1:] != shape:
                raise InvalidArgumentError(
                    "ticks", f"TickQP.{name} must have shape {shape}, got {arrays[name].shape[1:]}"
                )
    return arrays


def save_ticks(
    ticks: Sequence[qpsolvers.Problem],
    path: str | os.PathLike[str],
    *,
    metadata: Mapping[str, Any] | None = None,
) -> Path:
    """Write ``ticks`` to ``path`` (``.npz``, no pickle), atomically.

    Args:
        ticks: the QPs, all :class:`TickQP` (their extras are kept) or all plain
            ``qpsolvers.Problem``; every field must have the same shape in every tick. Sparse
            matrices are stored dense.
        path: destination; the suffix is set to ``.npz``. Parent directories are created.
        metadata: JSON-serialisable provenance (problem name, selection rule, ...), read back
            by :func:`load_metadata`.

    Returns:
        The path written.

    Raises:
        InvalidArgumentError: if ``ticks`` is empty, mixes kinds, has inconsistent shapes, or
            ``metadata`` is not JSON-serialisable.
    """
    arrays = _collect(ticks)
    try:
        meta_text = json.dumps(dict(metadata or {}), sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise InvalidArgumentError("metadata", f"must be JSON-serialisable ({exc})") from exc
    arrays["format"] = np.array(FORMAT)
    arrays["version"] = np.array(FORMAT_VERSION)
    arrays["kind"] = np.array("tick" if "alpha" in arrays else "problem")
    arrays["metadata"] = np.array(meta_text)

    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_suffix(".npz")
    with (
        atomic_write(path) as handle,
        zipfile.ZipFile(handle, "w", compression=zipfile.ZIP_DEFLATED) as archive,
    ):
        for name in sorted(arrays):
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            with archive.open(info, "w", force_zip64=True) as member:
                np.lib.format.write_array(member, arrays[name], allow_pickle=False)
    return path


# ---------------------------------------------------------------------- load


def _read(path: Path) -> dict[str, np.ndarray]:
    """Every array of the file, header checked."""
    try:
        data = np.load(path, allow_pickle=False)
        if not isinstance(data, np.lib.npyio.NpzFile):
            raise TickFileError(path, "", "is a single .npy array, not an .npz tick file")
        with data:
            contents = {key: data[key] for key in data.files}
    except TickFileError:
        raise
    except FileNotFoundError as exc:
        raise TickFileError(path, "", "no such file") from exc
    except Exception as exc:  # BadZipFile, truncated member, pickled object array, ...
        raise TickFileError(path, "", f"not a readable .npz tick file ({exc})") from exc
    for key, value in contents.items():
        if not isinstance(value, np.ndarray):  # NpzFile returns a non-.npy member as bytes
            raise TickFileError(path, key, "is not a .npy array (corrupt member)")
    missing = [name for name in _HEADER if name not in contents]
    if missing:
        raise TickFileError(path, "", f"not a tick file: missing header arrays {missing}")
    fmt = contents["format"]
    if fmt.shape != () or fmt.dtype.kind != "U" or str(fmt) != FORMAT:
        raise TickFileError(path, "format", f"must be {FORMAT!r}, got {fmt!r}")
    version = contents["version"]
    if (
        version.shape != ()
        or version.dtype.kind not in "iu"
        or int(version) not in _READABLE_VERSIONS
    ):
        raise TickFileError(
            path, "version", f"unsupported version {version!r} (this reader: {_READABLE_VERSIONS})"
        )
    for name in ("kind", "metadata"):
        if contents[name].shape != () or contents[name].dtype.kind != "U":
            raise TickFileError(path, name, f"must be a string, got {contents[name]!r}")
    return contents


def _check_arrays(path: Path, contents: dict[str, np.ndarray]) -> str:
    """Validate names, dtypes, shapes and values; returns the kind."""
    kind = str(contents["kind"])
    if kind not in ("tick", "problem"):
        raise TickFileError(path, "kind", f"must be 'tick' or 'problem', got {kind!r}")
    expected = {*_HEADER, *_REQUIRED}
    for names in (*_OPTIONAL_PAIRS, *((name,) for name in _OPTIONAL_BOUNDS)):
        present = [name in contents for name in names]
        if any(present) and not all(present):
            missing = [name for name, p in zip(names, present, strict=True) if not p]
            raise TickFileError(path, missing[0], "missing (its partner array is present)")
        if all(present):
            expected.update(names)
    version = int(contents["version"])
    if kind == "tick":  # a TickQP has rows and bounds, and no equalities
        expected.update(_EXTRAS, ("lb", "ub"))
        expected.update(("G", "h") if version == 1 else _TICK_ROWS)
        expected.difference_update(("A", "b") if version == 1 else ("A", "b", "G", "h"))
    missing = sorted(expected - contents.keys())
    if missing:
        raise TickFileError(path, missing[0], f"missing (arrays missing: {missing})")
    unexpected = sorted(contents.keys() - expected)
    if unexpected:
        raise TickFileError(path, unexpected[0], f"unexpected arrays {unexpected}")

    for name in expected - set(_HEADER):
        if contents[name].dtype.kind != "f":
            raise TickFileError(path, name, f"must hold floats, got dtype {contents[name].dtype}")
    P = contents["P"]
    if P.ndim != 3 or P.shape[1] != P.shape[2] or P.shape[1] == 0:
        raise TickFileError(path, "P", f"must have shape (N, n, n), got {P.shape}")
    n_ticks, n = P.shape[:2]
    shapes: dict[str, tuple[int, ...]] = {"q": (n,), "lb": (n,), "ub": (n,)}
    for matrix, vector in _OPTIONAL_PAIRS:
        if matrix in contents:
            rows = contents[matrix].shape[1] if contents[matrix].ndim == 3 else -1
            shapes[matrix], shapes[vector] = (rows, n), (rows,)
    if kind == "tick":
        if n != N_VARS:
            raise TickFileError(path, "P", f"a TickQP has {N_VARS} variables, got {P.shape}")
        shapes.update(_EXTRAS)
        if version > 1:
            rows_A = contents["rows_A"]
            m = rows_A.shape[1] if rows_A.ndim == 3 else -1
            shapes.update(rows_A=(m, n), rows_lower=(m,), rows_upper=(m,))
    for name, shape in shapes.items():
        if name in contents and contents[name].shape != (n_ticks, *shape):
            raise TickFileError(
                path,
                name,
                f"has shape {contents[name].shape}, expected {(n_ticks, *shape)} "
                f"({n_ticks} ticks, {n} variables)",
            )
    for name in expected - set(_HEADER):
        values = contents[name]
        infinite_ok = name in _OPTIONAL_BOUNDS or name in ("rows_lower", "rows_upper")
        bad = np.isnan(values) if infinite_ok else ~np.isfinite(values)
        if bad.any():
            first = int(np.argwhere(bad)[0][0])
            what = "NaN" if infinite_ok else "non-finite values"
            raise TickFileError(path, name, f"{what} (first in tick {first})")
    return kind


def load_ticks(path: str | os.PathLike[str]) -> list[qpsolvers.Problem]:
    """Read the ticks written by :func:`save_ticks`; validate what it reads.

    Args:
        path: the ``.npz`` file.

    Returns:
        The QPs in the order saved: :class:`TickQP` (physical, unscaled; re-solvable with
        ``qpsolvers.solve_problem`` or :func:`~safe_manip.planning.solve_reference`) if the
        file holds ticks, else plain ``qpsolvers.Problem``.

    Raises:
        TickFileError: if the file is missing or unreadable, is not a tick file of a supported
            version, or an array is missing, unexpected, of the wrong dtype or shape, or holds
            non-finite values (NaN bounds; ±inf is allowed in ``lb``/``ub`` only). The message
            names the file and the array.
    """
    path = Path(path)
    contents = _read(path)
    kind = _check_arrays(path, contents)
    ticks: list[qpsolvers.Problem] = []
    for i in range(contents["P"].shape[0]):
        fields = {
            name: contents[name][i].copy()
            for name in ("P", "q", "G", "h", "A", "b", "lb", "ub")
            if name in contents
        }
        if kind == "tick":
            extras: dict[str, Any] = {
                name: (float(contents[name][i]) if shape == () else contents[name][i].copy())
                for name, shape in _EXTRAS.items()
            }
            if "G" in fields:  # version 1: one-sided rows
                rows = Rows(fields["G"], np.full(len(fields["h"]), -np.inf), fields["h"])
            else:
                rows = Rows(*(contents[name][i].copy() for name in _TICK_ROWS))
            ticks.append(
                TickQP(fields["P"], fields["q"], rows, fields["lb"], fields["ub"], **extras)
            )
        else:
            ticks.append(qpsolvers.Problem(**fields))
    return ticks


def load_metadata(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The ``metadata`` saved with the ticks of ``path`` (the whole file is validated).

    Raises:
        TickFileError: as :func:`load_ticks`, or if the metadata is not a JSON object.
    """
    path = Path(path)
    contents = _read(path)
    _check_arrays(path, contents)
    try:
        meta = json.loads(str(contents["metadata"]))
    except json.JSONDecodeError as exc:
        raise TickFileError(path, "metadata", f"is not valid JSON ({exc})") from exc
    if not isinstance(meta, dict):
        raise TickFileError(path, "metadata", f"must be a JSON object, got {type(meta).__name__}")
    return meta
