"""Training, fine-tuning and checkpoints on small generated data."""

from __future__ import annotations

import os
import pickle
import re

import numpy as np
import pytest

torch = pytest.importorskip("torch", exc_type=ImportError)

import adlstate_models as am  # noqa: E402
from adlstate import NonFiniteError, ParameterError, ShapeError  # noqa: E402
from adlstate_models.checkpoint import CheckpointError  # noqa: E402


def generated(n=96, classes=3, seed=0):
    """Model inputs and labels of :func:`generated_windows`."""
    windows, labels = generated_windows(n, classes, seed)
    inputs = {"joints": torch.tensor(am.normalize_skeleton(windows), dtype=torch.float32)}
    return inputs, labels


def generated_windows(n=96, classes=3, seed=0):
    """Skeleton windows whose class is a distinct arm motion, easy to learn."""
    rng = np.random.default_rng(seed)
    base = rng.normal(size=(19, 3)) * 0.3
    base[4] = 0  # waist at the origin; hips apart, collar above, as a body
    base[13], base[16], base[2] = [-0.2, 0, 0], [0.2, 0, 0], [0, 0, 0.5]
    labels = np.arange(n) % classes
    t = np.linspace(0, 1, 16)[:, None]
    windows = np.repeat(base[None], 16, axis=0)[None].repeat(n, axis=0).copy()
    for i, label in enumerate(labels):
        windows[i, :, 12, label] += (
            np.sin(2 * np.pi * t[:, 0]) * 0.5
        )  # right hand moves on one axis
        windows[i] += rng.normal(size=(16, 19, 3)) * 0.02
    return windows, labels.astype(np.int64)


def tiny_pose(**overrides):
    torch.manual_seed(0)  # the same initial weights whatever ran before
    return am.create_model(
        "povnet_plus_pose",
        gcn_hidden=16,
        attention_heads=2,
        fusion_channels=16,
        embedding_dim=16,
        classes=3,
        **overrides,
    )


def test_training_makes_the_loss_fall_and_learns() -> None:
    inputs, labels = generated()
    model = tiny_pose()
    result = am.train(model, inputs, labels, epochs=25, lr=3e-3, batch_size=32, progress=False)
    assert result.history[-1]["loss"] < 0.5 * result.history[0]["loss"]
    assert result.best_f1 > 0.8
    assert set(result.history[-1]) >= {"loss", "precision", "recall", "f1"}


def test_training_resumes_from_its_checkpoint(tmp_path) -> None:
    inputs, labels = generated()
    path = tmp_path / "run.pt"
    options = {"lr": 3e-3, "batch_size": 32, "progress": False}
    straight = am.train(tiny_pose(), inputs, labels, epochs=4, checkpoint=path, **options)
    torch.manual_seed(0)
    model = tiny_pose()
    am.train(model, inputs, labels, epochs=2, checkpoint=tmp_path / "half.pt", **options)
    resumed = am.train(
        model, inputs, labels, epochs=4, checkpoint=tmp_path / "half.pt", resume=True, **options
    )
    assert [h["epoch"] for h in resumed.history] == [1.0, 2.0, 3.0, 4.0]
    assert am.load_checkpoint(path)["epoch"] == 4
    assert len(straight.history) == 4


def test_resuming_from_another_models_checkpoint_is_a_checkpoint_error(tmp_path) -> None:
    inputs, labels = generated()
    options = {"lr": 3e-3, "batch_size": 32, "progress": False}
    path = tmp_path / "other.pt"
    other = am.create_model("povnet_plus_pose", gcn_hidden=8, attention_heads=2, classes=3)
    am.train(other, inputs, labels, epochs=1, checkpoint=path, **options)
    with pytest.raises(CheckpointError, match=r"other\.pt"):
        am.train(tiny_pose(), inputs, labels, epochs=2, checkpoint=path, resume=True, **options)


