"""core.checks: the one way a number is refused, in the same words everywhere it is used."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from core.checks import (
    at_least_one,
    fraction,
    non_negative,
    open_fraction,
    pair_positive,
    positive,
    require,
)
from core.clock import ScaledClock
from core.config import load_config
from core.errors import ConfigError, InputError


@pytest.mark.parametrize("bad", [0, -1, -0.5, math.nan, math.inf, -math.inf])
def test_positive_refuses_zero_negatives_and_non_numbers(bad: float) -> None:
    assert positive(bad) == "a number greater than 0"


@pytest.mark.parametrize("good", [1e-9, 1, 2.5, 10**20])
def test_positive_takes_every_finite_number_above_zero(good: float) -> None:
    assert positive(good) is None


def test_the_range_checks_draw_their_lines_where_they_say() -> None:
    assert non_negative(0) is None and non_negative(-1e-9) == "a number of 0 or more"
    assert at_least_one(1) is None and at_least_one(0) == "an integer of 1 or more"
    assert fraction(1) is None and fraction(0) == "a fraction in (0, 1]"
    assert open_fraction(0.5) is None
    assert open_fraction(1) == open_fraction(0) == "a fraction in (0, 1)"
    assert pair_positive((1.0, 2.0)) is None
    assert pair_positive((1.0, 0.0)) == "two numbers greater than 0 (width, height)"


def test_require_names_the_setting_and_raises_the_error_asked_for() -> None:
    require("speed", 3.0, positive)  # fine: nothing raised
    with pytest.raises(
        ValueError, match=r"^speed: 0 is not valid, expected a number greater than 0$"
    ):
        require("speed", 0, positive)
    with pytest.raises(InputError, match=r"^field_mm: \[1, 0\] is not valid, expected two numbers"):
        require("field_mm", (1, 0), pair_positive, InputError)


def test_a_clock_and_the_config_file_refuse_zero_in_the_same_words(tmp_path: Path) -> None:
    with pytest.raises(ValueError) as clock_error:
        ScaledClock(0)
    path = tmp_path / "fw.toml"
    path.write_text(
        '[field]\ncamera = "sim"\n[robot]\nport = "sim"\nspeed_mm_s = 0\n'
        '[network]\nport = "sim"\n[[sensors]]\nsubfield = "S1"\nnode = "0013A20041A70001"\n'
    )
    with pytest.raises(ConfigError) as config_error:
        load_config(path)
    expected = "0 is not valid, expected a number greater than 0"
    assert str(clock_error.value) == f"speed: {expected}"
    assert str(config_error.value) == f"{path}: robot.speed_mm_s: {expected}"
