"""The shared input checks of :mod:`endoservo.errors`: what they accept and what they say."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from endoservo.errors import (
    EndoservoError,
    as_float_array,
    check_fields,
    check_finite,
    check_int,
    check_positive,
)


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


def test_an_integer_no_float_holds_is_named_not_raised_by_float():
    """float(10**400) raises OverflowError, which escaped as a traceback without a name."""
    with pytest.raises(EndoservoError, match=r"^x=10{400} is not finite"):
        check_finite("x", 10**400)


def test_check_positive_with_an_upper_bound():
    assert check_positive("x", 5.0, high=5.0) == 5.0
    assert check_positive("x", 0.0, allow_zero=True, high=1.0) == 0.0
    with pytest.raises(
        EndoservoError, match=r"x=5.5 is out of range; valid: a finite value > 0 and <= 5$"
    ):
        check_positive("x", 5.5, high=5.0)
    with pytest.raises(EndoservoError, match=r"valid: a finite value > 0$"):
        check_positive("x", 0.0)


@pytest.mark.parametrize(
    "value", [24.0, 2.5, float("nan"), float("inf"), "3", True, np.True_, None]
)
def test_check_int_refuses_everything_but_integer_types(value):
    """A JSON 24.0 would pass a frozen config unconverted and reach NumPy as a float."""
    with pytest.raises(EndoservoError, match=r"^n=.* is not an integer; valid: a whole number"):
        check_int("n", value, 0)


def test_check_int_accepts_python_and_numpy_integers_and_checks_the_range():
    assert check_int("n", 3, 0) == 3 and type(check_int("n", np.int64(3), 0)) is int
    with pytest.raises(EndoservoError, match=r"^n=5 is out of range; valid: an integer 0 to 4$"):
        check_int("n", 5, 0, 4)


def test_a_profile_with_a_float_element_count_is_refused_at_load(tmp_path):
    from endoservo.plant.profiles import load_profile, save_profile

    path = save_profile(tmp_path / "p.json", load_profile("paper"))
    text = path.read_text()
    assert '"n_elements": 24' in text
    path.write_text(text.replace('"n_elements": 24', '"n_elements": 24.0'))
    with pytest.raises(EndoservoError, match=r"n_elements=24.0 is not an integer"):
        load_profile(path)


@pytest.mark.parametrize("fit", [5, [1, 2], "x"])
def test_a_profile_whose_fit_is_not_an_object_is_refused_at_load(tmp_path, fit):
    import json

    from endoservo.plant.profiles import load_profile

    path = tmp_path / "p.json"
    path.write_text(json.dumps({"plant": {}, "fit": fit}))
    with pytest.raises(EndoservoError, match=r"'fit' is a .*; valid: a JSON object"):
        load_profile(path)


@pytest.mark.parametrize(
    "value",
    ["30", [True, False], [["10", True]], None, [1.0, None], [[1.0, 2.0], [3.0]], 1 + 2j,
     np.array(["a"]), np.array([True])],
)  # fmt: skip
def test_as_float_array_refuses_what_numpy_would_misread(value):
    """NumPy reads "30" as 30, True as 1 and None as NaN: each is named instead."""
    with pytest.raises(EndoservoError, match=r"theta_deg=.* is not a number or an array"):
        as_float_array("theta_deg", value)


def test_as_float_array_converts_numbers():
    assert as_float_array("x", [1, 2.5]).tolist() == [1.0, 2.5]
    assert as_float_array("x", 3).dtype == np.float64 and float(as_float_array("x", 3)) == 3.0
    ints = as_float_array("x", np.array([[1, 2]], dtype=np.int32))
    assert ints.dtype == np.float64 and ints.tolist() == [[1.0, 2.0]]
    floats = np.array([0.5])
    assert as_float_array("x", floats) is floats  # no copy on the loop's fast path
    assert as_float_array("x", np.float32(2.0)) == 2.0
    mixed = np.array([1.0, 2], dtype=object)  # numbers in an object array (a pandas column)
    assert as_float_array("x", mixed).tolist() == [1.0, 2.0]


class _NoRepr(np.ndarray):
    def __repr__(self) -> str:
        raise AssertionError("the message was built for a valid array")


def test_as_float_array_builds_no_message_for_a_valid_array():
    """The plant converts its command twice per 1 kHz tick: formatting the array's repr
    on every call (for a message that is never raised) made a tick 3.5x slower."""
    value = np.array([1.0, 2.0]).view(_NoRepr)
    assert as_float_array("theta_cmd_deg", value).tolist() == [1.0, 2.0]
    assert as_float_array("theta_cmd_deg", [1.0, 2.0]).tolist() == [1.0, 2.0]
