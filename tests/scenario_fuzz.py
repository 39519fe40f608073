"""Scenario fuzzing from the schema itself: generate tables, valid and invalid, and check the
contract (used by ``tests/test_fuzz.py`` and ``benchmarks/fuzz.py``).

The generator walks the dataclasses of :mod:`clustersync.scenario` and each field's checker
(``metadata["check"]``: a ``functools.partial`` of ``_number`` with its ``_Range``,
``_choice`` with its options, a nested table …), so a new field or a new range is fuzzed
without touching this file. Each field is left out (its default), drawn inside its range,
or, with a small probability, drawn wrong: out of range, NaN or inf, 1e308, the wrong type,
nested 500 deep, or an unknown key.

The contract of one case (:func:`check_case`):

- a **clean refusal**: :class:`~clustersync.scenario.ScenarioError` (or another
  ``ClusterSyncError``) with a one-line message whose field is a dotted path; or
- a **run with finite results** (kinematic plant, short runs simulated in full; the one
  exception is a loop with neither saturation nor plant limits, which may grow to inf and
  must then be flagged diverged, not converged, with no settling time): every
  metric finite (settling times may be NaN: never settled), **honest flags** (converged ⇔
  every final error below its threshold, never both converged and diverged, saturation
  time = the steps flagged saturated × dt, max ≥ final) and **commands within limits**
  (|v| ≤ v_max, |ω| ≤ ω_max and wheel speeds ≤ the wheel limit when saturating, applied
  wheel speeds ≤ the wheel limit when the plant limits them).

Anything else, an uncaught exception above all, is a violation.
"""

from __future__ import annotations

import math
import random
from collections import Counter
from dataclasses import MISSING, fields, is_dataclass
from functools import partial
from typing import Any

import numpy as np

from clustersync import scenario
from clustersync.errors import ClusterSyncError
from clustersync.metrics import GROUPS, THRESHOLDS
from clustersync.scenario import _schema as kit
from clustersync.scenario import disturbances, formation, safety, specs

#: Probability that a present field is drawn wrong.
P_BAD = 0.02
#: Probability that a field with a default is left out.
P_OMIT = 0.55
#: Longest run simulated in full (control steps); longer valid cases are only validated.
MAX_STEPS = 20_000
_WRONG = ("wrong", math.nan, math.inf, -math.inf, 1e308, -1e308, True, [1.0, 2.0], {"a": 1},
          "", None)


def _deep(depth: int = 500) -> Any:
    v: Any = 1.0
    for _ in range(depth):
        v = [v]
    return v


def _in_range(rng: kit._Range, r: random.Random, integer: bool = False) -> float:
    lo = rng.lo if math.isfinite(rng.lo) else -1e3
    hi = rng.hi if math.isfinite(rng.hi) else lo + 1e3
    if integer:
        lo_i = math.ceil(lo) + (1 if rng.lo_open and lo == math.ceil(lo) else 0)
        hi_i = math.floor(min(hi, lo_i + 1e6))
        return r.randint(int(lo_i), int(max(lo_i, hi_i)))
    pick = r.random()
    if pick < 0.1:
        x = lo
    elif pick < 0.2:
        x = hi
    elif pick < 0.6 and lo >= 0 and hi > 0:  # log-uniform: small gains and rates matter
        x = math.exp(r.uniform(math.log(max(lo, hi * 1e-6)), math.log(hi)))
    else:
        x = r.uniform(lo, hi)
    if x not in rng:  # an open bound picked: step inside
        x = lo + (hi - lo) * 1e-6 if x == lo else hi - (hi - lo) * 1e-6
    return x


def _out_of_range(rng: kit._Range, r: random.Random) -> Any:
    options = []
    if math.isfinite(rng.lo):
        options += [rng.lo - abs(rng.lo) * 0.5 - 1e-3, rng.lo] if rng.lo_open else \
            [rng.lo - abs(rng.lo) * 0.5 - 1e-3]
    if math.isfinite(rng.hi):
        options += [rng.hi * 2 + 1.0, rng.hi] if rng.hi_open else [rng.hi * 2 + 1.0]
    options += [math.nan, math.inf, 1e308]
    return r.choice(options)


