"""Scenario files: dict and TOML conversion, the shipped scenarios and the default one."""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import fields, is_dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from ._schema import ScenarioError, _build, _suggest
from .disturbances import KickSpec
from .specs import Scenario

_SCENARIO_DIR = "scenarios"


def toml_loads(text: str, source: str) -> dict[str, Any]:
    """Parse TOML text, turning every parser failure into a one-line :class:`ScenarioError`.

    Parameters
    ----------
    text : str
        TOML document.
    source : str
        Where it came from, for the message.

    Returns
    -------
    dict
    """
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"invalid TOML: {exc}", source=source) from None
    except RecursionError:  # tomllib recurses once per nesting level of arrays and tables
        raise ScenarioError("invalid TOML: arrays or inline tables nested too deeply for the "
                            "parser (a scenario needs at most 3 levels)", source=source) from None


def scenario_from_dict(data: Mapping[str, Any], source: str = "<dict>") -> Scenario:
    """Validate a scenario given as a (TOML-shaped) mapping.

    Parameters
    ----------
    data : mapping
        Top-level keys name, description, duration (s), seed, robots, trajectory,
        controller, sensing, actuation, disturbances (array of tables with ``type``),
        outputs; any may be missing (defaults of :class:`Scenario`).
    source : str
        Origin named in error messages (``" (in <source>)"``); ``"<dict>"`` adds nothing.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        Unknown key, wrong type, out-of-range or non-finite value, missing required key,
        inconsistent fields; the one-line message names the dotted field path.
    """
    try:
        return _build(Scenario, data)
    except ScenarioError as exc:
        raise exc.located("" if source == "<dict>" else source) from None


def _plain(value: Any) -> Any:
    """Dataclasses → dicts (None omitted; a field's ``null`` word written instead), tuples
    → lists, disturbances get their ``type``."""
    if is_dataclass(value):
        names = {f.name for f in fields(value)}
        kind = None if "kind" in names else getattr(type(value), "kind", None)
        out: dict[str, Any] = {"type": kind} if kind else {}
        for f in fields(value):
            v = getattr(value, f.name)
            v = f.metadata.get("null") if v is None else v
            if v is not None:
                out[f.name] = _plain(v)
        return out
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    return value


def scenario_to_dict(s: Scenario) -> dict[str, Any]:
    """The TOML-shaped dict form of a scenario (the inverse of :func:`scenario_from_dict`).

    Parameters
    ----------
    s : Scenario
        The scenario.

    Returns
    -------
    dict
        Every field, nested tables as dicts, arrays as lists, disturbances as a list of
        tables with ``type``; None values omitted (``trajectory.preset = None`` is written
        ``"none"``), headings in radians. ``scenario_from_dict(scenario_to_dict(s)) == s``.
    """
    return _plain(s)


def dump_scenario(s: Scenario) -> str:
    """Write a scenario as TOML text.

    Parameters
    ----------
    s : Scenario
        The scenario.

    Returns
    -------
    str
        TOML text with every field (SI units, radians) that loads back to an equal scenario:
        ``scenario_from_dict(tomllib.loads(dump_scenario(s))) == s``.
    """
    import tomli_w  # only needed for writing

    return (f"# clustersync scenario {s.name!r}: SI units, radians\n"
            + tomli_w.dumps(scenario_to_dict(s)))


def _shipped() -> dict[str, Any]:
    """Shipped scenario files by stem."""
    folder = resources.files("clustersync").joinpath(_SCENARIO_DIR)
    return {Path(p.name).stem: p for p in folder.iterdir() if p.name.endswith(".toml")}


def _parse_toml(text: str, source: str) -> Scenario:
    return scenario_from_dict(toml_loads(text, source), source)


def load_scenario(path_or_name: str | Path) -> Scenario:
    """Load and validate a scenario file, or a shipped scenario by name.

    Parameters
    ----------
    path_or_name : str or Path
        A path to a ``.toml`` file (a Path, or a string ending in ``.toml`` or containing a
        directory separator), or the name of a shipped scenario (:func:`list_scenarios`),
        e.g. ``"paper"``, ``"s3"``, ``"far-start"``.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        No such file or shipped name (the message lists the shipped names), unreadable
        file, TOML syntax error (with line and column), or invalid content.
    """
    text = str(path_or_name)
    is_path = (isinstance(path_or_name, Path) or text.endswith(".toml") or "/" in text
               or "\\" in text)
    shipped = _shipped()
    names = ", ".join(sorted(shipped))
    if not is_path:
        if text not in shipped:
            raise ScenarioError(f"unknown scenario {text!r}{_suggest(text, list(shipped))}: "
                                f"not a shipped name and not a .toml path; shipped: {names}")
        return _parse_toml(shipped[text].read_text(encoding="utf-8"), f"{text}.toml")
    path = Path(path_or_name)
    try:
        content = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(f"no such scenario file; shipped scenarios (load by name): "
                            f"{names}", source=str(path)) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"cannot read the scenario file: {exc}", source=str(path)) \
            from None
    return _parse_toml(content, str(path))


def list_scenarios() -> list[tuple[str, str]]:
    """The shipped scenarios.

    Returns
    -------
    list of (str, str)
        (name, description) of every file in ``clustersync/scenarios/``, sorted by name.
        Each file is loaded (and so validated).
    """
    return sorted((s.name, s.description) for s in map(load_scenario, _shipped()))


def default_scenario() -> Scenario:
    """The paper experiment (also shipped as ``scenarios/paper.toml``).

    Three TurtleBot3 Burgers, the spec §3.4 gains (k = 1, μ = β = 1, μ̄ = β̄ = −0.3,
    k_q = 1.5, K = 0.3, L = 2), mode A at 50 Hz, the S1 circle for 150 s, the default start
    (:data:`DEFAULT_INITIAL_OFFSET`) and the S6 perturbation: robot 2 displaced by
    (0.15, 0.10) m at t = 60 s.

    Returns
    -------
    Scenario
    """
    return Scenario(
        name="paper",
        description="The paper experiment: three Burgers on the S1 circle with the spec §3.4 "
                    "gains; robot 2 kicked by (0.15, 0.10) m at t = 60 s",
        disturbances=(KickSpec(robot=2, time=60.0, dx=0.15, dy=0.10),),
    )
