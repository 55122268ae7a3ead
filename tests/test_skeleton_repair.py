"""Corrupted frames: skeleton.outlier_frames and skeleton.repair.

Synthetic walks with rigid bones, with glitches put in where the truth is
known (spikes, swapped arms, collapsed limbs, runs of them, at the ends),
and real CITI clips (the outlier set 301-482 and glitches made in the clean
subjects 7-10), skipping when the data folder is absent.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from adlstate import EmbeddingSpace, NonFiniteError, ParameterError, ShapeError, skeleton
from adlstate.features import FeatureEncoder

from .test_skeleton_prepare import _BODY, rotation

J = skeleton.joint_index
_ARMS = {side: [J(f"{side}_{part}") for part in ("shoulder", "elbow", "wrist", "hand")]
         for side in ("left", "right")}  # fmt: skip
_LEGS = {side: [J(f"{side}_{part}") for part in ("hip", "knee", "ankle")]
         for side in ("left", "right")}  # fmt: skip


def _swing(points: np.ndarray, pivot: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """``points`` (K, 3) turned about the x axis through ``pivot`` by ``angle`` (T,)
    radians: (T, K, 3), every distance between them kept."""
    c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
    y, z = points[None, :, 1] - pivot[1], points[None, :, 2] - pivot[2]
    out = np.broadcast_to(points, (angle.shape[0], *points.shape)).copy()
    out[..., 1] = pivot[1] + c * y - s * z
    out[..., 2] = pivot[2] + s * y + c * z
    return out


def walk(seed: int, frames: int = 60, noise: float = 0.003) -> np.ndarray:
    """A walk of rigid limbs (T, 19, 3) in metres, converted like Nuitrack's joints:
    arms and legs swing in opposition (one stride cycle over the window, 0.3-0.6
    rad), the body goes forward 1 m and sways; tracker noise of ``noise`` m."""
    rng = np.random.default_rng(seed)
    base = np.zeros((19, 3))
    for name, position in _BODY.items():
        base[J(name)] = position
    t = np.linspace(0.0, 1.0, frames)
    phase, amplitude = rng.uniform(0, 2 * np.pi), rng.uniform(0.3, 0.6)
    angle = amplitude * np.sin(2 * np.pi * t + phase)
    window = np.broadcast_to(base, (frames, 19, 3)).copy()
    for side, sign in (("left", 1.0), ("right", -1.0)):
        arm, leg = _ARMS[side], _LEGS[side]
        window[:, arm[1:]] = _swing(base[arm[1:]], base[arm[0]], sign * angle)
        window[:, leg[1:]] = _swing(base[leg[1:]], base[leg[0]], -sign * angle)
    window[..., 1] += t[:, None]  # forward
    window[..., 2] += 0.02 * np.sin(4 * np.pi * t)[:, None]  # sway
    window += rng.normal(scale=noise, size=window.shape)
    return skeleton.convert(window, layout="nuitrack")


def _error(a: np.ndarray, b: np.ndarray, unit: float) -> np.ndarray:
    """Per frame, the largest joint distance between two windows, in body units."""
    return np.linalg.norm(a - b, axis=2).max(axis=1) / unit


seeds = st.integers(0, 2**32 - 1)


@given(seeds, seeds, st.floats(0.01, 100.0))
def test_a_clean_walk_is_left_as_it_is(body, turn, scale) -> None:
    window = scale * walk(body) @ rotation(turn).T + np.random.default_rng(turn).normal(size=3)
    assert not skeleton.outlier_frames(window).any()
    np.testing.assert_array_equal(skeleton.repair(window), window)


@given(seeds, seeds, st.floats(0.01, 100.0))
def test_what_is_flagged_does_not_depend_on_the_sensor(body, turn, scale) -> None:
    window = walk(body)
    rng = np.random.default_rng(body)
    window[rng.integers(0, 60, size=3), rng.integers(0, 19)] += 0.6  # metres: ~1.7 body units
    moved = scale * window @ rotation(turn).T + rng.normal(size=3)
    np.testing.assert_array_equal(skeleton.outlier_frames(moved), skeleton.outlier_frames(window))


@pytest.mark.parametrize("seed", range(5))
def test_spikes_are_found_and_repaired(seed) -> None:
    truth = walk(seed)
    unit = skeleton.body_unit(truth)
    rng = np.random.default_rng(seed)
    hit = np.sort(rng.choice(np.arange(1, 59), size=4, replace=False))
    broken = truth.copy()
    for frame in hit:
        direction = rng.normal(size=3)
        broken[frame, rng.integers(0, 19)] += 1.5 * unit * direction / np.linalg.norm(direction)
    flagged = skeleton.outlier_frames(broken)
    assert flagged[hit].all() and flagged.sum() <= len(hit) + 2
    repaired = skeleton.repair(broken)
    assert _error(repaired, truth, unit).max() < 0.05  # against 1.5 before
    np.testing.assert_array_equal(repaired[~flagged], broken[~flagged])


@pytest.mark.parametrize("start", [0, 25, 50])
def test_a_run_of_swapped_arms_is_found_and_repaired(start) -> None:
    truth = walk(start)
    unit = skeleton.body_unit(truth)
    run = slice(start, start + 10)  # at the start, the middle and the end of the window
    broken = truth.copy()
    broken[run, _ARMS["left"]], broken[run, _ARMS["right"]] = (
        truth[run, _ARMS["right"]],
        truth[run, _ARMS["left"]],
    )
    flagged = skeleton.outlier_frames(broken)
    assert flagged[run].all() and flagged.sum() == 10
    before = _error(broken, truth, unit)[run].max()
    after = _error(skeleton.repair(broken), truth, unit)[run].max()
    # ten frames of a swing bridged by a straight line (in the middle) or held at the
    # nearest good frame (at an end): nearer the truth than the swapped arms, not on it
    assert before > 1.0 and after < (0.25 if start == 25 else 0.5) * before


@pytest.mark.parametrize("limb", ["left_arm", "right_leg"])
def test_a_run_of_collapsed_joints_is_found_and_repaired(limb) -> None:
    truth = walk(7)
    unit = skeleton.body_unit(truth)
    joints = _ARMS["left"] if limb == "left_arm" else _LEGS["right"]
    broken = truth.copy()
    broken[20:32, joints[1:]] = truth[20:32, joints[:1]]  # the limb lost: all on its root
    flagged = skeleton.outlier_frames(broken)
    assert flagged[20:32].all() and flagged.sum() == 12
    after = _error(skeleton.repair(broken), truth, unit)[20:32].max()
    assert after < 0.25 * _error(broken, truth, unit)[20:32].max()


def test_a_run_at_the_end_holds_the_last_good_frame() -> None:
    truth = walk(3)
    broken = truth.copy()
    broken[55:, J("head")] = 0.0  # the sensor's origin, metres away
    assert np.flatnonzero(skeleton.outlier_frames(broken)).tolist() == [55, 56, 57, 58, 59]
    repaired = skeleton.repair(broken)
    np.testing.assert_array_equal(repaired[55:], np.broadcast_to(broken[54], (5, 19, 3)))


def test_a_window_with_no_good_frame_is_returned_as_it_is() -> None:
    # each frame has another joint thrown far away: every frame has a bone that
    # the other frames do not share, so every frame is an outlier
    window = np.broadcast_to(walk(0)[0], (4, 19, 3)).copy()
    for frame, name in enumerate(("head", "left_hand", "right_hand", "left_ankle")):
        window[frame, J(name)] += 5.0
    assert skeleton.outlier_frames(window).all()
    np.testing.assert_array_equal(skeleton.repair(window), window)


@pytest.mark.parametrize("frames", [1, 2])
def test_windows_too_short_to_judge_are_returned_as_they_are(frames) -> None:
    window = walk(0)[:frames].copy()
    window[0, J("head")] += 5.0
    assert not skeleton.outlier_frames(window).any()
    np.testing.assert_array_equal(skeleton.repair(window), window)


def test_three_frames_are_enough() -> None:
    window = walk(0, frames=3)
    window[1, J("head")] += 5.0
    assert skeleton.outlier_frames(window).tolist() == [False, True, False]


def test_a_batch_is_its_windows() -> None:
    windows = np.stack([walk(seed) for seed in range(3)])
    windows[1, 30, J("left_hand")] += 5.0
    np.testing.assert_array_equal(
        skeleton.outlier_frames(windows), np.stack([skeleton.outlier_frames(w) for w in windows])
    )
    np.testing.assert_array_equal(
        skeleton.repair(windows), np.stack([skeleton.repair(w) for w in windows])
    )
    assert skeleton.repair(np.empty((0, 5, 19, 3))).shape == (0, 5, 19, 3)


def test_missing_joints_are_filled_from_the_frames_that_have_them() -> None:
    # an untracked joint (MediaPipe's NaN, a Kinect's dropout) over a few frames
    truth = walk(0)
    window = truth.copy()
    window[3:6, 4] = np.nan
    window[0, 7, 2] = np.inf  # at the start: the first frame that has it is held
    repaired = skeleton.repair(window)
    assert np.isfinite(repaired).all()
    np.testing.assert_array_equal(
        repaired[:, [j for j in range(19) if j not in (4, 7)]],
        truth[:, [j for j in range(19) if j not in (4, 7)]],
    )
    for frame in (3, 4, 5):
        step = (frame - 2) / 4.0
        np.testing.assert_allclose(
            repaired[frame, 4], truth[2, 4] + step * (truth[6, 4] - truth[2, 4])
        )
    np.testing.assert_array_equal(repaired[0, 7], truth[1, 7])
    assert not skeleton.outlier_frames(window).any()  # filled, the walk is plausible
    batch = np.stack([truth, window])
    np.testing.assert_array_equal(skeleton.repair(batch)[1], repaired)
    assert np.isnan(window[3, 4, 0])  # the caller's array is left as it was


def test_bad_input_is_refused() -> None:
    window = walk(0)
    window[:, 4, 1] = np.nan
    for function in (skeleton.outlier_frames, skeleton.repair):
        with pytest.raises(NonFiniteError, match=r"Joint 'waist' is missing .* in every frame"):
            function(window)
        with pytest.raises(NonFiniteError, match="of window 1"):
            function(np.stack([walk(0), window]))
        with pytest.raises(ShapeError, match="19, 3"):
            function(np.zeros((10, 20, 3)))
        with pytest.raises(ParameterError, match="spread"):
            function(walk(0), spread=0.0)
        with pytest.raises(ParameterError, match="odd"):
            function(walk(0), span=4)
        with pytest.raises(ParameterError, match="span"):
            function(walk(0), span=1)


# --- real CITI clips -------------------------------------------------------------------


def _accuracy(clips, actions, train, test) -> float:
    """The share of ``test`` clips nearest their activity's centre (the mean of its
    ``train`` clips' embeddings: an EmbeddingSpace's nearest class, eq. 7), the
    FeatureEncoder fitted on ``train``."""
    encoder = FeatureEncoder.fit(clips[train], actions[train])
    space = EmbeddingSpace(encoder.embedding_dim)
    space.add_many([str(a) for a in actions[train]], encoder.encode_many(clips[train]))
    named = space.score_many(encoder.encode_many(clips[test])).labels
    return float(np.mean(named == actions[test].astype(str)))


def _glitched(window: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A run of swapped arms and a run of a collapsed arm, 5-15 frames each, and a
    1-2 frame spike of 1-2 body units, at random places (as the benchmark's)."""
    out, frames, unit = window.copy(), window.shape[0], skeleton.body_unit(window)
    start = rng.integers(0, frames - 15)
    run = slice(start, start + rng.integers(5, 16))
    out[run, _ARMS["left"]], out[run, _ARMS["right"]] = (
        window[run, _ARMS["right"]],
        window[run, _ARMS["left"]],
    )
    arm = _ARMS[("left", "right")[rng.integers(0, 2)]]
    start = rng.integers(0, frames - 15)
    run = slice(start, start + rng.integers(5, 16))
    out[run, arm[1:]] = out[run, arm[:1]]
    start = rng.integers(0, frames - 2)
    direction = rng.normal(size=3)
    out[start : start + rng.integers(1, 3), rng.integers(0, 19)] += (
        rng.uniform(1.0, 2.0) * unit * direction / np.linalg.norm(direction)
    )
    return out


