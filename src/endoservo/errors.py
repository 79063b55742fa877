"""Errors raised for user mistakes, and small validators that produce them.

Every validator names the parameter, the offending value and what is valid, so that a
bad input never surfaces as a traceback from deep inside NumPy, MuJoCo or torch.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable
from typing import Any

import numpy as np


class EndoservoError(ValueError):
    """A user-facing error: bad input, a bad file or a bad configuration."""


#: Types that ``float()`` converts but that are never a number in a config: "0.5", true.
NOT_NUMBERS: tuple[type, ...] = (str, bytes, bool, np.bool_)


def check_finite(name: str, value: float) -> float:
    """Return ``value`` as float if it is a finite number, else raise.

    Parameters
    ----------
    name
        The parameter's name, used in the message.
    value
        The value to check.
    """
    # float() would take "0.5" and True: a config file's string or boolean is a mistake
    # that must not pass as a number (or pass here and fail later in the arithmetic).
    if isinstance(value, NOT_NUMBERS):
        raise EndoservoError(f"{name}={value!r} is not a number; expected a finite float")
    try:
        x = float(value)
    except OverflowError:  # an int too large for a float (10**400 from a JSON file)
        raise EndoservoError(f"{name}={value!r} is not finite; expected a finite float") from None
    except (TypeError, ValueError):
        raise EndoservoError(f"{name}={value!r} is not a number; expected a finite float") from None
    if not math.isfinite(x):
        raise EndoservoError(f"{name}={value!r} is not finite; expected a finite float")
    return x


def as_float_array(name: str, value: Any, expected: str = "numbers") -> np.ndarray:
    """``value`` as a float64 array; a value NumPy cannot convert is named, not raised on.

    ``expected`` says what was wanted, for the message (``"degrees"``). As in
    :func:`check_finite`, strings and booleans are refused, although NumPy would read
    ``"30"`` as 30 and ``True`` as 1.
    """
    if isinstance(value, np.ndarray) and value.dtype.kind in "fiu":
        return value.astype(np.float64, copy=False)  # the fast path of the 1 kHz loop

    def error() -> EndoservoError:  # built only when raised: the repr of a big array is slow
        return EndoservoError(
            f"{name}={value!r} is not a number or an array of numbers; expected {expected}"
        )

    if isinstance(value, np.ndarray) and value.dtype.kind != "O":
        raise error()  # strings, booleans, complex, datetimes...
    try:
        items = np.asarray(value, dtype=object).ravel()
        if any(v is None or isinstance(v, NOT_NUMBERS) for v in items):
            raise error()  # NumPy reads None as NaN, "30" as 30 and True as 1
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):  # not numbers, or a ragged nesting
        raise error() from None


def check_positive(
    name: str, value: float, *, allow_zero: bool = False, high: float | None = None
) -> float:
    """Return ``value`` if it is finite and > 0 (or >= 0 with ``allow_zero``) and at most
    ``high`` (when given), else raise."""
    x = check_finite(name, value)
    if x < 0 or (x == 0 and not allow_zero) or (high is not None and x > high):
        valid = ">= 0" if allow_zero else "> 0"
        if high is not None:
            valid += f" and <= {high:g}"
        raise EndoservoError(f"{name}={value!r} is out of range; valid: a finite value {valid}")
    return x


def check_range(name: str, value: float, low: float, high: float, unit: str = "") -> float:
    """Return ``value`` if it is finite and within ``[low, high]``, else raise."""
    x = check_finite(name, value)
    if not low <= x <= high:
        raise EndoservoError(
            f"{name}={value!r}{unit} is out of range; valid: {low:g}{unit} to {high:g}{unit}"
        )
    return x


def check_int(name: str, value: int, low: int, high: int | None = None) -> int:
    """Return ``value`` as int if it is an integer within ``[low, high]``, else raise.

    Only integer types pass (``int`` and NumPy integers, not ``bool``): a float such as
    ``24.0`` from a JSON file is refused rather than converted, because the frozen
    configs that call this keep the value they were given, and a float would reach
    NumPy's shape and ``range`` arguments as one.
    """
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
        raise EndoservoError(
            f"{name}={value!r} is not an integer; valid: a whole number without a decimal point"
        )
    v = int(value)
    if v < low or (high is not None and v > high):
        valid = f">= {low}" if high is None else f"{low} to {high}"
        raise EndoservoError(f"{name}={value!r} is out of range; valid: an integer {valid}")
    return v


def plain_numbers(config: Any) -> None:
    """Replace each NumPy scalar field of the frozen dataclass ``config`` by the Python
    number it holds (after its checks, which accept both).

    A config keeps the values it was given; ``np.int64(16)`` would then fail in
    ``json.dumps`` when its database, checkpoint or model is written (after the work),
    and hash differently from ``16`` in a cache key.
    """
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if isinstance(value, np.generic):
            object.__setattr__(config, f.name, value.item())


def check_choice(name: str, value: str, choices: Iterable[str]) -> str:
    """Return ``value`` if it is one of ``choices``, else raise."""
    options = list(choices)
    if value not in options:
        raise EndoservoError(f"{name}={value!r} is unknown; valid: {', '.join(options)}")
    return value


def check_fields(where: str, data: Any, cls: type) -> dict[str, Any]:
    """Return ``data`` if it is a dict whose keys are all fields of dataclass ``cls``.

    ``where`` names the object in the message (``"plant config 'motor'"``).
    """
    if not isinstance(data, dict):
        raise EndoservoError(f"{where} must be a JSON object, got {type(data).__name__}")
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise EndoservoError(f"{where} has unknown keys {unknown}; valid: {', '.join(names)}")
    return data
