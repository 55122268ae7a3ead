"""The encoder feeds the tracker; the sampler cuts a stream into windows."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch", exc_type=ImportError)

import adlstate_models as am  # noqa: E402
from adlstate import (  # noqa: E402
    Encoder,
    NonFiniteError,
    ParameterError,
    ShapeError,
    Tracker,
    motion_embedding,
    skeleton,
)


def test_embeddings_feed_tracker_observe_end_to_end(citi_clips) -> None:
    encoder = am.POVNetEncoder(am.create_model("povnet_plus_pose", classes=15))
    assert isinstance(encoder, Encoder) and encoder.embedding_dim == 128
    windows = [am.data.resample(skeleton.from_citi(c["positions"]), 16) for c in citi_clips[:120]]
    labels = [f"action_{c['action']}" for c in citi_clips[:120]]
    embeddings = np.stack([encoder.encode(w) for w in windows])
    motions = np.stack([motion_embedding(w) for w in windows])
    assert embeddings.dtype == np.float32 and np.isfinite(embeddings).all()
    tracker = Tracker(":memory:")
    tracker.seed(labels, embeddings, motions)
    made = tracker.observe("ann", encoder.encode(windows[7]), motion_embedding(windows[7]))
    assert made.state.value in {"seen", "atypical", "unseen", "non_adl"}
    assert made.id == 1


def test_full_encoder_with_video_objects_and_motion() -> None:
    model = am.create_model("povnet_plus_tiny", include_motion=True)
    encoder = am.POVNetEncoder(model)
    joints = np.random.default_rng(0).normal(size=(16, 19, 3))
    embedding = encoder.encode(
        joints,
        video=np.random.rand(3, 16, 64, 64).astype(np.float32),
        detections=[("cup", 0.4, 0.6), ("chair", 0.1, 0.9)],
    )
    assert embedding.shape == (model.config.embedding_dim + 19,)
    # M_u of the prepared joints, in body units, scaled by the config's weight
    prepared = skeleton.prepare(joints, centring=model.config.centring)
    np.testing.assert_allclose(embedding[:19], motion_embedding(prepared), rtol=1e-5)
    np.testing.assert_allclose(encoder.motion(joints), motion_embedding(prepared))
    with pytest.raises(ShapeError, match="video"):
        encoder.encode(joints)


def test_channels_last_gives_the_same_embedding() -> None:
    torch.manual_seed(0)
    model = am.create_model("povnet_plus_tiny")
    reference = am.create_model("povnet_plus_tiny")
    reference.load_state_dict(model.state_dict())
    fast = am.POVNetEncoder(model)
    plain = am.POVNetEncoder(reference, channels_last=False)
    assert fast.channels_last and not plain.channels_last
    conv = next(m for m in model.video.modules() if isinstance(m, torch.nn.Conv3d))
    assert conv.weight.is_contiguous(memory_format=torch.channels_last_3d)
    joints = np.random.default_rng(1).normal(size=(16, 19, 3))
    video = np.random.default_rng(2).random((3, 16, 64, 64), dtype=np.float32)
    np.testing.assert_allclose(
        fast.encode(joints, video=video), plain.encode(joints, video=video), rtol=1e-4, atol=1e-5
    )
    # the pose-only variant has no video backbone to lay out
    assert not am.POVNetEncoder(am.create_model("povnet_plus_pose")).channels_last


def test_sampler_keeps_every_sixth_frame_and_rolls() -> None:
    sampler = am.MultimodalSampler(video_size=32, image_size=48, hop=4)
    windows = []
    for frame in range(6 * 24):
        rgb = np.full((60, 80, 3), frame % 256, dtype=np.uint8)
        joints = np.full((19, 3), float(frame))
        window = sampler.push(rgb, joints, depth=np.ones((60, 80)))
        if window is not None:
            windows.append(window)
    assert [w.frame for w in windows] == [6 * 15, 6 * 19, 6 * 23]
    first = windows[0]
    assert first.video.shape == (3, 16, 32, 32) and first.image.shape == (3, 48, 48)
    assert first.joints.shape == (16, 19, 3) and first.depth.shape == (16, 32, 32)
    np.testing.assert_array_equal(first.joints[:, 0, 0], np.arange(0, 96, 6))
    assert first.video.max() <= 1.0


def test_precomputed_detections_become_centroids() -> None:
    table = am.centroids([("cup", 0.2, 0.4), ("cup", 0.4, 0.6), ("giraffe", 0.5, 0.5)])
    assert table.shape == (38, 2)
    np.testing.assert_allclose(table[am.detect.HOUSEHOLD_OBJECTS.index("cup")], [0.3, 0.5])
    assert np.isnan(table[0]).all()
    with pytest.raises(ParameterError, match=r"centroid \(1.5, 0.2\) outside"):
        am.centroids([("cup", 1.5, 0.2)])


@pytest.mark.parametrize("include_motion", [False, True])
def test_the_head_rule_scores_the_models_own_logits(include_motion) -> None:
    torch.manual_seed(3)
    model = am.create_model("povnet_plus_pose", classes=4, include_motion=include_motion)
    encoder = am.POVNetEncoder(model)
    joints = np.random.default_rng(1).normal(size=(2, 16, 19, 3))
    embeddings = np.stack([encoder.encode(w) for w in joints])
    with torch.inference_mode():
        direct = torch.cat([model(encoder.inputs(w)) for w in joints]).double().numpy()
    np.testing.assert_allclose(encoder.logits(embeddings), direct, rtol=1e-5, atol=1e-6)
    with pytest.raises(ParameterError, match="4 classes"):
        encoder.head_rule()
    rule = encoder.head_rule(labels=["a", "b", "c", "d"])
    assert rule.name == "max_logit"
    np.testing.assert_allclose(
        rule.scores(embeddings.astype(np.float64), [], labels=["c"])[:, 0],
        -direct[:, 2],
        rtol=1e-5,
        atol=1e-6,
    )
    with pytest.raises(ShapeError, match=r"\(N, \d+\)"):
        encoder.logits(embeddings[:, :5])


@pytest.mark.parametrize(
    ("embeddings", "error", "says"),
    [
        (lambda d: np.array([["a"] * d]), ShapeError, "str values"),
        (lambda d: np.ones((1, d)) + 1j, ShapeError, "complex values"),
        (lambda d: np.ones((1, d), dtype=bool), ShapeError, "bool values"),
        (lambda d: [[1.0] * d, [1.0]], ShapeError, "real numeric array"),
        (lambda d: np.full((1, d), np.nan), NonFiniteError, "finite; got nan"),
        (lambda d: np.full((1, d), 1e300), NonFiniteError, r"1e\+13 in magnitude"),
        (lambda d: np.ones(d), ShapeError, "2-d array"),
    ],
    ids=["str", "complex", "bool", "ragged", "nan", "1e300", "1-d"],
)
def test_logits_validates_embeddings_as_encode_does_joints(embeddings, error, says) -> None:
    # was: a raw ValueError for strings, NaN logits for NaN or 1e300, complex
    # silently truncated
    model = am.create_model("povnet_plus_pose", classes=4)
    encoder = am.POVNetEncoder(model)
    with pytest.raises(error, match=says):
        encoder.logits(embeddings(encoder.embedding_dim))
    assert np.isfinite(encoder.logits(np.full((2, encoder.embedding_dim), 1e13))).all()


def _tiny_video_encoder() -> am.POVNetEncoder:
    torch.manual_seed(0)
    return am.POVNetEncoder(am.create_model("povnet_plus_tiny"))


_JOINTS = np.random.default_rng(4).normal(size=(16, 19, 3))
_VIDEO = np.random.default_rng(5).random((3, 16, 64, 64), dtype=np.float32)


@pytest.mark.parametrize(
    ("video", "error", "says"),
    [
        # was: NaN or infinite embeddings, or 1e20 taken
        (lambda: np.full((3, 16, 64, 64), np.nan, np.float32), NonFiniteError, "got nan at"),
        (lambda: np.full((3, 16, 64, 64), -np.inf), NonFiniteError, "got -inf at"),
        (lambda: np.full((3, 16, 64, 64), 1e300), NonFiniteError, r"1e\+13 .* got 1e\+300 at"),
        (lambda: _VIDEO * 1e20, NonFiniteError, r"'video' parameter must hold values of at most"),
        # was: a raw RuntimeError from torch (memory format, conv3d, the fusion's cat)
        (lambda: _VIDEO[0], ShapeError, r"\(3, 16, 64, 64\) .* got \(16, 64, 64\)"),
        (lambda: _VIDEO[None], ShapeError, r"got \(1, 3, 16, 64, 64\)"),
        (lambda: _VIDEO[:1], ShapeError, r"got \(1, 16, 64, 64\)"),
        (lambda: _VIDEO[:, :8], ShapeError, r"16 frames of 64 x 64\); got \(3, 8, 64, 64\)"),
        (lambda: _VIDEO.transpose(1, 2, 3, 0), ShapeError, r"got \(16, 64, 64, 3\)"),
        (lambda: _VIDEO[:, :0], ShapeError, r"got \(3, 0, 64, 64\)"),
        # was: taken, on frames of a size the backbone was not made for
        (lambda: _VIDEO[:, :, :32, :32], ShapeError, r"got \(3, 16, 32, 32\)"),
        # was: 8-bit frames taken as values up to 255
        (lambda: (_VIDEO * 255).astype(np.uint8), ShapeError, "floats .* dtype uint8 .* 255"),
        (lambda: torch.zeros((3, 16, 64, 64), dtype=torch.uint8), ShapeError, "torch.uint8"),
        (lambda: _VIDEO.astype(np.int64), ShapeError, "dtype int64"),
        (lambda: _VIDEO > 0.5, ShapeError, "dtype bool"),
        # was: a raw ValueError from numpy
        (lambda: np.full((3, 16, 64, 64), "a"), ShapeError, "floats .* dtype <U1"),
        (lambda: [[[[0.5]]], [[[0.5, 0.5]]]], ShapeError, "'video' parameter must be a real"),
        (
            lambda: np.ma.masked_array(_VIDEO, mask=_VIDEO > 0.99),
            ShapeError,
            "'video' parameter .* masked value",
        ),
    ],
    ids=[
        "nan",
        "inf",
        "1e300",
        "beyond-value-max",
        "rank-3",
        "batched",
        "one-channel",
        "8-frames",
        "frames-last",
        "empty",
        "32-pixels",
        "uint8",
        "tensor-uint8",
        "int64",
        "bool",
        "str",
        "ragged",
        "masked",
    ],
)
def test_the_video_is_validated_as_the_joints_are(video, error, says) -> None:
    encoder = _tiny_video_encoder()
    with pytest.raises(error, match=says):
        encoder.encode(_JOINTS, video=video(), detections=[])
    with pytest.raises(error, match=says):
        encoder.encode_clip(
            np.repeat(_JOINTS, 2, axis=0), layout="nuitrack", video=video(), detections=[]
        )


def test_a_valid_video_is_taken_from_numpy_or_torch_in_any_float_dtype() -> None:
    encoder = _tiny_video_encoder()
    reference = encoder.encode(_JOINTS, video=_VIDEO, detections=[])
    assert np.isfinite(reference).all()
    for same in (
        _VIDEO.astype(np.float64),
        np.asfortranarray(_VIDEO),
        torch.from_numpy(_VIDEO).requires_grad_(),
        torch.from_numpy(_VIDEO).to(torch.bfloat16),
    ):
        np.testing.assert_allclose(
            encoder.encode(_JOINTS, video=same, detections=[]), reference, rtol=0.05, atol=0.01
        )


@pytest.mark.parametrize(
    ("detections", "says"),
    [
        # was: a raw ValueError (unpacking) or TypeError (comparing a str with floats)
        ([("cup", 0.5)], r"'detections\[0\]' must be a \(name, u, v\) triple .*; got tuple"),
        (("cup", 0.5, 0.5), r"'detections\[0\]' must be a \(name, u, v\) .*; got str 'cup'"),
        ("cup", "'detections' parameter must be a sequence"),
        ([("cup", 0.5, 0.5), ("cup", "0.5", 0.5)], r"detections\[1\].* str '0.5'"),
        # was: taken as 1.0, and as no class at all
        ([("cup", True, 0.5)], r"not a real number: bool True"),
        ([(3, 0.5, 0.5)], r"'detections\[0\]' class name must be a str; got int 3"),
        # as before
        ([("cup", np.nan, 0.5)], r"centroid \(nan, 0.5\) outside"),
    ],
    ids=["pair", "bare-triple", "str", "str-coordinate", "bool", "int-name", "nan"],
)
def test_detections_are_validated_by_name(detections, says) -> None:
    with pytest.raises(ParameterError, match=says):
        am.centroids(detections)
    with pytest.raises(ParameterError, match=says):
        _tiny_video_encoder().encode(_JOINTS, video=_VIDEO, detections=detections)


def test_detections_as_an_array_are_refused_by_name() -> None:
    # was: a raw ValueError ("truth value of an array is ambiguous") in encode
    rows = np.array([("cup", 0.4, 0.6)], dtype=object)
    with pytest.raises(ParameterError, match=r"'detections\[0\]' must be a .* got ndarray"):
        _tiny_video_encoder().encode(_JOINTS, video=_VIDEO, detections=rows)


@pytest.mark.parametrize(
    ("arguments", "error", "says"),
    [
        # was: handed to YOLO, which downloads weights it does not find
        (lambda tmp: {"model": tmp / "missing.pt"}, ParameterError, r"missing.pt' is not on disk"),
        (lambda tmp: {"model": ""}, ParameterError, "'model' parameter must be a file path"),
        # was: taken, and every detection (or none) kept
        (lambda tmp: {"model": object(), "confidence": 1.5}, ParameterError, r"got 1.5"),
        (lambda tmp: {"model": object(), "confidence": np.nan}, NonFiniteError, "confidence"),
    ],
)
def test_the_yolo_detector_refuses_what_it_cannot_use_before_importing(
    tmp_path, arguments, error, says
) -> None:
    # checked before ultralytics is imported, so this runs without it
    with pytest.raises(error, match=says):
        am.detect.UltralyticsDetector(**arguments(tmp_path))


@pytest.mark.parametrize("export", ["weights.pt", "weights_openvino_model"])
def test_the_yolo_detector_hands_a_model_on_disk_to_ultralytics(tmp_path, export) -> None:
    path = tmp_path / export
    path.mkdir() if "." not in export else path.write_bytes(b"")
    # past the checks, the path goes on: without ultralytics its import fails;
    # with it, its own loader reads (and refuses) the empty export
    with pytest.raises(Exception) as caught:
        am.detect.UltralyticsDetector(path)
    assert not isinstance(caught.value, ParameterError), caught.value
    if isinstance(caught.value, ImportError):
        assert "needs the 'ultralytics' package" in str(caught.value)