def _splits(subjects):
    return np.flatnonzero(subjects[:300] <= 6), np.flatnonzero(subjects[:300] > 6)


def test_citi_outlier_set_has_more_outlier_frames(citi_all) -> None:
    clips, _, _ = citi_all
    flagged = skeleton.outlier_frames(clips)
    clean, outliers = flagged[:300].mean(), flagged[300:].mean()
    print(f"\nCITI frames flagged: clean {clean:.4f}, outlier set {outliers:.4f}")
    assert outliers > 2.5 * clean  # measured: 0.0360 against 0.0109 (3.3 times)
    assert clean < 0.02


def test_citi_glitches_made_in_clean_clips_are_repaired(citi_all) -> None:
    clips, actions, subjects = citi_all
    seed, users = _splits(subjects)
    rng = np.random.default_rng(13)
    broken = clips.copy()
    broken[users] = np.stack([_glitched(clips[i], rng) for i in users])
    raw = _accuracy(broken, actions, seed, users)
    fixed = _accuracy(skeleton.repair(broken), actions, seed, users)  # the seed's clips too
    print(f"\nCITI clean 1-6 -> glitched 7-10: raw {raw:.4f}, repaired {fixed:.4f}")
    # measured: raw 0.8000, repaired 0.9167 (0.9500 unglitched, 0.9417 repaired unglitched)
    assert raw < 0.85 and fixed > 0.89 and fixed - raw > 0.08


