"""Hand-made skeleton features: an ADL encoder without a trained model.

A clip's features (:func:`clip_features`) are, in the body frame of
:func:`adlstate.skeleton.prepare` (per-frame centring, body units): each
joint's path length (eq. 1 / eq. 4, the motion embedding of the prepared
clip), the mean and the spread over the window of each joint coordinate,
each joint coordinate's change over the window (its least-squares slope in
time times the window's length), and how the hands, head, trunk and feet
are held against each other (the distance between every two of
:data:`LANDMARKS`: its mean, spread, least and greatest value and change
over the window). Path, mean and spread are the same for a clip played
backwards; the change is what tells sitting down from standing up. A
batch is an array (N, T, 19, 3) or a sequence of windows of different
lengths (real recordings: one performance each, at one frame rate).

:class:`FeatureEncoder` standardises them on seed clips and projects them
on the seed's discriminant directions (Fisher's LDA with a Ledoit-Wolf
shrunk within-activity covariance: K - 1 directions for K activities, in
units of how much one activity varies). It is an
:class:`~adlstate.Encoder`, so it feeds a :class:`~adlstate.Tracker` as a
trained model would; on CITI's real skeletons it tells held-out activities
from known ones better than the pose-only POVNet+ trained on the same seed
(``benchmarks/bench_citi_openset.py``; docs/decisions.md).

An encoder fitted on the seed embeds the seed's own clips closer to their
activity than it will a new person's, so thresholds calibrated on those
embeddings are too tight. :meth:`FeatureEncoder.fit_seed` returns the seed's
embeddings *cross-fitted*: each group's (subject's) clips embedded by an
encoder fitted without that group, mapped into the full encoder's space.
"""

from __future__ import annotations

import itertools
import os
import zipfile
import zlib
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adlstate.errors import AdlStateError, ParameterError, ShapeError
from adlstate.population import ledoit_wolf_shrinkage
from adlstate.skeleton import JOINT_NAMES, N_JOINTS, prepare
from adlstate.validation import VALUE_MAX, as_float_array, check_path, check_sequence

__all__ = ["LANDMARKS", "N_FEATURES", "FeatureEncoder", "clip_features"]

#: The joints whose distances to each other are features (every pair of them).
LANDMARKS = ("head", "collar", "waist", "left_hand", "right_hand", "left_ankle", "right_ankle")
_PAIRS = np.array(list(itertools.combinations([JOINT_NAMES.index(n) for n in LANDMARKS], 2)))
#: The length of a row of :func:`clip_features`: 10 per joint and 5 per pair of landmarks.
N_FEATURES = 10 * N_JOINTS + 5 * len(_PAIRS)

_STATE_KEYS = ("mean", "scale", "projection")
#: Added to each feature's spread over the seed (body units) before dividing by it.
_SPREAD_FLOOR = 1e-9


def _windows(clips: NDArray[np.float64]) -> tuple[NDArray[np.float64], bool]:
    """``clips`` (N, T, 19, 3) or one window (T, 19, 3), prepared, as (N, T, 19, 3);
    and whether it was one window."""
    prepared = prepare(clips)
    batch = prepared if prepared.ndim == 4 else prepared[None]
    if batch.shape[1] < 2:
        raise ShapeError(
            f"The 'clips' parameter needs windows of at least 2 frames; got shape "
            f"{prepared.shape}.",
            prepared.shape,
        )
    return batch, prepared.ndim != 4


def _as_windows(clips: Any) -> NDArray[np.float64] | list[NDArray[np.float64]]:
    """``clips`` as one array, or as its windows (each (T_i, 19, 3)) when it is a
    sequence of windows of different lengths, which numpy cannot stack."""
    try:
        return as_float_array(clips, "clips", ndim=None, finite=False)  # prepare names NaN
    except ShapeError:
        # ragged (windows of different lengths) is taken window by window; an
        # array or anything else that is not a sequence of windows is refused
        if isinstance(clips, (str, bytes, np.ndarray)) or not isinstance(clips, Sequence):
            raise
    windows = []
    for index, window in enumerate(clips):
        try:
            array = as_float_array(window, "clips", ndim=None, finite=False)
        except ShapeError as error:
            raise ShapeError(
                f"Window {index} of the 'clips' parameter is not an array: {error}", index
            ) from None
        if array.ndim != 3:
            raise ShapeError(
                f"Window {index} of the 'clips' parameter must be (T, 19, 3); got shape "
                f"{array.shape}.",
                array.shape,
            )
        windows.append(array)
    return windows


