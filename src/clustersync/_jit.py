"""The one compile policy for every numba kernel of the package (internal).

``cache=True`` keeps compiled code in ``__pycache__`` between processes.
``error_model="numpy"`` makes a division by zero give inf/NaN instead of raising, which
drops a branch from every division (the controller step runs 1.5× faster); inputs are
validated at the public edges, so kernels never see the singular cases.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from numba import njit

_PKG = Path(__file__).resolve().parent


def _invalidate_stale_cache() -> None:
    """Drop numba's cache files when any source of the package changed.

    numba keys a cached function by its own file's timestamp only, but our kernels inline
    kernels of other files: after an edit (or a ``git pull``) to one file, a dependent
    kernel could load stale machine code. A stamp of every source file's hash guards it.
    """
    digest = hashlib.sha256()
    for f in sorted(_PKG.glob("*.py")):
        text = f.read_bytes()
        if f.name == "_jit.py" or b"from ._jit import kernel" in text:  # kernel modules
            digest.update(f.name.encode())
            digest.update(text)
    stamp = _PKG / "__pycache__" / "numba-sources.sha256"
    try:
        if stamp.exists() and stamp.read_text() == digest.hexdigest():
            return
        stamp.parent.mkdir(exist_ok=True)
        for cached in stamp.parent.glob("*.nb[ic]"):
            cached.unlink(missing_ok=True)
        stamp.write_text(digest.hexdigest())
    except OSError:  # read-only install: numba falls back to its user cache directory
        pass


_invalidate_stale_cache()


def kernel(fn=None, **options):
    """Compile ``fn`` with the package policy; usable as ``@kernel`` or ``@kernel(...)``.

    Parameters
    ----------
    fn : callable, optional
        The function (when used without arguments).
    **options
        Extra numba options (``inline="always"``, ``parallel=True``).

    Returns
    -------
    numba dispatcher, or a decorator
    """
    opts = {"cache": True, "error_model": "numpy", **options}
    return njit(**opts)(fn) if fn is not None else njit(**opts)
