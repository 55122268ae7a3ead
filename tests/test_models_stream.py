"""encode_clip, the pose-only sampler and the monitor that joins them to a tracker."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch", exc_type=ImportError)

import adlstate_models as am  # noqa: E402
from adlstate import (  # noqa: E402
    ParameterError,
    ShapeError,
    Tracker,
    UnknownLabelError,
    motion_embedding,
    skeleton,
)


def small_encoder() -> am.POVNetEncoder:
    torch.manual_seed(0)
    model = am.create_model(
        "povnet_plus_pose", gcn_hidden=16, attention_heads=2, fusion_channels=16, embedding_dim=8
    )
    return am.POVNetEncoder(model)


def test_encode_clip_takes_any_length_and_layout(citi_clips) -> None:
    encoder = small_encoder()
    clip = citi_clips[10]["positions"]  # (100, 19, 3), CITI layout
    embedding, motion = encoder.encode_clip(clip, layout="citi")
    assert embedding.shape == (8,) and embedding.dtype == np.float32
    expected = skeleton.prepare(skeleton.resample(skeleton.from_citi(clip), 16))
    np.testing.assert_allclose(
        embedding, encoder.encode(skeleton.resample(skeleton.from_citi(clip), 16)), atol=1e-6
    )
    np.testing.assert_allclose(motion, motion_embedding(expected))
    for frames in (4, 7, 250):
        part = skeleton.resample(clip, frames)
        assert encoder.encode_clip(part, layout="citi")[0].shape == (8,)
    # the same clip from a "raw" right-handed sensor in another layout gives the same result
    right_handed = clip * [-1.0, 1.0, 1.0]  # CITI order, un-mirrored
    kinect = np.zeros((100, 20, 3))
    for index, name in enumerate(skeleton.CITI_JOINTS):
        kinect[:, skeleton.KINECT_V1_JOINTS.index(name)] = right_handed[:, index]
    moved = 1000.0 * kinect @ np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]).T + [0, 900, 2500]
    again, motion_again = encoder.encode_clip(moved, layout="kinect_v1")
    np.testing.assert_allclose(again, embedding, atol=1e-5)
    np.testing.assert_allclose(motion_again, motion, atol=1e-9)
    with pytest.raises(ShapeError, match="at least 4 frames"):
        encoder.encode_clip(clip[:3], layout="citi")
    with pytest.raises(UnknownLabelError, match="kinect_v1"):
        encoder.encode_clip(clip, layout="kinect")


def test_pose_sampler_emits_windows_evenly_in_time() -> None:
    sampler = am.PoseSampler(window=1.0, hop=0.5, frames=5)
    rng = np.random.default_rng(0)
    frames = rng.normal(size=(100, 17, 3))
    times = np.cumsum(rng.uniform(0.02, 0.05, size=100))  # an uneven, dropping sensor
    windows = [(i, w) for i in range(100) if (w := sampler.push(frames[i], times[i])) is not None]
    assert windows
    for i, window in windows:
        assert window.joints.shape == (5, 17, 3)
        assert window.end == times[i] and window.end - window.start <= 1.0
        inside = times[(times >= window.start) & (times <= window.end)]
        assert window.count == inside.size and window.start == inside[0]
        # the last instant is the newest frame; the middle one interpolated in time
        np.testing.assert_allclose(window.joints[-1], frames[i])
    ends = [w.end for _, w in windows]
    assert ends[0] - times[0] >= 1.0 and min(np.diff(ends)) >= 0.5
    with pytest.raises(ParameterError, match="increase"):
        sampler.push(frames[0], times[-1])
    with pytest.raises(ShapeError, match=r"\(17, 3\)"):
        sampler.push(np.zeros((19, 3)), times[-1] + 1)
    with pytest.raises(ParameterError, match="window"):
        am.PoseSampler(window=0.0)
    # checked by validation.check_positive_number now, the message unchanged
    with pytest.raises(ParameterError) as caught:
        am.PoseSampler(hop=0)
    assert str(caught.value) == "The 'hop' parameter must be > 0 seconds; got 0."


def test_resampling_in_time_is_linear() -> None:
    joints = np.arange(3, dtype=float)[:, None, None] * np.ones((3, 1, 3))
    out = am.sampler.resample_in_time(joints, np.array([0.0, 1.0, 3.0]), 4)
    np.testing.assert_allclose(out[:, 0, 0], [0.0, 1.0, 1.5, 2.0])


def test_monitor_turns_a_stream_into_observations(citi_clips) -> None:
    encoder = small_encoder()
    clips = [c for c in citi_clips if c["subject"] <= 6][:60]
    embeddings, motions = zip(
        *(encoder.encode_clip(c["positions"], layout="citi") for c in clips), strict=True
    )
    tracker = Tracker(":memory:")
    tracker.seed([str(c["action"]) for c in clips], np.stack(embeddings), np.stack(motions))
    monitor = am.PoseMonitor(encoder, tracker, user="ann", layout="citi", window=3.0, hop=1.0)
    stream = np.concatenate([c["positions"] for c in citi_clips[200:203]])
    made = [monitor.push(frame, 1_700_000_000 + t / 30) for t, frame in enumerate(stream)]
    observations = [m for m in made if m is not None]
    # 300 frames at 30 Hz: windows end at 3, 4, ..., 9.97 s
    assert len(observations) == 7
    assert [o.id for o in observations] == list(range(1, 8))
    assert len(tracker.history("ann")) == 7
    tracker.close()


@pytest.mark.parametrize(
    ("change", "error", "says"),
    [
        # each was taken, and failed only when the first window completed
        ({"layout": "kinect"}, UnknownLabelError, "Unknown skeleton layout 'kinect'; valid"),
        ({"layout": None}, UnknownLabelError, "Unknown skeleton layout None"),
        ({"user": ""}, ParameterError, "'user' parameter must not be empty"),
        ({"user": 7}, ParameterError, "'user' parameter must be a str"),
        ({"mirrored": "yes"}, ParameterError, "'mirrored' parameter must be True or False"),
        ({"tracker": None}, ParameterError, "'tracker' parameter must be a Tracker"),
        # was: a raw AttributeError
        ({"encoder": "citi_pose"}, ParameterError, "'encoder' parameter must be a POVNetEncoder"),
    ],
    ids=["layout", "layout-none", "empty-user", "int-user", "mirrored-str", "tracker", "encoder"],
)
def test_a_monitor_refuses_bad_settings_when_made(change, error, says) -> None:
    tracker = Tracker(":memory:")
    options = {"encoder": small_encoder(), "tracker": tracker, "user": "ann", "layout": "citi"}
    options.update(change)
    encoder, given = options.pop("encoder"), options.pop("tracker")
    with pytest.raises(error, match=says):
        am.PoseMonitor(encoder, given, **options)
    tracker.close()


def test_a_monitor_refuses_a_frame_of_another_layout_and_keeps_its_stream(citi_clips) -> None:
    # was: taken by the sampler (frames are only compared with each other), and
    # the window failed to convert once the stream had run three seconds
    encoder = small_encoder()
    clips = [c for c in citi_clips if c["subject"] <= 6][:60]
    embeddings, motions = zip(
        *(encoder.encode_clip(c["positions"], layout="citi") for c in clips), strict=True
    )
    stream = np.concatenate([c["positions"] for c in citi_clips[200:202]])
    made = {}
    for refuse in (False, True):
        tracker = Tracker(":memory:")
        tracker.seed([str(c["action"]) for c in clips], np.stack(embeddings), np.stack(motions))
        monitor = am.PoseMonitor(encoder, tracker, user="ann", layout="citi")
        if refuse:
            with pytest.raises(ShapeError, match=r"citi frame must be \(19, 3\); got \(20, 3\)"):
                monitor.push(np.zeros((20, 3)), 1_700_000_000 - 1.0)
        made[refuse] = [
            (o.timestamp, o.state, o.label, o.d_min, o.mean_motion)
            for t, frame in enumerate(stream)
            if (o := monitor.push(frame, 1_700_000_000 + t / 30)) is not None
        ]
        tracker.close()
    assert made[True] == made[False] and len(made[True]) > 0
