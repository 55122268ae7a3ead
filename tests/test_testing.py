from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from adlstate import EmbeddingSpace, ParameterError, motion_embedding
from adlstate import testing as adl_st


@pytest.mark.parametrize(
    ("factory", "kwargs", "fragment"),
    [
        (adl_st.embeddings, {"dim": 0}, "'dim'"),
        (adl_st.embeddings, {"dim": "8"}, "'dim'"),
        (adl_st.embeddings, {"count": -1}, "'count'"),
        (adl_st.motion_vectors, {"joints": 0}, "'joints'"),
        (adl_st.motion_vectors, {"max_value": 0.0}, "'max_value'"),
        (adl_st.skeleton_windows, {"frames": 1}, "'frames'"),
        (adl_st.labelled_embeddings, {"classes": 0}, "'classes'"),
        (adl_st.labelled_embeddings, {"members": True}, "'members'"),
        (adl_st.embedding_spaces, {"dim": 1.5}, "'dim'"),
        (adl_st.dyadic_values, {"bound": -1.0}, "'bound' parameter must be > 0"),
        (adl_st.dyadic_values, {"bound": 1.0, "step": 2.0}, "step <= bound"),
        (adl_st.dyadic_values, {"bound": 1e300, "step": 1e-300}, "bound <= 2**52 step"),
        (adl_st.dyadic_values, {"bound": 1e14, "step": 1.0}, "bound <= 1e+13"),
        (adl_st.dyadic_values, {"step": None}, "'step'"),
        (adl_st.motion_vectors, {"max_value": "5"}, "'max_value'"),
        (adl_st.embeddings, {"dim": 10**30}, "'dim'"),
        (adl_st.embeddings, {"elements": 1}, "'elements' parameter must be a strategy"),
        (adl_st.skeleton_windows, {"elements": [0.5]}, "'elements'"),
    ],
)
def test_bad_arguments_are_refused_at_once(factory, kwargs, fragment) -> None:
    with pytest.raises(ParameterError) as caught:
        factory(**kwargs)
    assert fragment in str(caught.value)


@given(adl_st.skeleton_windows(frames=st.integers(2, 5), joints=st.just(7)))
def test_windows_have_the_asked_shape(window) -> None:
    assert window.ndim == 3 and window.shape[1:] == (7, 3) and 2 <= window.shape[0] <= 5
    assert motion_embedding(window).shape == (7,)


@given(adl_st.motion_vectors(batch=3, joints=4))
def test_motion_vectors_are_non_negative(motion) -> None:
    assert motion.shape == (3, 4) and (motion >= 0).all()


@given(adl_st.labelled_embeddings(dim=3, classes=2, members=st.integers(2, 4)))
def test_labelled_embeddings_have_one_label_a_row(drawn) -> None:
    labels, embeddings = drawn
    assert len(labels) == embeddings.shape[0] and embeddings.shape[1] == 3
    assert set(labels) == {"adl_0", "adl_1"}
    assert np.isfinite(embeddings).all()


@given(adl_st.embedding_spaces(dim=st.just(2), classes=st.just(3)))
def test_spaces_come_filled(space) -> None:
    assert isinstance(space, EmbeddingSpace) and len(space) == 3 and space.dim == 2


def test_a_bound_or_step_not_above_zero_keeps_its_message() -> None:
    # checked by validation.check_positive_number now, the message unchanged
    with pytest.raises(ParameterError) as caught:
        adl_st.dyadic_values(bound=-1.0)
    assert str(caught.value) == "The 'bound' parameter must be > 0; got -1.0."
