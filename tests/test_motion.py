from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from adlstate import (
    MotionGate,
    NonFiniteError,
    ParameterError,
    ShapeError,
    mean_motion,
    motion_embedding,
    skeleton,
)
from adlstate import testing as adl_st


def reference_path_length(joints: np.ndarray) -> np.ndarray:
    total = np.zeros(joints.shape[1])
    for t in range(joints.shape[0] - 1):
        for j in range(joints.shape[1]):
            total[j] += np.linalg.norm(joints[t + 1, j] - joints[t, j])
    return total


@given(adl_st.skeleton_windows())
def test_motion_embedding_equals_a_loop_over_frames(window: np.ndarray) -> None:
    np.testing.assert_allclose(
        motion_embedding(window), reference_path_length(window), rtol=1e-12, atol=1e-12
    )


@given(adl_st.skeleton_windows(), adl_st.dyadic_values(bound=8), adl_st.dyadic_values(bound=8))
def test_motion_embedding_is_translation_invariant(window, dx, dz) -> None:
    shifted = window + np.array([dx, 0.0, dz])
    np.testing.assert_allclose(
        motion_embedding(shifted), motion_embedding(window), rtol=1e-9, atol=1e-9
    )


def test_motion_embedding_of_a_known_path() -> None:
    joints = np.zeros((3, 19, 3))
    joints[1, 4] = [3.0, 4.0, 0.0]  # 5 away, then back: path 10
    motion = motion_embedding(joints)
    assert motion.shape == (19,)
    assert motion[4] == 10.0
    assert motion.sum() == 10.0


@pytest.mark.parametrize(
    ("joints", "error", "fragment"),
    [
        (np.zeros((1, 19, 3)), ShapeError, "at least 2 frames"),
        (np.zeros((0, 19, 3)), ShapeError, "at least 2 frames"),
        (np.zeros((5, 19, 2)), ShapeError, "(5, 19, 2)"),
        (np.zeros((5, 57)), ShapeError, "3-d"),
        (np.zeros((5, 0, 3)), ShapeError, "J >= 1"),
        (np.full((4, 19, 3), np.nan), NonFiniteError, "nan"),
        ("walk", ShapeError, "numeric"),
    ],
)
def test_motion_embedding_rejects_bad_windows(joints, error, fragment) -> None:
    with pytest.raises(error, match=None) as caught:
        motion_embedding(joints)
    assert fragment in str(caught.value)


def test_non_finite_error_names_the_index() -> None:
    joints = np.zeros((4, 19, 3))
    joints[2, 7, 1] = np.inf
    with pytest.raises(NonFiniteError) as caught:
        motion_embedding(joints)
    assert caught.value.value == (2, 7, 1)
    assert isinstance(caught.value, ValueError)


def test_mean_motion_is_eq_2() -> None:
    assert mean_motion([1.0, 2.0, 6.0]) == 3.0
    np.testing.assert_array_equal(mean_motion(np.array([[1.0, 3.0], [0.0, 0.0]])), [2.0, 0.0])
    with pytest.raises(ParameterError, match="negative"):
        mean_motion([1.0, -0.5])


def test_gate_is_strict_eq_3() -> None:
    gate = MotionGate(1.0, 3.0)
    assert not gate.is_adl([1.0, 1.0])
    assert not gate.is_adl([3.0, 3.0])
    assert gate.is_adl([1.0, 1.0 + 2e-15])
    np.testing.assert_array_equal(
        gate.is_adl(np.array([[0.5, 0.5], [2.0, 2.0], [4.0, 4.0]])), [False, True, False]
    )


@pytest.mark.parametrize(
    ("low", "high", "error", "says"),
    [
        (1.0, 1.0, ParameterError, "got m_min=1.0, m_max=1.0"),
        (2.0, 1.0, ParameterError, "got m_min=2.0, m_max=1.0"),
        (-1.0, 1.0, ParameterError, "got m_min=-1.0, m_max=1.0"),
        (0.0, np.inf, NonFiniteError, "'m_max' parameter must be finite; got inf"),
    ],
)
def test_gate_rejects_bad_thresholds(low, high, error, says) -> None:
    with pytest.raises(error, match=re.escape(says)):
        MotionGate(low, high)


