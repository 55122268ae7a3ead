"""Training: the paper's Table 1, a schedule for small data, and fine-tuning.

Two schedules (:data:`SCHEDULES`), both cross-entropy with Adam, scored by
macro precision, recall and F1 on a stratified validation split when
there is one:

* ``"table1"``, the paper's: lr 2e-4, batch 128, 20 epochs, a 70 / 30
  train / validation split. It is sized for ETRI's 11,892 clips; on a few
  hundred it stays near chance.
* ``"small_data"``, for a few hundred clips (CITI's 180 training clips):
  lr 1e-3 decayed to 0 along a cosine over 120 epochs, batch 32, weight
  decay 1e-4, label smoothing 0.1, and random changes of each clip
  (:class:`Augmentation`): turns about the vertical, rescaling, a
  left-right mirror of half the clips (one of CITI's ten actors is
  left-handed), a crop in time stretched back to the window (speed and
  phase) and coordinate noise. It trains on all the clips and keeps the
  last epoch's weights: on so little data a 30% validation split costs
  more than choosing the best epoch gains (measured on training subjects
  only: docs/models.md). ``restore_best=True, validation=0.3`` brings the
  best-validation epoch back. A single model's F1 varies with its seed;
  an :class:`~adlstate_models.ensemble.Ensemble` of several seeds evens it
  out (:func:`train_ensemble`).

Fine-tuning trains only the pose backbone and the fusion, on new data mixed
with a replay subset of the original data against forgetting. Training is
resumable: a checkpoint holds the model, the optimiser and the epoch.
"""

from __future__ import annotations

import copy
import math
import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn
from tqdm import tqdm

from adlstate import motion_embedding, skeleton
from adlstate.errors import NonFiniteError, ParameterError, ShapeError, UnknownLabelError
from adlstate.validation import (
    check_bool,
    check_in_range,
    check_path,
    check_positive_int,
    check_positive_number,
    check_sequence,
)
from adlstate_models.checkpoint import load_checkpoint, load_weights, savable, save_checkpoint
from adlstate_models.data import SkeletonSet
from adlstate_models.ensemble import Ensemble
from adlstate_models.povnet import POVNet
from adlstate_models.registry import create_model

__all__ = [
    "SCHEDULES",
    "Augmentation",
    "TrainResult",
    "augment",
    "balance_motion",
    "fine_tune",
    "macro_scores",
    "predict",
    "skeleton_inputs",
    "train",
    "train_ensemble",
]

Inputs = dict[str, torch.Tensor]


@dataclass
class TrainResult:
    """Per-epoch history (loss, validation macro P/R/F1) and the best F1.

    ``restored_epoch`` is the epoch whose weights the model kept when the
    best validation epoch was restored, else None.
    """

    history: list[dict[str, float]] = field(default_factory=list)
    restored_epoch: int | None = None

    @property
    def best_f1(self) -> float:
        """The best validation macro F1 over the epochs (NaN without a validation split)."""
        return max((h["f1"] for h in self.history if "f1" in h), default=float("nan"))


@dataclass(frozen=True)
class Augmentation:
    """Random changes to each prepared clip of a training batch.

    Attributes
    ----------
    rotation:
        Largest turn about the vertical (z), radians, either way.
    scale:
        Largest relative change of size, either way (0.1: 0.9x to 1.1x).
    mirror:
        Probability of swapping the body's left and right (negating x and
        exchanging left and right joints), which also mirrors handedness.
    crop:
        Shortest share of the window kept by a random crop in time, which
        is stretched back to the window's length (1.0: no crop). It changes
        the speed and the phase of the performance.
    noise:
        Standard deviation of Gaussian noise added to every coordinate,
        body units (sensor jitter).
    """

    rotation: float = 0.3
    scale: float = 0.1
    mirror: float = 0.0
    crop: float = 1.0
    noise: float = 0.0

    def __post_init__(self) -> None:
        # a NaN or out-of-range value trains on NaN or flipped clips, silently
        check_in_range(self.rotation, "rotation", 0.0, math.inf, where="Augmentation")
        check_in_range(self.scale, "scale", 0.0, 1.0, where="Augmentation", high_open=True)
        check_in_range(self.mirror, "mirror", 0.0, 1.0, where="Augmentation")
        check_in_range(self.crop, "crop", 0.0, 1.0, where="Augmentation", low_open=True)
        check_in_range(self.noise, "noise", 0.0, math.inf, where="Augmentation")


