from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from adlstate import NonFiniteError
from adlstate._validation import as_stored

FLOAT32_MAX = float(np.finfo(np.float32).max)


def storable(array: np.ndarray) -> bool:
    return bool((np.abs(array) <= FLOAT32_MAX).all())


@given(
    hnp.arrays(
        np.float64,
        hnp.array_shapes(min_dims=1, max_dims=2, max_side=6),
        elements=st.one_of(
            st.floats(allow_nan=True, allow_infinity=True),
            st.sampled_from([FLOAT32_MAX, -FLOAT32_MAX, 3.5e38, 1e38, 1e155, -1e200]),
        ),
    )
)
def test_as_stored_takes_exactly_what_float32_holds(array):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no overflow warning escapes either way
        if storable(array):
            stored = as_stored(array, "x")
            assert np.array_equal(stored, array.astype(np.float32).astype(np.float64))
            assert np.isfinite(stored).all()
        else:
            with pytest.raises(NonFiniteError) as raised:
                as_stored(array, "x")
            first = tuple(np.argwhere(~(np.abs(array) <= FLOAT32_MAX))[0])
            assert raised.value.args[0].count("'x'") == 1
            assert f"at index {tuple(int(i) for i in first)}" in str(raised.value)


@pytest.mark.parametrize(
    ("value", "says"),
    [
        (np.nan, "must be finite; got nan"),
        (-np.inf, "must be finite; got -inf"),
        (1e39, "must fit float32 storage"),
    ],
)
def test_as_stored_names_the_kind_of_value(value, says):
    array = np.ones(128)
    array[7] = value
    with pytest.raises(NonFiniteError, match=f"{says}.* at index \\(7,\\)"):
        as_stored(array, "embedding")