@given(adl_st.motion_vectors(batch=st.integers(2, 40)))
def test_fit_band_contains_the_median_instance(motions: np.ndarray) -> None:
    means = motions.mean(axis=1)
    logs = np.log(means[means > 0])
    if means.min() <= 0 or np.median(np.abs(logs - np.median(logs))) == 0:
        with pytest.raises(ParameterError):
            MotionGate.fit(motions)
        return
    gate = MotionGate.fit(motions)
    assert gate.m_min < np.median(means) < gate.m_max


def test_fit_is_robust_to_outliers(rng) -> None:
    motions = np.exp(rng.normal(0.0, 0.2, size=(200, 1))) * np.ones((1, 19))
    clean = MotionGate.fit(motions)
    dirty = np.vstack([motions, np.full((20, 19), 1e-4), np.full((20, 19), 1e4)])
    polluted = MotionGate.fit(dirty)
    # 18% of gross outliers move the thresholds by little, and stay rejected.
    assert abs(np.log(polluted.m_min / clean.m_min)) < 0.35
    assert abs(np.log(polluted.m_max / clean.m_max)) < 0.35
    assert not polluted.is_adl(np.full(19, 1e-4)) and not polluted.is_adl(np.full(19, 1e4))
    # width 3.5 robust sigmas: about 2e-4 of log-normal ADLs fall outside each side
    fresh = np.exp(rng.normal(0.0, 0.2, size=(20000, 1))) * np.ones((1, 19))
    assert clean.is_adl(fresh).mean() > 0.995


def test_fit_rejects_still_or_degenerate_training_sets() -> None:
    with pytest.raises(ParameterError, match="must move"):
        MotionGate.fit(np.vstack([np.ones((3, 19)), np.zeros((1, 19))]))
    with pytest.raises(ParameterError, match="median absolute deviation"):
        MotionGate.fit(np.ones((5, 19)))
    with pytest.raises(ShapeError):
        MotionGate.fit(np.ones(19))
    with pytest.raises(ParameterError, match="width"):
        MotionGate.fit(np.random.default_rng(0).random((5, 19)) + 0.1, width=0.0)


def test_explain_names_the_joints_that_drove_the_decision() -> None:
    gate = MotionGate(0.1, 1.0)
    motion = np.full(19, 0.5)
    motion[skeleton.joint_index("right_hand")] = 20.0
    explanation = gate.explain(motion)
    assert not explanation.is_adl and explanation.reason == "above_max"
    assert explanation.drivers[0][0] == "right_hand"
    assert explanation.margin == pytest.approx(motion.mean() - 1.0)
    assert sum(share for _, _, share in explanation.drivers) == pytest.approx(1.0)
    still = gate.explain(np.zeros(19))
    assert still.reason == "below_min" and not still.is_adl
    inside = gate.explain(np.full(4, 0.5))
    assert inside.is_adl and inside.drivers[0][0] == "joint_0"
    assert inside.margin == pytest.approx(0.4)


@pytest.mark.parametrize(
    ("call", "name"),
    [
        (lambda bad: mean_motion(bad), "motion"),
        (lambda bad: MotionGate(0.1, 1.0).is_adl(bad), "motion"),
        (lambda bad: MotionGate(0.1, 1.0).explain(bad), "motion"),
        (lambda bad: MotionGate.fit(bad), "motions"),
    ],
    ids=["mean_motion", "is_adl", "explain", "fit"],
)
def test_ragged_motion_is_refused_by_name(call, name) -> None:
    # was: a raw numpy ValueError from np.asarray, before the motion was validated
    with pytest.raises(ShapeError, match=f"'{name}' parameter must be a real numeric array"):
        call([[1.0, 2.0], [1.0]])
    with pytest.raises(ShapeError, match="bool values"):
        call(np.ones((3, 19), dtype=bool))


def test_fit_refuses_a_band_wider_than_its_maximum() -> None:
    # was: width=1e308 gave m_max = 1.8e308
    motions = np.random.default_rng(0).random((5, 19)) + 0.1
    for width in (1e308, MotionGate.MAX_WIDTH * 1.01):
        with pytest.raises(ParameterError, match=r"'width'.*<= 20\.0"):
            MotionGate.fit(motions, width=width)
    widest = MotionGate.fit(motions, width=MotionGate.MAX_WIDTH)
    assert widest.m_max < 1e300 and widest.m_min > 0