_MIRROR = [
    skeleton.JOINT_NAMES.index(
        name.replace("left", "@").replace("right", "left").replace("@", "right")
    )
    for name in skeleton.JOINT_NAMES
]


def augment(
    joints: torch.Tensor, augmentation: Augmentation, generator: torch.Generator
) -> torch.Tensor:
    """The batch of prepared clips (B, T, 19, 3), each changed at random."""
    count = joints.shape[0]
    angle = (torch.rand(count, generator=generator) * 2 - 1) * augmentation.rotation
    cos, sin = torch.cos(angle), torch.sin(angle)
    rotation = torch.zeros(count, 3, 3)
    rotation[:, 0, 0], rotation[:, 0, 1], rotation[:, 1, 0], rotation[:, 1, 1] = cos, -sin, sin, cos
    rotation[:, 2, 2] = 1
    scale = 1 + (torch.rand(count, 1, 1, 1, generator=generator) * 2 - 1) * augmentation.scale
    moved = torch.einsum("bij,btkj->btki", rotation, joints) * scale
    flip = torch.rand(count, generator=generator) < augmentation.mirror
    if bool(flip.any()):
        mirrored = moved[flip][:, :, _MIRROR] * torch.tensor([-1.0, 1.0, 1.0])
        moved = moved.clone()
        moved[flip] = mirrored
    if augmentation.crop < 1.0:
        moved = _crop(moved, augmentation.crop, generator)
    if augmentation.noise > 0.0:
        moved = moved + torch.randn(moved.shape, generator=generator) * augmentation.noise
    return moved


def _crop(joints: torch.Tensor, shortest: float, generator: torch.Generator) -> torch.Tensor:
    """Each clip's random span of ``shortest`` to all of its frames, linearly resampled."""
    count, frames = joints.shape[:2]
    span = (shortest + (1 - shortest) * torch.rand(count, generator=generator)) * (frames - 1)
    start = torch.rand(count, generator=generator) * ((frames - 1) - span)
    times = start[:, None] + span[:, None] * torch.linspace(0, 1, frames)[None]
    low = times.floor().long().clamp(0, frames - 1)
    high = (low + 1).clamp(max=frames - 1)
    weight = (times - low)[:, :, None, None]
    rows = torch.arange(count)[:, None]
    return joints[rows, low] * (1 - weight) + joints[rows, high] * weight


#: The named training schedules of :func:`train` (module docstring).
SCHEDULES: dict[str, dict[str, Any]] = {
    "table1": {
        "epochs": 20,
        "lr": 2e-4,
        "batch_size": 128,
        "weight_decay": 0.0,
        "augmentation": None,
        "restore_best": False,
        "label_smoothing": 0.0,
        "cosine": False,
        "validation": 0.3,
    },
    "small_data": {
        "epochs": 120,
        "lr": 1e-3,
        "batch_size": 32,
        "weight_decay": 1e-4,
        "augmentation": Augmentation(rotation=0.3, scale=0.1, mirror=0.5, crop=0.8, noise=0.02),
        "restore_best": False,
        "label_smoothing": 0.1,
        "cosine": True,
        "validation": 0.0,
    },
}


def skeleton_inputs(data: SkeletonSet, *, centring: str = "frame") -> Inputs:
    """Model inputs of a pose-only data set: its joints, prepared (``skeleton.prepare``)."""
    if not isinstance(data, SkeletonSet):
        raise ParameterError(
            f"The 'data' parameter must be a SkeletonSet; got {type(data).__name__}.", data
        )
    prepared = skeleton.prepare(data.joints, centring=centring)
    return {"joints": torch.tensor(prepared, dtype=torch.float32)}