class Generator:
    """Draws scenario tables from the schema (see the module notes).

    Parameters
    ----------
    seed : int
        Seed of the draws.
    p_bad : float
        Probability that a present field is drawn wrong.
    """

    def __init__(self, seed: int, p_bad: float = P_BAD) -> None:
        self.r = random.Random(seed)
        self.p_bad = p_bad

    # --- per checker -------------------------------------------------------------
    def value(self, check: Any, name: str, ctx: dict[str, Any]) -> Any:
        """A value for a field with checker ``check`` (``ctx``: robot count, rate …)."""
        r = self.r
        if r.random() < self.p_bad:
            return self.wrong(check)
        if isinstance(check, partial):
            f, kw = check.func, check.keywords
            if f is kit._maybe:
                return None if r.random() < 0.3 else self.value(kw["check"], name, ctx)
            if f is kit._number:
                return self.number(name, kw.get("rng", kit._ANY), ctx)
            if f is kit._integer:
                return _in_range(kw.get("rng", kit._ANY), r, integer=True)
            if f is kit._choice:
                return r.choice(list(kw["options"]))
            if f is kit._number_or_numbers:
                rng = kw["rng"]
                if r.random() < 0.6:
                    return _in_range(rng, r)
                size = ctx["n"] if name in ("k_q", "sigma") else 2 * ctx["n"]
                if name == "weight":  # one per edge of a ring, mostly
                    size = ctx["n"] if ctx["n"] > 2 else 1
                return [_in_range(rng, r) for _ in range(size)]
            if f is kit._triples:
                reach = 2.0 if name == "initial_poses" else 0.3
                return [[r.uniform(-reach, reach), r.uniform(-reach, reach), r.uniform(-1, 1)]
                        for _ in range(ctx["n"])]
            if f is kit._build:
                return self.table(kw.get("cls") or check.args[0], ctx)
        if check is kit._boolean:
            return r.random() < 0.5
        if check is kit._name:
            return r.choice(["fuzz", "a.b-c", "x+k=1", "n" * 120])
        if check is kit._string:
            return r.choice(["", "a description", "ü" * 40])
        if check is kit._topic:
            return r.choice(["pose", "mocap/pose", "cmd_vel"])
        if check is kit._formats:
            return r.sample(["png", "svg", "pdf"], r.randint(0, 3))
        if check is specs._preset:
            return r.choice(["S1", "s2", "S3", "S4", "S5", "S6"])
        if check is specs._terms:
            return [[_in_range(specs._SIGNAL_AMPLITUDE, r) * 1e-3,
                     _in_range(specs._SIGNAL_PERIOD, r), _in_range(specs._SIGNAL_PHASE, r)]
                    for _ in range(r.randint(0, 2))]
        if check is specs._variables:
            names = ["x_c", "y_c", "theta_c"] + (["p", "q", "beta_c"] if ctx["n"] == 3 else
                                                 ["d"] if ctx["n"] == 2 else [])
            out = {}
            for v in r.sample(names, r.randint(0, 2)):
                out[v] = self.table(specs.SignalSpec, ctx)
            return out
        if check is disturbances._disturbances:
            return [self.disturbance(ctx) for _ in range(r.randint(0, 3))]
        if check is formation._pairs:  # a polygon, sometimes squeezed below 0.3 m
            rho = r.choice([0.6, 1.0, 0.1])
            return [[rho * math.cos(2 * math.pi * i / ctx["n"]),
                     rho * math.sin(2 * math.pi * i / ctx["n"])] for i in range(ctx["n"])]
        if check is formation._edges:
            n = ctx["n"]
            return [[i, i % n + 1] for i in range(1, n)] if r.random() < 0.8 else [[1, n + 1]]
        if check is formation._matrix:
            n = ctx["n"]
            return [[1.0 if i == j else -0.1 for j in range(n)] for i in range(n)]
        if check is formation._morphs:
            dur = ctx.get("duration", 10.0)
            return [{"at": r.uniform(0.0, dur), "duration": r.uniform(0.1, 5.0),
                     "shape": r.choice(["polygon", "line", "column", "wedge", "grid"])}
                    for _ in range(r.randint(0, 2))]
        if check is kit._namespaces:
            return [f"r{i}" for i in range(ctx["n"])]
        if check is safety._obstacles:
            return [self.obstacle() for _ in range(r.randint(0, 3))]
        raise AssertionError(f"the fuzzer does not know the checker of {name}: {check!r}")

    def number(self, name: str, rng: kit._Range, ctx: dict[str, Any]) -> float:
        r = self.r
        if name == "duration":  # keep most runs short enough to simulate
            rate = ctx.get("rate", 50.0)
            lo = 10.0 / rate
            return r.choice([lo, lo * 1.01, r.uniform(lo, 5.0), r.uniform(lo, 30.0),
                             r.uniform(lo, 200.0 / rate), 1e5])
        if name in ("offset", "rate") and ctx.get("in_signal"):
            return _in_range(rng, r) * 1e-3  # formations in a lab, mostly
        return _in_range(rng, r)

    def wrong(self, check: Any) -> Any:
        r = self.r
        if isinstance(check, partial) and check.func in (kit._number, kit._integer) \
                and r.random() < 0.7:
            return _out_of_range(check.keywords.get("rng", kit._ANY), r)
        if r.random() < 0.05:
            return _deep()
        return r.choice(_WRONG)

    # --- tables --------------------------------------------------------------------
    def table(self, cls: type, ctx: dict[str, Any]) -> dict[str, Any]:
        """A table for dataclass ``cls`` (required fields always present)."""
        r = self.r
        out: dict[str, Any] = {}
        sub = dict(ctx, in_signal=cls is specs.SignalSpec)
        for f in fields(cls):
            required = f.default is MISSING and f.default_factory is MISSING
            if not required and r.random() < P_OMIT:
                continue
            check = f.metadata.get("check")
            if check is None:
                continue
            if isinstance(check, partial) and check.func is kit._build:
                v = self.table(check.args[0] if check.args else check.keywords["cls"], sub)
            else:
                v = self.value(check, f.name, sub)
            if v is not None:
                out[f.name] = v
        if r.random() < self.p_bad / 4:
            out["unknown_key"] = 1
        return out

    def disturbance(self, ctx: dict[str, Any]) -> dict[str, Any]:
        r = self.r
        kind = r.choice(list(disturbances._DISTURBANCES))
        t = self.table(disturbances._DISTURBANCES[kind], ctx)
        dur = ctx.get("duration", 10.0)
        if "robot" in t and isinstance(t["robot"], int) and r.random() > self.p_bad:
            t["robot"] = r.randint(1, ctx["n"])
        for key in ("time", "start", "end"):
            if key in t and isinstance(t[key], float) and r.random() > self.p_bad:
                t[key] = r.uniform(0.0, dur)
        if "start" in t and "end" in t and isinstance(t["start"], float) \
                and isinstance(t["end"], float) and t["end"] <= t["start"]:
            t["start"], t["end"] = t["end"] / 2, t["start"] + 1e-3
        return {"type": kind, **t}

    def obstacle(self) -> dict[str, Any]:
        """One ``[[obstacles]]`` table: a wall or a circle (static, moving or on a path)
        within a few metres of the start, so that some touch a robot and are refused."""
        r = self.r
        if r.random() < 0.25:
            out: dict[str, Any] = {"type": "wall", "point": [0.0, r.uniform(-20.0, -0.5)],
                                   "normal": [r.uniform(-0.2, 0.2), 1.0]}
        else:
            x, y = r.uniform(-4.0, 4.0), r.uniform(-4.0, 4.0)
            out = {"type": "circle", "radius": _in_range(safety._OBSTACLE_RADIUS, r) * 0.05}
            pick = r.random()
            if pick < 0.7:
                out["center"] = [x, y]
                if pick < 0.35:
                    out["velocity"] = [r.uniform(-0.5, 0.5), r.uniform(-0.5, 0.5)]
            else:
                t1 = r.uniform(1.0, 30.0)
                out["path"] = [[0.0, x, y], [t1, x + r.uniform(-1.0, 1.0) * t1,
                                             y + r.uniform(-1.0, 1.0) * t1]]
        if r.random() < self.p_bad:
            out[r.choice(list(out))] = self.wrong(None)
        return out

    def scenario(self) -> dict[str, Any]:
        """One scenario table."""
        r = self.r
        n = r.choice([2, 3, 3, 4, 6])
        rate = _in_range(specs._RATE, r)
        ctx = {"n": n, "rate": rate}
        data = self.table(specs.Scenario, ctx)
        data.setdefault("robots", {})
        if isinstance(data["robots"], dict):
            data["robots"]["count"] = n if r.random() > self.p_bad else r.choice([1, 51, "3"])
        if isinstance(data.get("controller"), dict):
            data["controller"]["rate_hz"] = rate
        else:
            data["controller"] = {"rate_hz": rate}
        if isinstance(data.get("duration"), float):
            ctx["duration"] = data["duration"]
        if isinstance(data.get("actuation"), dict) and "command_delay" in data["actuation"]:
            if r.random() > self.p_bad:  # a multiple of the period, mostly
                data["actuation"]["command_delay"] = r.randint(0, 5) / rate
        data["plant"] = "kinematic" if r.random() > 0.01 else "mujoco"
        data.pop("physics", None) if r.random() < 0.5 else None
        data.pop("ros", None) if r.random() < 0.5 else None
        if data.get("disturbances") and isinstance(data["disturbances"], list):
            data["disturbances"] = [self.disturbance(ctx) for _ in data["disturbances"]]
        sf = data.get("safety")
        if isinstance(sf, dict) and isinstance(sf.get("cluster"), dict) and \
                sf["cluster"].get("enabled") is True and r.random() > self.p_bad:
            sf["enabled"] = True  # the cluster policy needs the filter, mostly kept
        if isinstance(sf, dict) and sf.get("enabled") is True and \
                isinstance(sf.get("gamma"), float) and sf["gamma"] > rate and \
                r.random() > self.p_bad:
            sf["gamma"] = rate * r.uniform(0.1, 1.0)  # γ·dt ≤ 1 with the filter on, mostly
        return data


