"""Argument checks shared by the learners: a ``ValueError`` that names the parameter, the
accepted range and the value given."""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np


def is_number(value: Any, integer: bool = False) -> bool:
    """``value`` is a real number (an integer if ``integer``), not a bool."""
    kind = numbers.Integral if integer else numbers.Real
    return isinstance(value, kind) and not isinstance(value, (bool, np.bool_))


def check_number(
    name: str,
    value: Any,
    low: float,
    high: float = math.inf,
    *,
    integer: bool = False,
    low_open: bool = False,
    high_open: bool = False,
) -> None:
    """Raise ``ValueError``, naming ``name``, the accepted range and ``value``, unless ``value``
    is a number (an integer if ``integer``) from ``low`` to ``high`` (each end included unless
    open)."""
    ok = is_number(value, integer)
    ok = ok and (low < value if low_open else low <= value)
    ok = ok and (value < high if high_open else value <= high)
    if not ok:
        kind = "an integer" if integer else "a number"
        if high == math.inf:
            accepted = f"{'>' if low_open else '>='} {low:g}"
        else:
            accepted = f"in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
        raise ValueError(f"{name} must be {kind} {accepted}, got {value!r}")
