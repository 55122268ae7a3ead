"""Checkpoints: weights, the frozen config, and training state; safe to load.

A checkpoint is a dict of plain values and tensors, loaded with
``torch.load(weights_only=True)``: an untrusted file cannot run code.
Every other way a file can be malformed (keys missing or extra, a config
out of :data:`~adlstate_models.config.LIMITS` or building a model of more
than :data:`MAX_PARAMETERS` parameters, counted before any is allocated,
weights of other names, shapes or kinds, or holding NaN or infinity) is a
:class:`CheckpointError` too.
"""

from __future__ import annotations

import os
import pickle
from pathlib import Path
from typing import Any

import torch
from torch import nn

from adlstate.errors import AdlStateError, NonFiniteError, ParameterError
from adlstate.validation import check_path, check_positive_int
from adlstate_models.config import POVNetConfig
from adlstate_models.povnet import POVNet
from adlstate_models.registry import create_model, list_models

__all__ = [
    "CheckpointError",
    "build_model",
    "check_weights",
    "checked_config",
    "load_checkpoint",
    "load_model",
    "load_weights",
    "read_trusted",
    "refuse_non_finite",
    "savable",
    "save_checkpoint",
    "write_atomically",
]

FORMAT = "adlstate-models-checkpoint"
VERSION = 1
#: The largest model a checkpoint may build (2 GiB of float32 weights).
MAX_PARAMETERS = 2**29
_KEYS = frozenset(
    ("format", "version", "model", "config", "state_dict", "optimizer", "epoch", "history")
)


class CheckpointError(AdlStateError, ValueError):
    """A file is not a loadable adlstate_models checkpoint."""


def save_checkpoint(
    path: str | os.PathLike[str],
    model: nn.Module,
    *,
    optimizer: torch.optim.Optimizer | None = None,
    epoch: int = 0,
    history: list[dict[str, float]] | None = None,
) -> None:
    """Write ``model`` (and training state, for resuming) to ``path`` atomically.

    Only what :func:`load_checkpoint` and :func:`load_model` take is written:
    raises :class:`~adlstate.ParameterError` for a ``path`` that is not a
    file path, a ``model`` that is not a registered POVNet (an
    :class:`~adlstate_models.ensemble.Ensemble` is saved member by member),
    an ``optimizer`` that is not one, an ``epoch`` that is not an int >= 0
    or a ``history`` that is not a list of dicts, and
    :class:`~adlstate.NonFiniteError` for a weight holding NaN or infinity
    (training that diverged). Nothing is written then, so a checkpoint
    already at ``path`` is kept.
    """
    target = check_path(path, "path")
    config, state = savable(model, "model"), model.state_dict()
    if optimizer is not None and not isinstance(optimizer, torch.optim.Optimizer):
        raise ParameterError(
            f"The 'optimizer' parameter must be a torch optimizer or None; got "
            f"{type(optimizer).__name__}.",
            optimizer,
        )
    records = [] if history is None else history
    if not isinstance(records, list) or not all(isinstance(h, dict) for h in records):
        raise ParameterError(
            f"The 'history' parameter must be a list of dicts or None; got {records!r}.", records
        )
    payload = {
        "format": FORMAT,
        "version": VERSION,
        "model": model.name,
        "config": config.to_dict(),
        "state_dict": state,
        "optimizer": None if optimizer is None else optimizer.state_dict(),
        "epoch": check_positive_int(epoch, "epoch", minimum=0),
        "history": list(records),
    }
    refuse_non_finite(state, target)
    write_atomically(payload, target)


def write_atomically(payload: dict[str, Any], path: str) -> None:
    """``torch.save`` of ``payload`` to ``path`` through a temporary beside it:
    a reader sees the old file or the new one, never half of one."""
    temporary = f"{path}.tmp"
    torch.save(payload, temporary)
    os.replace(temporary, path)


def savable(model: Any, name: str) -> POVNetConfig:
    """The config of ``model``, a POVNet of a registered name (what a file can
    name and a loader build), or a :class:`~adlstate.ParameterError` naming
    the parameter ``name``."""
    if not isinstance(model, POVNet) or model.name not in list_models():
        hint = " (save each of an Ensemble's members)" if isinstance(model, nn.Module) else ""
        raise ParameterError(
            f"The {name!r} parameter must be a POVNet of a registered model ({list_models()}); "
            f"got {type(model).__name__} named {getattr(model, 'name', None)!r}{hint}.",
            model,
        )
    return model.config


def refuse_non_finite(state: dict[str, torch.Tensor], where: str) -> None:
    """Raise :class:`~adlstate.NonFiniteError` naming the first weight of
    ``state``, about to be written to ``where``, that holds NaN or infinity,
    which :func:`check_weights` refuses when the file is read."""
    for key, tensor in state.items():
        if not tensor.is_floating_point():
            continue
        finite = torch.isfinite(tensor)
        if not bool(finite.all()):
            index = tuple(int(i) for i in torch.nonzero(~finite)[0])
            raise NonFiniteError(
                f"Nothing was written to {where!r}: weight {key!r} holds "
                f"{tensor[index].item()} at index {index}, and no loader takes weights that "
                "are not finite.",
                key,
            )