# ---------------------------------------------------------------------------------------
# the contract


def _leaves(data: Any, prefix: str = "") -> set[str]:
    out = {prefix} if prefix else set()
    if isinstance(data, dict):
        for k, v in data.items():
            out |= _leaves(v, f"{prefix}.{k}" if prefix else str(k))
    elif isinstance(data, list):
        for i, v in enumerate(data):
            out |= _leaves(v, f"{prefix}.{i}" if prefix else str(i))
    return out


def _refusal_ok(exc: ClusterSyncError, data: dict[str, Any]) -> str | None:
    msg = str(exc)
    if "\n" in msg or not msg:
        return "refusal message is not one line"
    field = getattr(exc, "field", None)
    if isinstance(exc, scenario.ScenarioError) and field:
        paths = _leaves(data)
        head = field.split(".")[0]
        known = {f.name for f in fields(specs.Scenario)}
        if head not in known and head not in paths:
            return f"refusal names no field of the input: {field!r}"
    return None


def check_run(s: specs.Scenario) -> str | None:
    """The run contract for a valid scenario (module notes); None if it holds."""
    from clustersync.sim import simulate

    r = simulate(s, progress=False)
    m = r.metrics[0]
    dt = r.dt
    unbounded = s.controller.saturation == "none" and not s.actuation.limits
    # without obstacles min_clearance is honestly inf: not a blow-up
    blew_up = not np.all(np.isfinite(r.poses)) or not all(
        math.isfinite(v) for k, v in m.items() if not k.endswith("_settling_time")
        and not (k == "min_clearance" and not s.obstacles))
    if unbounded and blew_up:
        # neither the controller nor the plant limits anything: an unstable loop grows to
        # inf, and the only honest report is that it diverged
        if m["diverged"] != 1.0 or m["converged"] != 0.0:
            return "non-finite run not flagged diverged"
        if any(not math.isnan(m[f"{g}_settling_time"]) for g in GROUPS):
            return "settling time reported from non-finite data"
        return None
    for k, v in m.items():
        if k.endswith("_settling_time"):
            if not (math.isnan(v) or 0 <= v <= s.duration + dt):
                return f"settling time {k} = {v}"
        elif k == "min_clearance" and not s.obstacles:
            if v != math.inf:  # no obstacle: no clearance, honestly infinite
                return f"min_clearance = {v} without obstacles"
        elif not math.isfinite(v):
            return f"non-finite metric {k} = {v}"
    finals = np.array([m[f"{g}_final"] for g in GROUPS])
    if bool(m["converged"]) != bool(np.all(np.abs(finals) < THRESHOLDS)):
        return "converged flag disagrees with the final errors"
    if m["converged"] and m["diverged"]:
        return "converged and diverged"
    for g in GROUPS:
        if m[f"{g}_max"] < abs(m[f"{g}_final"]) - 1e-12:
            return f"{g}_max < |{g}_final|"
    D = r.diagnostics
    sat_steps = int(np.count_nonzero(D.saturated[0].any(axis=-1)))
    if not math.isclose(m["saturation_time"], sat_steps * dt, rel_tol=1e-9, abs_tol=1e-9):
        return f"saturation_time {m['saturation_time']} != {sat_steps} steps × dt"
    robot = s.robot()
    tol = 1 + 1e-9
    if s.controller.saturation != "none":
        if np.abs(D.v[0]).max() > robot.v_max * tol:
            return "|v| above v_max"
        if np.abs(D.omega[0]).max() > robot.omega_max * tol:
            return "|omega| above omega_max"
        if np.abs(D.wheels[0]).max() > robot.wheel_speed_max * tol:
            return "commanded wheel speed above the limit"
    if s.actuation.limits and m["peak_wheel_speed_applied"] > robot.wheel_speed_max * tol:
        return "applied wheel speed above the limit"
    if not np.all(np.isfinite(r.poses)):
        return "non-finite poses"
    return None