def test_citi_repair_costs_clean_and_outlier_clips_little(citi_all) -> None:
    # On the source's outlier set the repair neither helps nor hurts beyond a few
    # clips (its glitches are mostly long runs of plausible wrong poses): this pins
    # that it costs little; it is not a gain.
    clips, actions, subjects = citi_all
    seed, users = _splits(subjects)
    repaired = skeleton.repair(clips)
    clean = _accuracy(repaired, actions, seed, users)
    outlier = _accuracy(repaired, actions, seed, np.arange(300, 482))
    print(f"\nCITI repaired: clean 1-6 -> 7-10 {clean:.4f}, 1-6 -> outlier set {outlier:.4f}")
    assert clean >= 0.925  # measured: 0.9417 (raw 0.9500)
    assert outlier >= 0.75  # measured: 0.7692 (raw 0.7802)


def test_a_lost_frame_of_zeros_is_named_by_prepare_and_replaced_by_repair() -> None:
    # a Kinect reports a frame it lost the person in as all zeros
    truth = walk(0)
    window = truth.copy()
    window[7] = 0.0
    with pytest.raises(ShapeError, match=r"Frames \[7\] have their shoulders on their hips"):
        skeleton.prepare(window)
    assert np.flatnonzero(skeleton.outlier_frames(window)).tolist() == [7]
    repaired = skeleton.repair(window)
    np.testing.assert_allclose(repaired[7], (truth[6] + truth[8]) / 2.0)
    assert np.isfinite(skeleton.prepare(repaired)).all()


