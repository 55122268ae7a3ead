"""The pretrained encoders shipped in the package."""

from __future__ import annotations

import os
from importlib import resources

import numpy as np
import pytest

torch = pytest.importorskip("torch", exc_type=ImportError)

import adlstate_models as am  # noqa: E402
from adlstate import NonFiniteError, ParameterError, UnknownLabelError, skeleton  # noqa: E402
from adlstate_models.checkpoint import CheckpointError  # noqa: E402
from adlstate_models.data import CITI_ACTIONS  # noqa: E402


def test_shipped_weights_are_small_and_load_safely() -> None:
    shipped = resources.files("adlstate_models") / "weights" / "citi_pose.pt"
    assert shipped.is_file() and shipped.stat().st_size < 5e6  # a few MB
    with resources.as_file(shipped) as path:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    assert payload["format"] == am.pretrained.FORMAT and len(payload["members"]) == 3
    assert "CITI" in payload["provenance"]["data"]


def test_every_name_loads_a_ready_encoder(citi_clips) -> None:
    assert am.list_pretrained() == ["citi_pose", "citi_pose_1"]
    single, ensemble = am.load_pretrained("citi_pose_1"), am.load_pretrained("citi_pose")
    assert isinstance(ensemble.model, am.Ensemble) and not isinstance(single.model, am.Ensemble)
    assert single.labels == ensemble.labels == CITI_ACTIONS
    assert (single.embedding_dim, ensemble.embedding_dim) == (128, 384)
    assert not single.model.training
    clip = citi_clips[5]["positions"]
    embedding, motion = ensemble.encode_clip(clip, layout="citi")
    # the ensemble's first 128 features are its first member's
    np.testing.assert_allclose(
        embedding[:128], single.encode_clip(clip, layout="citi")[0], atol=1e-5
    )
    assert motion.shape == (19,)


def test_the_weights_are_the_trained_ones(citi_clips) -> None:
    # Trained on every clean CITI clip: they must classify those clips well
    # (random weights give about 1/15).
    encoder = am.load_pretrained("citi_pose_1")
    windows = np.stack(
        [skeleton.resample(skeleton.from_citi(c["positions"]), 16) for c in citi_clips]
    )
    inputs = {"joints": torch.tensor(skeleton.prepare(windows), dtype=torch.float32)}
    predicted = am.predict(encoder.model, inputs)
    truth = np.array([c["action"] - 1 for c in citi_clips])
    assert am.macro_scores(truth, predicted)["f1"] > 0.85


def test_unknown_names_and_foreign_files_are_refused(tmp_path) -> None:
    with pytest.raises(UnknownLabelError, match="citi_pose, citi_pose_1"):
        am.load_pretrained("imagenet")
    path = tmp_path / "evil.pt"
    torch.save({"format": am.pretrained.FORMAT, "version": 1, "run": os.system}, path)
    with pytest.raises(CheckpointError, match="not a trusted pretrained file") as refused:
        am.load_pretrained("citi_pose", path=path)
    assert "weights_only" not in str(refused.value)  # no advice to load it unsafely
    torch.save({"format": "something else"}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="not an adlstate_models pretrained"):
        am.load_pretrained("citi_pose", path=tmp_path / "other.pt")


def _shipped_payload() -> dict:
    weights = resources.files("adlstate_models") / "weights" / "citi_pose.pt"
    with resources.as_file(weights) as file:
        return torch.load(file, map_location="cpu", weights_only=True)


def _change_first(payload: dict, change) -> None:
    """Replace the first member's first tensor by ``change`` of it."""
    member = payload["members"][0]
    name = next(iter(member))
    member[name] = change(member[name])


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda p: p.pop("members"), "no list of members"),
        (lambda p: p.update(members=[]), "no list of members"),
        (lambda p: p.update(members=[[1, 2]]), "not a dict of named tensors"),
        (lambda p: p["members"][0].popitem(), "do not fit its model"),
        (lambda p: p.update(labels="walk"), "no list of activity names"),
        (lambda p: p.update(config=None), "invalid config"),
        (lambda p: p["config"].update(embedding_dim=2**28), "invalid config"),
        (lambda p: p.update(model="resnet"), "unknown model"),
        # was: loaded, and failed only later (head_rule), or named classes wrongly
        (lambda p: p.update(labels=p["labels"][:3]), "names 3 activities for a head of 15"),
        (lambda p: p.update(labels=[]), "names 0 activities"),
        # was: loaded; every embedding NaN
        (lambda p: _change_first(p, lambda t: torch.full_like(t, float("nan"))), "finite"),
        (lambda p: _change_first(p, lambda t: t.float() * float("inf")), "finite"),
        (lambda p: _change_first(p, lambda t: t.to(torch.complex64)), "not real numbers"),
        (lambda p: _change_first(p, lambda t: t > 0), "not real numbers"),
        (lambda p: _change_first(p, lambda t: t.to(torch.int64)), "int64 values where"),
    ],
)
def test_every_malformed_pretrained_file_is_a_checkpoint_error(tmp_path, change, message) -> None:
    payload = _shipped_payload()
    change(payload)
    path = tmp_path / "bad.pt"
    torch.save(payload, path)
    with pytest.raises(CheckpointError, match=message):
        am.load_pretrained("citi_pose", path=path)


