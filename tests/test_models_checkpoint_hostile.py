"""Malformed checkpoints (issue 15): every one a CheckpointError, nothing huge allocated."""

from __future__ import annotations

import pickle
import tracemalloc

import pytest

torch = pytest.importorskip("torch", exc_type=ImportError)

import adlstate_models as am  # noqa: E402
from adlstate import ParameterError  # noqa: E402
from adlstate_models.checkpoint import CheckpointError  # noqa: E402
from adlstate_models.config import LIMITS, POVNetConfig  # noqa: E402


@pytest.fixture(scope="module")
def payload(tmp_path_factory):
    model = am.create_model("povnet_plus_tiny", classes=4)
    path = tmp_path_factory.mktemp("ckpt") / "tiny.pt"
    am.save_checkpoint(path, model, epoch=2)
    return torch.load(path, weights_only=True)


def _first(state):
    return next(iter(state))


def _change_first(payload, change) -> None:
    """Replace the first floating-point weight by ``change`` of it."""
    state = payload["state_dict"]
    name = next(k for k, v in state.items() if v.is_floating_point())
    state[name] = change(state[name])


def _change_counter(payload, change) -> None:
    """Replace the first integer buffer (a BatchNorm counter) by ``change`` of it."""
    state = payload["state_dict"]
    name = next(k for k, v in state.items() if not v.is_floating_point())
    state[name] = change(state[name])