def test_fine_tuning_trains_only_the_chosen_parts() -> None:
    inputs, labels = generated()
    model = am.create_model("povnet_plus_tiny", classes=3)
    full = {
        "joints": inputs["joints"][:24],
        "video": torch.rand(24, 3, 16, 64, 64),
        "objects": torch.full((24, 38, 2), float("nan")),
    }
    before = {name: p.detach().clone() for name, p in model.named_parameters()}
    running = model.video.stem[2].running_mean.clone()
    am.fine_tune(
        model,
        {k: v[:12] for k, v in full.items()},
        labels[:12],
        replay_inputs={k: v[12:] for k, v in full.items()},
        replay_labels=labels[12:24],
        replay_fraction=0.5,
        epochs=2,
        lr=1e-2,
        batch_size=8,
        progress=False,
    )
    for name, p in model.named_parameters():
        changed = not torch.equal(before[name], p.detach())
        if name.startswith(("video.", "head.")):
            assert not changed, name
    assert any(
        not torch.equal(before[n], p.detach())
        for n, p in model.named_parameters()
        if n.startswith("pose.")
    )
    assert torch.equal(running, model.video.stem[2].running_mean)  # frozen batch norm


def test_balance_motion_gives_both_parts_of_e_o_the_same_mean_norm(tmp_path) -> None:
    windows, labels = generated_windows(24)
    clips = am.SkeletonSet(windows, labels, ("a", "b", "c"), np.ones(24, dtype=np.int64))
    model = tiny_pose().eval()
    before = {k: v.clone() for k, v in model.state_dict().items()}
    weight = am.balance_motion(model, clips)
    assert model.config.include_motion and model.config.motion_weight == weight > 0
    assert all(torch.equal(before[k], v) for k, v in model.state_dict().items())
    encoder = am.POVNetEncoder(model)
    assert encoder.embedding_dim == 19 + 16
    embeddings = np.stack([encoder.encode(w) for w in windows]).astype(np.float64)
    motion_norm = np.linalg.norm(embeddings[:, :19], axis=1).mean()
    feature_norm = np.linalg.norm(embeddings[:, 19:], axis=1).mean()
    assert motion_norm == pytest.approx(feature_norm, rel=1e-4)
    path = tmp_path / "balanced.pt"
    am.save_checkpoint(path, model)
    assert am.load_model(path).config.motion_weight == weight
    with pytest.raises(ParameterError, match="at least one clip"):
        am.balance_motion(model, clips.subset(np.zeros(24, dtype=bool)))


def test_macro_scores_by_hand() -> None:
    truth = np.array([0, 0, 1, 1, 2])
    predicted = np.array([0, 1, 1, 1, 1])
    scores = am.macro_scores(truth, predicted)
    # class 0: P 1, R .5; class 1: P 2/4, R 1; class 2: P 0, R 0
    assert scores["precision"] == pytest.approx((1 + 0.5 + 0) / 3)
    assert scores["recall"] == pytest.approx((0.5 + 1 + 0) / 3)
    assert scores["f1"] == pytest.approx((2 / 3 + 2 / 3 + 0) / 3)


def test_checkpoints_round_trip_with_their_config(tmp_path) -> None:
    model = am.create_model("povnet_plus_tiny", classes=4).eval()
    path = tmp_path / "tiny.pt"
    am.save_checkpoint(path, model, epoch=3)
    loaded = am.load_model(path)
    assert loaded.config == model.config and loaded.name == "povnet_plus_tiny"
    inputs = {
        "joints": torch.randn(1, 16, 19, 3),
        "video": torch.rand(1, 3, 16, 64, 64),
        "objects": torch.rand(1, 38, 2),
    }
    with torch.no_grad():
        torch.testing.assert_close(loaded(inputs), model(inputs))


class _Exploit:
    def __reduce__(self):
        return (os.system, ("echo pwned > /tmp/adlstate_pwned",))


def test_a_malicious_pickle_is_refused_without_running(tmp_path) -> None:
    marker = "/tmp/adlstate_pwned"
    if os.path.exists(marker):
        os.remove(marker)
    path = tmp_path / "evil.pt"
    torch.save({"format": "adlstate-models-checkpoint", "version": 1, "payload": _Exploit()}, path)
    with pytest.raises(CheckpointError, match="not a trusted checkpoint"):
        am.load_checkpoint(path)
    assert not os.path.exists(marker)
    raw = tmp_path / "raw.pkl"
    raw.write_bytes(pickle.dumps(_Exploit()))
    with pytest.raises(CheckpointError):
        am.load_model(raw)
    assert not os.path.exists(marker)
    (tmp_path / "junk.pt").write_bytes(b"junk")
    with pytest.raises(CheckpointError):
        am.load_checkpoint(tmp_path / "junk.pt")


