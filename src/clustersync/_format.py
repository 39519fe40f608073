"""Plain types and compact numbers for the certificates' summaries and JSON documents.

Shared by :mod:`clustersync.period`, :mod:`clustersync.ltv`, :mod:`clustersync.floquet` and
:mod:`clustersync.monodromy`. Private: no public API.
"""

from __future__ import annotations

import math
from dataclasses import fields, is_dataclass
from typing import Any

import numpy as np


def fmt(x: float) -> str:
    """A number with 4 significant digits."""
    return f"{x:.4g}"


def fmt_complex(z: complex) -> str:
    """A complex number with 4 significant digits per part; a real one without ``+0j``."""
    if abs(z.imag) < 1e-12 * max(1.0, abs(z)):
        return fmt(z.real)
    return f"{z.real:.4g}{'+' if z.imag >= 0 else '−'}{abs(z.imag):.4g}j"


def plain(value: Any) -> Any:
    """JSON-able plain types; complex numbers become [re, im], inf and nan strings."""
    if value is None or isinstance(value, bool | int | str):
        return value
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, complex | np.complexfloating):
        return [plain(float(value.real)), plain(float(value.imag))]
    if isinstance(value, float | np.floating):
        x = float(value)
        return x if math.isfinite(x) else ("inf" if x > 0 else "-inf" if x < 0 else "nan")
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.ndarray):
        return [plain(v) for v in value.tolist()] if value.ndim else plain(value.item())
    if isinstance(value, tuple | list):
        return [plain(v) for v in value]
    if is_dataclass(value):
        return {f.name: plain(getattr(value, f.name)) for f in fields(value)}
    raise TypeError(f"cannot convert {type(value).__name__} to a plain type")


def frozen(a, dtype=None) -> np.ndarray:
    """A read-only copy of ``a`` (for the arrays of frozen result dataclasses)."""
    a = np.array(a, dtype=dtype)
    a.setflags(write=False)
    return a
