"""The hand-made feature encoder: its features, its fit, its cross-fitted seed, its file."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from adlstate import Encoder, ParameterError, ShapeError, Tracker, motion_embedding, skeleton
from adlstate.features import LANDMARKS, N_FEATURES, FeatureEncoder, clip_features

J = skeleton.joint_index
#: Where each side's joints stand (x for the right side; the left mirrors it), metres.
_SIDE = {
    "shoulder": (0.2, 0, 0.5), "elbow": (0.25, 0, 0.22), "wrist": (0.27, 0.05, -0.02),
    "hand": (0.28, 0.07, -0.1), "hip": (0.12, 0, 0), "knee": (0.12, 0.03, -0.45),
    "ankle": (0.12, 0, -0.88),
}  # fmt: skip


def standing() -> np.ndarray:
    """A standing body (19, 3), right-handed, z up, facing +y, in metres; the joints a
    Nuitrack skeleton does not measure (the trunk's) at 0, for skeleton.convert."""
    body = np.zeros((19, 3))
    body[J("head")] = (0, 0, 0.75)
    for side, sign in (("left", -1.0), ("right", 1.0)):
        for joint, (x, y, z) in _SIDE.items():
            body[J(f"{side}_{joint}")] = (sign * x, y, z)
    return body


#: Activities: which joints move, and where to, over the clip (metres).
_ACTIVITIES = {
    "raise right hand": {"right_hand": (0, 0.2, 0.9), "right_wrist": (0, 0.15, 0.8)},
    "raise left hand": {"left_hand": (0, 0.2, 0.9), "left_wrist": (0, 0.15, 0.8)},
    "reach forward": {"right_hand": (0, 0.5, 0.5), "left_hand": (0, 0.5, 0.5)},
    "kick": {"right_ankle": (0, 0.5, 0.3), "right_knee": (0, 0.3, 0.2)},
    "drink": {"right_hand": (0.1, 0.1, 0.8), "right_wrist": (0.1, 0.1, 0.7)},
}
FRAMES = 24


def clip(activity: str, person: np.random.Generator, trial: np.random.Generator) -> np.ndarray:
    """One performance: the body of ``person`` (its size and habits), moving as
    ``activity`` does, with the trial's own speed and noise; converted joints."""
    base = standing()
    habit = person.normal(scale=0.04, size=(19, 3))
    size = person.uniform(0.8, 1.2)
    t = np.linspace(0, 1, FRAMES) ** trial.uniform(0.7, 1.4)
    window = np.repeat(base[None], FRAMES, axis=0)
    for name, target in _ACTIVITIES[activity].items():
        amount = trial.uniform(0.7, 1.3) * (np.asarray(target) + habit[J(name)])
        window[:, J(name)] += np.sin(np.pi * t)[:, None] * amount
    window = window + trial.normal(scale=0.01, size=window.shape)
    return skeleton.convert(size * window, layout="nuitrack")


def clips_of(people: range, trials: int, seed: int = 0):
    clips, labels, groups = [], [], []
    for p in people:
        person = np.random.default_rng([seed, p])
        for activity in _ACTIVITIES:
            for k in range(trials):
                clips.append(clip(activity, person, np.random.default_rng([seed, p, k, 7])))
                labels.append(activity)
                groups.append(p)
    return np.stack(clips), labels, groups


def test_features_are_path_mean_spread_change_and_relations_of_the_prepared_clip() -> None:
    window = clip("kick", np.random.default_rng(1), np.random.default_rng(2))
    prepared = skeleton.prepare(window)
    features = clip_features(window)
    assert features.shape == (N_FEATURES,) == (295,)
    np.testing.assert_allclose(features[:19], motion_embedding(prepared), rtol=1e-12)
    np.testing.assert_allclose(features[19:76], prepared.mean(axis=0).ravel(), atol=1e-12)
    np.testing.assert_allclose(features[76:133], prepared.std(axis=0).ravel(), atol=1e-12)
    slope = np.polyfit(np.arange(FRAMES), prepared.reshape(FRAMES, -1), 1)[0]
    np.testing.assert_allclose(features[133:190], slope * (FRAMES - 1), atol=1e-9)
    head, right_hand = J("head"), J("right_hand")
    pair = [(a, b) for a, b in itertools.combinations(LANDMARKS, 2)].index(("head", "right_hand"))
    gap = np.linalg.norm(prepared[:, head] - prepared[:, right_hand], axis=1)
    relations = features[190:].reshape(5, 21)[:, pair]
    gap_slope = np.polyfit(np.arange(FRAMES), gap, 1)[0] * (FRAMES - 1)
    np.testing.assert_allclose(
        relations, [gap.mean(), gap.std(), gap.min(), gap.max(), gap_slope], atol=1e-9
    )
    batch = clip_features(np.stack([window, window]))
    assert batch.shape == (2, N_FEATURES)
    np.testing.assert_allclose(batch[1], features, atol=1e-12)


def test_a_clip_played_backwards_differs_only_in_its_changes() -> None:
    window = clip("drink", np.random.default_rng(3), np.random.default_rng(4))
    forward, backward = clip_features(window), clip_features(window[::-1])
    changes = np.zeros(N_FEATURES, dtype=bool)
    changes[133:190] = changes[190 + 4 * 21 :] = True
    np.testing.assert_allclose(backward[~changes], forward[~changes], atol=1e-9)
    np.testing.assert_allclose(backward[changes], -forward[changes], atol=1e-9)
    assert np.abs(forward[changes]).max() > 0.1


def test_features_ignore_where_the_sensor_stands_and_the_unit() -> None:
    window = clip("reach forward", np.random.default_rng(5), np.random.default_rng(6))
    turn = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(
        clip_features(100.0 * window @ turn.T + 3.0), clip_features(window), atol=1e-9
    )


def test_bad_clips_are_refused_by_name() -> None:
    window = clip("kick", np.random.default_rng(1), np.random.default_rng(2))
    with pytest.raises(ShapeError, match="2 frames"):
        clip_features(window[:1])
    with pytest.raises(ShapeError, match="19, 3"):
        clip_features(window[:, :18])
    broken = window.copy()
    broken[3, 4, 1] = np.nan
    with pytest.raises(ValueError, match="joints"):
        clip_features(broken)


def test_windows_of_different_lengths_are_each_taken_as_they_are() -> None:
    # a slower performance, another frame rate: each window's features are its own
    clips, labels, _ = clips_of(range(3), trials=2)
    windows = [c if i % 3 else skeleton.resample(c, 15 + i) for i, c in enumerate(clips)]
    features = clip_features(windows)
    assert features.shape == (len(windows), N_FEATURES)
    for i, window in enumerate(windows):
        np.testing.assert_allclose(features[i], clip_features(window), rtol=1e-12, atol=1e-12)
    encoder = FeatureEncoder.fit(windows, labels)
    embedded = encoder.encode_many(windows)
    for i, window in enumerate(windows):
        np.testing.assert_allclose(embedded[i], encoder.encode(window), rtol=1e-6, atol=1e-6)
    assert FeatureEncoder.fit_seed(windows, labels, [i % 2 for i in range(len(labels))])[
        1
    ].shape == (
        len(windows),
        4,
    )
    # an error in a ragged batch names its window, not its place among the same length
    broken = [w.copy() for w in windows]
    broken[4][2, 3, 0] = np.nan
    with pytest.raises(ValueError, match="Window 4 of 'clips'"):
        encoder.encode_many(broken)
    with pytest.raises(ShapeError, match=r"Window 3 of 'clips'.*2 frames"):
        clip_features([windows[0], windows[1], windows[2], windows[3][:1]])
    with pytest.raises(ShapeError, match="Window 1 of the 'clips' parameter is not an array"):
        clip_features([windows[0], [[1.0], [1.0, 2.0]]])


def test_the_encoder_separates_the_activities_of_people_it_never_saw() -> None:
    clips, labels, _ = clips_of(range(6), trials=3)
    encoder = FeatureEncoder.fit(clips, labels)
    assert isinstance(encoder, Encoder)
    assert encoder.embedding_dim == len(_ACTIVITIES) - 1
    embedded = encoder.encode_many(clips)
    assert embedded.dtype == np.float32 and embedded.shape == (len(labels), 4)
    np.testing.assert_array_equal(encoder.encode(clips[0]), embedded[0])
    names = list(_ACTIVITIES)
    centres = np.stack([embedded[np.asarray(labels) == a].mean(axis=0) for a in names])
    new_clips, new_labels, _ = clips_of(range(100, 104), trials=2, seed=1)
    new = encoder.encode_many(new_clips)
    nearest = np.linalg.norm(new[:, None] - centres[None], axis=2).argmin(axis=1)
    accuracy = np.mean([names[i] == label for i, label in zip(nearest, new_labels, strict=True)])
    assert accuracy >= 0.9


def test_rounding_in_the_body_frame_does_not_move_an_embedding() -> None:
    """Features the body frame fixes (the hips' height is 0 up to rounding) must not
    be standardised into unit-spread noise: a turned sensor moves nothing."""
    clips, labels, _ = clips_of(range(3), trials=2)
    encoder = FeatureEncoder.fit(clips, labels)
    turn = np.array([[0.6, -0.8, 0.0], [0.8, 0.6, 0.0], [0.0, 0.0, 1.0]])
    embedded = encoder.encode_many(clips)
    np.testing.assert_allclose(
        encoder.encode_many(clips @ turn.T + 2.5), embedded, atol=1e-5 * np.abs(embedded).max()
    )


def test_cross_fitted_seed_embeddings_spread_as_new_peoples_do() -> None:
    """In-sample embeddings sit closer to their activity than a new person's;
    cross-fitted ones do not (the claim fit_seed makes)."""
    clips, labels, groups = clips_of(range(6), trials=2)
    encoder, crossed = FeatureEncoder.fit_seed(clips, labels, groups)
    assert crossed.dtype == np.float32 and crossed.shape == (len(labels), encoder.embedding_dim)
    in_sample = encoder.encode_many(clips)
    new_clips, new_labels, _ = clips_of(range(200, 206), trials=2, seed=2)
    new = encoder.encode_many(new_clips)

    def spread(embedded: np.ndarray, of: list[str]) -> float:
        of_array = np.asarray(of)
        distances = [
            np.linalg.norm(
                embedded[of_array == a] - in_sample[np.asarray(labels) == a].mean(axis=0), axis=1
            )
            for a in _ACTIVITIES
        ]
        return float(np.median(np.concatenate(distances)))

    tight, crossed_spread, new_spread = (
        spread(in_sample, labels),
        spread(crossed, labels),
        spread(new, new_labels),
    )
    assert tight < 0.8 * new_spread
    assert abs(np.log(crossed_spread / new_spread)) < abs(np.log(tight / new_spread))


def test_the_encoder_feeds_a_tracker() -> None:
    clips, labels, groups = clips_of(range(6), trials=2)
    encoder, crossed = FeatureEncoder.fit_seed(clips, labels, groups)
    motions = np.stack([motion_embedding(c) for c in clips])
    with Tracker(":memory:") as tracker:
        tracker.seed(labels, crossed, motions, groups=groups)
        performance = clip("kick", np.random.default_rng([9, 9]), np.random.default_rng(10))
        observation = tracker.observe(
            "ann", encoder.encode(performance), motion_embedding(performance)
        )
    assert observation.label == "kick"


def test_save_and_load_give_the_same_encoder(tmp_path) -> None:
    clips, labels, _ = clips_of(range(3), trials=2)
    encoder = FeatureEncoder.fit(clips, labels)
    path = tmp_path / "encoder.npz"
    encoder.save(path)
    loaded = FeatureEncoder.load(path)
    np.testing.assert_array_equal(loaded.encode_many(clips), encoder.encode_many(clips))
    assert repr(loaded) == "FeatureEncoder(features=295, embedding_dim=4)"


def test_a_foreign_or_hostile_file_is_refused_by_name(tmp_path) -> None:
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a zip at all")
    with pytest.raises(ParameterError, match=r"garbage\.npz"):
        FeatureEncoder.load(garbage)
    pickled = tmp_path / "pickled.npz"
    np.savez(
        pickled,
        mean=np.array([object()]),
        scale=np.ones(N_FEATURES),
        projection=np.ones((N_FEATURES, 2)),
    )
    with pytest.raises(ParameterError, match=r"pickled\.npz"):
        FeatureEncoder.load(pickled)
    wrong = tmp_path / "wrong.npz"
    np.savez(
        wrong, mean=np.zeros(N_FEATURES), scale=np.ones(N_FEATURES), projection=np.ones((12, 2))
    )
    with pytest.raises(ParameterError, match="projection"):
        FeatureEncoder.load(wrong)
    nan = tmp_path / "nan.npz"
    np.savez(
        nan,
        mean=np.full(N_FEATURES, np.nan),
        scale=np.ones(N_FEATURES),
        projection=np.ones((N_FEATURES, 2)),
    )
    with pytest.raises(ParameterError, match="'mean' holds NaN"):
        FeatureEncoder.load(nan)
    bare = tmp_path / "bare.npy"
    np.save(bare, np.ones(3))
    with pytest.raises(ParameterError, match=r"bare\.npy.*one array"):
        FeatureEncoder.load(bare)
    other = tmp_path / "other.npz"
    np.savez(other, weights=np.ones(3))
    with pytest.raises(ParameterError, match="exactly the arrays"):
        FeatureEncoder.load(other)


def test_bad_fits_are_refused_by_name() -> None:
    clips, labels, groups = clips_of(range(2), trials=1)
    with pytest.raises(ParameterError, match="two activities"):
        FeatureEncoder.fit(clips[:2], ["kick", "kick"])
    with pytest.raises(ShapeError, match="one entry per clip"):
        FeatureEncoder.fit(clips, labels[:-1])
    with pytest.raises(ParameterError, match="two groups"):
        FeatureEncoder.fit_seed(clips, labels, [0] * len(labels))
    with pytest.raises(ShapeError, match="batch"):
        FeatureEncoder.fit(clips[0], labels[:1])
    with pytest.raises(ShapeError, match=r"Window 1 .* must be \(T, 19, 3\); got shape \(10, 19\)"):
        FeatureEncoder.fit([clips[0], clips[1][:10, :, 0]], labels[:2])
    with pytest.raises(ParameterError, match=r"hashable\); got \[1\] at index 0"):
        FeatureEncoder.fit(clips, [[1]] * len(labels))
    with pytest.raises(ParameterError, match=r"two activities; got \[\]"):
        FeatureEncoder.fit(np.empty((0, FRAMES, 19, 3)), [])
    # without person 0, only one activity is left to fit on
    lonely = [labels[0] if p == 1 else label for label, p in zip(labels, groups, strict=True)]
    with pytest.raises(ParameterError, match="two activities"):
        FeatureEncoder.fit_seed(clips, lonely, groups)
    encoder = FeatureEncoder.fit(clips, labels)
    with pytest.raises(ShapeError, match="one window"):
        encoder.encode(clips)
    assert encoder.encode_many(np.empty((0, FRAMES, 19, 3))).shape == (0, 4)
    assert clip_features(np.empty((0, FRAMES, 19, 3))).shape == (0, N_FEATURES)


def test_citi_held_out_subjects_are_recognised(citi_clips) -> None:
    """Real skeletons: fitted on CITI subjects 1-6, the nearest activity centre
    names the activity of 85% of the clips of subjects 7-10 or more (15 activities;
    chance 7%; 95% measured)."""
    joints = np.stack([skeleton.from_citi(c["positions"]) for c in citi_clips])
    actions = np.array([c["action"] for c in citi_clips])
    subjects = np.array([c["subject"] for c in citi_clips])
    seed = subjects <= 6
    encoder = FeatureEncoder.fit(joints[seed], actions[seed].tolist())
    embedded = encoder.encode_many(joints)
    names = np.unique(actions[seed])
    centres = np.stack([embedded[seed & (actions == a)].mean(axis=0) for a in names])
    nearest = names[np.linalg.norm(embedded[~seed][:, None] - centres[None], axis=2).argmin(axis=1)]
    assert np.mean(nearest == actions[~seed]) >= 0.85


def _state() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(4)
    return {
        "mean": rng.normal(size=N_FEATURES),
        "scale": rng.uniform(0.5, 2.0, size=N_FEATURES),
        "projection": rng.normal(size=(N_FEATURES, 3)),
    }


def test_save_refuses_what_is_not_a_file_path_and_names_what_cannot_be_written(tmp_path) -> None:
    # was: an int was taken for a file descriptor, written into and closed (an
    # application's open log); a folder or a missing folder raised a raw OSError
    encoder = FeatureEncoder(**_state())
    log = tmp_path / "app.log"
    with open(log, "w") as file:
        file.write("app log\n")
        file.flush()
        with pytest.raises(ParameterError, match="'path' parameter must be a file path"):
            encoder.save(file.fileno())
        file.write("still open\n")
    assert log.read_text() == "app log\nstill open\n"
    for path in (tmp_path, tmp_path / "no" / "such" / "encoder.npz"):
        with pytest.raises(ParameterError, match="Cannot save the FeatureEncoder to"):
            encoder.save(path)
    encoder.save(str(tmp_path / "ok.npz"))
    assert repr(FeatureEncoder.load(tmp_path / "ok.npz")) == repr(encoder)


@pytest.mark.parametrize(
    ("key", "value", "says"),
    [
        ("mean", np.zeros(N_FEATURES) + 1j, "complex values"),
        ("mean", np.array(["0.5"] * N_FEATURES), "str values"),
        ("scale", np.ones(N_FEATURES, dtype=bool), "bool values"),
        (
            "projection",
            np.full((N_FEATURES, 3), 1e300),
            r"1e\+300 at index \(0, 0\), beyond 1e\+13",
        ),
        (
            "scale",
            np.full(N_FEATURES, 1e-300),
            r"'scale' must be at least 1e-09 .*; got 1e-300 at index 0",
        ),
        ("scale", np.zeros(N_FEATURES), "'scale' must be at least 1e-09"),
    ],
    ids=["complex", "str", "bool", "huge", "tiny-scale", "zero-scale"],
)
def test_load_refuses_arrays_that_are_not_an_encoders(tmp_path, key, value, says) -> None:
    # was: complex lost its imaginary part, "0.5" was parsed, bools taken as
    # 0 and 1, and scale 1e-300 with projection 1e300 made every embedding NaN
    state = _state()
    state[key] = value
    path = tmp_path / "tampered.npz"
    np.savez(path, **state)
    with pytest.raises(ParameterError, match=says):
        FeatureEncoder.load(path)
    with pytest.raises(ParameterError, match=says):
        FeatureEncoder(**state)


def test_an_encoder_within_the_bounds_gives_finite_embeddings() -> None:
    state = _state()
    state["scale"][:] = 1e-9
    state["projection"][:] = 1e13
    window = skeleton.prepare(standing()[None].repeat(FRAMES, axis=0))
    assert np.isfinite(FeatureEncoder(**state).encode(window)).all()


def test_ragged_or_masked_clips_are_refused_by_name() -> None:
    # was: encode raised a raw numpy ValueError for ragged nested lists, and a
    # masked window had its mask dropped
    encoder = FeatureEncoder(**_state())
    ragged = [np.zeros((19, 3)).tolist(), np.zeros((5, 3)).tolist()]
    with pytest.raises(ShapeError, match="'joints' parameter must be a real numeric array"):
        encoder.encode(ragged)
    window = np.ma.masked_array(np.zeros((FRAMES, 19, 3)))
    window[2, 4, 0] = np.ma.masked
    with pytest.raises(ShapeError, match=r"masked value\(s\), the first at index \(2, 4, 0\)"):
        encoder.encode(window)
    with pytest.raises(ShapeError, match=r"Window 1 of the 'clips' parameter .* masked"):
        encoder.encode_many([np.zeros((FRAMES - 1, 19, 3)), window])
    with pytest.raises(ShapeError, match="masked"):
        clip_features(np.ma.stack([window, window]))
