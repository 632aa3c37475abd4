"""The value rules a config schema is made of. A rule's :meth:`Rule.check` returns ``None`` for an accepted value
and otherwise what is allowed (``"must be an integer > 0"``), which :func:`blockrl.config.validate` puts after
``key=value:``. Values arrive as Hydra parsed them (``rl.batch_size=abc`` is the string ``"abc"``), so every rule
checks the type as well as the range; ``True`` is never accepted as an integer.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any


def show(value: Any) -> str:
    """A value as the user would type it on the command line."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, str):
        return value if value else "''"
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(show(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ",".join(f"{k}:{show(v)}" for k, v in value.items()) + "}"
    return str(value)


def _num(v: Any) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


class Rule:
    """What one config value may be: :meth:`accepts` says yes or no, :meth:`describe` says what is allowed."""

    def accepts(self, value: Any) -> bool:  # pragma: no cover - every rule overrides it
        raise NotImplementedError

    def describe(self) -> str:  # pragma: no cover - every rule overrides it
        raise NotImplementedError

    def check(self, value: Any) -> str | None:
        """``None`` when ``value`` is accepted, else ``"must be <what is allowed>"``."""
        return None if self.accepts(value) else f"must be {self.describe()}"


def _is_int(v: Any) -> bool:
    """An int, or a whole float as a user types it (``frames=1e5``: the tools cast with ``int``)."""
    if isinstance(v, float):
        return math.isfinite(v) and v.is_integer()
    return isinstance(v, int) and not isinstance(v, bool)


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


@dataclass(frozen=True)
class Int(Rule):
    """An integer in ``[min, max]`` (either end open when ``None``)."""
    min: int | None = None
    max: int | None = None

    def accepts(self, value):
        return _is_int(value) and (self.min is None or value >= self.min) and (self.max is None or value <= self.max)

    def describe(self):
        if self.min is not None and self.max is not None:
            return f"an integer in {self.min}..{self.max}"
        if self.min is not None:
            return "an integer > 0" if self.min == 1 else f"an integer >= {self.min}"
        return f"an integer <= {self.max}" if self.max is not None else "an integer"


@dataclass(frozen=True)
class Float(Rule):
    """A finite number (an integer is accepted) within the given bounds; ``gt``/``lt`` are strict."""
    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None

    def accepts(self, value):
        return (_is_num(value) and (self.ge is None or value >= self.ge) and (self.gt is None or value > self.gt)
                and (self.le is None or value <= self.le) and (self.lt is None or value < self.lt))

    def describe(self):
        lo = f"[{_num(self.ge)}" if self.ge is not None else (f"({_num(self.gt)}" if self.gt is not None else None)
        hi = f"{_num(self.le)}]" if self.le is not None else (f"{_num(self.lt)})" if self.lt is not None else None)
        if lo and hi:
            return f"a number in {lo}, {hi}"
        if lo:
            return f"a number {'>=' if self.ge is not None else '>'} {lo[1:]}"
        if hi:
            return f"a number {'<=' if self.le is not None else '<'} {hi[:-1]}"
        return "a number"


class Bool(Rule):
    def accepts(self, value):
        return isinstance(value, bool)

    def describe(self):
        return "true or false"


class Choice(Rule):
    """One of the listed values (of the same type: ``1`` does not match ``"1"``)."""

    def __init__(self, *values):
        self.values = tuple(values)

    def accepts(self, value):
        return any(type(value) is type(v) and value == v for v in self.values)

    def describe(self):
        return f"one of {', '.join(show(v) for v in self.values)}"


class Str(Rule):
    """A non-empty string (a name, a folder that the tool will create)."""

    def accepts(self, value):
        return isinstance(value, str) and bool(value.strip())

    def describe(self):
        return "a non-empty string"


@dataclass(frozen=True)
class ExistingPath(Rule):
    """A path that exists now (an input): ``kind`` ``file``, ``dir`` or ``any``; ``also`` lists accepted words."""
    kind: str = "any"
    also: tuple = ()

    def accepts(self, value):
        if isinstance(value, str) and value in self.also:
            return True
        if not isinstance(value, str) or not value.strip():
            return False
        p = Path(value).expanduser()
        return {"file": p.is_file, "dir": p.is_dir, "any": p.exists}[self.kind]()

    def describe(self):
        what = {"file": "an existing file", "dir": "an existing folder", "any": "an existing file or folder"}
        return what[self.kind] + "".join(f" or {a}" for a in self.also)

    def check(self, value):
        msg = super().check(value)
        if msg and isinstance(value, str) and value.strip() and not Path(value).expanduser().exists():
            msg += " (not found)"
        return msg


@dataclass(frozen=True)
class Optional(Rule):
    """``null`` or what ``rule`` accepts."""
    rule: Rule

    def accepts(self, value):
        return value is None or self.rule.accepts(value)

    def describe(self):
        return f"null or {self.rule.describe()}"


@dataclass(frozen=True)
class ListOf(Rule):
    """A list whose items ``item`` accepts, of exactly ``length`` items or at least ``min_len``."""
    item: Rule
    min_len: int = 0
    length: int | None = None

    def accepts(self, value):
        if not isinstance(value, (list, tuple)) or len(value) < self.min_len:
            return False
        if self.length is not None and len(value) != self.length:
            return False
        return all(self.item.accepts(v) for v in value)

    def describe(self):
        size = f"a list of {self.length}" if self.length is not None else (
            "a non-empty list" if self.min_len else "a list")
        return f"{size}, each {self.item.describe()}"


@dataclass(frozen=True)
class PerObjects(Rule):
    """One value, or a list with one value per object count (1, 2, 3, ... objects), each accepted by ``rule``."""
    rule: Rule

    def accepts(self, value):
        values = value if isinstance(value, (list, tuple)) else [value]
        return bool(values) and all(self.rule.accepts(v) for v in values)

    def describe(self):
        return f"{self.rule.describe()} (or a list of them, one per object count)"


@dataclass(frozen=True)
class Interval(Rule):
    """``[low, high]`` with low <= high, both accepted by ``bound``."""
    bound: Rule = Float()

    def accepts(self, value):
        return (isinstance(value, (list, tuple)) and len(value) == 2 and all(self.bound.accepts(v) for v in value)
                and value[0] <= value[1])

    def describe(self):
        return f"[low,high] with low <= high, each {self.bound.describe()}"


@dataclass(frozen=True)
class Pattern(Rule):
    """A string matching ``regex``; ``text`` says in words what is allowed."""
    regex: str
    text: str

    def accepts(self, value):
        return isinstance(value, str) and re.fullmatch(self.regex, value) is not None

    def describe(self):
        return self.text


class Mapping(Rule):
    """A mapping (a config section), where replacing the section by a scalar would break the tool."""

    def accepts(self, value):
        return isinstance(value, dict)

    def describe(self):
        return "a section of settings (key: value)"


class AnyOf(Rule):
    """What any of ``rules`` accepts."""

    def __init__(self, *rules: Rule):
        self.rules = rules

    def accepts(self, value):
        return any(r.accepts(value) for r in self.rules)

    def describe(self):
        return " or ".join(r.describe() for r in self.rules)


DEVICE = Pattern(r"auto|cpu|cuda(:\d+)?", "auto, cpu, cuda or cuda:N")
