"""The one compile policy for every numba kernel of the package (internal).

``cache=True`` keeps compiled code in ``__pycache__`` between processes.
``error_model="numpy"`` makes a division by zero give inf/NaN instead of raising, which
drops a branch from every division (the controller step runs 1.5× faster); inputs are
validated at the public edges, so kernels never see the singular cases.
"""

from __future__ import annotations

from numba import njit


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
