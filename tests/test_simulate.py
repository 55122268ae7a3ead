"""The class shapes of adlstate.simulate.covariance_root."""

from __future__ import annotations

import numpy as np
import pytest

from adlstate.errors import NonFiniteError, ParameterError
from adlstate.simulate import SHAPES, World, covariance_root


@pytest.mark.parametrize("shape", SHAPES)
def test_covariance_roots_have_trace_dim_and_their_shape(shape, rng) -> None:
    root = covariance_root(rng, shape, 20, ranks=(4, 5))
    values = np.sort(np.linalg.eigvalsh(root @ root.T))[::-1]
    assert values.sum() == pytest.approx(20)
    if shape == "isotropic":
        np.testing.assert_allclose(values, 1.0)
    elif shape == "anisotropic":
        assert np.all(np.diff(values) < 0) and values[0] / values[-1] > 50
    else:
        assert values[3] / values[4] == pytest.approx(50)  # rank 4 over the 0.02 floor


def test_an_unknown_shape_is_refused(rng) -> None:
    with pytest.raises(ParameterError, match="'shape'"):
        covariance_root(rng, "spherical", 4)


@pytest.mark.parametrize(
    ("separation", "error", "says"),
    [
        (0.0, ParameterError, "must be > 0; got 0.0"),
        (-1, ParameterError, "must be > 0; got -1"),
        (float("inf"), NonFiniteError, "must be finite; got inf"),
        (float("nan"), NonFiniteError, "must be finite; got nan"),
        ("4", ParameterError, "must be a real number; got '4'"),
    ],
)
def test_a_world_refuses_a_separation_that_is_no_finite_number_above_zero(
    separation, error, says
) -> None:
    # was: inf was taken (every centre infinite) and "4" a raw TypeError
    with pytest.raises(error, match=f"'separation' parameter {says}"):
        World(dim=4, n_adls=3, separation=separation)