@pytest.mark.parametrize("path", [5, b"weights.pt", "", "a\x00b"])
def test_a_path_that_is_not_a_file_path_is_refused(path) -> None:
    # was: a raw TypeError from pathlib for an int
    with pytest.raises(ParameterError, match="'path' parameter must be a file path"):
        am.load_pretrained("citi_pose", path=path)


def _pose(seed: int = 0, **overrides) -> am.POVNet:
    torch.manual_seed(seed)
    options = {"gcn_hidden": 16, "attention_heads": 2, "fusion_channels": 16, "embedding_dim": 8}
    return am.create_model("povnet_plus_pose", classes=3, **{**options, **overrides})


def _changed(change) -> am.POVNet:
    model = _pose()
    with torch.no_grad():
        change(model.pose.embed.weight)
    return model


_LABELS = ("sit", "stand", "walk")


@pytest.mark.parametrize(
    ("members", "labels", "provenance", "error", "says"),
    [
        # was: a raw IndexError
        ([], _LABELS, {}, ParameterError, "at least one model"),
        # each was written, and then refused by load_pretrained
        ([_pose()], _LABELS[:2], {}, ParameterError, "must be 3 str, one per class"),
        ([_pose(), _pose(gcn_hidden=8)], _LABELS, {}, ParameterError, r"members\[1\]"),
        ([am.Ensemble([_pose(), _pose(1)])], _LABELS, {}, ParameterError, "Ensemble's members"),
        ([_changed(lambda w: w.fill_(float("nan")))], _LABELS, {}, NonFiniteError, "holds nan"),
        # float16 holds at most 65504: the file would hold inf
        ([_changed(lambda w: w.mul_(1e6))], _LABELS, {}, NonFiniteError, "holds inf"),
        # was: written with the labels 's', 'i', 't'
        ([_pose()], "sit", {}, ParameterError, "'labels' parameter must be a sequence"),
        # was: a raw AttributeError
        ([_pose()], _LABELS, ["cited"], ParameterError, "'provenance' parameter"),
    ],
    ids=["no-members", "two-labels", "other-config", "ensemble", "nan", "fp16-overflow",
         "labels-str", "provenance-list"],
)  # fmt: skip
def test_save_pretrained_writes_only_what_load_pretrained_takes(
    tmp_path, members, labels, provenance, error, says
) -> None:
    path = tmp_path / "pose.pt"
    am.save_pretrained(path, [_pose(), _pose(1)], labels=_LABELS, provenance={"data": "generated"})
    kept = path.read_bytes()
    with pytest.raises(error, match=says):
        am.save_pretrained(path, members, labels=labels, provenance=provenance)
    assert path.read_bytes() == kept and os.listdir(tmp_path) == ["pose.pt"]
    encoder = am.load_pretrained("citi_pose", path=path)
    assert encoder.labels == _LABELS and isinstance(encoder.model, am.Ensemble)


def test_a_model_trained_past_65504_batches_is_saved_and_loaded(tmp_path) -> None:
    # was: the batch counters were written as fp16, inf past 65504, and refused
    models = [_pose(), _pose(1)]
    counters = [
        b for m in models for n, b in m.named_buffers() if n.endswith("num_batches_tracked")
    ]
    assert counters
    for counter in counters:
        counter.fill_(70_000)
    path = tmp_path / "pose.pt"
    am.save_pretrained(path, models, labels=_LABELS, provenance={"data": "generated"})
    loaded = am.load_pretrained("citi_pose", path=path).model
    read = [int(b) for n, b in loaded.named_buffers() if n.endswith("num_batches_tracked")]
    assert len(read) == len(counters) and set(read) == {70_000}
