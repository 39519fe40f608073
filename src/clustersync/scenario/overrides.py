"""The override language: ``PATH=VALUE[,VALUE...]`` on the command line, dotted-path overrides
of a scenario (:func:`with_overrides`) and shortening a run (:func:`with_duration`).
"""

from __future__ import annotations

import re
import reprlib
import tomllib
from collections.abc import Mapping
from dataclasses import replace
from typing import Any

from ._schema import ScenarioError
from .files import scenario_from_dict, scenario_to_dict
from .specs import Scenario


def _variant_name(base: str, overrides: Mapping[str, object]) -> str:
    """``base+leaf=value+…``: a name that tells the variants of one scenario apart."""
    parts = [base]
    for path, value in overrides.items():
        leaf = str(path).split(".")[-1]
        if isinstance(value, bool):
            text = str(value).lower()
        elif isinstance(value, (int, float)):
            text = f"{value:g}"
        else:
            text = str(value)
        text = re.sub(r"[^A-Za-z0-9_.=-]+", "_", text).strip("_") or "_"
        parts.append(f"{leaf}={text}")
    name = "+".join(parts)
    if len(name) > 120:  # keep it a valid folder name; the hash keeps variants apart
        import hashlib

        digest = hashlib.sha1(name.encode()).hexdigest()[:8]
        name = f"{name[:111]}+{digest}"
    return name


_PATH_RE = re.compile(r"[A-Za-z_][\w-]*(\.[\w-]+)*")


def _split_items(text: str) -> list[str]:
    """Split at commas outside brackets, braces and quotes."""
    items, depth, quote, start, i = [], 0, "", 0, 0
    while i < len(text):
        ch = text[i]
        if quote:
            if ch == "\\" and quote == '"':
                i += 1
            elif ch == quote:
                quote = ""
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            items.append(text[start:i])
            start = i + 1
        i += 1
    items.append(text[start:])
    return [item.strip() for item in items]


def _parse_value(item: str, path: str) -> object:
    try:
        return tomllib.loads(f"v = {item}")["v"]
    except RecursionError:
        raise ScenarioError(f"cannot parse {reprlib.repr(item)}: nested too deeply",
                            path) from None
    except tomllib.TOMLDecodeError as exc:
        if item and not any(ch in item for ch in "\"'[]{}=#\n"):
            return item  # a bare word: a string
        reason = "empty value" if not item else f"not a TOML value ({exc})"
        raise ScenarioError(f"cannot parse {item!r}: {reason}", path) from None


def parse_override(text: str) -> tuple[str, list[object]]:
    """Parse a command-line override ``PATH=VALUE[,VALUE...]``.

    Parameters
    ----------
    text : str
        E.g. ``"controller.mu_bar=0,-0.3"``, ``"trajectory.preset=S3"``,
        ``"controller.K=[0.3,0.3,0.3,0.3,0.3,0.3]"``. Each comma-separated item (commas
        inside brackets or quotes do not split) is a TOML value (number, true/false, quoted
        string, array, inline table); a bare word that is not TOML is taken as a string.

    Returns
    -------
    (str, list)
        The dotted path and the parsed values (several values = a sweep), e.g.
        ``("controller.mu_bar", [0, -0.3])``.

    Raises
    ------
    ScenarioError
        No ``=``, a malformed path, or an item that is neither TOML nor a bare word.
    """
    path, sep, values = text.partition("=")
    path = path.strip()
    if not sep or not _PATH_RE.fullmatch(path):
        raise ScenarioError(f"override {text!r}: expected PATH=VALUE[,VALUE...] with a dotted "
                            "path, e.g. controller.mu_bar=0,-0.3")
    return path, [_parse_value(item, path) for item in _split_items(values)]


def _set_path(data: dict[str, Any], path: str, value: object) -> None:
    """Set (or, for None, remove) the value at a dotted path in the dict form."""
    parts = path.split(".")
    if not all(parts):
        raise ScenarioError("expected a dotted path like controller.k", path)
    node: Any = data
    for depth, part in enumerate(parts):
        here = ".".join(parts[:depth])
        last = depth == len(parts) - 1
        if isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                raise ScenarioError(f"expected a 0-based index into {here} (length "
                                    f"{len(node)}), got {part!r}", path)
            key: Any = int(part)
        elif isinstance(node, dict):
            key = part
        else:
            raise ScenarioError(f"{here} is a value, not a table", path)
        if not last:
            if isinstance(node, dict) and key not in node:
                node[key] = {}
            node = node[key]
        elif value is None and isinstance(node, dict):
            node.pop(key, None)
        else:
            node[key] = value


def with_duration(s: Scenario, duration: float) -> Scenario:
    """The scenario run for ``duration`` seconds, without the disturbances and formation
    morphs that no longer fit (those that would start at or after the new end).

    Parameters
    ----------
    s : Scenario
    duration : float
        New simulated time (s).

    Returns
    -------
    Scenario
    """
    keep = tuple(d for d in s.disturbances
                 if max(getattr(d, "time", 0.0), getattr(d, "end", 0.0)) <= duration)
    morph = tuple(m for m in s.formation.morph if m.at < duration)
    return replace(s, duration=float(duration), disturbances=keep,
                   formation=replace(s.formation, morph=morph))


def with_overrides(s: Scenario, overrides: Mapping[str, object]) -> Scenario:
    """Apply dotted-path overrides to a scenario and validate the result.

    Parameters
    ----------
    s : Scenario
        The base scenario.
    overrides : mapping of str to object
        Dotted path (as in the TOML, list entries by 0-based index) → new value in the
        dict form, e.g. ``{"controller.mu_bar": -0.3, "duration": 60,
        "trajectory.preset": "S3", "disturbances.0.time": 30}``. Missing tables on the way
        are created (``"trajectory.variables.p.offset"``); None removes the key (back to its
        default). Headings are radians unless ``robots.heading_degrees`` is set too.

    Returns
    -------
    Scenario
        Named ``<name>+<leaf>=<value>+…`` (e.g. ``s3+mu_bar=-0.3+beta_bar=-0.3``) unless
        the overrides set ``name``, so that variants of one scenario stay apart in tables
        and folders.

    Raises
    ------
    ScenarioError
        An unknown path, an index out of range, or a value the field does not accept; the
        message names the path.
    """
    data = scenario_to_dict(s)
    for path, value in overrides.items():
        _set_path(data, str(path), value)
    if overrides and "name" not in overrides:
        data["name"] = _variant_name(s.name, overrides)
    try:
        return scenario_from_dict(data)
    except ScenarioError as exc:
        near = [p for p in overrides if exc.field and (p == exc.field or
                p.startswith(exc.field + ".") or exc.field.startswith(p + "."))]
        what = f"override {near[0]} = {overrides[near[0]]!r}" if near else "overrides"
        raise exc.located(f"{what} of scenario {s.name!r}") from None
