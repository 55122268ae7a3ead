"""Pretrained pose encoders shipped inside the package.

``load_pretrained(name)`` returns a ready :class:`~adlstate_models.encoder.POVNetEncoder`
whose weights come from a file in ``adlstate_models/weights/``, loaded with
``torch.load(weights_only=True)`` (a file that would run code is refused).
The weights were made by ``scripts/train_pretrained.py``, seeded, on the
300 clean clips of all ten CITI subjects; docs/models.md gives the data
set, its citation and terms, and the measured figures.

================  ==========================================================
name              what
================  ==========================================================
``citi_pose``     an ensemble of three pose-only POVNet+ models (seeds 0-2),
                  15 CITI activities; embedding: the members' o_ADL side by
                  side (384 values)
``citi_pose_1``   the ensemble's first member alone (128 values), the
                  fastest
================  ==========================================================

Both prepare joints per frame (``centring="frame"``), as CITI's source
prepared its clips; feed whole performances, or windows of one, to
:meth:`~adlstate_models.encoder.POVNetEncoder.encode_clip`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

from torch import nn

from adlstate.errors import ParameterError, UnknownLabelError
from adlstate.validation import check_path, check_sequence
from adlstate_models.checkpoint import (
    CheckpointError,
    build_model,
    checked_config,
    read_trusted,
    refuse_non_finite,
    savable,
    write_atomically,
)
from adlstate_models.encoder import POVNetEncoder
from adlstate_models.ensemble import Ensemble
from adlstate_models.povnet import POVNet

__all__ = ["FORMAT", "list_pretrained", "load_pretrained", "save_pretrained"]

FORMAT = "adlstate-models-pretrained"
VERSION = 1

# name -> (file in weights/, how many of its members to use; None: all)
_PRETRAINED: dict[str, tuple[str, int | None]] = {
    "citi_pose": ("citi_pose.pt", None),
    "citi_pose_1": ("citi_pose.pt", 1),
}


def list_pretrained() -> list[str]:
    """The names :func:`load_pretrained` takes, sorted."""
    return sorted(_PRETRAINED)


def save_pretrained(
    path: str | os.PathLike[str],
    members: list[nn.Module],
    *,
    labels: tuple[str, ...],
    provenance: dict[str, str],
) -> None:
    """Write pose models of one config as one pretrained file (plain values and tensors).

    Only what :func:`load_pretrained` takes is written: raises
    :class:`~adlstate.ParameterError` for a ``path`` that is not a file path,
    no ``members``, a member that is not a registered POVNet or whose model
    or config differs from the first's, ``labels`` that are not one str per
    class of the head (a str would be split into letters), or a
    ``provenance`` that is not a mapping; :class:`~adlstate.NonFiniteError`
    for a weight that holds NaN or infinity once in float16 (as stored:
    beyond 65504 it becomes infinite). Nothing is written then, so a file
    already at ``path`` is kept.
    """
    target = check_path(path, "path")
    models = check_sequence(members, "members")
    if not models:
        raise ParameterError("The 'members' parameter must hold at least one model; got none.", 0)
    config = savable(models[0], "members[0]")
    for index, member in enumerate(models[1:], start=1):
        if savable(member, f"members[{index}]") != config or member.name != models[0].name:
            raise ParameterError(
                f"Pretrained members share one model and config; members[{index}] "
                f"({member.name}) differs from members[0] ({models[0].name}).",
                index,
            )
    names = check_sequence(labels, "labels")
    if len(names) != config.classes or not all(isinstance(name, str) for name in names):
        raise ParameterError(
            f"The 'labels' parameter must be {config.classes} str, one per class of the head; "
            f"got {names!r}.",
            names,
        )
    if not isinstance(provenance, Mapping):
        raise ParameterError(
            f"The 'provenance' parameter must be a mapping; got {type(provenance).__name__}.",
            provenance,
        )
    # fp16 halves the file; the weights are put back in float32 when loaded.
    # Counters (BatchNorm's num_batches_tracked) stay integers: past 65504
    # batches fp16 would make them inf.
    halves = [
        {
            key: value.half() if value.is_floating_point() else value
            for key, value in member.state_dict().items()
        }
        for member in models
    ]
    for state in halves:
        refuse_non_finite(state, target)
    payload = {
        "format": FORMAT,
        "version": VERSION,
        "model": models[0].name,
        "config": config.to_dict(),
        "members": halves,
        "labels": list(names),
        "provenance": {str(key): str(value) for key, value in provenance.items()},
    }
    write_atomically(payload, target)


def _read(path: Path) -> dict[str, Any]:
    payload = read_trusted(path, "pretrained file")
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{str(path)!r} is not an adlstate_models pretrained file.", path)
    if payload.get("version") != VERSION:
        raise CheckpointError(
            f"{str(path)!r} has pretrained-file version {payload.get('version')!r}; this "
            f"adlstate_models reads version {VERSION}.",
            payload.get("version"),
        )
    members, labels = payload.get("members"), payload.get("labels")
    if not isinstance(members, list) or not members:
        raise CheckpointError(f"{str(path)!r} holds no list of members.", type(members).__name__)
    if not isinstance(labels, list) or not all(isinstance(label, str) for label in labels):
        raise CheckpointError(f"{str(path)!r} holds no list of activity names.", labels)
    classes = checked_config(payload.get("config"), str(path)).classes
    # the names are the head's classes, one each: a mismatch only shows later, as
    # a head_rule refused or a class named wrongly
    if len(labels) != classes:
        raise CheckpointError(
            f"{str(path)!r} names {len(labels)} activities for a head of {classes} classes.",
            len(labels),
        )
    return payload


def load_pretrained(name: str, *, path: str | os.PathLike[str] | None = None) -> POVNetEncoder:
    """The pretrained encoder ``name`` (see the module docstring), in eval mode.

    ``path`` reads another pretrained file (as :func:`save_pretrained`
    writes) instead of the shipped one. The encoder's ``labels`` are the
    classifier head's activity names.

    Raises
    ------
    UnknownLabelError
        For an unknown name, listing the available ones.
    ParameterError
        For a ``path`` that is not a file path.
    CheckpointError
        For a file that is not a pretrained file of this version, or whose
        activity names, config or weights (as
        :func:`~adlstate_models.checkpoint.check_weights` checks them) do
        not fit each other.

    Example
    -------
    >>> import adlstate_models as am
    >>> am.list_pretrained()
    ['citi_pose', 'citi_pose_1']
    """
    if not isinstance(name, str) or name not in _PRETRAINED:
        raise UnknownLabelError(
            f"Unknown pretrained model {name!r}; available: {', '.join(list_pretrained())}.",
            name,
        )
    filename, count = _PRETRAINED[name]
    if path is None:
        with resources.as_file(resources.files("adlstate_models") / "weights" / filename) as file:
            payload = _read(Path(file))
    else:
        payload = _read(Path(check_path(path, "path")))
    where = str(path) if path is not None else filename
    # fp16 weights are cast to the model's float32 as they are copied in
    members = [
        build_model(payload.get("model"), payload.get("config"), state, where)
        for state in payload["members"][:count]
    ]
    model: POVNet | Ensemble = members[0] if len(members) == 1 else Ensemble(members)
    return POVNetEncoder(model, labels=tuple(payload["labels"]))