def _ragged_features(windows: list[NDArray[Any]]) -> NDArray[np.float64]:
    """:func:`clip_features` (N, 295) of windows of different lengths, in their
    order: the windows of each length as one batch. An error names its window."""
    features = np.empty((len(windows), N_FEATURES))
    lengths = np.array([window.shape[0] for window in windows])
    for length in np.unique(lengths):
        rows = np.flatnonzero(lengths == length)
        try:
            features[rows] = _features(_windows(np.stack([windows[i] for i in rows]))[0])
        except AdlStateError:
            for i in rows:  # the batch's error locates a row of it: name the window
                try:
                    _windows(windows[i])
                except AdlStateError as error:
                    raise type(error)(f"Window {i} of 'clips': {error}", error.value) from None
            raise
    return features


def _change(frames: int) -> NDArray[np.float64]:
    """Weights (frames,): a series' least-squares slope in time times the window's length."""
    time = np.arange(frames, dtype=np.float64) - (frames - 1) / 2
    weights: NDArray[np.float64] = time / float(time @ time) * (frames - 1)
    return weights


def clip_features(clips: Any) -> NDArray[np.float64]:
    """The hand-made features of clips: (N, 295) for (N, T, 19, 3) or a sequence of
    N windows (T_i, 19, 3) of different lengths, (295,) for one window.

    Columns, in body units of the prepared clip (a joint's three coordinates
    x y z together, joints in :data:`adlstate.skeleton.JOINT_NAMES` order):
    path length (19), mean position (57), spread (standard deviation over
    the window, 57), change over the window (57); then, for each of the 21
    pairs of :data:`LANDMARKS` (in ``itertools.combinations`` order), their
    distance's mean (21), spread (21), least (21) and greatest (21) value
    and change over the window (21). Each window's features are its own:
    the path length and the change are totals over the window, so windows
    of other lengths (a slower performance, another frame rate) give other
    values; compare windows that cover one performance each, at one frame
    rate.

    Raises
    ------
    ShapeError
        For another shape, fewer than 2 frames, or a degenerate skeleton.
    NonFiniteError
        For NaN or infinite positions.
    """
    windows = _as_windows(clips)
    if isinstance(windows, list):
        return _ragged_features(windows)
    batch, one = _windows(windows)
    features = _features(batch)
    return features[0] if one else features


def _features(batch: NDArray[np.float64]) -> NDArray[np.float64]:
    """:func:`clip_features` of prepared windows (N, T, 19, 3)."""
    n, frames = batch.shape[:2]
    steps = np.diff(batch, axis=1)
    path = np.sqrt(np.einsum("ntjc,ntjc->ntj", steps, steps)).sum(axis=1)
    change = _change(frames)
    gaps = np.linalg.norm(batch[:, :, _PAIRS[:, 0]] - batch[:, :, _PAIRS[:, 1]], axis=3)
    features = np.concatenate(
        [
            path,
            batch.mean(axis=1).reshape(n, 3 * N_JOINTS),
            batch.std(axis=1).reshape(n, 3 * N_JOINTS),
            np.einsum("t,ntjc->njc", change, batch).reshape(n, 3 * N_JOINTS),
            gaps.mean(axis=1),
            gaps.std(axis=1),
            gaps.min(axis=1),
            gaps.max(axis=1),
            np.einsum("t,ntp->np", change, gaps),
        ],
        axis=1,
    )
    return features


def _batch_features(clips: Any, where: str) -> NDArray[np.float64]:
    """:func:`clip_features` of a batch (N, T, 19, 3) or a sequence of windows of
    different lengths; one window is refused, naming ``where``."""
    windows = _as_windows(clips)
    if isinstance(windows, list):
        return _ragged_features(windows)
    batch, one = _windows(windows)
    if one:
        raise ShapeError(
            f"The 'clips' parameter of {where} must be a batch (N, T, 19, 3); got one window "
            f"{batch.shape[1:]}.",
            batch.shape[1:],
        )
    return _features(batch)


