"""Argument checks shared by the learners: a ``ValueError`` that names the parameter, the
accepted range and the value given."""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np
from stable_baselines3.common.type_aliases import TrainFrequencyUnit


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


def as_count(name: str, value: Any, low: int = 1) -> int:
    """``value`` as an ``int`` if it is an integer ``>= low``, a whole float included (YAML
    reads ``1.5e5`` as one); else the ``ValueError`` of :func:`check_number`."""
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    check_number(name, value, low, integer=True)
    return int(value)


def check_train_freq(train_freq: Any) -> None:
    """Raise ``ValueError`` unless ``train_freq`` is an integer >= 1 or a ``(frequency >= 1,
    "step" | "episode")`` tuple (such as SB3's ``TrainFreq``), the frequency a Python ``int``
    as SB3 requires."""
    pair = train_freq if isinstance(train_freq, tuple) else (train_freq, "step")
    ok = len(pair) == 2 and type(pair[0]) is int and pair[0] >= 1
    if ok:
        try:
            TrainFrequencyUnit(pair[1])
        except (ValueError, TypeError):
            ok = False
    if not ok:
        raise ValueError(
            'train_freq must be a Python int >= 1 or a (frequency >= 1, "step" | "episode") '
            f"tuple, got {train_freq!r}"
        )
