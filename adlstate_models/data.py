"""Skeleton data sets: the CITI clips shipped beside the project, and the
ETRI-Activity3D layout for those who have it.

Both give :class:`SkeletonSet`: windows of 16 frames of 19 joints in
:mod:`adlstate.skeleton` order (converted, right-handed, not yet prepared),
labels and subjects.
"""

from __future__ import annotations

import csv
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adlstate import skeleton
from adlstate.errors import NonFiniteError, ParameterError, ShapeError
from adlstate.validation import check_path

__all__ = ["SkeletonSet", "cross_subject_split", "load_citi", "load_etri", "resample"]

CITI_ACTIONS = (
    "walk", "sit down", "sit still", "use a TV remote", "stand up", "stand still",
    "pick up books", "carry books", "put down books", "carry a backpack", "drop a backpack",
    "make a phone call", "drink water", "wave hand", "clap",
)  # fmt: skip


@dataclass(frozen=True)
class SkeletonSet:
    """Windows (N, frames, 19, 3), integer labels (N,), their names, subjects (N,)."""

    joints: NDArray[np.float64]
    labels: NDArray[np.int64]
    label_names: tuple[str, ...]
    subjects: NDArray[np.int64]

    def __len__(self) -> int:
        return int(self.labels.shape[0])

    def subset(self, mask: NDArray[np.bool_]) -> SkeletonSet:
        """The windows where ``mask`` is True."""
        return SkeletonSet(
            self.joints[mask], self.labels[mask], self.label_names, self.subjects[mask]
        )


#: Kept for the name: :func:`adlstate.skeleton.resample`.
resample = skeleton.resample


def load_citi(
    root: str | os.PathLike[str], *, frames: int = 16, clean_only: bool = True
) -> SkeletonSet:
    """The CITI-DailyActivities 3D clips under ``root`` (its README gives the format).

    Clips are resampled to ``frames`` frames and converted to the 19-joint
    layout, right-handed (:func:`adlstate.skeleton.convert` with
    ``layout="citi"``), not yet prepared. ``clean_only`` leaves out clips
    301-482, which have corrupted frames and no real subject.

    Raises :class:`~adlstate.ParameterError` naming the folder or file for
    a folder without CITI's two folders, a label file that is missing or
    not one integer per clip, actions outside 1-15, and a clip file that is
    missing or unreadable; :class:`~adlstate.ShapeError` for a clip that is
    not (frames, 57) numbers with at least one frame.
    """
    folder = Path(check_path(root, "root"))
    labels_dir = folder / "citi_labels"
    if not (folder / "citi_data").is_dir() or not labels_dir.is_dir():
        raise ParameterError(f"No CITI data under {str(folder)!r}.", str(folder))
    actions = _citi_labels(labels_dir / "action_labels.npy")
    subjects = _citi_labels(labels_dir / "subject_labels.npy")
    if actions.shape != subjects.shape or not np.all((actions >= 1) & (actions <= 15)):
        raise ParameterError(
            f"The CITI labels under {str(labels_dir)!r} must be one action (1-15) and one "
            f"subject per clip; got {actions.shape[0]} actions from {actions.min()} to "
            f"{actions.max()} and {subjects.shape[0]} subjects.",
            str(labels_dir),
        )
    count = min(300, actions.shape[0]) if clean_only else actions.shape[0]
    windows = []
    for index in range(1, count + 1):
        clip = _citi_clip(folder / "citi_data" / f"citi_data_{index:04d}.npy")
        joints = skeleton.from_citi(clip.reshape(-1, 19, 3))
        windows.append(resample(joints, frames))
    return SkeletonSet(
        np.stack(windows),
        (actions[:count] - 1).astype(np.int64),
        CITI_ACTIONS,
        subjects[:count].astype(np.int64),
    )


def _citi_labels(path: Path) -> NDArray[np.int64]:
    """One integer label per clip, from CITI's (clips, 1) label file ``path``."""
    values = _read_npy(path)
    if values.dtype.kind not in "iu" or values.ndim not in (1, 2) or values.size == 0:
        raise ParameterError(
            f"{str(path)!r} must hold one integer label per clip; got {values.dtype} "
            f"{values.shape}.",
            str(path),
        )
    return values.reshape(-1).astype(np.int64)


def _citi_clip(path: Path) -> NDArray[np.float64]:
    """One CITI clip (frames, 57): x, y, z of 19 joints per frame."""
    clip = _read_npy(path)
    if clip.ndim != 2 or clip.shape[0] < 1 or clip.shape[1] != 57 or clip.dtype.kind not in "fiu":
        raise ShapeError(
            f"The CITI clip {str(path)!r} must be (frames, 57) numbers (x, y, z of 19 "
            f"joints); got {clip.dtype} {clip.shape}.",
            clip.shape,
        )
    return clip.astype(np.float64)


def _read_npy(path: Path) -> NDArray[Any]:
    """The array in the .npy file ``path``, or a ParameterError naming it."""
    try:
        return np.asarray(np.load(path, allow_pickle=False))
    except (OSError, ValueError, EOFError) as exc:
        # numpy's advice to allow pickles is not repeated: a data file holds no objects
        reason = "missing" if isinstance(exc, FileNotFoundError) else "not a readable .npy file"
        raise ParameterError(f"The CITI file {str(path)!r} is {reason}.", str(path)) from None