def _codes(labels: Any, n: int, name: str) -> tuple[NDArray[np.int64], list[Any]]:
    """Each entry's index among the distinct entries (first seen first), and those."""
    values = check_sequence(labels, name)
    if len(values) != n:
        raise ShapeError(
            f"The {name!r} parameter must have one entry per clip ({n}); got {len(values)}.",
            len(values),
        )
    index: dict[Any, int] = {}
    codes = np.empty(n, dtype=np.int64)
    for row, value in enumerate(values):
        try:
            codes[row] = index.setdefault(value, len(index))
        except TypeError:
            raise ParameterError(
                f"The {name!r} parameter must hold names (str, int: hashable); got {value!r} "
                f"at index {row}.",
                value,
            ) from None
    return codes, list(index)


def _discriminant(features: NDArray[np.float64], codes: NDArray[np.int64]) -> NDArray[np.float64]:
    """The (F, K - 1) map from standardised features to Fisher's discriminant space
    (``codes`` (N,): each row's activity, 0 to K - 1)."""
    k = int(codes.max()) + 1
    masks = [codes == c for c in range(k)]
    means = np.stack([features[mask].mean(axis=0) for mask in masks])
    within = np.concatenate([features[mask] - means[i] for i, mask in enumerate(masks)])
    shrinkage = ledoit_wolf_shrinkage(within)
    scatter = within.T @ within / within.shape[0]
    level = float(np.trace(scatter)) / scatter.shape[0]
    values, vectors = np.linalg.eigh(
        (1 - shrinkage) * scatter + shrinkage * level * np.eye(scatter.shape[0])
    )
    # A direction with no spread at all (only when the shrinkage is 0) cannot be whitened.
    keep = values > 1e-12 * max(float(values.max()), 1e-300)
    whiten = vectors[:, keep] / np.sqrt(values[keep])
    centred = (means - means.mean(axis=0)) @ whiten
    directions = np.linalg.svd(centred, full_matrices=False)[2][: k - 1]
    projection: NDArray[np.float64] = whiten @ directions.T
    return projection