def read_trusted(path: str | Path, what: str) -> Any:
    """What ``torch.load(path, weights_only=True)`` gives: tensors and plain values only.

    Every failure is a :class:`CheckpointError` naming ``path`` and ``what``
    the file should be. A file holding other Python objects is refused as
    not trusted; torch's own message, which suggests loading it again with
    ``weights_only=False`` (which would run whatever code the file holds), is
    not passed on.
    """
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        raise CheckpointError(
            f"{str(path)!r} is not a trusted {what}: torch's safe loader refused it (it holds "
            "Python objects other than tensors and plain values, or is damaged), and "
            "adlstate_models loads files no other way.",
            str(path),
        ) from None
    except Exception as exc:  # torch raises many kinds for foreign or unreadable files
        first = str(exc).splitlines()[0] if str(exc) else repr(exc)
        if "weights_only" in str(exc):  # advice to load unsafely, whatever the kind
            first = "it is not a file of tensors and plain values"
        raise CheckpointError(
            f"{str(path)!r} is not a loadable {what} ({type(exc).__name__}: {first}).",
            str(path),
        ) from None


def load_checkpoint(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The checkpoint's dict, loaded with ``weights_only=True``.

    Raises :class:`CheckpointError` for a file that is not one (including a
    pickle that would run code, which ``weights_only`` refuses: it is not a
    trusted checkpoint).
    """
    if not isinstance(path, (str, os.PathLike)):
        raise CheckpointError(
            f"The 'path' parameter must be a file path; got {type(path).__name__} {path!r}.",
            path,
        )
    payload = read_trusted(os.fspath(path), "checkpoint")
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(
            f"{os.fspath(path)!r} is not an adlstate_models checkpoint.", os.fspath(path)
        )
    if payload.get("version") != VERSION:
        raise CheckpointError(
            f"{os.fspath(path)!r} has checkpoint version {payload.get('version')!r}; this "
            f"adlstate_models reads version {VERSION}.",
            payload.get("version"),
        )
    _check_payload(payload, os.fspath(path))
    return payload


def _check_payload(payload: dict[str, Any], where: str) -> None:
    """Refuse a checkpoint dict whose fields are not what :func:`save_checkpoint` writes."""

    def refuse(problem: str, value: Any) -> CheckpointError:
        return CheckpointError(f"{where!r} is not a valid checkpoint: {problem}.", value)

    if set(payload) != _KEYS:
        raise refuse(
            f"its keys must be {sorted(_KEYS)}; missing {sorted(_KEYS - set(payload))}, "
            f"unknown {sorted(map(str, set(payload) - _KEYS))}",
            sorted(map(str, payload)),
        )
    if payload["model"] not in list_models():
        raise refuse(
            f"unknown model {payload['model']!r} (known: {list_models()})", payload["model"]
        )
    state = payload["state_dict"]
    if not isinstance(state, dict) or not all(
        isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in state.items()
    ):
        raise refuse("'state_dict' must map names to tensors", type(state).__name__)
    if payload["optimizer"] is not None and not isinstance(payload["optimizer"], dict):
        raise refuse("'optimizer' must be a dict or None", type(payload["optimizer"]).__name__)
    epoch = payload["epoch"]
    if isinstance(epoch, bool) or not isinstance(epoch, int) or epoch < 0:
        raise refuse(f"'epoch' must be an int >= 0; got {epoch!r}", epoch)
    history = payload["history"]
    if not isinstance(history, list) or not all(isinstance(h, dict) for h in history):
        raise refuse("'history' must be a list of dicts", type(history).__name__)
    try:
        POVNetConfig.from_dict(payload["config"])
    except (AdlStateError, TypeError) as exc:
        raise refuse(f"its config is invalid ({exc})", payload["config"]) from None


def load_model(path: str | os.PathLike[str]) -> nn.Module:
    """The model a checkpoint holds, built from its own config, in eval mode.

    Raises :class:`CheckpointError` for a file :func:`load_checkpoint`
    refuses, a model larger than :data:`MAX_PARAMETERS`, or weights whose
    names or shapes differ from the model's. Nothing is allocated for a
    model before its size is known.
    """
    payload = load_checkpoint(path)
    return build_model(payload["model"], payload["config"], payload["state_dict"], os.fspath(path))


def checked_config(config: Any, where: str) -> POVNetConfig:
    """``config`` (a dict, as :meth:`POVNetConfig.to_dict` writes) read from a file
    at ``where``, or a :class:`CheckpointError` saying why it is invalid."""
    try:
        return POVNetConfig.from_dict(config)
    except (AdlStateError, TypeError) as exc:
        raise CheckpointError(f"{where!r} holds an invalid config ({exc}).", config) from None


def build_model(name: Any, config: Any, state: Any, where: str) -> POVNet:
    """The registered model ``name`` built from ``config`` (a dict, as
    :meth:`POVNetConfig.to_dict` writes) with the weights ``state``, in eval mode.

    Every problem, in a file read from ``where``, is a :class:`CheckpointError`:
    an unknown model, an invalid config, a model larger than
    :data:`MAX_PARAMETERS` (counted on the meta device, before anything is
    allocated), or weights whose names or shapes differ from the model's.
    """
    if not isinstance(name, str) or name not in list_models():
        raise CheckpointError(
            f"{where!r} names unknown model {name!r} (known: {list_models()}).", name
        )
    options = checked_config(config, where).to_dict_for_build()
    with torch.device("meta"):  # shapes only: counts parameters without memory
        skeleton = create_model(name, **options)
    size = sum(p.numel() for p in skeleton.parameters())
    if size > MAX_PARAMETERS:
        raise CheckpointError(
            f"{where!r} asks for a model of {size} parameters; at most {MAX_PARAMETERS} are "
            "loaded.",
            size,
        )
    check_weights(skeleton, state, where)
    model: POVNet = create_model(name, **options)
    load_weights(model, state, where)
    return model.eval()


def check_weights(model: nn.Module, state: dict[str, Any], where: str) -> None:
    """Raise :class:`CheckpointError` unless ``state`` has exactly ``model``'s
    weight names and shapes, and values it can take (``model`` may live on the
    meta device).

    Each tensor must be a dense CPU tensor; where the model's is
    floating-point, a floating-point one (float16 pretrained files included)
    whose values are finite once cast to the model's dtype (NaN or infinite
    weights give NaN embeddings); elsewhere (counters such as BatchNorm's
    ``num_batches_tracked``) a real one. A complex tensor would lose its
    imaginary part and a bool or integer one would be read as weights; each
    is refused, naming the tensor.
    """
    if not isinstance(state, dict) or not all(
        isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in state.items()
    ):
        raise CheckpointError(
            f"{where!r} holds weights that are not a dict of named tensors.", type(state).__name__
        )
    expected = {name: tuple(t.shape) for name, t in model.state_dict().items()}
    given = {name: tuple(t.shape) for name, t in state.items()}
    if expected != given:
        missing = sorted(set(expected) - set(given))
        unknown = sorted(set(given) - set(expected))
        shapes = sorted(k for k in set(expected) & set(given) if expected[k] != given[k])
        raise CheckpointError(
            f"{where!r} holds weights that do not fit its model: missing {missing[:5]}, "
            f"unknown {unknown[:5]}, other shapes "
            f"{[(k, given[k], expected[k]) for k in shapes[:5]]}.",
            (missing, unknown, shapes),
        )
    expected_dtypes = {name: t.dtype for name, t in model.state_dict().items()}
    for name, tensor in state.items():
        problem = _weight_problem(tensor, expected_dtypes[name])
        if problem is not None:
            raise CheckpointError(
                f"{where!r} holds weight {name!r} that the model cannot take: {problem}.", name
            )


def _weight_problem(tensor: torch.Tensor, expected: torch.dtype) -> str | None:
    """Why ``tensor`` cannot be copied into a model tensor of dtype ``expected``, or None."""
    if tensor.layout != torch.strided or tensor.device.type != "cpu":
        return f"a {tensor.layout} tensor on {tensor.device}, not a dense CPU tensor"
    if tensor.is_complex() or tensor.dtype == torch.bool:
        return f"{tensor.dtype} values are not real numbers"
    if expected.is_floating_point:
        if not tensor.is_floating_point():
            return f"{tensor.dtype} values where the model holds {expected} weights"
        # cast first: a float64 value beyond float32's range becomes inf when copied
        finite = torch.isfinite(tensor.to(expected))
        if not bool(finite.all()):
            index = tuple(int(i) for i in torch.nonzero(~finite)[0])
            value = tensor[index].item() if index else tensor.item()
            return f"{value} at index {index}: weights must be finite"
    elif tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
        return "NaN or infinity"
    return None


def load_weights(model: nn.Module, state: dict[str, Any], where: str) -> None:
    """``model.load_state_dict(state)``, every failure a :class:`CheckpointError`.

    For a checkpoint read with :func:`load_checkpoint` (resuming training, say).
    """
    check_weights(model, state, where)
    try:
        model.load_state_dict(state)
    except (RuntimeError, TypeError) as exc:  # e.g. a dtype that cannot be copied
        raise CheckpointError(
            f"{where!r} holds weights that cannot be loaded ({str(exc).splitlines()[0]}).", where
        ) from None
