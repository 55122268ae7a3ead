"""The small-data schedule, augmentation and ensembles (small generated data)."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch", exc_type=ImportError)

import adlstate_models as am  # noqa: E402
from adlstate import NonFiniteError, ParameterError, ShapeError, UnknownLabelError, skeleton  # noqa: E402
from adlstate_models.train import SCHEDULES, augment  # noqa: E402

from .test_models_training import generated, generated_windows, tiny_pose  # noqa: E402


def test_small_data_schedule_restores_the_best_validation_epoch() -> None:
    inputs, labels = generated(60)
    model = tiny_pose()
    result = am.train(
        model,
        inputs,
        labels,
        schedule="small_data",
        epochs=6,
        batch_size=16,
        restore_best=True,
        validation=0.3,
        progress=False,
    )
    f1s = [h["f1"] for h in result.history]
    assert len(f1s) == 6
    assert result.restored_epoch == 1 + int(np.argmax(f1s))  # the first best epoch
    validation_f1 = f1s[result.restored_epoch - 1]
    # the kept weights are that epoch's: re-scoring the validation split gives its F1
    rows = np.concatenate(
        [
            np.random.default_rng(0).permutation(np.flatnonzero(labels == c))[: round(20 * 0.3)]
            for c in range(3)
        ]
    )
    predicted = am.predict(model, {"joints": inputs["joints"][rows]})
    assert am.macro_scores(labels[rows], predicted)["f1"] == pytest.approx(validation_f1)


def test_schedules_are_named_and_overridable() -> None:
    inputs, labels = generated(30)
    with pytest.raises(UnknownLabelError, match="table1, small_data"):
        am.train(tiny_pose(), inputs, labels, schedule="fast", progress=False)
    with pytest.raises(ParameterError, match="validation split"):
        am.train(tiny_pose(), inputs, labels, restore_best=True, validation=0.0, progress=False)
    with pytest.raises(ParameterError, match="label_smoothing"):
        am.train(tiny_pose(), inputs, labels, label_smoothing=1.0, progress=False)
    result = am.train(tiny_pose(), inputs, labels, schedule="small_data", epochs=2, progress=False)
    # small_data trains on every clip and keeps the last epoch
    assert len(result.history) == 2 and result.restored_epoch is None
    assert "f1" not in result.history[-1] and np.isnan(result.best_f1)
    assert SCHEDULES["small_data"]["weight_decay"] > 0


def test_bad_values_are_refused_by_name_before_any_training(tmp_path) -> None:
    inputs, labels = generated(12)
    model = tiny_pose()
    before = [parameter.detach().clone() for parameter in model.parameters()]
    cases = [
        (
            ShapeError,
            "class indices \\(N,\\) of ints",
            lambda: am.train(model, inputs, labels * 0.5),
        ),
        (ShapeError, "class indices", lambda: am.train(model, inputs, None)),
        (ParameterError, "indices >= 0; got -1", lambda: am.train(model, inputs, labels - 1)),
        (
            ParameterError,
            "Label 3 is beyond the model's 3 classes",
            lambda: am.train(model, inputs, labels + 1),
        ),
        (
            ParameterError,
            "dict of the model's input tensors",
            lambda: am.train(model, None, labels),
        ),
        (
            ParameterError,
            "dict of the model's input tensors",
            lambda: am.predict(model, {"joints": [1]}),
        ),
        (
            ParameterError,
            "must be a SkeletonSet; got ndarray",
            lambda: am.skeleton_inputs(np.zeros(3)),
        ),
        (
            ParameterError,
            "must be a POVNet or an Ensemble; got NoneType",
            lambda: am.POVNetEncoder(None),
        ),
        (UnknownLabelError, "Unknown model \\[\\]", lambda: am.create_model([])),
        (UnknownLabelError, "Unknown pretrained model \\[\\]", lambda: am.load_pretrained([])),
        (am.CheckpointError, "must be a file path; got NoneType", lambda: am.load_checkpoint(None)),
    ]
    for error, message, call in cases:
        with pytest.raises(error, match=message):
            call()
    encoder = am.POVNetEncoder(model)
    with pytest.raises(ShapeError, match="real numeric array"):
        encoder.encode("x" * 16)
    with pytest.raises(ShapeError, match="real numeric array; got dict"):
        encoder.encode({})
    with pytest.raises(ShapeError, match="3-d array"):
        encoder.encode(np.zeros(16))
    assert all(torch.equal(a, b) for a, b in zip(before, model.parameters(), strict=True))


def test_augmentation_turns_about_the_vertical_rescales_and_mirrors() -> None:
    windows, _ = generated_windows(8)
    joints = torch.tensor(skeleton.prepare(windows), dtype=torch.float32)
    generator = torch.Generator().manual_seed(0)
    turned = augment(joints, am.Augmentation(rotation=0.5, scale=0.0), generator)
    # heights and horizontal distances from the origin are kept
    torch.testing.assert_close(turned[..., 2], joints[..., 2])
    torch.testing.assert_close(turned[..., :2].norm(dim=-1), joints[..., :2].norm(dim=-1))
    assert not torch.allclose(turned, joints)
    mirrored = augment(joints, am.Augmentation(0.0, 0.0, mirror=1.0), generator)
    left, right = skeleton.joint_index("left_hand"), skeleton.joint_index("right_hand")
    torch.testing.assert_close(mirrored[:, :, left, 0], -joints[:, :, right, 0])
    torch.testing.assert_close(mirrored[:, :, left, 1:], joints[:, :, right, 1:])
    scaled = augment(joints, am.Augmentation(0.0, 0.2), generator)
    ratio = scaled.flatten(1).norm(dim=1) / joints.flatten(1).norm(dim=1)
    assert ((ratio > 0.8 - 1e-6) & (ratio < 1.2 + 1e-6)).all()


def test_an_ensemble_is_a_model_and_an_encoder() -> None:
    windows, labels = generated_windows(30)
    data = am.SkeletonSet(windows, labels, ("a", "b", "c"), np.ones(30, dtype=np.int64))
    config = {"gcn_hidden": 16, "attention_heads": 2, "fusion_channels": 16, "embedding_dim": 8}
    ensemble, results = am.train_ensemble(data, members=3, epochs=2, config=config)
    assert len(results) == 3 and ensemble.config.embedding_dim == 24
    inputs = am.skeleton_inputs(data)
    with torch.no_grad():
        mean = torch.stack([torch.softmax(m(inputs), 1) for m in ensemble.members]).mean(0)
        torch.testing.assert_close(ensemble(inputs).exp(), mean)
    encoder = am.POVNetEncoder(ensemble)
    assert encoder.encode(windows[0]).shape == (24,)
    weight = am.balance_motion(ensemble, data)
    assert am.POVNetEncoder(ensemble).encode(windows[0]).shape == (24 + 19,) and weight > 0
    with pytest.raises(ParameterError, match="at least one member"):
        am.Ensemble([])
    other = am.create_model("povnet_plus_pose", classes=4, **config)
    with pytest.raises(ParameterError, match="classes"):
        am.Ensemble([ensemble.members[0], other])


def test_augmentation_crops_in_time_and_adds_noise() -> None:
    # every coordinate of frame t is t, so a crop shows as an evenly spaced span of times
    ramp = torch.arange(16.0)[None, :, None, None].expand(64, 16, 19, 3).contiguous()
    generator = torch.Generator().manual_seed(0)
    still = am.Augmentation(rotation=0.0, scale=0.0)
    torch.testing.assert_close(augment(ramp, still, generator), ramp)
    cropped = augment(ramp, am.Augmentation(rotation=0.0, scale=0.0, crop=0.6), generator)
    times = cropped[:, :, 0, 0]
    steps = times.diff(dim=1)
    torch.testing.assert_close(steps, steps[:, :1].expand_as(steps))
    assert (times >= 0).all() and (times <= 15 + 1e-5).all()
    span = times[:, -1] - times[:, 0]
    assert (span >= 0.6 * 15 - 1e-4).all() and (span < 15).all() and span.std() > 0
    noisy = augment(ramp, am.Augmentation(rotation=0.0, scale=0.0, noise=0.05), generator)
    assert float((noisy - ramp).std()) == pytest.approx(0.05, rel=0.05)


def test_cosine_decay_and_label_smoothing_resume_on_schedule(tmp_path) -> None:
    inputs, labels = generated(30)
    options = {"cosine": True, "label_smoothing": 0.1, "lr": 1e-3, "progress": False}
    straight = am.train(tiny_pose(), inputs, labels, epochs=4, **options)
    lrs = [h["lr"] for h in straight.history]
    assert lrs == pytest.approx([1e-3 * 0.5 * (1 + np.cos(np.pi * e / 4)) for e in range(4)])
    model = tiny_pose()
    path = tmp_path / "run.pt"
    am.train(model, inputs, labels, epochs=2, checkpoint=path, **options)
    resumed = am.train(model, inputs, labels, epochs=4, checkpoint=path, resume=True, **options)
    # the decay is a function of the epoch of the whole run, not of the restart
    assert [h["lr"] for h in resumed.history[2:]] == pytest.approx(lrs[2:])


def _with_nan(inputs):
    joints = inputs["joints"].clone()
    joints[1, 2, 3, 0] = float("nan")
    return {"joints": joints}


@pytest.mark.parametrize(
    ("options", "error", "says"),
    [
        # was: taken for "schedule", so the schedule's augmentation ran
        ({"schedule": "small_data", "augmentation": "none"}, ParameterError, "'augmentation'"),
        # was: no training and an empty history, or a ZeroDivisionError with cosine
        ({"epochs": 0}, ParameterError, "'epochs' parameter must be an int >= 1"),
        ({"epochs": 0, "cosine": True}, ParameterError, "'epochs'"),
        ({"epochs": 1.5}, ParameterError, "'epochs'"),
        # was: a NaN model (inf), torch's ValueError (-1, NaN)
        ({"lr": float("inf")}, NonFiniteError, "'lr' parameter must be finite; got inf"),
        ({"lr": -1.0}, ParameterError, "'lr' parameter must be > 0; got -1.0"),
        # was: no batches and a NaN loss (-1), a raw ValueError from range (0)
        ({"batch_size": -1}, ParameterError, "'batch_size'"),
        ({"batch_size": 0}, ParameterError, "'batch_size'"),
        ({"weight_decay": -1e-4}, ParameterError, "'weight_decay' parameter of train .* >= 0"),
        ({"seed": -1}, ParameterError, "'seed' parameter must be an int >= 0"),
        # was: a TypeError (unhashable, or str compared with float)
        ({"schedule": ["table1"]}, UnknownLabelError, "Unknown training schedule"),
        ({"validation": "0.3"}, ParameterError, "'validation' parameter must be a real number"),
        (
            {"validation": 1.0},
            ParameterError,
            r"'validation' parameter of train .* \[0, 1\); got 1.0",
        ),
        ({"validation": float("nan")}, NonFiniteError, "'validation'"),
        ({"label_smoothing": "0.1"}, ParameterError, "'label_smoothing'"),
        # was: read by its truth
        ({"restore_best": "no", "validation": 0.3}, ParameterError, "'restore_best'"),
        ({"cosine": 1}, ParameterError, "'cosine' parameter must be True or False"),
        ({"checkpoint": 3}, ParameterError, "'checkpoint' parameter must be a file path"),
    ],
    ids=[
        "augmentation-name",
        "no-epochs",
        "no-epochs-cosine",
        "fractional-epochs",
        "infinite-lr",
        "negative-lr",
        "negative-batch",
        "empty-batch",
        "negative-weight-decay",
        "negative-seed",
        "schedule-list",
        "validation-str",
        "validation-one",
        "validation-nan",
        "label-smoothing-str",
        "restore-best-str",
        "cosine-int",
        "checkpoint-int",
    ],
)
def test_train_refuses_bad_settings_before_touching_the_model(options, error, says) -> None:
    inputs, labels = generated(12)
    model = tiny_pose()
    before = {k: v.clone() for k, v in model.state_dict().items()}
    with pytest.raises(error, match=says):
        am.train(model, inputs, labels, progress=False, **options)
    after = model.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)


def test_train_and_predict_refuse_inputs_that_are_not_finite(tmp_path) -> None:
    # was: a NaN loss and NaN weights, saved to a checkpoint no loader takes,
    # and a prediction of class 0 for a NaN clip
    inputs, labels = generated(12)
    model = tiny_pose()
    path = tmp_path / "run.pt"
    says = r"'inputs' tensor 'joints' must be finite; got nan at index \(1, 2, 3, 0\)"
    with pytest.raises(NonFiniteError, match=says):
        am.train(model, _with_nan(inputs), labels, epochs=1, checkpoint=path, progress=False)
    assert not path.exists()
    with pytest.raises(NonFiniteError, match=says):
        am.predict(model, _with_nan(inputs))
    with pytest.raises(ParameterError, match=r"'joints' must be floating-point; got torch\.int64"):
        am.predict(model, {"joints": inputs["joints"].long()})
    # a class not detected is NaN in 'objects', as centroids writes it: taken
    objects = torch.full((12, 38, 2), float("nan"))
    am.predict(am.create_model("povnet_plus_tiny"), {**_video_inputs(12), "objects": objects})


def _video_inputs(count):
    return {
        "joints": torch.zeros(count, 16, 19, 3),
        "video": torch.rand(count, 3, 16, 64, 64),
    }


def test_predict_takes_no_samples_and_refuses_a_bad_batch_size() -> None:
    inputs, _ = generated(12)
    model = tiny_pose()
    # was: a raw ValueError (nothing to concatenate)
    empty = am.predict(model, {"joints": inputs["joints"][:0]})
    assert empty.shape == (0,) and empty.dtype == np.int64
    for bad in (0, -1, 2.5):
        with pytest.raises(ParameterError, match="'batch_size'"):
            am.predict(model, inputs, batch_size=bad)


def test_macro_scores_refuse_predictions_of_another_length() -> None:
    # was: one prediction broadcast against every label: precision 1.0, recall 0.5
    with pytest.raises(ShapeError, match="one length; got 3 and 1"):
        am.macro_scores(np.array([0, 1, 1]), np.array([1]))
    with pytest.raises(ShapeError, match="'predicted' must be class indices"):
        am.macro_scores(np.array([0, 1]), np.array([0.0, 1.0]))
    assert am.macro_scores(np.array([0, 1, 1]), np.array([0, 1, 0]))["recall"] == 0.75


@pytest.mark.parametrize(
    ("field", "value", "error"),
    [
        ("rotation", float("nan"), NonFiniteError),
        ("rotation", -0.1, ParameterError),
        ("scale", 1.0, ParameterError),
        ("mirror", 2.0, ParameterError),
        ("crop", 0.0, ParameterError),
        ("crop", 1.5, ParameterError),
        ("noise", -0.01, ParameterError),
        ("noise", "0.02", ParameterError),
    ],
)
def test_an_augmentation_out_of_range_is_refused_when_made(field, value, error) -> None:
    # was: taken, and a NaN turn or a crop of nothing trained a NaN model
    with pytest.raises(error, match=f"'{field}' parameter"):
        am.Augmentation(**{field: value})


def test_fine_tune_refuses_replay_inputs_of_other_tensors() -> None:
    # was: a raw KeyError
    inputs, labels = generated(12)
    with pytest.raises(ParameterError, match=r"'replay_inputs' must have .*\['joints'\]"):
        am.fine_tune(
            tiny_pose(),
            inputs,
            labels,
            replay_inputs={"motion": torch.zeros(12, 19)},
            replay_labels=labels,
            epochs=1,
            progress=False,
        )


@pytest.mark.parametrize(
    ("settings", "error", "message"),
    [
        # was: "pose" read letter by letter, refused as "no part 'p'"
        ({"parts": "pose"}, ParameterError, r"parts' of fine_tune must be a sequence.*str 'pose'"),
        ({"parts": ()}, ParameterError, r"'parts' of fine_tune name no part"),
        # was: an attribute that is no module, a raw AttributeError
        ({"parts": ("training",)}, ParameterError, r"no part 'training'; its parts are \["),
        ({"parts": (["pose"],)}, ParameterError, r"must be part names \(str\); got list"),
        ({"replay_fraction": "0.2"}, ParameterError, "replay_fraction"),
        # was: a ParameterError, as for a fraction out of range
        ({"replay_fraction": float("nan")}, NonFiniteError, "replay_fraction"),
        # was: a raw ValueError from numpy's generator
        ({"seed": -1}, ParameterError, r"'seed' parameter must be an int >= 0"),
        # was: replay labels shorter than their inputs, a raw IndexError; longer,
        # taken, and the replay drew labels of other samples
        ({"replay_labels": np.arange(3)}, ShapeError, r"'replay_labels' hold 3 labels for 12"),
        ({"replay_labels": np.arange(20) % 3}, ShapeError, r"'replay_labels' hold 20 labels"),
        ({"labels": np.arange(5) % 3}, ShapeError, r"'labels' hold 5 labels for 12 samples"),
        ({"replay_labels": np.full(12, 0.5)}, ShapeError, r"'replay_labels' must be class indices"),
        # was: a ParameterError only because the object had no part 'pose'
        ({"model": None}, ParameterError, r"'model' of fine_tune must be a torch module.*NoneType"),
    ],
)
def test_fine_tune_refuses_bad_settings_before_touching_the_model(settings, error, message) -> None:
    inputs, labels = generated(12)
    model = tiny_pose()
    before = [parameter.detach().clone() for parameter in model.parameters()]
    arguments = {
        "model": model,
        "labels": labels,
        "replay_inputs": inputs,
        "replay_labels": labels,
        "epochs": 1,
        "progress": False,
    } | settings
    with pytest.raises(error, match=message):
        am.fine_tune(inputs=inputs, **arguments)
    assert all(torch.equal(a, b) for a, b in zip(before, model.parameters(), strict=True))


@pytest.mark.parametrize("parts", [["fusion"], np.array(["fusion"]), {"fusion": 1}.keys()])
def test_fine_tune_trains_only_the_parts_named_in_any_sequence(parts) -> None:
    # passes before the checks of parts too: a guard against refusing a sequence of names
    inputs, labels = generated(12)
    model = tiny_pose()
    before = {
        name: {key: value.clone() for key, value in part.state_dict().items()}
        for name, part in model.named_children()
    }
    am.fine_tune(
        model,
        inputs,
        labels,
        replay_inputs=inputs,
        replay_labels=labels,
        parts=parts,
        epochs=1,
        progress=False,
    )
    for name, part in model.named_children():
        changed = any(
            not torch.equal(value, before[name][key]) for key, value in part.state_dict().items()
        )
        assert changed == (name == "fusion"), name


@pytest.mark.parametrize(
    ("members", "message"),
    [
        ([], "at least one member"),
        # was: a raw AttributeError on .config
        (["pose"], "member 0 must be a POVNet or an Ensemble; got str"),
        (lambda: [tiny_pose(), torch.nn.Linear(2, 2)], "member 1 must be a POVNet .* got Linear"),
        (3, "'members' parameter must be a sequence"),
        # was: "must be a sequence", then the model's repr over dozens of lines
        (lambda: tiny_pose(), r"takes a sequence of members; got one POVNet \(pass \[model\]"),
        # was: taken, and member 1 ran on frames of member 0's size, not its own
        (
            lambda: [
                am.create_model("povnet_plus", video_size=32, x3d_depths=(1, 1, 1, 1)),
                am.create_model("povnet_plus", video_size=48, x3d_depths=(1, 1, 1, 1)),
            ],
            "member 1 differs from member 0 in 'video_size': 48 against 32",
        ),
    ],
)
def test_an_ensemble_refuses_members_it_cannot_run_as_one_model(members, message) -> None:
    with pytest.raises(ParameterError, match=message):
        am.Ensemble(members() if callable(members) else members)


def test_an_ensemble_takes_any_sequence_of_members_and_ensembles() -> None:
    # but for the generator these ran before the member checks: a guard against
    # refusing what ran
    first = am.Ensemble([tiny_pose(), tiny_pose()])
    assert len(am.Ensemble(first.members).members) == 2  # an nn.ModuleList
    # was: a raw TypeError (a generator has no [0])
    assert len(am.Ensemble(m for m in first.members).members) == 2
    nested = am.Ensemble([first, tiny_pose()])
    windows, _ = generated_windows(2)
    assert am.POVNetEncoder(nested).encode(windows[0]).shape == (48,)
    # without video, members may differ in the frame size they never use
    assert am.Ensemble([tiny_pose(), tiny_pose(video_size=64)]).config.video_size == 256