def test_etri_layout_loader_reads_generated_csvs(tmp_path) -> None:
    # The ETRI-Activity3D skeleton layout: one CSV per clip, a header row,
    # then frame, body, and per Kinect v2 joint x, y, z and further values.
    rng = np.random.default_rng(0)
    for action, person in ((1, 1), (1, 2), (5, 3)):
        rows = [
            "frameNum,bodyindexID,"
            + ",".join(f"j{j}_{c}" for j in range(25) for c in ("x", "y", "z", "dx", "dy"))
        ]
        for frame in range(30):
            for body in (0, 1):  # a second body in every frame is ignored
                values = rng.normal(size=(25, 5)).ravel()
                rows.append(f"{frame},{body}," + ",".join(f"{v:.5f}" for v in values))
        folder = tmp_path / f"P{person:03d}"
        folder.mkdir(exist_ok=True)
        (folder / f"A{action:03d}_P{person:03d}_G001_C001.csv").write_text("\n".join(rows))
    data = am.load_etri(tmp_path)
    assert data.joints.shape == (3, 16, 19, 3)
    assert sorted(data.labels.tolist()) == [0, 0, 4] and sorted(data.subjects.tolist()) == [1, 2, 3]
    train, test = am.cross_subject_split(data, {1, 2})
    assert len(train) == 2 and len(test) == 1
    with pytest.raises(ParameterError, match="No ETRI-Activity3D skeleton CSVs under"):
        am.load_etri(tmp_path / "P001" / "missing")


def test_load_citi_reads_the_clean_clips_converted(citi_dir, citi_clips) -> None:
    data = am.load_citi(citi_dir)
    assert data.joints.shape == (300, 16, 19, 3) and np.isfinite(data.joints).all()
    assert data.labels.tolist() == [c["action"] - 1 for c in citi_clips]
    assert data.subjects.tolist() == [c["subject"] for c in citi_clips]
    assert data.label_names == am.data.CITI_ACTIONS


def _citi_folder(root, clips: int = 3):
    """A folder in CITI's layout: ``clips`` clips of 10 frames, actions 1-3."""
    (root / "citi_data").mkdir(parents=True)
    (root / "citi_labels").mkdir()
    actions = np.arange(clips, dtype=np.uint8)[:, None] % 3 + 1
    np.save(root / "citi_labels" / "action_labels.npy", actions)
    np.save(root / "citi_labels" / "subject_labels.npy", np.ones((clips, 1), np.uint8))
    rng = np.random.default_rng(0)
    for index in range(1, clips + 1):
        np.save(root / "citi_data" / f"citi_data_{index:04d}.npy", rng.normal(size=(10, 57)))
    return root


@pytest.mark.parametrize(
    ("damage", "error", "says"),
    [
        ("no clip", ParameterError, r"citi_data_0002\.npy' is missing"),
        ("text clip", ParameterError, r"citi_data_0002\.npy' is not a readable \.npy"),
        ("pickled clip", ParameterError, r"citi_data_0002\.npy' is not a readable \.npy"),
        ("clip of 19 x 2", ShapeError, r"citi_data_0002\.npy' must be \(frames, 57\).*\(10, 38\)"),
        ("empty clip", ShapeError, r"citi_data_0002\.npy' must be \(frames, 57\).*\(0, 57\)"),
        ("no labels", ParameterError, r"action_labels\.npy' is missing"),
        ("float labels", ParameterError, r"action_labels\.npy' must hold one integer label"),
        ("action 16", ParameterError, r"one action \(1-15\).*from 1 to 16"),
        ("fewer subjects", ParameterError, r"3 actions .* and 2 subjects"),
    ],
)
def test_load_citi_names_the_file_it_cannot_take(tmp_path, damage, error, says) -> None:
    # was: raw FileNotFoundError, ValueError (numpy's reshape, or its advice to
    # allow pickles) or IndexError, naming no file
    root = _citi_folder(tmp_path / "citi")
    clip = root / "citi_data" / "citi_data_0002.npy"
    labels = root / "citi_labels" / "action_labels.npy"
    if damage == "no clip":
        clip.unlink()
    elif damage == "text clip":
        clip.write_text("x, y, z")
    elif damage == "pickled clip":
        np.save(clip, np.array([{"x": 1}], dtype=object), allow_pickle=True)
    elif damage == "clip of 19 x 2":
        np.save(clip, np.zeros((10, 38)))
    elif damage == "empty clip":
        np.save(clip, np.zeros((0, 57)))
    elif damage == "no labels":
        labels.unlink()
    elif damage == "float labels":
        np.save(labels, np.ones((3, 1)))
    elif damage == "action 16":
        np.save(labels, np.array([[1], [16], [2]], np.uint8))
    else:
        np.save(root / "citi_labels" / "subject_labels.npy", np.ones((2, 1), np.uint8))
    with pytest.raises(error, match=says):
        am.load_citi(root)
    assert len(am.load_citi(_citi_folder(tmp_path / "sound"))) == 3


