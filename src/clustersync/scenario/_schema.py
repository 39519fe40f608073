"""The schema kit of scenario files (internal): the error type with its field path, the field
checkers (numbers in a range, choices, arrays …) and the dataclass builder every section uses.
"""

from __future__ import annotations

import difflib
import math
import re
import reprlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import MISSING, dataclass, field, fields
from functools import partial
from numbers import Integral, Real
from typing import Any

from ..errors import ClusterSyncError

_FORMATS = ("png", "svg", "pdf")

_NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+=-]{0,119}")


def _join(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix and name else prefix or name


class ScenarioError(ClusterSyncError):
    """An invalid scenario: a one-line message naming the field, the value and the range.

    The message is ``"<field>: <detail> (in <source>)"``, e.g. ``"controller.k: expected a
    number > 0, got -1.0 (in s1.toml)"``; a CLI prints it as is, without a traceback.
    Errors raised while a spec dataclass is constructed directly name the field relative to
    it (``k``); :func:`scenario_from_dict`, :class:`Scenario` and the spec methods name it
    from the top of the scenario (``controller.k``).

    Parameters
    ----------
    detail : str
        What is wrong and what is allowed (whitespace is collapsed to keep one line).
    field : str
        Dotted path of the offending field, e.g. ``"disturbances.0.time"``; empty when the
        error concerns the whole input (a TOML syntax error, a missing file).
    source : str
        Where the input came from (a file name); empty for none.

    Attributes
    ----------
    detail, field, source : str
        As given.
    """

    def __init__(self, detail: str, field: str = "", source: str = "") -> None:
        self.detail = " ".join(str(detail).split())
        self.field = field
        self.source = source
        message = f"{field}: {self.detail}" if field else self.detail
        super().__init__(f"{message} (in {source})" if source else message)

    def within(self, prefix: str) -> ScenarioError:
        """Return the same error with ``prefix`` put in front of its field path.

        Parameters
        ----------
        prefix : str
            Dotted path of the enclosing table, e.g. ``"controller"``.

        Returns
        -------
        ScenarioError
        """
        return ScenarioError(self.detail, _join(prefix, self.field), self.source)

    def located(self, source: str) -> ScenarioError:
        """Return the same error naming ``source`` (a file name) as its origin.

        Parameters
        ----------
        source : str
            File name or description of the input.

        Returns
        -------
        ScenarioError
        """
        return ScenarioError(self.detail, self.field, source)


@contextmanager
def _at(prefix: str) -> Iterator[None]:
    """Prefix the field path of any ScenarioError raised inside the block."""
    try:
        yield
    except ScenarioError as exc:
        raise exc.within(prefix) from None


@contextmanager
def _translated(prefix: str) -> Iterator[None]:
    """Turn another ClusterSyncError ("name: detail") into a ScenarioError under ``prefix``."""
    try:
        yield
    except ScenarioError:
        raise
    except ClusterSyncError as exc:
        name, sep, detail = str(exc).partition(": ")
        if sep and name.isidentifier():
            raise ScenarioError(detail, _join(prefix, name)) from None
        raise ScenarioError(str(exc), prefix) from None


_REPR = reprlib.Repr()

_REPR.maxlevel, _REPR.maxstring, _REPR.maxother = 3, 60, 60


def _describe(value: Any) -> str:
    # reprlib: a value nested 500 deep or 10 MB long must not blow up the error message
    return f"{_REPR.repr(value)} ({type(value).__name__})"


def _suggest(word: object, options: Sequence[str]) -> str:
    close = difflib.get_close_matches(str(word), list(options), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _listing(options: Sequence[str]) -> str:
    return ", ".join(repr(o) for o in options)


@dataclass(frozen=True)
class _Range:
    """Interval of allowed values; ``str`` gives the wording used in messages."""

    lo: float = -math.inf
    hi: float = math.inf
    lo_open: bool = False
    hi_open: bool = False

    def __contains__(self, x: float) -> bool:
        above = x > self.lo if self.lo_open else x >= self.lo
        below = x < self.hi if self.hi_open else x <= self.hi
        return above and below

    def __str__(self) -> str:
        lo_inf, hi_inf = math.isinf(self.lo), math.isinf(self.hi)
        if lo_inf and hi_inf:
            return ""
        if hi_inf:
            return f"{'>' if self.lo_open else '>='} {self.lo:g}"
        if lo_inf:
            return f"{'<' if self.hi_open else '<='} {self.hi:g}"
        return (f"in {'(' if self.lo_open else '['}{self.lo:g}, {self.hi:g}"
                f"{')' if self.hi_open else ']'}")


_ANY = _Range()

_POSITIVE = _Range(0.0, lo_open=True)

_NONNEGATIVE = _Range(0.0)


def _want(what: str, rng: _Range) -> str:
    return f"{what} {rng}" if str(rng) else what


def _number(value: Any, rng: _Range = _ANY) -> float:
    """A finite real number (not a bool) inside ``rng``, as float."""
    if isinstance(value, bool) or not isinstance(value, Real):
        raise ScenarioError(f"expected {_want('a number', rng)}, got {_describe(value)}")
    try:
        x = float(value)
    except OverflowError:  # an integer beyond float range
        x = math.inf if value > 0 else -math.inf
    if not math.isfinite(x):
        raise ScenarioError(f"expected {_want('a finite number', rng)}, got {x!r}")
    if x not in rng:
        raise ScenarioError(f"expected {_want('a number', rng)}, got {value!r}")
    return x


def _integer(value: Any, rng: _Range = _ANY) -> int:
    """An integer (not a bool, not a float) inside ``rng``."""
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise ScenarioError(f"expected {_want('an integer', rng)}, got {_describe(value)}")
    if value not in rng:
        raise ScenarioError(f"expected {_want('an integer', rng)}, got {value!r}")
    return int(value)


def _boolean(value: Any) -> bool:
    """true or false."""
    if not isinstance(value, bool):
        raise ScenarioError(f"expected true or false, got {_describe(value)}")
    return value


def _string(value: Any) -> str:
    """Any string."""
    if not isinstance(value, str):
        raise ScenarioError(f"expected a string, got {_describe(value)}")
    return value


def _choice(value: Any, options: Sequence[str]) -> str:
    """One of ``options`` (exact spelling)."""
    if not isinstance(value, str) or value not in options:
        hint = _suggest(value, options) if isinstance(value, str) else ""
        raise ScenarioError(f"expected one of {_listing(options)}, got {_describe(value)}"
                            f"{hint}")
    return value


def _name(value: Any) -> str:
    """A scenario name usable as a file or folder name."""
    if not isinstance(value, str) or not _NAME_RE.fullmatch(value):
        raise ScenarioError("expected a name of at most 120 letters, digits, '_', '.', '-', "
                            "'+' and '=' starting with a letter or digit (it names output "
                            f"folders), got {_describe(value)}")
    return value


def _sequence(value: Any, what: str) -> list:
    if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, Sequence):
        raise ScenarioError(f"expected {what}, got {_describe(value)}")
    return list(value)


def _numbers(value: Any, rng: _Range = _ANY, size: int | None = None,
             what: str | None = None) -> tuple[float, ...]:
    """An array of numbers inside ``rng`` (of exactly ``size`` items if given)."""
    what = what or (f"an array of {size} numbers" if size else "an array of numbers")
    items = _sequence(value, what)
    if (size is not None and len(items) != size) or not items:
        raise ScenarioError(f"expected {what}, got {value!r}")
    out = []
    for i, item in enumerate(items):
        with _at(str(i)):
            out.append(_number(item, rng))
    return tuple(out)


def _number_or_numbers(value: Any, rng: _Range) -> float | tuple[float, ...]:
    """A number, or a non-empty array of numbers, inside ``rng``."""
    if isinstance(value, Sequence) and not isinstance(value, str):
        return _numbers(value, rng, what=_want("an array of numbers", rng))
    return _number(value, rng)


def _triples(value: Any, what: str) -> tuple[tuple[float, ...], ...]:
    """An array of arrays of 3 numbers, e.g. poses [[x, y, heading], ...]."""
    items = _sequence(value, f"an array of {what}")
    out = []
    for i, item in enumerate(items):
        with _at(str(i)):
            out.append(_numbers(item, size=3, what=what))
    return tuple(out)


def _maybe(value: Any, check: Callable[[Any], Any]) -> Any:
    return None if value is None else check(value)


def _optional(check: Callable[[Any], Any]) -> Callable[[Any], Any]:
    # a partial, not a lambda: the schema stays inspectable (the fuzz tests walk it)
    return partial(_maybe, check=check)


def _formats(value: Any) -> tuple[str, ...]:
    """A subset of png, svg, pdf without repeats."""
    items = _sequence(value, f"an array of formats from {_listing(_FORMATS)}")
    out = []
    for i, item in enumerate(items):
        with _at(str(i)):
            fmt = _choice(item, _FORMATS)
            if fmt in out:
                raise ScenarioError(f"format {fmt!r} listed twice")
            out.append(fmt)
    return tuple(out)


def _check_fields(obj: Any) -> None:
    """Run every field's checker (``metadata["check"]``) and store the normalised value."""
    for f in fields(obj):
        check = f.metadata.get("check")
        if check is not None:
            with _at(f.name):
                object.__setattr__(obj, f.name, check(getattr(obj, f.name)))


def _build(cls: type, value: Any, ignore: tuple[str, ...] = ()) -> Any:
    """Build dataclass ``cls`` from a table (unknown or missing keys named), or pass an
    instance through. Keys in ``ignore`` are allowed and dropped."""
    if isinstance(value, cls):
        return value
    if not isinstance(value, Mapping):
        raise ScenarioError(f"expected a table, got {_describe(value)}")
    allowed = [*ignore, *(f.name for f in fields(cls))]
    for key in value:
        if key not in allowed:
            raise ScenarioError(f"unknown key{_suggest(key, allowed)}; allowed: "
                                f"{', '.join(allowed)}", str(key))
    for f in fields(cls):
        if f.default is MISSING and f.default_factory is MISSING and f.name not in value:
            kind = getattr(cls, "kind", None)
            noun = getattr(cls, "_noun", "disturbance")
            raise ScenarioError("required" + (f" for a {kind!r} {noun}" if kind else ""),
                                f.name)
    return cls(**{k: v for k, v in value.items() if k not in ignore})


def _table(cls: type) -> dict[str, Any]:
    return {"check": partial(_build, cls)}


def _field(default: Any = MISSING, check: Callable[[Any], Any] | None = None,
           **metadata: Any) -> Any:
    return field(default=default, metadata={"check": check, **metadata})


def _num(default: Any = MISSING, rng: _Range = _ANY) -> Any:
    return _field(default, partial(_number, rng=rng))


def _flag(default: bool) -> Any:
    return _field(default, _boolean)


class _Spec:
    """Mixin: validate the fields (their checkers), then the cross-field rules."""

    def __post_init__(self) -> None:
        _check_fields(self)
        self._check()

    def _check(self) -> None:
        """Cross-field rules inside this table (after every field passed)."""


def _topic(value: Any) -> str:
    """A ROS 2 topic name: letters, digits, ``_`` and ``/`` separators, no empty tokens."""
    text = _string(value)
    toks = text.strip("/").split("/")
    if not text or not all(t and (t[0].isalpha() or t[0] == "_") and
                           all(c.isalnum() or c == "_" for c in t) for t in toks):
        raise ScenarioError(f"expected a ROS 2 name (tokens of letters, digits and '_' "
                            f"separated by '/'), got {text!r}")
    return text


def _namespaces(value: Any) -> tuple[str, ...]:
    items = _sequence(value, "an array of namespaces, one per robot")
    out = []
    for i, item in enumerate(items):
        with _at(str(i)):
            out.append(_topic(item).strip("/"))
    if len(set(out)) != len(out):
        raise ScenarioError(f"expected distinct namespaces, got {out}")
    return tuple(out)