def balance_motion(model: POVNet, data: SkeletonSet) -> float:
    """Make ``model.embed`` hand the core the paper's e_o = [w M_u, o_ADL].

    M_u (per-joint path length of the prepared joints, body units) and o_ADL (the fusion's output)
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
        features = (
            model.forward_features(skeleton_inputs(data, centring=model.config.centring))
            .double()
            .numpy()
        )
    model.train(was_training)
    centring = model.config.centring
    motion = np.stack(
        [motion_embedding(skeleton.prepare(window, centring=centring)) for window in data.joints]
    )
    motion_norm = float(np.linalg.norm(motion, axis=1).mean())
    if not motion_norm > 0:
        raise ParameterError("balance_motion needs clips with some motion.", motion_norm)
    weight = float(np.linalg.norm(features, axis=1).mean()) / motion_norm
    model.config = replace(model.config, include_motion=True, motion_weight=weight)
    return weight


def macro_scores(truth: NDArray[np.int64], predicted: NDArray[np.int64]) -> dict[str, float]:
    """Macro precision, recall and F1 over the classes present in ``truth``.

    A class never predicted has precision 0 (not undefined). Raises
    :class:`~adlstate.ShapeError` unless both are class indices (N,) of the
    same N: numpy would broadcast a single prediction against every label.
    """
    truth, predicted = _class_indices(truth, "truth"), _class_indices(predicted, "predicted")
    if truth.shape != predicted.shape:
        raise ShapeError(
            f"The 'truth' and 'predicted' must be of one length; got {truth.shape[0]} and "
            f"{predicted.shape[0]}.",
            (truth.shape[0], predicted.shape[0]),
        )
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
    if (
        not isinstance(inputs, dict)
        or not inputs
        or not all(isinstance(value, torch.Tensor) for value in inputs.values())
    ):
        raise ParameterError(
            "The 'inputs' must be a dict of the model's input tensors (skeleton_inputs makes "
            f"one); got {type(inputs).__name__}.",
            None,
        )
    sizes = {value.shape[0] for value in inputs.values()}
    if len(sizes) != 1:
        raise ShapeError(
            f"Input tensors disagree on the number of samples: {sorted(sizes)}.", sizes
        )
    return sizes.pop()


def _check_finite_inputs(inputs: Inputs) -> None:
    """Refuse input tensors that are not floating-point or hold NaN or infinity
    (``objects`` may hold NaN: a class not detected), naming the tensor and the
    first such value: the model would turn it into NaN logits, and training
    into NaN weights."""
    _size(inputs)
    for key, tensor in inputs.items():
        if not tensor.is_floating_point():
            raise ParameterError(
                f"The 'inputs' tensor {key!r} must be floating-point; got {tensor.dtype}.", key
            )
        bad = torch.isinf(tensor) if key == "objects" else ~torch.isfinite(tensor)
        if bool(bad.any()):
            index = tuple(int(i) for i in torch.nonzero(bad)[0])
            raise NonFiniteError(
                f"The 'inputs' tensor {key!r} must be finite; got {tensor[index].item()} at "
                f"index {index}.",
                (key, index),
            )


def _chosen_augmentation(given: Any, planned: Augmentation | None) -> Augmentation | None:
    """The :class:`Augmentation` ``given`` (None for none, ``"schedule"`` for the
    schedule's ``planned`` one), or a :class:`ParameterError`: any other str was
    taken for ``"schedule"``, so ``"none"`` augmented."""
    if given == "schedule" and isinstance(given, str):
        return planned
    if given is None or isinstance(given, Augmentation):
        return given
    raise ParameterError(
        "The 'augmentation' parameter of train must be an Augmentation, None (no "
        f"augmentation) or 'schedule' (the schedule's own); got {given!r}.",
        given,
    )


def predict(model: nn.Module, inputs: Inputs, *, batch_size: int = 256) -> NDArray[np.int64]:
    """Predicted classes (N,), in eval mode; (0,) for no samples.

    Raises :class:`~adlstate.ParameterError` for inputs that are not a dict of
    floating-point tensors of one batch size or a ``batch_size`` that is not
    an int >= 1, :class:`~adlstate.NonFiniteError` for NaN or infinite inputs
    (argmax would name class 0 for them).
    """
    batch_size = check_positive_int(batch_size, "batch_size")
    _check_finite_inputs(inputs)
    return _predicted(model, inputs, batch_size)


def _predicted(model: nn.Module, inputs: Inputs, batch_size: int) -> NDArray[np.int64]:
    """:func:`predict` of checked inputs (train's validation split each epoch)."""
    count = _size(inputs)
    model.eval()
    out = [np.zeros(0, dtype=np.int64)]
    with torch.no_grad():
        for start in range(0, count, batch_size):
            batch = _take(inputs, torch.arange(start, min(start + batch_size, count)))
            out.append(model(batch).argmax(dim=1).numpy())
    return np.concatenate(out).astype(np.int64)


def _class_indices(labels: Any, name: str = "labels") -> NDArray[np.int64]:
    """``labels`` (N,) as class indices >= 0, or a named error."""
    values = np.asarray(labels)  # a str or bytes is 0-d of kind U or S: refused below
    if values.ndim != 1 or values.dtype.kind not in "iu":
        raise ShapeError(
            f"The {name!r} must be class indices (N,) of ints; got {type(labels).__name__} of "
            f"shape {values.shape} and dtype {values.dtype}.",
            values.shape,
        )
    if values.size and values.min() < 0:
        raise ParameterError(
            f"The {name!r} must be class indices >= 0; got {values.min()}.", int(values.min())
        )
    return values.astype(np.int64)


def _labels_for(labels: Any, inputs: Inputs, name: str) -> NDArray[np.int64]:
    """``labels`` as class indices, one per sample of ``inputs``, or a named error."""
    values = _class_indices(labels, name)
    if values.shape[0] != _size(inputs):  # _size: a dict of tensors of one batch size
        raise ShapeError(
            f"The {name!r} hold {values.shape[0]} labels for {_size(inputs)} samples.",
            values.shape[0],
        )
    return values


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
    schedule: str = "table1",
    epochs: int | None = None,
    lr: float | None = None,
    batch_size: int | None = None,
    weight_decay: float | None = None,
    augmentation: Augmentation | str | None = "schedule",
    restore_best: bool | None = None,
    label_smoothing: float | None = None,
    cosine: bool | None = None,
    validation: float | None = None,
    seed: int = 0,
    checkpoint: str | os.PathLike[str] | None = None,
    resume: bool = False,
    progress: bool = True,
    parameters: list[nn.Parameter] | None = None,
    frozen: list[nn.Module] | None = None,
) -> TrainResult:
    """Train ``model`` on ``schedule``; returns the per-epoch history.

    ``schedule`` names one of :data:`SCHEDULES` (``"table1"``, the paper's,
    or ``"small_data"``); ``epochs``, ``lr``, ``batch_size``,
    ``weight_decay``, ``augmentation`` (an :class:`Augmentation` of the
    ``joints`` input, or None for none), ``restore_best`` (keep the
    weights of the epoch with the best validation F1), ``label_smoothing``
    (of the cross-entropy targets), ``cosine`` (decay the learning rate
    from ``lr`` to 0 along a half cosine over the epochs) and
    ``validation`` (the stratified share of clips held out to score each
    epoch; 0 for none) override its values. Validation clips are never
    augmented. Each epoch's record holds its loss, its learning rate and,
    with a validation split, its macro P/R/F1.

    With ``checkpoint``, the state is saved after every epoch (the model must
    be a registered POVNet; weights that turned NaN are not saved: the last
    finite epoch's checkpoint is kept and :class:`~adlstate.NonFiniteError`
    raised), and ``resume=True`` continues from it. ``parameters`` restricts what is
    trained and ``frozen`` modules stay in eval mode (see :func:`fine_tune`).

    Raises
    ------
    UnknownLabelError
        For an unknown ``schedule``, naming the valid ones.
    ParameterError, ShapeError
        For a validation fraction or label smoothing outside [0, 1), labels
        that do not match the inputs, best-epoch restoring without a
        validation split, an ``augmentation`` that is neither an
        :class:`Augmentation`, None nor ``"schedule"``, ``epochs`` or
        ``batch_size`` that is not an int >= 1, a ``seed`` that is not an
        int >= 0, ``lr`` <= 0, ``weight_decay`` < 0, a flag that is not a
        bool, or input tensors that are not floating-point. Each is checked
        before the model or the checkpoint is touched.
    NonFiniteError
        For NaN or infinite ``lr``, ``weight_decay``, ``validation`` or
        ``label_smoothing``, or input tensors holding NaN or infinity
        (``objects`` may hold NaN).
    """
    if not isinstance(schedule, str) or schedule not in SCHEDULES:
        raise UnknownLabelError(
            f"Unknown training schedule {schedule!r}; choose one of {', '.join(SCHEDULES)}.",
            schedule,
        )
    plan = SCHEDULES[schedule]
    # every value is checked before the model or the checkpoint is touched: torch
    # took lr=inf, NaN augmentations and batch_size=-1 and trained a NaN model
    epochs = check_positive_int(plan["epochs"] if epochs is None else epochs, "epochs")
    lr = check_positive_number(plan["lr"] if lr is None else lr, "lr")
    batch_size = check_positive_int(
        plan["batch_size"] if batch_size is None else batch_size, "batch_size"
    )
    weight_decay = check_in_range(
        plan["weight_decay"] if weight_decay is None else weight_decay,
        "weight_decay",
        0.0,
        math.inf,
        where="train",
    )
    chosen = _chosen_augmentation(augmentation, plan["augmentation"])
    restore_best = check_bool(
        plan["restore_best"] if restore_best is None else restore_best, "restore_best"
    )
    cosine = check_bool(plan["cosine"] if cosine is None else cosine, "cosine")
    validation, label_smoothing = (
        check_in_range(
            plan[name] if given is None else given, name, 0.0, 1.0, where="train", high_open=True
        )
        for name, given in (("validation", validation), ("label_smoothing", label_smoothing))
    )
    if restore_best and validation == 0.0:
        raise ParameterError(
            "restore_best needs a validation split; got validation=0.0.", validation
        )
    seed = check_positive_int(seed, "seed", minimum=0)
    resume, progress = check_bool(resume, "resume"), check_bool(progress, "progress")
    if checkpoint is not None:
        check_path(checkpoint, "checkpoint")
        savable(model, "model")  # refused now, not after the first epoch
    _check_finite_inputs(inputs)
    targets = torch.as_tensor(_labels_for(labels, inputs, "labels"))
    classes = getattr(getattr(model, "config", None), "classes", None)
    if classes is not None and targets.numel() and int(targets.max()) >= classes:
        raise ParameterError(
            f"Label {int(targets.max())} is beyond the model's {classes} classes (0 to "
            f"{classes - 1}).",
            int(targets.max()),
        )
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    train_rows, validation_rows = _split(targets.numpy(), validation, rng)
    trainable = (
        parameters if parameters is not None else [p for p in model.parameters() if p.requires_grad]
    )
    optimizer = torch.optim.Adam(trainable, lr=lr, weight_decay=weight_decay)
    # a cosine decay is a function of the epoch alone, so a resumed run continues it
    decay = torch.optim.lr_scheduler.LambdaLR(
        optimizer,
        lambda epoch: 0.5 * (1 + math.cos(math.pi * epoch / epochs)) if cosine else 1.0,
    )
    loss_function = nn.CrossEntropyLoss(label_smoothing=label_smoothing)
    result = TrainResult()
    best: tuple[float, int, dict[str, Any] | None] = (-1.0, 0, None)
    first_epoch = 0
    if resume and checkpoint is not None and Path(checkpoint).exists():
        state = load_checkpoint(checkpoint)
        load_weights(model, state["state_dict"], str(checkpoint))
        if state["optimizer"] is not None:
            optimizer.load_state_dict(state["optimizer"])
        first_epoch = state["epoch"]
        for group in optimizer.param_groups:
            group["lr"] = group["initial_lr"] * decay.lr_lambdas[0](first_epoch)
        decay.last_epoch = first_epoch
        result.history = list(state["history"])
        rng = np.random.default_rng([seed, first_epoch])
    for epoch in range(first_epoch, epochs):
        model.train()
        for module in frozen or ():
            module.eval()
        order = rng.permutation(train_rows)
        generator = torch.Generator().manual_seed(int(seed) * 100_003 + epoch)
        losses = []
        batches = range(0, len(order), batch_size)
        for start in tqdm(
            batches, desc=f"epoch {epoch + 1}/{epochs}", disable=not progress, leave=False
        ):
            rows = torch.as_tensor(order[start : start + batch_size])
            optimizer.zero_grad()
            batch = _take(inputs, rows)
            if chosen is not None:
                batch["joints"] = augment(batch["joints"], chosen, generator)
            loss = loss_function(model(batch), targets[rows])
            loss.backward()
            optimizer.step()
            losses.append(loss.item())
        record = {
            "epoch": float(epoch + 1),
            "loss": float(np.mean(losses)),
            "lr": float(optimizer.param_groups[0]["lr"]),
        }
        decay.step()
        if len(validation_rows):
            # the inputs were checked before the first epoch
            rows = torch.as_tensor(validation_rows)
            predicted = _predicted(model, _take(inputs, rows), batch_size=256)
            record.update(macro_scores(targets.numpy()[validation_rows], predicted))
            if restore_best and record["f1"] > best[0]:
                best = (record["f1"], epoch + 1, copy.deepcopy(model.state_dict()))
        result.history.append(record)
        if checkpoint is not None:
            save_checkpoint(
                checkpoint, model, optimizer=optimizer, epoch=epoch + 1, history=result.history
            )
    if restore_best and best[2] is not None:
        model.load_state_dict(best[2])
        result.restored_epoch = best[1]
    model.eval()
    return result


def train_ensemble(
    data: SkeletonSet,
    *,
    members: int = 5,
    model: str = "povnet_plus_pose",
    schedule: str = "small_data",
    seed: int = 0,
    progress: bool = False,
    **options: Any,
) -> tuple[Ensemble, list[TrainResult]]:
    """``members`` pose models trained on ``data``, seeds ``seed`` to ``seed + members - 1``.

    Each member has its own initial weights, its own augmentation draws and
    its own validation split where the schedule has one; ``options`` go to :func:`train` (and model
    sizes such as ``gcn_hidden`` to :func:`create_model` when given as
    ``config={...}``). Returns the ensemble and each member's history.
    """
    config = dict(options.pop("config", {}))
    config.setdefault("classes", len(data.label_names))
    trained, results = [], []
    for offset in range(members):
        torch.manual_seed(seed + offset)
        member = create_model(model, **config)
        inputs = skeleton_inputs(data, centring=member.config.centring)
        results.append(
            train(
                member,
                inputs,
                data.labels,
                schedule=schedule,
                seed=seed + offset,
                progress=progress,
                **options,
            )
        )
        trained.append(member)
    return Ensemble(trained), results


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
    statistics. ``parts`` names child modules of the model (a sequence, even
    of one: ``("pose",)``).

    Raises
    ------
    ParameterError, ShapeError
        For a ``model`` that is not a torch module, ``parts`` that is not a
        non-empty sequence of the model's child module names (a bare
        ``"pose"`` is refused, not read letter by letter), a
        ``replay_fraction`` outside [0, 1], a ``seed`` that is not an int
        >= 0, ``replay_inputs`` of other tensors than ``inputs``, or labels
        that are not one class index per sample of their inputs; and
        whatever :func:`train` refuses. Each is checked before the model is
        touched.
    NonFiniteError
        For a NaN or infinite ``replay_fraction``.
    """
    if not isinstance(model, nn.Module):
        raise ParameterError(
            f"The 'model' of fine_tune must be a torch module (a POVNet); got "
            f"{type(model).__name__}.",
            model,
        )
    replay_fraction = check_in_range(
        replay_fraction, "replay_fraction", 0.0, 1.0, where="fine_tune"
    )
    if isinstance(parts, (str, bytes)):
        raise ParameterError(
            f"The 'parts' of fine_tune must be a sequence of part names, such as ('pose',); "
            f"got {type(parts).__name__} {parts!r}.",
            parts,
        )
    parts = tuple(check_sequence(parts, "parts"))
    if not parts:
        raise ParameterError("The 'parts' of fine_tune name no part of the model.", parts)
    children = dict(model.named_children())
    for part in parts:
        if not isinstance(part, str):
            raise ParameterError(
                f"The 'parts' of fine_tune must be part names (str); got {type(part).__name__}.",
                part,
            )
        if part not in children:
            raise ParameterError(
                f"The model has no part {part!r}; its parts are {sorted(children)}.", part
            )
    seed = check_positive_int(seed, "seed", minimum=0)
    labels, replay_labels = (
        _labels_for(given, samples, name)
        for given, samples, name in (
            (labels, inputs, "labels"),
            (replay_labels, replay_inputs, "replay_labels"),
        )
    )
    if set(replay_inputs) != set(inputs):
        raise ParameterError(
            f"The 'replay_inputs' must have the inputs' tensors {sorted(inputs)}; got "
            f"{sorted(replay_inputs)}.",
            sorted(replay_inputs),
        )
    rng = np.random.default_rng(seed)
    replay_count = min(_size(replay_inputs), round(replay_fraction * _size(inputs)))
    chosen = torch.as_tensor(rng.choice(_size(replay_inputs), replay_count, replace=False))
    mixed = {key: torch.cat([inputs[key], replay_inputs[key][chosen]]) for key in inputs}
    mixed_labels = np.concatenate([labels, replay_labels[chosen.numpy()]])
    trainable = [p for part in parts for p in children[part].parameters()]
    frozen = [module for name, module in children.items() if name not in parts]
    return train(
        model, mixed, mixed_labels, seed=seed, parameters=trainable, frozen=frozen, **options
    )
