"""The layout of a cluster vector: definitions, variable names and indices per robot count.

The cluster definitions (triangle, pair, frame) and their integer kernel codes, the names
of the cluster variables in order, and where the position variables and the relative
headings φ_i sit inside c. Re-exported by :mod:`clustersync.kinematics`, whose kernels take
these codes.

θ_c is the spec's cluster angle, clockwise from +y (controller spec §2.3).
"""

from __future__ import annotations

from .errors import RangeError
from .gains import check_robot_count

#: Cluster definitions, in the order of their integer codes inside the kernels.
DEFINITIONS = ("triangle", "pair", "frame")
DEF_TRIANGLE, DEF_PAIR, DEF_FRAME = 0, 1, 2


def default_definition(n: int) -> str:
    """The default cluster definition of ``n`` robots.

    Parameters
    ----------
    n : int
        Robot count.

    Returns
    -------
    str
        ``"triangle"`` for 3 robots, ``"pair"`` for 2, ``"frame"`` otherwise.
    """
    n = check_robot_count(n)
    return "triangle" if n == 3 else "pair" if n == 2 else "frame"


def definition_code(n: int, definition: str | None = None) -> int:
    """Validate a cluster definition for ``n`` robots and return its kernel code.

    Parameters
    ----------
    n : int
        Robot count.
    definition : {"triangle", "pair", "frame"} or None
        None means :func:`default_definition`.

    Returns
    -------
    int
        :data:`DEF_TRIANGLE`, :data:`DEF_PAIR` or :data:`DEF_FRAME`.

    Raises
    ------
    RangeError
        An unknown name, ``triangle`` with n ≠ 3 or ``pair`` with n ≠ 2.
    """
    n = check_robot_count(n)
    name = default_definition(n) if definition is None else definition
    if name not in DEFINITIONS:
        raise RangeError(f"definition: expected one of {list(DEFINITIONS)}, got {name!r}")
    if name == "triangle" and n != 3:
        raise RangeError(f"definition: 'triangle' needs 3 robots, got n = {n} (use 'frame')")
    if name == "pair" and n != 2:
        raise RangeError(f"definition: 'pair' needs 2 robots, got n = {n} (use 'frame')")
    return DEFINITIONS.index(name)


def shape_names(n: int, definition: str | None = None) -> tuple[str, ...]:
    """Names of the 2n − 3 shape variables of ``n`` robots under a cluster definition.

    Parameters
    ----------
    n : int
        Robot count.
    definition : {"triangle", "pair", "frame"}, optional
        Default as :func:`default_definition`.

    Returns
    -------
    tuple of str
        E.g. ``("p", "q", "beta_c")`` or ``("d_1", "a_2", "b_2", …)``.
    """
    code = definition_code(n, definition)
    if code == DEF_TRIANGLE:
        return ("p", "q", "beta_c")
    if code == DEF_PAIR:
        return ("d",)
    return ("d_1", *tuple(f"{ab}_{i}" for i in range(2, n) for ab in "ab"))


def cluster_names(n: int, definition: str | None = None) -> tuple[str, ...]:
    """Names of the 3n cluster variables, in order.

    Parameters
    ----------
    n : int
        Robot count.
    definition : {"triangle", "pair", "frame"}, optional
        Default as :func:`default_definition`.

    Returns
    -------
    tuple of str
        x_c, y_c, theta_c, phi_1 … phi_n, then :func:`shape_names`.
    """
    phis = tuple(f"phi_{i}" for i in range(1, n + 1))
    return ("x_c", "y_c", "theta_c", *phis, *shape_names(n, definition))


def position_index(n: int) -> tuple[int, ...]:
    """Indices of the 2n position cluster variables (x_c, y_c, θ_c, shape) inside c.

    Parameters
    ----------
    n : int
        Robot count.

    Returns
    -------
    tuple of int
        0, 1, 2, then 3 + n … 3n − 1.
    """
    n = check_robot_count(n)
    return (0, 1, 2, *tuple(range(3 + n, 3 * n)))


def phi_index(n: int) -> tuple[int, ...]:
    """Indices of the relative headings φ_1 … φ_n inside c.

    Parameters
    ----------
    n : int
        Robot count.

    Returns
    -------
    tuple of int
        3 … n + 2.
    """
    n = check_robot_count(n)
    return tuple(range(3, 3 + n))


class _PerCount(dict):
    """A read-only table keyed by robot count, filled on first use."""

    def __init__(self, build) -> None:
        super().__init__()
        self._build = build

    def __missing__(self, n: int):
        value = self._build(n)
        self[n] = value
        return value


#: Indices of the position cluster variables inside c, per robot count (see
#: :func:`position_index`): (x_c, y_c, θ_c, p, q, β_c) for n = 3, (x_c, y_c, θ_c, d) for n = 2.
#: These are the controlled variables (spec §2.8).
POSITION_INDEX = _PerCount(position_index)
#: Indices of the relative headings φ_i inside c, per robot count.
PHI_INDEX = _PerCount(phi_index)
#: Names of the cluster variables, in order, per robot count (default definition).
CLUSTER_NAMES = _PerCount(cluster_names)