def _etri_joints(path: Path) -> NDArray[np.float64]:
    """The first body's x, y, z (frames, 25, 3) per frame of one ETRI CSV ``path``.

    Only the rows kept (each frame's first) and their x, y, z are checked:
    Kinect's mapper writes -Infinity into the colour and depth columns of
    joints it cannot map, and other bodies are dropped.
    """
    first_body: dict[str, list[float]] = {}
    width = first_line = 0
    try:
        with open(path, newline="", encoding="utf-8") as handle:
            rows = csv.reader(handle)
            next(rows, None)  # the header
            for row in rows:
                if not row or row[0] in first_body:
                    continue
                if not first_body:
                    width, first_line = len(row), rows.line_num
                if width < 2 + 25 * 3:
                    raise ShapeError(
                        f"The ETRI file {str(path)!r} has {len(row)} values on line "
                        f"{rows.line_num}; a frame's row must be a frame, a body, then 25 "
                        f"joints of at least x, y, z each (77 values or more).",
                        len(row),
                    )
                if len(row) != width:
                    raise ShapeError(
                        f"The ETRI file {str(path)!r} has {len(row)} values on line "
                        f"{rows.line_num}, where the first frame's row (line {first_line}) "
                        f"has {width}.",
                        len(row),
                    )
                per_joint = (width - 2) // 25
                first_body[row[0]] = _etri_numbers(
                    [row[2 + joint * per_joint + axis] for joint in range(25) for axis in range(3)],
                    path,
                    rows.line_num,
                )
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise ParameterError(
            f"The ETRI file {str(path)!r} cannot be read as CSV text: {exc}.", str(path)
        ) from None
    return np.array(list(first_body.values()), dtype=np.float64).reshape(-1, 25, 3)


def _etri_numbers(texts: list[str], path: Path, line: int) -> list[float]:
    """The joint coordinates ``texts`` on ``line`` of ``path`` as numbers, or an
    error naming the first that is not a finite number."""
    numbers = []
    for text in texts:
        try:
            value = float(text)
        except ValueError:
            raise ParameterError(
                f"The ETRI file {str(path)!r} holds {text!r} on line {line}, where a joint "
                f"coordinate must be a number.",
                str(path),
            ) from None
        if not math.isfinite(value):
            raise NonFiniteError(
                f"The ETRI file {str(path)!r} holds {text!r} on line {line}, where a joint "
                f"coordinate must be finite.",
                str(path),
            )
        numbers.append(value)
    return numbers


_ETRI_NAME = re.compile(r"A(\d{3})_P(\d{3})_G\d{3}_C\d{3}", re.IGNORECASE)


def load_etri(root: str | os.PathLike[str], *, frames: int = 16) -> SkeletonSet:
    """Skeleton CSVs in the ETRI-Activity3D layout under ``root`` (searched recursively).

    One file per clip, named ``A<action>_P<person>_G<group>_C<camera>.csv``;
    after a header row, each row is one body in one frame: the frame number,
    the body index, then for each of Kinect v2's 25 joints its x, y, z in
    metres followed by any further per-joint values (depth and colour
    coordinates, orientation, tracking state). Only the first body of each
    frame is used. Labels are action numbers minus one. Files named
    otherwise, and clips of fewer than two frames, are left out.

    Raises :class:`~adlstate.ParameterError` naming the folder when it holds
    no readable clip; naming the file and line, :class:`~adlstate.ParameterError`
    for a file that cannot be read as text or a joint coordinate that is not
    a number, :class:`~adlstate.NonFiniteError` for one that is NaN or
    infinite, and :class:`~adlstate.ShapeError` for a frame's row whose
    length is not a frame, a body and 25 joints of at least x, y, z, or not
    the first frame's. Only each frame's first body and its x, y, z are
    checked, as only they are read.
    """
    folder = check_path(root, "root")
    files = sorted(Path(folder).rglob("*.csv"))
    if not files:
        raise ParameterError(f"No ETRI-Activity3D skeleton CSVs under {folder!r}.", folder)
    windows, labels, subjects = [], [], []
    for path in files:
        match = _ETRI_NAME.search(path.stem)
        if match is None:
            continue
        joints = _etri_joints(path)
        if joints.shape[0] < 2:
            continue
        windows.append(resample(skeleton.from_kinect_v2(joints), frames))
        labels.append(int(match.group(1)) - 1)
        subjects.append(int(match.group(2)))
    if not windows:
        raise ParameterError(f"No readable ETRI-Activity3D clip under {folder!r}.", folder)
    names = tuple(f"A{i + 1:03d}" for i in range(max(labels) + 1))
    return SkeletonSet(np.stack(windows), np.array(labels), names, np.array(subjects))


def cross_subject_split(
    data: SkeletonSet, train_subjects: set[int] | range
) -> tuple[SkeletonSet, SkeletonSet]:
    """(train, test): the windows of ``train_subjects``, and of everyone else."""
    mask = np.isin(data.subjects, list(train_subjects))
    return data.subset(mask), data.subset(~mask)