def check_case(data: dict[str, Any]) -> str:
    """Classify one generated table against the contract.

    Parameters
    ----------
    data : dict
        A scenario table.

    Returns
    -------
    str
        ``"refused: <top-level field>"``, ``"ran"``, ``"valid, not run (<why>)"`` or
        ``"VIOLATION: <what>"``.
    """
    try:
        s = scenario.scenario_from_dict(data)
    except ClusterSyncError as exc:
        bad = _refusal_ok(exc, data)
        if bad:
            return f"VIOLATION: {bad}"
        field = getattr(exc, "field", "") or "(whole input)"
        return f"refused: {field.split('.')[0]}"
    except Exception as exc:  # the contract is "nothing else escapes"
        return f"VIOLATION: validation raised {type(exc).__name__}: {exc}"[:200]
    if s.plant == "mujoco":
        return "valid, not run (mujoco)"
    steps = s.duration * s.controller.rate_hz
    if steps > MAX_STEPS:
        return "valid, not run (long)"
    try:
        bad = check_run(s)
    except ClusterSyncError as exc:  # a refusal at run time is still clean, but late
        return f"VIOLATION: refused only at run time: {exc}"[:200]
    except Exception as exc:
        return f"VIOLATION: run raised {type(exc).__name__}: {exc}"[:200]
    return f"VIOLATION: {bad}" if bad else "ran"


def fuzz(cases: int, seed: int = 0, p_bad: float = P_BAD) -> Counter:
    """Generate and check ``cases`` tables; counts per class.

    Parameters
    ----------
    cases : int
        Number of tables.
    seed : int
        Seed of the generator.
    p_bad : float
        Probability that a present field is drawn wrong.

    Returns
    -------
    collections.Counter
        Class → count (see :func:`check_case`).
    """
    g = Generator(seed, p_bad)
    out: Counter = Counter()
    for _ in range(cases):
        out[check_case(g.scenario())] += 1
    return out


assert is_dataclass(specs.Scenario)