def _nan_model():
    model = tiny_pose()
    with torch.no_grad():
        model.pose.embed.weight[0, 1] = float("nan")
    return model


@pytest.mark.parametrize(
    ("save", "error", "says"),
    [
        # each was written, and then refused by load_checkpoint or load_model
        (lambda p: am.save_checkpoint(p, tiny_pose(), epoch=-1), ParameterError, "'epoch'"),
        (lambda p: am.save_checkpoint(p, tiny_pose(), history=[1.0]), ParameterError, "'history'"),
        (
            lambda p: am.save_checkpoint(p, _nan_model()),
            NonFiniteError,
            r"weight 'pose.embed.weight' holds nan at index \(0, 1\)",
        ),
        (
            lambda p: am.save_checkpoint(p, am.Ensemble([tiny_pose(), tiny_pose()])),
            ParameterError,
            "named 'ensemble' \\(save each of an Ensemble's members\\)",
        ),
        # was: 2 written for 2.7; a raw AttributeError or TypeError
        (lambda p: am.save_checkpoint(p, tiny_pose(), epoch=2.7), ParameterError, "'epoch'"),
        (lambda p: am.save_checkpoint(p, torch.nn.Linear(2, 2)), ParameterError, "got Linear"),
        (lambda p: am.save_checkpoint(p, tiny_pose(), optimizer="adam"), ParameterError, "optim"),
        (lambda p: am.save_checkpoint(12345, tiny_pose()), ParameterError, "'path' parameter"),
    ],
    ids=["negative-epoch", "history", "nan-weight", "ensemble", "float-epoch", "linear",
         "optimizer-str", "int-path"],
)  # fmt: skip
def test_save_checkpoint_writes_only_what_its_loaders_take(tmp_path, save, error, says) -> None:
    path = tmp_path / "run.pt"
    am.save_checkpoint(path, tiny_pose(), epoch=1)
    kept = path.read_bytes()
    with pytest.raises(error, match=says):
        save(path)
    assert path.read_bytes() == kept and sorted(os.listdir(tmp_path)) == ["run.pt"]
    assert am.load_checkpoint(path)["epoch"] == 1


def test_training_an_ensemble_into_a_checkpoint_is_refused_before_it_starts(tmp_path) -> None:
    # was: an epoch of training, then a checkpoint of model 'ensemble' that no loader takes
    inputs, labels = generated(12)
    ensemble = am.Ensemble([tiny_pose(), tiny_pose()])
    before = {k: v.clone() for k, v in ensemble.state_dict().items()}
    with pytest.raises(ParameterError, match="Ensemble's members"):
        am.train(ensemble, inputs, labels, epochs=1, checkpoint=tmp_path / "e.pt", progress=False)
    assert all(torch.equal(before[k], v) for k, v in ensemble.state_dict().items())
    assert not (tmp_path / "e.pt").exists()


def _etri_file(root, lines):
    """An ETRI CSV of a header and ``lines`` (rows of text) for action 1, person 1."""
    header = "frameNum,bodyindexID," + ",".join(f"j{j}_{c}" for j in range(25) for c in "xyz")
    path = root / "A001_P001_G001_C001.csv"
    path.write_text("\n".join([header, *lines]))
    return path