def test_a_span_longer_than_the_window_reaches_is_refused() -> None:
    # was: span=10**9 + 1 (under the 2**31 - 1 cap) raised a raw MemoryError
    for function in (skeleton.outlier_frames, skeleton.repair):
        with pytest.raises(ParameterError, match=r"'span'.*at most 2T - 1 = 31 .* T = 16"):
            function(walk(0, frames=16), span=10**9 + 1)
        with pytest.raises(ParameterError, match="2T - 1 = 31"):
            function(np.stack([walk(0, frames=16)] * 2), span=33)
    assert skeleton.outlier_frames(walk(0, frames=16), span=31).shape == (16,)
    # the default span still judges the shortest windows it can
    assert skeleton.outlier_frames(walk(0, frames=3)).shape == (3,)
    assert skeleton.repair(walk(0, frames=2), span=10**9 + 1).shape == (2, 19, 3)


def test_values_prepare_refuses_are_refused_here_too() -> None:
    # was: outlier_frames took values above 3.4e38 (and up to float64's
    # largest) that prepare refuses
    huge = walk(0) * 1e300
    for function in (skeleton.prepare, skeleton.outlier_frames, skeleton.repair):
        with pytest.raises(NonFiniteError, match=r"'joints'.*at most 1e\+13.*index \(0, 0, 0\)"):
            function(huge)


@pytest.mark.parametrize("function", [skeleton.outlier_frames, skeleton.repair, skeleton.prepare])
def test_ragged_or_masked_windows_are_refused_by_name(function) -> None:
    # was: a raw numpy ValueError for ragged nested lists; a mask silently dropped
    ragged = [walk(0, frames=5).tolist(), walk(1, frames=4).tolist()]
    with pytest.raises(ShapeError, match="'joints' parameter must be a real numeric array"):
        function(ragged)
    window = np.ma.masked_array(walk(0), mask=np.zeros((60, 19, 3), dtype=bool))
    window.mask[7, 4, 1] = True
    with pytest.raises(ShapeError, match=r"masked value\(s\), the first at index \(7, 4, 1\)"):
        function(window)
    with pytest.raises(ShapeError, match="bool values"):
        function(walk(0) > 0)
