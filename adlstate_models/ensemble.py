"""An ensemble of POVNet+ models that is a model (and so an encoder) itself.

On a few hundred clips a single model's F1 varies a lot with its seed
(``benchmarks/bench_citi.py``); the mean of several members' class
probabilities varies much less. The ensemble keeps the model interface of
:class:`~adlstate_models.povnet.POVNet`, so :class:`~adlstate_models.encoder.POVNetEncoder`
runs it like one model:

* ``forward_features``: the members' o_ADL side by side, (B, sum of their
  ``embedding_dim``): each member's feature space is its own, so they are
  concatenated, not averaged;
* ``forward_head``: the log of the mean of the members' class
  probabilities, so ``argmax`` is the ensemble's prediction;
* ``embed``: what the core gets, with [w M_u, ...] when the config says so.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import cast

import torch
from torch import nn

from adlstate.errors import ParameterError
from adlstate.validation import check_sequence
from adlstate_models.config import POVNetConfig
from adlstate_models.povnet import POVNet, with_motion

__all__ = ["Ensemble"]

# The settings members must share, each with the setting without which it is
# unused (members without video may differ in their frame size). A setting
# comes after its switch, so a differing switch is named first.
_MUST_AGREE: dict[str, str | None] = {
    "frames": None,
    "joints": None,
    "video": None,
    "video_size": "video",
    "use_objects": None,
    "objects": "use_objects",
    "classes": None,
    "centring": None,
}


class Ensemble(nn.Module):
    """Members with one input configuration, used as one model.

    Raises :class:`~adlstate.ParameterError` for no members, a member that
    is neither a :class:`~adlstate_models.povnet.POVNet` nor an Ensemble
    (naming its index and type), or members that disagree on their inputs
    (frames, joints, video and its frame size where there is video, objects
    where they are used, centring) or classes. A member that is an Ensemble
    counts as one: in ``Ensemble([Ensemble([a, b]), c])`` the class
    probabilities of ``c`` weigh 1/2, those of ``a`` and ``b`` 1/4 each.
    """

    name = "ensemble"

    def __init__(self, members: Sequence[POVNet | Ensemble]) -> None:
        super().__init__()
        if isinstance(members, (POVNet, Ensemble)):
            raise ParameterError(
                f"An Ensemble takes a sequence of members; got one {type(members).__name__} "
                f"(pass [model] for an ensemble of one).",
                type(members).__name__,
            )
        members = check_sequence(members, "members")
        if not members:
            raise ParameterError("An Ensemble needs at least one member.", 0)
        for index, member in enumerate(members):
            if not isinstance(member, (POVNet, Ensemble)):
                raise ParameterError(
                    f"Ensemble member {index} must be a POVNet or an Ensemble; got "
                    f"{type(member).__name__}.",
                    index,
                )
        first = members[0].config
        for index, member in enumerate(members):
            differing = [
                key
                for key, switch in _MUST_AGREE.items()
                if (switch is None or getattr(first, switch))
                and getattr(member.config, key) != getattr(first, key)
            ]
            if differing:
                raise ParameterError(
                    f"Ensemble member {index} differs from member 0 in {differing[0]!r}: "
                    f"{getattr(member.config, differing[0])!r} against "
                    f"{getattr(first, differing[0])!r}.",
                    differing[0],
                )
        self.members = nn.ModuleList(members)
        self.sizes = [member.config.embedding_dim for member in members]
        self.config: POVNetConfig = replace(
            first, embedding_dim=sum(self.sizes), include_motion=False, motion_weight=1.0
        )

    def _members(self) -> list[POVNet]:
        return cast(list[POVNet], list(self.members))

    def forward_features(self, inputs: dict[str, torch.Tensor]) -> torch.Tensor:
        """The members' o_ADL concatenated, (B, config.embedding_dim)."""
        return torch.cat([member.forward_features(inputs) for member in self._members()], dim=1)

    def forward_head(self, features: torch.Tensor) -> torch.Tensor:
        """Log of the mean of the members' class probabilities, (B, classes)."""
        parts = torch.split(features, self.sizes, dim=1)
        probabilities = torch.stack(
            [
                torch.softmax(member.forward_head(part), dim=1)
                for member, part in zip(self._members(), parts, strict=True)
            ]
        ).mean(dim=0)
        return torch.log(probabilities.clamp_min(1e-12))

    def forward(self, inputs: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.forward_head(self.forward_features(inputs))

    def embed(self, inputs: dict[str, torch.Tensor]) -> torch.Tensor:
        """The embedding handed to the core, (B, config.output_dim)."""
        return with_motion(self.forward_features(inputs), inputs, self.config)
