"""The edge checks (autonav/validate.py) and the CLI's argument helpers (autonav/cli/common.py)."""

from __future__ import annotations

import argparse
import math

import pytest

from autonav.cli.common import arg_number, normalize_argv
from autonav.errors import SettingsError
from autonav.validate import image_size, number, range_text


def test_number_accepts_in_range_and_names_the_range() -> None:
    assert number("x", 3, 0, 5) == 3.0
    with pytest.raises(SettingsError, match=r"x must be in \(0, 5\] mm, got 0"):
        number("x", 0, 0, 5, lo_open=True, unit="mm")
    with pytest.raises(SettingsError, match="must be finite"):
        number("x", math.nan)
    with pytest.raises(SettingsError, match="must be a number, got True"):
        number("x", True)  # TOML/JSON true is not 1
    with pytest.raises(SettingsError, match="whole number"):
        number("n", 2.5, integer=True)
    assert range_text(-math.inf, 1) == "(-inf, 1]"


def test_image_size_limit() -> None:
    image_size("a.png", 4096, 4096)
    with pytest.raises(SettingsError, match="over the limit"):
        image_size("a.png", 10_000, 10_000)
    with pytest.raises(SettingsError, match="over the limit"):
        image_size("a.png", 2, 9000)  # one side too long
    with pytest.raises(SettingsError, match="empty"):
        image_size("a.png", 0, 10)


def test_arg_number_is_an_argparse_type() -> None:
    f = arg_number(0, 10, lo_open=True, unit="s")
    assert f("2.5") == 2.5
    for bad in ("0", "nan", "inf", "11", "x", ""):
        with pytest.raises(argparse.ArgumentTypeError):
            f(bad)
    assert arg_number(0, 9, integer=True)("3") == 3


def test_negative_values_join_their_option() -> None:
    assert normalize_argv(["plan", "w", "--start", "-40,0,0", "--goal", "-1.5e-3,-2,3"]) == [
        "plan",
        "w",
        "--start=-40,0,0",
        "--goal=-1.5e-3,-2,3",
    ]
    assert normalize_argv(["--seed", "-1"]) == ["--seed=-1"]
    # Left alone: values already joined, short options, a negative after a positional.
    assert normalize_argv(["--start=-4,0,0", "-h"]) == ["--start=-4,0,0", "-h"]
    assert normalize_argv(["x", "-4,0,0"]) == ["x", "-4,0,0"]
