"""``[[disturbances]]``: kicks, blocked robots, wheel slip and velocity drifts of a scenario.

Frozen, validated dataclasses like every section (:mod:`clustersync.scenario.specs` imports
them); each names its robot (1-based) and its times, which :class:`Scenario` checks against
the robot count and the duration.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import partial
from typing import Any, ClassVar

from ._schema import (
    _NONNEGATIVE,
    ScenarioError,
    _at,
    _build,
    _choice,
    _describe,
    _field,
    _integer,
    _listing,
    _num,
    _Range,
    _sequence,
    _Spec,
)

__all__ = ["BlockSpec", "Disturbance", "KickSpec", "SlipSpec", "VelocitySpec"]


_ROBOT = _Range(1)

_TIME = _NONNEGATIVE

_KICK = _Range(-10.0, 10.0)  # m: a push across a large lab, not across a continent


class _Disturbance(_Spec):
    """Shared rules of the disturbance specs: robot index and times vs the scenario."""

    kind: ClassVar[str]
    _times: ClassVar[tuple[str, ...]] = ("start", "end")

    def _check(self) -> None:
        start, end = getattr(self, "start", None), getattr(self, "end", None)
        if start is not None and not end > start:
            raise ScenarioError(f"expected a time > start = {start:g} s, got {end!r}", "end")

    def check_against(self, count: int, duration: float) -> None:
        """Check the robot index against the robot count and the times against the duration.

        Parameters
        ----------
        count : int
            Robot count (robots.count).
        duration : float
            Scenario duration (s).

        Returns
        -------
        None

        Raises
        ------
        ScenarioError
            ``robot`` > count, or a time > duration (field relative to the disturbance).
        """
        if self.robot > count:
            raise ScenarioError(f"expected an integer in [1, {count}] (robots.count), got "
                                f"{self.robot!r}", "robot")
        for name in self._times:
            t = getattr(self, name)
            if t > duration:
                raise ScenarioError(f"expected a time in [0, {duration:g}] s (duration), got "
                                    f"{t!r}", name)


@dataclass(frozen=True)
class KickSpec(_Disturbance):
    """``type = "kick"``: robot displaced instantly (a push), spec S6.

    Parameters
    ----------
    robot : int
        Robot index, 1-based (1..count).
    time : float
        When (s), in [0, duration].
    dx, dy : float
        Displacement (m), world frame, in [−10, 10].
    dtheta : float
        Heading change (rad), in [−π, π].
    """

    kind = "kick"  # the TOML type (a class attribute, not a field)
    _times = ("time",)
    robot: int = _field(check=partial(_integer, rng=_ROBOT))
    time: float = _num(rng=_TIME)
    dx: float = _num(0.0, _KICK)
    dy: float = _num(0.0, _KICK)
    dtheta: float = _num(0.0, _Range(-math.pi, math.pi))


@dataclass(frozen=True)
class BlockSpec(_Disturbance):
    """``type = "block"``: robot held still (blocked) on [start, end].

    Parameters
    ----------
    robot : int
        Robot index, 1-based (1..count).
    start, end : float
        Interval (s), 0 <= start < end <= duration.
    """

    kind = "block"  # the TOML type (a class attribute, not a field)
    robot: int = _field(check=partial(_integer, rng=_ROBOT))
    start: float = _num(rng=_TIME)
    end: float = _num(rng=_TIME)


@dataclass(frozen=True)
class SlipSpec(_Disturbance):
    """``type = "slip"``: one wheel's speed scaled by ``factor`` on [start, end].

    Parameters
    ----------
    robot : int
        Robot index, 1-based (1..count).
    start, end : float
        Interval (s), 0 <= start < end <= duration.
    wheel : str
        ``"left"`` or ``"right"``.
    factor : float
        Wheel speed scale, in [0, 2] (0 = that wheel stalls).
    """

    kind = "slip"  # the TOML type (a class attribute, not a field)
    robot: int = _field(check=partial(_integer, rng=_ROBOT))
    start: float = _num(rng=_TIME)
    end: float = _num(rng=_TIME)
    wheel: str = _field("left", partial(_choice, options=("left", "right")))
    factor: float = _num(0.5, _Range(0.0, 2.0))


@dataclass(frozen=True)
class VelocitySpec(_Disturbance):
    """``type = "velocity"``: an additive world-frame velocity on [start, end] (e.g. a drift).

    Parameters
    ----------
    robot : int
        Robot index, 1-based (1..count).
    start, end : float
        Interval (s), 0 <= start < end <= duration.
    vx, vy : float
        Added velocity (m/s), world frame, in [−1, 1].
    omega : float
        Added turn rate (rad/s), in [−10, 10].
    """

    kind = "velocity"  # the TOML type (a class attribute, not a field)
    robot: int = _field(check=partial(_integer, rng=_ROBOT))
    start: float = _num(rng=_TIME)
    end: float = _num(rng=_TIME)
    vx: float = _num(0.0, _Range(-1.0, 1.0))
    vy: float = _num(0.0, _Range(-1.0, 1.0))
    omega: float = _num(0.0, _Range(-10.0, 10.0))


Disturbance = KickSpec | BlockSpec | SlipSpec | VelocitySpec

_DISTURBANCES: dict[str, type] = {c.kind: c for c in (KickSpec, BlockSpec, SlipSpec,
                                                      VelocitySpec)}


def _disturbance(value: Any) -> Disturbance:
    """One disturbance: a spec instance, or a table with ``type``."""
    if isinstance(value, tuple(_DISTURBANCES.values())):
        return value
    if not isinstance(value, Mapping):
        raise ScenarioError(f"expected a table with a 'type' key, got {_describe(value)}")
    if "type" not in value:
        raise ScenarioError(f"required; expected one of {_listing(list(_DISTURBANCES))}",
                            "type")
    with _at("type"):
        kind = _choice(value["type"], tuple(_DISTURBANCES))
    return _build(_DISTURBANCES[kind], value, ignore=("type",))


def _disturbances(value: Any) -> tuple[Disturbance, ...]:
    items = _sequence(value, "an array of disturbance tables ([[disturbances]])")
    out = []
    for i, item in enumerate(items):
        with _at(str(i)):
            out.append(_disturbance(item))
    return tuple(out)
