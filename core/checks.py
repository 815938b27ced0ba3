"""Value checks, the one way to say a number is out of range: the config file, the command line
and constructors use the same checks and say the same words (`0 is not valid, expected ...`)."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from typing import Any

Check = Callable[[Any], str | None]
"""A value check: None when fine, else what was expected (`a number greater than 0`)."""


def positive(v: Any) -> str | None:
    return None if 0 < v < math.inf else "a number greater than 0"


def non_negative(v: Any) -> str | None:
    return None if 0 <= v < math.inf else "a number of 0 or more"


def at_least_one(v: Any) -> str | None:
    return None if v >= 1 else "an integer of 1 or more"


def percent(v: Any) -> str | None:
    return None if 0 <= v <= 100 else "a percentage from 0 to 100"


def fraction(v: Any) -> str | None:
    return None if 0 < v <= 1 else "a fraction in (0, 1]"


def open_fraction(v: Any) -> str | None:
    return None if 0 < v < 1 else "a fraction in (0, 1)"


def pair_positive(v: tuple[float, float]) -> str | None:
    return (
        None
        if positive(v[0]) is None and positive(v[1]) is None
        else ("two numbers greater than 0 (width, height)")
    )


def show(value: Any) -> str:
    """A value as it looks in TOML, for messages."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        # JSON's escapes are TOML's: control characters never break the one-line message.
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, list | tuple):
        text = "[" + ", ".join(show(v) for v in value) + "]"
        return text if len(text) <= 60 else text[:57] + "...]"
    return str(value)


def refusal(value: Any, expected: str) -> str:
    """The one sentence for a refused value: `0 is not valid, expected a number greater than 0`."""
    return f"{show(value)} is not valid, expected {expected}"


def require(name: str, value: Any, check: Check, error: type[Exception] = ValueError) -> None:
    """Raise `error("name: <refusal>")` unless `value` passes `check`: for constructors and
    functions that take a setting from code rather than from the config file."""
    problem = check(value)
    if problem:
        raise error(f"{name}: {refusal(value, problem)}")
