"""Training as in the paper's Table 1, and selective fine-tuning with replay.

Cross-entropy, Adam at lr 2e-4, batch 128, 20 epochs, a 70 / 30
train / validation split of the training set, macro precision, recall and
F1. Fine-tuning trains only the pose backbone and the fusion, on new data
mixed with a replay subset of the original data against forgetting.
Training is resumable: a checkpoint holds the model, the optimiser and the
epoch.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn
from tqdm import tqdm

from adlstate import motion_embedding
from adlstate.errors import ParameterError, ShapeError
from adlstate_models.checkpoint import load_checkpoint, save_checkpoint
from adlstate_models.data import SkeletonSet
from adlstate_models.normalize import normalize_skeleton
from adlstate_models.povnet import POVNet

__all__ = [
    "TrainResult",
    "balance_motion",
    "fine_tune",
    "macro_scores",
    "predict",
    "skeleton_inputs",
    "train",
]

Inputs = dict[str, torch.Tensor]


@dataclass
class TrainResult:
    """Per-epoch history (loss, validation macro P/R/F1) and the best F1."""

    history: list[dict[str, float]] = field(default_factory=list)

    @property
    def best_f1(self) -> float:
        """The best validation macro F1 over the epochs."""
        return max((h["f1"] for h in self.history), default=float("nan"))


def skeleton_inputs(data: SkeletonSet) -> Inputs:
    """Model inputs (normalised joints) of a pose-only data set."""
    return {"joints": torch.tensor(normalize_skeleton(data.joints), dtype=torch.float32)}


def balance_motion(model: POVNet, data: SkeletonSet) -> float:
    """Make ``model.embed`` hand the core the paper's e_o = [w M_u, o_ADL].

    M_u (per-joint path length, metres) and o_ADL (the fusion's output)
    live on unrelated scales; w is chosen so that both parts have the same
    mean Euclidean norm over ``data`` (the training clips), which lets each
    weigh in the distances the core computes. Sets the model's config
    (``include_motion``, ``motion_weight``), so a checkpoint keeps it;
    the weights are unchanged. Returns w.
    """
    if len(data) == 0:
        raise ParameterError("balance_motion needs at least one clip.", len(data))
    was_training = model.training
    model.eval()
    with torch.no_grad():
        features = model.forward_features(skeleton_inputs(data)).double().numpy()
    model.train(was_training)
    motion = np.stack([motion_embedding(window) for window in data.joints])
    motion_norm = float(np.linalg.norm(motion, axis=1).mean())
    if not motion_norm > 0:
        raise ParameterError("balance_motion needs clips with some motion.", motion_norm)
    weight = float(np.linalg.norm(features, axis=1).mean()) / motion_norm
    model.config = replace(model.config, include_motion=True, motion_weight=weight)
    return weight


def macro_scores(truth: NDArray[np.int64], predicted: NDArray[np.int64]) -> dict[str, float]:
    """Macro precision, recall and F1 over the classes present in ``truth``.

    A class never predicted has precision 0 (not undefined).
    """
    precision, recall, f1 = [], [], []
    for label in np.unique(truth):
        tp = float(np.sum((predicted == label) & (truth == label)))
        p = tp / max(float(np.sum(predicted == label)), 1.0)
        r = tp / float(np.sum(truth == label))
        precision.append(p)
        recall.append(r)
        f1.append(0.0 if p + r == 0 else 2 * p * r / (p + r))
    return {
        "precision": float(np.mean(precision)),
        "recall": float(np.mean(recall)),
        "f1": float(np.mean(f1)),
    }


def _take(inputs: Inputs, index: NDArray[np.intp] | torch.Tensor) -> Inputs:
    return {key: value[index] for key, value in inputs.items()}


def _size(inputs: Inputs) -> int:
    sizes = {value.shape[0] for value in inputs.values()}
    if len(sizes) != 1:
        raise ShapeError(
            f"Input tensors disagree on the number of samples: {sorted(sizes)}.", sizes
        )
    return sizes.pop()


def predict(model: nn.Module, inputs: Inputs, *, batch_size: int = 256) -> NDArray[np.int64]:
    """Predicted classes (N,), in eval mode."""
    model.eval()
    out = []
    with torch.no_grad():
        for start in range(0, _size(inputs), batch_size):
            batch = _take(inputs, torch.arange(start, min(start + batch_size, _size(inputs))))
            out.append(model(batch).argmax(dim=1).numpy())
    return np.concatenate(out).astype(np.int64)


def _split(
    labels: NDArray[np.int64], validation: float, rng: np.random.Generator
) -> tuple[Any, Any]:
    """Stratified train / validation indices."""
    train_rows, validation_rows = [], []
    for label in np.unique(labels):
        rows = rng.permutation(np.flatnonzero(labels == label))
        cut = round(len(rows) * validation)
        validation_rows.append(rows[:cut])
        train_rows.append(rows[cut:])
    return np.concatenate(train_rows), np.concatenate(validation_rows)


def train(
    model: nn.Module,
    inputs: Inputs,
    labels: NDArray[np.int64],
    *,
    epochs: int = 20,
    lr: float = 2e-4,
    batch_size: int = 128,
    validation: float = 0.3,
    seed: int = 0,
    checkpoint: str | os.PathLike[str] | None = None,
    resume: bool = False,
    progress: bool = True,
    parameters: list[nn.Parameter] | None = None,
    frozen: list[nn.Module] | None = None,
) -> TrainResult:
    """Train ``model`` (Table 1 defaults); returns the per-epoch history.

    With ``checkpoint``, the state is saved after every epoch, and
    ``resume=True`` continues from it. ``parameters`` restricts what is
    trained and ``frozen`` modules stay in eval mode (see :func:`fine_tune`).
    """
    if not 0.0 <= validation < 1.0:
        raise ParameterError(
            f"The 'validation' fraction must be in [0, 1); got {validation!r}.", validation
        )
    targets = torch.as_tensor(np.asarray(labels, dtype=np.int64))
    if targets.shape[0] != _size(inputs):
        raise ShapeError(
            f"{targets.shape[0]} labels for {_size(inputs)} samples.", targets.shape[0]
        )
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    train_rows, validation_rows = _split(targets.numpy(), validation, rng)
    trainable = (
        parameters if parameters is not None else [p for p in model.parameters() if p.requires_grad]
    )
    optimizer = torch.optim.Adam(trainable, lr=lr)
    loss_function = nn.CrossEntropyLoss()
    result = TrainResult()
    first_epoch = 0
    if resume and checkpoint is not None and Path(checkpoint).exists():
        state = load_checkpoint(checkpoint)
        model.load_state_dict(state["state_dict"])
        if state["optimizer"] is not None:
            optimizer.load_state_dict(state["optimizer"])
        first_epoch = state["epoch"]
        result.history = list(state["history"])
        rng = np.random.default_rng([seed, first_epoch])
    for epoch in range(first_epoch, epochs):
        model.train()
        for module in frozen or ():
            module.eval()
        order = rng.permutation(train_rows)
        losses = []
        batches = range(0, len(order), batch_size)
        for start in tqdm(
            batches, desc=f"epoch {epoch + 1}/{epochs}", disable=not progress, leave=False
        ):
            rows = torch.as_tensor(order[start : start + batch_size])
            optimizer.zero_grad()
            loss = loss_function(model(_take(inputs, rows)), targets[rows])
            loss.backward()
            optimizer.step()
            losses.append(loss.item())
        record = {"epoch": float(epoch + 1), "loss": float(np.mean(losses))}
        if len(validation_rows):
            predicted = predict(model, _take(inputs, torch.as_tensor(validation_rows)))
            record.update(macro_scores(targets.numpy()[validation_rows], predicted))
        result.history.append(record)
        if checkpoint is not None:
            save_checkpoint(
                checkpoint, model, optimizer=optimizer, epoch=epoch + 1, history=result.history
            )
    return result


def fine_tune(
    model: nn.Module,
    inputs: Inputs,
    labels: NDArray[np.int64],
    *,
    replay_inputs: Inputs,
    replay_labels: NDArray[np.int64],
    replay_fraction: float = 0.2,
    parts: tuple[str, ...] = ("pose", "fusion"),
    seed: int = 0,
    **options: Any,
) -> TrainResult:
    """Selective fine-tuning: train only ``parts`` on new data plus replay.

    A random ``replay_fraction`` of the original data (as a share of the
    new data's size) is mixed in against catastrophic forgetting. The other
    parts keep their weights and, held in eval mode, their batch-norm
    statistics.
    """
    if not 0.0 <= replay_fraction <= 1.0:
        raise ParameterError(
            f"The 'replay_fraction' must be in [0, 1]; got {replay_fraction!r}.", replay_fraction
        )
    unknown = [part for part in parts if not hasattr(model, part)]
    if unknown:
        raise ParameterError(f"The model has no part {unknown[0]!r}.", unknown[0])
    rng = np.random.default_rng(seed)
    replay_count = min(_size(replay_inputs), round(replay_fraction * _size(inputs)))
    chosen = torch.as_tensor(rng.choice(_size(replay_inputs), replay_count, replace=False))
    mixed = {key: torch.cat([inputs[key], replay_inputs[key][chosen]]) for key in inputs}
    mixed_labels = np.concatenate([np.asarray(labels), np.asarray(replay_labels)[chosen.numpy()]])
    trainable = [p for part in parts for p in getattr(model, part).parameters()]
    frozen = [module for name, module in model.named_children() if name not in parts]
    return train(
        model, mixed, mixed_labels, seed=seed, parameters=trainable, frozen=frozen, **options
    )