CASES = {
    "missing-config": lambda p: p.pop("config"),
    "config-None": lambda p: p.__setitem__("config", None),
    "config-list": lambda p: p.__setitem__("config", [1, 2]),
    "config-unknown-field": lambda p: p["config"].__setitem__("depth", 3),
    "config-str-size": lambda p: p["config"].__setitem__("embedding_dim", "128"),
    "config-bool-size": lambda p: p["config"].__setitem__("grid", True),
    "config-huge-embedding": lambda p: p["config"].__setitem__("embedding_dim", 2**28),
    "config-three-stages": lambda p: p["config"].__setitem__("x3d_widths", [8, 8, 16]),
    "config-nan-weight": lambda p: p["config"].__setitem__("motion_weight", float("nan")),
    "config-video-int": lambda p: p["config"].__setitem__("video", 1),
    "missing-state": lambda p: p.pop("state_dict"),
    "state-list": lambda p: p.__setitem__("state_dict", list(p["state_dict"].values())),
    "state-non-tensor": lambda p: p["state_dict"].__setitem__(_first(p["state_dict"]), 3.0),
    "state-missing-key": lambda p: p["state_dict"].pop(_first(p["state_dict"])),
    "state-extra-key": lambda p: p["state_dict"].__setitem__("extra.weight", torch.zeros(2)),
    "state-wrong-shape": lambda p: p["state_dict"].__setitem__(
        _first(p["state_dict"]), torch.zeros(3, 3, 3)
    ),
    # was: loaded (NaN weights give NaN embeddings; complex lost its imaginary
    # part; integers and bools were copied in as weights)
    "state-nan": lambda p: _change_first(p, lambda t: torch.full_like(t, float("nan"))),
    "state-inf": lambda p: _change_first(p, lambda t: torch.full_like(t, float("-inf"))),
    "state-float64-beyond-float32": lambda p: _change_first(
        p, lambda t: torch.full(t.shape, 1e300, dtype=torch.float64)
    ),
    "state-complex": lambda p: _change_first(p, lambda t: t.to(torch.complex64)),
    "state-int64": lambda p: _change_first(p, lambda t: t.to(torch.int64)),
    "state-bool": lambda p: _change_first(p, lambda t: t > 0),
    "state-sparse": lambda p: _change_first(p, lambda t: t.to_sparse()),
    "state-meta": lambda p: _change_first(p, lambda t: torch.empty(t.shape, device="meta")),
    "state-counter-complex": lambda p: _change_counter(p, lambda t: t.to(torch.complex64)),
    "state-counter-nan": lambda p: _change_counter(p, lambda t: t.double() * float("nan")),
    "extra-key": lambda p: p.__setitem__("payload", 1),
    "model-unknown": lambda p: p.__setitem__("model", "resnet"),
    "model-list": lambda p: p.__setitem__("model", ["povnet_plus"]),
    "epoch-negative": lambda p: p.__setitem__("epoch", -1),
    "epoch-str": lambda p: p.__setitem__("epoch", "2"),
    "history-dict": lambda p: p.__setitem__("history", {}),
    "optimizer-list": lambda p: p.__setitem__("optimizer", []),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_every_malformed_checkpoint_is_a_checkpoint_error(payload, tmp_path, case) -> None:
    # was: RuntimeError, TypeError or KeyError for wrong shapes, missing keys,
    # a list as state_dict, a missing or None config
    changed = {
        k: (dict(v) if isinstance(v, dict) else list(v) if isinstance(v, list) else v)
        for k, v in payload.items()
    }
    CASES[case](changed)
    path = tmp_path / f"{case}.pt"
    torch.save(changed, path)
    with pytest.raises(CheckpointError):
        am.load_model(path)


def test_a_huge_config_is_refused_before_any_allocation(payload, tmp_path) -> None:
    # was: embedding_dim 2**28 tried to allocate 52 TB; sizes within every
    # per-field limit can still multiply up, and are counted on the meta device
    big = dict(payload)
    big["config"] = dict(
        payload["config"], fusion_channels=4096, grid=64, embedding_dim=8192, gcn_hidden=4096
    )
    path = tmp_path / "big.pt"
    torch.save(big, path)
    tracemalloc.start()
    with pytest.raises(CheckpointError, match="parameters"):
        am.load_model(path)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < 64 << 20


def test_config_limits_are_enforced_and_the_defaults_fit() -> None:
    POVNetConfig()
    for name, top in LIMITS.items():
        value = (top + 1,) * 4 if name.startswith("x3d") else top + 1
        with pytest.raises(ParameterError, match=name):
            POVNetConfig(**{name: value})


def test_a_valid_checkpoint_still_loads(payload, tmp_path) -> None:
    path = tmp_path / "ok.pt"
    torch.save(payload, path)
    model = am.load_model(path)
    assert model.config == POVNetConfig.from_dict(payload["config"])


def test_load_weights_refuses_what_resuming_would_choke_on(payload) -> None:
    from adlstate_models.checkpoint import load_weights

    model = am.create_model("povnet_plus_tiny", classes=4)
    state = dict(payload["state_dict"])
    state[_first(state)] = torch.zeros(1)
    with pytest.raises(CheckpointError, match="other shapes"):
        load_weights(model, state, "resume.pt")
    load_weights(model, payload["state_dict"], "resume.pt")


def test_weights_of_the_wrong_kind_are_named(payload, tmp_path) -> None:
    changed = dict(payload, state_dict=dict(payload["state_dict"]))
    _change_first(changed, lambda t: torch.full_like(t, float("nan")))
    path = tmp_path / "nan.pt"
    torch.save(changed, path)
    name = next(k for k, v in payload["state_dict"].items() if v.is_floating_point())
    with pytest.raises(CheckpointError, match=f"weight '{name}'.*nan at index \\(0,"):
        am.load_model(path)


def test_a_half_precision_state_still_loads(payload) -> None:
    # pretrained files hold float16 weights; counters may come as floats too
    from adlstate_models.checkpoint import load_weights

    model = am.create_model("povnet_plus_tiny", classes=4)
    state = {k: v.half() for k, v in payload["state_dict"].items()}
    load_weights(model, state, "half.pt")


@pytest.mark.parametrize("text", [b"hello", b"", b"PK\x03\x04not a zip"])
def test_a_foreign_file_is_refused_without_advice_to_load_it_unsafely(tmp_path, text) -> None:
    # was: torch's message, quoted, suggested weights_only=False (which runs
    # whatever code the file holds)
    path = tmp_path / "foreign.pt"
    path.write_bytes(text)
    with pytest.raises(CheckpointError, match=r"foreign\.pt") as refused:
        am.load_checkpoint(path)
    assert "weights_only" not in str(refused.value)
    payload = {"format": "adlstate-models-checkpoint", "run": print}
    path.write_bytes(pickle.dumps(payload, protocol=2))
    with pytest.raises(CheckpointError, match="is not a trusted checkpoint") as refused:
        am.load_checkpoint(path)
    assert "weights_only" not in str(refused.value)
