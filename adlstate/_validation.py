"""Checks made once, at the public boundary. Inner code trusts its input."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from adlstate.errors import NonFiniteError, ParameterError, ShapeError

# Finite float64 values above this round to inf in float32.
_FLOAT32_MAX = float(np.finfo(np.float32).max)
# A sum of squares at most this proves every |x| <= 1e38 < _FLOAT32_MAX.
_SQUARED_BOUND = 1e76


def as_float_array(
    value: Any, name: str, *, ndim: int, dtype: type = np.float64, finite: bool = True
) -> NDArray[Any]:
    """Return ``value`` as a C-contiguous array of ``dtype`` with ``ndim`` dims.

    Raises :class:`ShapeError` for the wrong number of dimensions and, with
    ``finite``, :class:`NonFiniteError` for NaN or infinity, naming ``name``.
    Callers that pass ``finite=False`` must prove finiteness themselves.
    """
    try:
        array: NDArray[Any] = np.ascontiguousarray(value, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise ShapeError(
            f"The {name!r} parameter must be a numeric array; got {type(value).__name__} "
            f"that numpy cannot convert ({exc}).",
            value,
        ) from None
    if array.ndim != ndim:
        raise ShapeError(
            f"The {name!r} parameter must be a {ndim}-d array; got shape {array.shape} instead.",
            array.shape,
        )
    if finite:
        check_finite(array, name)
    return array


def check_finite(array: NDArray[Any], name: str) -> None:
    """Raise :class:`NonFiniteError` naming the first NaN or infinity."""
    # A finite sum proves every element finite, in one pass and no temporary;
    # only an overflowing (or non-finite) sum needs the element-wise look.
    if not np.isfinite(array.sum()) and not np.isfinite(array).all():
        bad = np.argwhere(~np.isfinite(array))[0]
        raise NonFiniteError(
            f"The {name!r} parameter must be finite; got {array[tuple(bad)]} at index "
            f"{tuple(int(i) for i in bad)}.",
            tuple(int(i) for i in bad),
        )


def as_stored(array: NDArray[np.float64], name: str) -> NDArray[np.float64]:
    """``array`` rounded to float32, the storage format, and widened back.

    Decisions are made on exactly what is stored. Raises
    :class:`NonFiniteError` naming the first NaN, infinity or value float32
    cannot hold, so the array needs no separate finiteness check.
    """
    # One dot product proves every |x| <= 1e38 (each x^2 is at most the sum,
    # and NaN or inf makes the sum fail the test): a single observation pays
    # one call, not the four of two finiteness and two range reductions.
    # vdot, unlike @, flattens and raises no overflow warning.
    if not float(np.vdot(array, array)) <= _SQUARED_BOUND:
        bad_mask = ~(np.abs(array) <= _FLOAT32_MAX)  # NaN fails <= too
        if bad_mask.any():
            bad = np.argwhere(bad_mask)[0]
            value = array[tuple(bad)]
            need = "be finite" if not np.isfinite(value) else "fit float32 storage (|x| <= 3.4e38)"
            raise NonFiniteError(
                f"The {name!r} parameter must {need}; got {value} at index "
                f"{tuple(int(i) for i in bad)}.",
                tuple(int(i) for i in bad),
            )
    return array.astype(np.float32).astype(np.float64)


def check_positive_int(value: Any, name: str, *, minimum: int = 1) -> int:
    """Return ``value`` as an int ``>= minimum`` or raise :class:`ParameterError`."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ParameterError(
            f"The {name!r} parameter must be an int >= {minimum}; got {value!r} instead.", value
        )
    return int(value)


def check_probability(value: Any, name: str, *, open_low: bool = True) -> float:
    """Return ``value`` as a float in (0, 1) or raise :class:`ParameterError`."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)):
        raise ParameterError(
            f"The {name!r} parameter must be a float in (0, 1); got {value!r} instead.", value
        )
    number = float(value)
    low_ok = number > 0.0 if open_low else number >= 0.0
    if not (low_ok and number < 1.0):
        raise ParameterError(
            f"The {name!r} parameter must be a float in (0, 1); got {value!r} instead.", value
        )
    return number


def check_finite_number(value: Any, name: str) -> float:
    """Return ``value`` as a finite float or raise."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ParameterError(
            f"The {name!r} parameter must be a real number; got {value!r} instead.", value
        )
    number = float(value)
    if not np.isfinite(number):
        raise NonFiniteError(
            f"The {name!r} parameter must be finite; got {value!r} instead.", value
        )
    return number
