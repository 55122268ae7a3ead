"""The preparation's invariants (hypothesis) and real-data checks on CITI."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from adlstate import NonFiniteError, ParameterError, ShapeError, motion_embedding, skeleton

J = skeleton.joint_index
# A standing body, right-handed, z up, facing +y, in metres.
_BODY = {
    "head": (0, 0, 0.75), "left_shoulder": (-0.2, 0, 0.5), "right_shoulder": (0.2, 0, 0.5),
    "left_elbow": (-0.25, 0, 0.22), "right_elbow": (0.25, 0, 0.22),
    "left_wrist": (-0.27, 0.05, -0.02), "right_wrist": (0.27, 0.05, -0.02),
    "left_hand": (-0.28, 0.07, -0.1), "right_hand": (0.28, 0.07, -0.1),
    "left_hip": (-0.12, 0, 0), "right_hip": (0.12, 0, 0),
    "left_knee": (-0.12, 0.03, -0.45), "right_knee": (0.12, 0.03, -0.45),
    "left_ankle": (-0.12, 0, -0.88), "right_ankle": (0.12, 0, -0.88),
}  # fmt: skip


def body_window(seed: int, frames: int = 12) -> np.ndarray:
    """A moving body, converted like a Nuitrack skeleton (trunk joints derived)."""
    rng = np.random.default_rng(seed)
    base = np.zeros((19, 3))
    for name, position in _BODY.items():
        base[J(name)] = position
    t = np.linspace(0, 1, frames)[:, None, None]
    window = base + 0.05 * np.sin(2 * np.pi * t + rng.uniform(0, 6, size=(1, 19, 3)))
    window = window + rng.normal(scale=0.01, size=window.shape)
    return skeleton.convert(window, layout="nuitrack")


def rotation(seed: int) -> np.ndarray:
    q, r = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    q *= np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return q


seeds = st.integers(0, 2**32 - 1)
scales = st.floats(0.01, 100.0)


@given(seeds, seeds, scales, st.sampled_from(skeleton.CENTRINGS))
def test_rotation_translation_and_scale_change_nothing(body, turn, scale, centring) -> None:
    window = body_window(body)
    shift = np.random.default_rng(turn).normal(scale=5.0, size=3)
    moved = scale * window @ rotation(turn).T + shift
    reference = skeleton.prepare(window, centring=centring)
    prepared = skeleton.prepare(moved, centring=centring)
    np.testing.assert_allclose(prepared, reference, atol=1e-8)
    np.testing.assert_allclose(motion_embedding(prepared), motion_embedding(reference), atol=1e-8)


@given(seeds, seeds, scales)
def test_a_walking_path_leaves_per_frame_preparation_unchanged(body, turn, scale) -> None:
    window = body_window(body)
    rng = np.random.default_rng(turn)
    # walking about: a smooth path over the floor, plus sway up and down
    path = np.cumsum(rng.normal(scale=0.1, size=(window.shape[0], 3)), axis=0)
    moved = scale * (window + path[:, None, :]) @ rotation(turn).T
    prepared = skeleton.prepare(moved, centring="frame")
    np.testing.assert_allclose(prepared, skeleton.prepare(window), atol=1e-8)
    assert np.abs(prepared[:, [J("left_hip"), J("right_hip")]].mean(axis=1)).max() < 1e-9
    # per window, the walk stays: the hips' path is motion
    walked = skeleton.prepare(moved, centring="window")
    assert motion_embedding(walked)[J("left_hip")] > motion_embedding(prepared)[J("left_hip")]


@given(seeds, seeds, scales)
def test_a_mirrored_source_declared_mirrored_prepares_as_the_original(body, turn, scale) -> None:
    window = body_window(body)
    reflection = rotation(turn) @ np.diag([-1.0, 1.0, 1.0])  # any improper orthogonal map
    mirrored = scale * window @ reflection.T
    back = skeleton.convert(mirrored, layout="nuitrack", mirrored=True)
    np.testing.assert_allclose(skeleton.prepare(back), skeleton.prepare(window), atol=1e-8)
    # not declaring it mirrored turns the body round: it faces -y
    wrong = skeleton.prepare(skeleton.convert(mirrored, layout="nuitrack"))
    assert (
        wrong[:, J("left_wrist"), 1].mean()
        < 0
        < skeleton.prepare(window)[:, J("left_wrist"), 1].mean()
    )


def test_the_body_frame_and_unit() -> None:
    prepared = skeleton.prepare(body_window(0))
    assert (prepared[:, J("right_hip"), 0] > 0).all() and (prepared[:, J("left_hip"), 0] < 0).all()
    assert (prepared[:, J("head"), 2] > 0.5).all()  # up, in body units
    np.testing.assert_allclose(prepared[:, [J("left_hip"), J("right_hip")], 1], 0.0, atol=1e-12)
    assert skeleton.body_unit(prepared) == pytest.approx(1.0)


def test_bad_input_is_refused() -> None:
    with pytest.raises(ShapeError, match="19, 3"):
        skeleton.prepare(np.zeros((4, 20, 3)))
    with pytest.raises(ShapeError, match="degenerate"):
        skeleton.prepare(np.zeros((4, 19, 3)))
    with pytest.raises(ParameterError, match="frame, window"):
        skeleton.prepare(body_window(0), centring="clip")
    assert skeleton.prepare(np.stack([body_window(0), body_window(1)])).shape == (2, 12, 19, 3)


def _prepared(clips, action):
    return [
        skeleton.prepare(skeleton.from_citi(c["positions"])) for c in clips if c["action"] == action
    ]


def test_citi_seated_knees_point_forward_and_the_head_is_up(citi_clips) -> None:
    for action in (3, 4):  # sit still, use a TV remote: seated throughout
        for prepared in _prepared(citi_clips, action):
            knees = prepared[:, [J("left_knee"), J("right_knee")], 1].mean()
            assert knees > 0.3  # body units in front of the hips
    for prepared in (skeleton.prepare(skeleton.from_citi(c["positions"])) for c in citi_clips):
        assert np.median(prepared[:, J("head"), 2]) > 1.0


def test_citi_left_is_left(citi_clips) -> None:
    # Shoulders are not used to set the frame: on the body's left they are a real check.
    raised_right = []
    for clip in citi_clips:
        prepared = skeleton.prepare(skeleton.from_citi(clip["positions"]))
        assert np.median(prepared[:, J("left_shoulder"), 0]) < 0
        assert np.median(prepared[:, J("right_shoulder"), 0]) > 0
        if clip["action"] == 12:  # make a phone call; 9 of the 10 actors are right-handed
            hands = prepared[:, [J("left_hand"), J("right_hand")], 2].max(axis=0)
            raised_right.append(hands[1] > hands[0])
    assert np.mean(raised_right) >= 0.8


def test_an_empty_batch_prepares_to_an_empty_batch() -> None:
    assert skeleton.prepare(np.empty((0, 5, 19, 3))).shape == (0, 5, 19, 3)


def test_body_unit_refuses_what_prepare_refuses() -> None:
    # was: no validation: IndexError for (4, 5, 3), TypeError for a list, NaN for NaN
    window = body_window(0)
    assert skeleton.body_unit(window.tolist()) == skeleton.body_unit(window)
    with pytest.raises(ShapeError, match=r"body_unit must be \(T, 19, 3\).*\(4, 5, 3\)"):
        skeleton.body_unit(np.zeros((4, 5, 3)))
    with pytest.raises(ShapeError, match=r"\(0, 19, 3\)"):
        skeleton.body_unit(np.zeros((0, 19, 3)))
    with pytest.raises(ShapeError, match="3-d array"):
        skeleton.body_unit(np.zeros((19, 3)))
    with pytest.raises(NonFiniteError, match="'joints' parameter must be finite; got nan"):
        skeleton.body_unit(np.full((4, 19, 3), np.nan))
    with pytest.raises(ShapeError, match="real numeric array"):
        skeleton.body_unit([window[0].tolist(), window[1, :5].tolist()])
