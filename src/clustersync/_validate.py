"""Input checks shared by the public API (internal).

Each helper returns a float64 C-contiguous array (ready for the numba kernels) or raises a
:class:`~clustersync.errors.ClusterSyncError` whose message names the argument.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .errors import RangeError, ShapeError


def _fmt(value: Any) -> str:
    arr = np.asarray(value)
    if arr.size <= 6:
        return repr(arr.tolist()) if arr.ndim else repr(arr.item())
    return f"array of shape {arr.shape}"


def as_float_array(value: Any, name: str) -> np.ndarray:
    """Convert ``value`` to a float64 array, raising a named error if impossible."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ShapeError(f"{name}: expected a numeric array, got {value!r}") from exc
    return arr if arr.flags.c_contiguous else arr.copy(order="C")


def require_finite(arr: np.ndarray, name: str) -> None:
    """Raise :class:`RangeError` if ``arr`` holds NaN or inf, saying where."""
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise RangeError(
            f"{name}: expected finite values, got {arr[idx]!r} at index {idx}"
        )


def as_poses(value: Any, name: str = "poses", n: int | None = None,
             any_n: bool = False) -> np.ndarray:
    """Validate robot poses of shape ``(..., n, 3)``: 2 ≤ n ≤ 50, or the given n, or any."""
    arr = as_float_array(value, name)
    bad_n = arr.ndim >= 2 and not any_n and (
        not 2 <= arr.shape[-2] <= 50 if n is None else arr.shape[-2] != n)
    if arr.ndim < 2 or arr.shape[-1] != 3 or bad_n:
        want = "2 ≤ n ≤ 50" if n is None else f"n = {n}"
        want = "any n" if any_n else want
        raise ShapeError(
            f"{name}: expected shape (..., n, 3) of (x, y, heading) with {want}, "
            f"got shape {arr.shape}"
        )
    require_finite(arr, name)
    return arr


def as_cluster(value: Any, name: str = "c", n: int | None = None) -> np.ndarray:
    """Validate a cluster vector of shape ``(..., 3n)`` with 2 ≤ n ≤ 50."""
    arr = as_float_array(value, name)
    ok = (arr.ndim >= 1 and arr.shape[-1] % 3 == 0 and 6 <= arr.shape[-1] <= 150
          if n is None else arr.ndim >= 1 and arr.shape[-1] == 3 * n)
    if not ok:
        want = "3n, 2 ≤ n ≤ 50" if n is None else str(3 * n)
        raise ShapeError(
            f"{name}: expected a cluster vector of shape (..., {want}), got shape {arr.shape}"
        )
    require_finite(arr, name)
    return arr


def positive(value: Any, name: str, *, allow_zero: bool = False) -> float:
    """Validate a finite scalar ``> 0`` (or ``>= 0``) and return it as float."""
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise RangeError(f"{name}: expected a number, got {value!r}") from exc
    ok = x >= 0 if allow_zero else x > 0
    if not np.isfinite(x) or not ok:
        rng = "[0, inf)" if allow_zero else "(0, inf)"
        raise RangeError(f"{name}: expected a finite value in {rng}, got {_fmt(value)}")
    return x


def positive_array(value: Any, name: str, size: int) -> np.ndarray:
    """Validate a scalar or length-``size`` vector of finite values ``> 0``."""
    arr = as_float_array(value, name)
    if arr.ndim == 0:
        arr = np.full(size, float(arr))
    if arr.shape != (size,):
        raise ShapeError(f"{name}: expected a scalar or shape ({size},), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise RangeError(f"{name}: expected finite values in (0, inf), got {_fmt(arr)}")
    return arr


def finite(value: Any, name: str) -> float:
    """Validate a finite scalar and return it as float."""
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise RangeError(f"{name}: expected a number, got {value!r}") from exc
    if not np.isfinite(x):
        raise RangeError(f"{name}: expected a finite number, got {x!r}")
    return x