def _etri_row(frame, value="0.5", per_joint=3, body=0, rest="0.1"):
    """One body's row: joint 0's x is ``value``; the other x, y, z 0.1, further values ``rest``."""
    joints = [[value if j == 0 and c == 0 else "0.1" for c in range(3)] for j in range(25)]
    return f"{frame},{body}," + ",".join(",".join(xyz + [rest] * (per_joint - 3)) for xyz in joints)


@pytest.mark.parametrize(
    ("lines", "error", "says"),
    [
        # was: raw ValueErrors from float() or numpy's reshape, naming no file
        (
            [_etri_row(0), _etri_row(1, "abc")],
            ParameterError,
            r"holds 'abc' on line 3, where a joint coordinate must be a number",
        ),
        (
            [_etri_row(0), _etri_row(1)[:-4]],
            ShapeError,
            r"has 76 values on line 3, where the first frame's row \(line 2\) has 77",
        ),
        (
            [f"{f},0," + ",".join(["0.1"] * 50) for f in range(2)],  # x, y of 25 joints
            ShapeError,
            r"has 52 values on line 2; a frame's row must be .* \(77 values or more\)",
        ),
        (["0,0,1,2,3", "1,0,1,2,3"], ShapeError, r"has 5 values on line 2"),
        # was: a NonFiniteError from the conversion, naming no file
        ([_etri_row(0), _etri_row(1, "nan")], NonFiniteError, r"holds 'nan' on line 3"),
        ([_etri_row(0), _etri_row(1, "-Infinity")], NonFiniteError, r"'-Infinity' on line 3"),
    ],
)
def test_load_etri_names_the_file_and_line_it_cannot_take(tmp_path, lines, error, says) -> None:
    path = _etri_file(tmp_path, lines)
    with pytest.raises(error, match=re.escape(str(path)) + ".*" + says):
        am.load_etri(tmp_path)


def test_load_etri_names_a_file_that_is_not_text(tmp_path) -> None:
    (tmp_path / "A001_P001_G001_C001.csv").write_bytes(b"\xff\xfe\x00garbage\x81")
    with pytest.raises(ParameterError, match="cannot be read as CSV text"):
        am.load_etri(tmp_path)


@pytest.mark.parametrize(
    "lines",
    [
        [_etri_row(frame) for frame in range(5)],
        # values it does not read are not checked: Kinect's mapper writes -Infinity
        # into the colour and depth columns of a joint it cannot map
        [_etri_row(frame, per_joint=5, rest="-Infinity") for frame in range(5)],
        # other bodies are dropped, whatever they hold
        [row for f in range(5) for row in (_etri_row(f), _etri_row(f, "nan", body=1)[:-9])],
        # a trailing comma on every row: the values past 25 joints are not read
        # (was: a raw ValueError from float(""))
        [_etri_row(frame) + "," for frame in range(5)],
        # Windows line ends
        [_etri_row(frame) + "\r" for frame in range(5)],
    ],
    ids=["plain", "unmapped-colour", "second-body", "trailing-comma", "crlf"],
)
def test_load_etri_takes_what_a_kinect_export_holds(tmp_path, lines) -> None:
    # but for the trailing comma these loaded before the file checks: a guard against
    # checks stricter than the reading
    _etri_file(tmp_path, lines)
    data = am.load_etri(tmp_path)
    assert data.joints.shape == (1, 16, 19, 3) and np.isfinite(data.joints).all()


def test_load_etri_leaves_out_one_frame_clips(tmp_path) -> None:
    _etri_file(tmp_path, [_etri_row(0)])
    with pytest.raises(ParameterError, match="No readable ETRI-Activity3D clip"):
        am.load_etri(tmp_path)


@pytest.mark.parametrize("loader", [am.load_etri, am.load_citi])
def test_the_loaders_refuse_a_root_that_is_no_path(loader) -> None:
    # was: a raw TypeError from pathlib
    with pytest.raises(ParameterError, match="'root' parameter must be a file path"):
        loader(None)
