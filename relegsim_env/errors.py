"""The env package's error types, and the small argument checks that raise them.

Everything the package refuses (an action it cannot read, a bad reset option or constructor argument, a terrain
raster it cannot play on) raises a :class:`ReLeGSimError`, with a one-line message that names the bad input, so a
caller can catch all of them in one place. It is a ``ValueError``: code written against the plain ``ValueError``
the package raised before keeps working. Stepping an episode that has ended, or one never reset, raises
Gymnasium's own ``gymnasium.error.ResetNeeded`` instead, as Gymnasium's order-enforcing wrapper does.
"""

from __future__ import annotations

import math
import numbers

import numpy as np


class ReLeGSimError(ValueError):
    """An input the ReLeGSim env refuses; the message names the input and what was expected."""


class ReLeGSimTypeError(ReLeGSimError, TypeError):
    """A :class:`ReLeGSimError` for a value of the wrong type (also a ``TypeError``, for callers that catch that)."""


class ActionError(ReLeGSimError):
    """An action that is not a sentence: not of the action space's shape, or entries that are not numbers.

    Numbers that name no token (negative, too large, fractions, NaN) are not an error: the env counts the
    commands they spoil as invalid commands, as it counts any other broken command.
    """


class TerrainError(ReLeGSimError):
    """A terrain raster the env cannot play on: unreadable, of the wrong size, bad field codes, or unreachable areas."""


def integer(name: str, value: object, low: int | None = None, high: int | None = None) -> int:
    """``value`` as an ``int``, refusing anything that is not an integer (bools, floats, strings) or out of range.

    :param name: what the value is, for the message
    :param value: the value to check
    :param low: the smallest allowed value (inclusive), or ``None``
    :param high: the largest allowed value (inclusive), or ``None``
    :return: the value as a Python int
    """
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Integral):
        raise ReLeGSimTypeError(f"{name} must be an integer, got {value!r} ({type(value).__name__})")
    number = int(value)
    if (low is not None and number < low) or (high is not None and number > high):
        bounds = f"{low}..{high}" if low is not None and high is not None else f">= {low}" if low is not None else f"<= {high}"
        raise ReLeGSimError(f"{name} must be in {bounds}, got {number}")
    return number


def real(name: str, value: object, low: float = -math.inf) -> float:
    """``value`` as a finite ``float`` of at least ``low``, refusing NaN, infinities, bools and non-numbers.

    :param name: what the value is, for the message
    :param value: the value to check
    :param low: the smallest allowed value (inclusive)
    :return: the value as a Python float
    """
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real):
        raise ReLeGSimTypeError(f"{name} must be a real number, got {value!r} ({type(value).__name__})")
    number = float(value)
    if not math.isfinite(number) or number < low:
        raise ReLeGSimError(f"{name} must be a finite number >= {low:g}, got {value!r}")
    return number
