"""The shared input checks of :mod:`endoservo.errors`: what they accept and what they say."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from endoservo.errors import EndoservoError, check_fields, check_finite


@dataclass
class _Part:
    gain: float = 1.0
    limit_deg: float = 2.0


def test_check_fields_returns_a_dict_of_known_keys() -> None:
    data = {"limit_deg": 3.0}
    assert check_fields("part", data, _Part) is data
    assert check_fields("part", {}, _Part) == {}


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ([1, 2], r"^part must be a JSON object, got list$"),
        ("gain", r"^part must be a JSON object, got str$"),
        (
            {"gain": 1, "gian": 2, "a": 0},
            r"^part has unknown keys \['a', 'gian'\]; valid: gain, limit_deg$",
        ),
    ],
)
def test_check_fields_names_what_is_wrong_and_what_is_valid(data: object, message: str) -> None:
    with pytest.raises(EndoservoError, match=message):
        check_fields("part", data, _Part)


@pytest.mark.parametrize("value", ["0.5", b"1", True, False, np.True_])
def test_strings_and_booleans_are_not_numbers(value):
    """float() would accept them; a config file's "0.5" or true must be named instead."""
    with pytest.raises(EndoservoError, match=r"x=.* is not a number"):
        check_finite("x", value)


def test_numpy_and_python_numbers_are_numbers():
    assert check_finite("x", np.float32(0.5)) == 0.5
    assert check_finite("x", np.int64(3)) == 3.0 and check_finite("x", 2) == 2.0