class FeatureEncoder:
    """Standardised :func:`clip_features` projected on a seed's discriminant directions.

    Made by :meth:`fit` (or :meth:`fit_seed`, or :meth:`load`); the
    constructor takes the learned arrays, and raises :class:`ParameterError`
    for arrays that are not real numbers of their shapes and bounds (a
    ``scale`` under 1e-9, a value beyond 1e13). ``embedding_dim`` is K - 1
    for a seed of K activities.

    Example
    -------
    >>> import numpy as np
    >>> from adlstate import Encoder
    >>> rng = np.random.default_rng(0)
    >>> encoder = FeatureEncoder(np.zeros(295), np.ones(295), rng.normal(size=(295, 4)))
    >>> encoder.embedding_dim, isinstance(encoder, Encoder)
    (4, True)
    """

    def __init__(self, mean: Any, scale: Any, projection: Any) -> None:
        self.mean, self.scale, self.projection = _checked_state(
            {"mean": mean, "scale": scale, "projection": projection}, "FeatureEncoder"
        )
        self.embedding_dim = int(self.projection.shape[1])

    @classmethod
    def fit(cls, clips: Any, labels: Any) -> FeatureEncoder:
        """Fit on clips (N, T, 19, 3) of at least two activities ``labels`` (N,).

        Raises
        ------
        ShapeError, NonFiniteError
            For clips :func:`clip_features` refuses, or labels of another length.
        ParameterError
            For fewer than two activities.
        """
        features = _batch_features(clips, "FeatureEncoder.fit")
        return cls._fit_features(features, *_codes(labels, features.shape[0], "labels"))

    @classmethod
    def _fit_features(
        cls, features: NDArray[np.float64], codes: NDArray[np.int64], names: list[Any]
    ) -> FeatureEncoder:
        present = np.unique(codes)
        if present.shape[0] < 2:
            found = [names[c] for c in present]
            raise ParameterError(
                f"FeatureEncoder needs clips of at least two activities; got {found}.", found
            )
        mean = features.mean(axis=0)
        # In body units, plus a floor: a feature fixed by the body frame (the hips'
        # height is 0 up to rounding, ~1e-17) stays near 0 rather than having its
        # rounding noise blown up to the spread of a real feature.
        scale = features.std(axis=0) + _SPREAD_FLOOR
        # codes renumbered 0..K-1 over the activities present
        projection = _discriminant((features - mean) / scale, np.searchsorted(present, codes))
        return cls(mean, scale, projection)

    @classmethod
    def fit_seed(
        cls, clips: Any, labels: Any, groups: Any
    ) -> tuple[FeatureEncoder, NDArray[np.float32]]:
        """The encoder fitted on every clip, and the clips' embeddings as a new
        person's would be, for :meth:`adlstate.Tracker.seed`.

        Each group's clips (``groups`` (N,): who performed each clip) are
        embedded by an encoder fitted on the other groups, then mapped into
        the full encoder's space by the least-squares linear map (with an
        intercept) that takes the other groups' embeddings there. Pass the
        same ``groups`` to :meth:`~adlstate.Tracker.seed`.

        Returns
        -------
        (FeatureEncoder, numpy.ndarray)
            The encoder for new clips; the seed's embeddings (N, K - 1), float32.

        Raises
        ------
        ShapeError, NonFiniteError
            As :meth:`fit`, or groups of another length.
        ParameterError
            For fewer than two groups, or a group whose absence leaves fewer
            than two activities.
        """
        features = _batch_features(clips, "FeatureEncoder.fit_seed")
        n = features.shape[0]
        codes, activities = _codes(labels, n, "labels")
        group_codes, names = _codes(groups, n, "groups")
        if len(names) < 2:
            raise ParameterError(
                f"FeatureEncoder.fit_seed needs clips of at least two groups; got {names}.", names
            )
        encoder = cls._fit_features(features, codes, activities)
        full = encoder._embed(features)
        crossed = np.empty_like(full)
        for group in range(len(names)):
            mine = group_codes == group
            fold = cls._fit_features(features[~mine], codes[~mine], activities)
            others = np.hstack([fold._embed(features[~mine]), np.ones((n - mine.sum(), 1))])
            mapping = np.linalg.lstsq(others, full[~mine], rcond=None)[0]
            crossed[mine] = np.hstack([fold._embed(features[mine]), np.ones((mine.sum(), 1))]) @ (
                mapping
            )
        return encoder, crossed.astype(np.float32)

    def _embed(self, features: NDArray[np.float64]) -> NDArray[np.float64]:
        embedded: NDArray[np.float64] = (features - self.mean) / self.scale @ self.projection
        return embedded

    def encode(self, joints: Any, **inputs: Any) -> NDArray[np.float32]:
        """The (embedding_dim,) float32 embedding of one window (T, 19, 3); other
        inputs (video, objects) are ignored."""
        window = as_float_array(joints, "joints", ndim=None, finite=False)  # prepare names NaN
        if window.ndim != 3:
            raise ShapeError(
                f"The 'joints' parameter of FeatureEncoder.encode must be one window "
                f"(T, 19, 3); got shape {window.shape} (encode_many takes a batch).",
                window.shape,
            )
        embedding: NDArray[np.float32] = self.encode_many(window[None])[0]
        return embedding

    def encode_many(self, clips: Any) -> NDArray[np.float32]:
        """The (N, embedding_dim) float32 embeddings of clips (N, T, 19, 3)."""
        features = _batch_features(clips, "FeatureEncoder.encode_many")
        return self._embed(features).astype(np.float32)

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the learned arrays to ``path`` (a ``.npz`` file, no pickled objects).

        Raises
        ------
        ParameterError
            For a ``path`` that is not a file path (an int would be taken for
            an open file descriptor, written into and closed), or a file that
            cannot be written (a folder, a missing folder, no permission).
        """
        path = check_path(path, "path")
        try:
            with open(path, "wb") as file:
                np.savez(file, mean=self.mean, scale=self.scale, projection=self.projection)
        except OSError as error:
            raise ParameterError(
                f"Cannot save the FeatureEncoder to {path!r}: {error}", path
            ) from error

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> FeatureEncoder:
        """An encoder saved by :meth:`save`; nothing in the file is executed.

        Raises
        ------
        ParameterError
            For a file that is not such an encoder (named, with what is wrong).
        """
        path = check_path(path, "path")
        try:
            loaded = np.load(path, allow_pickle=False)
        except (OSError, ValueError, zipfile.BadZipFile, zlib.error, EOFError) as error:
            raise ParameterError(
                f"{os.fspath(path)!r} is not a saved FeatureEncoder: {error}", os.fspath(path)
            ) from error
        if not isinstance(loaded, np.lib.npyio.NpzFile):  # a bare .npy array
            raise ParameterError(
                f"{os.fspath(path)!r} is not a saved FeatureEncoder: one array, not an .npz "
                "archive of mean, scale and projection.",
                os.fspath(path),
            )
        try:
            with loaded as arrays:
                state = {key: arrays[key] for key in arrays.files}
        except (OSError, ValueError, zipfile.BadZipFile, zlib.error, EOFError) as error:
            raise ParameterError(
                f"{os.fspath(path)!r} is not a saved FeatureEncoder: {error}", os.fspath(path)
            ) from error
        mean, scale, projection = _checked_state(state, repr(os.fspath(path)))
        return cls(mean, scale, projection)

    def __repr__(self) -> str:
        return f"FeatureEncoder(features={self.mean.shape[0]}, embedding_dim={self.embedding_dim})"


def _checked_state(
    state: dict[str, Any], where: str
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """mean (F,), scale (F,) >= 1e-9 and projection (F, D >= 1), real float64 values of at
    most :data:`~adlstate.validation.VALUE_MAX` (1e13) in magnitude, or a named error.

    The bounds keep what :meth:`FeatureEncoder.encode` computes finite: each
    standardised feature is at most ``(|f| + 1e13) * 1e9``, so an embedding
    entry at most about ``295 * 1e22 * (|f| + 1e13)``, far inside float64 (and
    inside float32 for features of body size). :meth:`FeatureEncoder.fit`
    gives a scale of at least 1e-9 (the floor it adds to every spread).
    """
    if sorted(state) != sorted(_STATE_KEYS):
        raise ParameterError(
            f"{where} must hold exactly the arrays {', '.join(_STATE_KEYS)}; got "
            f"{', '.join(sorted(state)) or 'none'}.",
            sorted(state),
        )
    arrays = []
    for key in _STATE_KEYS:
        try:
            # a copy: the encoder's arrays are its own
            array = np.array(as_float_array(state[key], key, ndim=None, finite=False))
        except ShapeError as error:  # complex, str, bool, masked: not real numbers
            raise ParameterError(f"{where}: {key!r} is not numeric ({error}).", key) from None
        if not np.isfinite(array).all():
            raise ParameterError(f"{where}: {key!r} holds NaN or infinity.", key)
        beyond = np.flatnonzero(np.abs(array) > VALUE_MAX)
        if beyond.size:
            index = tuple(int(i) for i in np.unravel_index(beyond[0], array.shape))
            raise ParameterError(
                f"{where}: {key!r} holds {float(array[index])!r} at index {index}, beyond "
                f"{VALUE_MAX:g} in magnitude.",
                key,
            )
        arrays.append(array)
    mean, scale, projection = arrays
    features = N_FEATURES
    if mean.shape != (features,) or scale.shape != (features,):
        raise ParameterError(
            f"{where}: 'mean' and 'scale' must have shape ({features},); got {mean.shape} and "
            f"{scale.shape}.",
            (mean.shape, scale.shape),
        )
    if (scale < _SPREAD_FLOOR).any():
        low = int(np.argmax(scale < _SPREAD_FLOOR))
        raise ParameterError(
            f"{where}: 'scale' must be at least {_SPREAD_FLOOR:g} (the floor fit adds to every "
            f"spread); got {float(scale[low])!r} at index {low}.",
            "scale",
        )
    if projection.ndim != 2 or projection.shape[0] != features or projection.shape[1] < 1:
        raise ParameterError(
            f"{where}: 'projection' must have shape ({features}, D) with D >= 1; got "
            f"{projection.shape}.",
            projection.shape,
        )
    return mean, scale, projection
