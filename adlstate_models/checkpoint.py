"""Checkpoints: weights, the frozen config, and training state; safe to load.

A checkpoint is a dict of plain values and tensors, loaded with
``torch.load(weights_only=True)``: an untrusted file cannot run code.
"""

from __future__ import annotations

import os
from typing import Any

import torch
from torch import nn

from adlstate.errors import AdlStateError
from adlstate_models.config import POVNetConfig
from adlstate_models.registry import create_model

__all__ = ["CheckpointError", "load_checkpoint", "load_model", "save_checkpoint"]

FORMAT = "adlstate-models-checkpoint"
VERSION = 1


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
    """Write ``model`` (and training state, for resuming) to ``path`` atomically."""
    config: POVNetConfig = model.config  # type: ignore[assignment]
    payload = {
        "format": FORMAT,
        "version": VERSION,
        "model": getattr(model, "name", "povnet_plus"),
        "config": config.to_dict(),
        "state_dict": model.state_dict(),
        "optimizer": None if optimizer is None else optimizer.state_dict(),
        "epoch": int(epoch),
        "history": list(history or []),
    }
    temporary = f"{os.fspath(path)}.tmp"
    torch.save(payload, temporary)
    os.replace(temporary, path)


def load_checkpoint(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The checkpoint's dict, loaded with ``weights_only=True``.

    Raises :class:`CheckpointError` for a file that is not one (including a
    pickle that would run code, which ``weights_only`` refuses).
    """
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many kinds for foreign or unsafe files
        raise CheckpointError(
            f"{os.fspath(path)!r} is not a loadable checkpoint ({type(exc).__name__}: "
            f"{str(exc).splitlines()[0] if str(exc) else exc!r}).",
            os.fspath(path),
        ) from None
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
    return payload


def load_model(path: str | os.PathLike[str]) -> nn.Module:
    """The model a checkpoint holds, built from its own config, in eval mode."""
    payload = load_checkpoint(path)
    model = create_model(
        payload["model"], **POVNetConfig.from_dict(payload["config"]).to_dict_for_build()
    )
    model.load_state_dict(payload["state_dict"])
    return model.eval()
