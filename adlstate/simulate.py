"""Simulated households: populations of ADLs, users with a personal style.

For tests, benchmarks and the demo. A :class:`World` draws ADL classes as
Gaussian clusters in the embedding space, each with its own spread and its
own motion profile (a 19-joint vector of mean path lengths). A user's
:class:`Style` shifts every class centre and scales its spread, as a
person's own way of washing their hands differs from everyone's.

Performances come in the five kinds a robot meets: typical ones of a known
ADL; atypical ones (the same ADL, displaced from the user's own habit by a
chosen number of their spreads); two kinds of unseen ones, features unlike
any known class and a blend of two known classes (like the paper's
"setting the table"); and non-ADL motion (stillness).

Example
-------
>>> world = World(dim=16, n_adls=4, seed=1)
>>> labels, embeddings, motions = world.seed_set(per_class=30)
>>> embeddings.shape, motions.shape
((120, 16), (120, 19))
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from adlstate.errors import ParameterError, UnknownLabelError
from adlstate.validation import check_positive_int, check_positive_number

__all__ = ["SHAPES", "Style", "World", "covariance_root", "history"]

#: The class shapes :func:`covariance_root` draws.
SHAPES = ("isotropic", "anisotropic", "low-rank")


@dataclass(frozen=True)
class Style:
    """A user's personal way of performing every ADL.

    ``offset`` (dim,) is added to every class centre; ``spread`` scales the
    population's within-class spread (below 1: more consistent than the
    population); ``motion`` scales the motion profile (below 1: moves less).
    """

    offset: NDArray[np.float64]
    spread: float
    motion: float = 1.0


class World:
    """A population of ADL classes in a ``dim``-dimensional embedding space.

    Parameters
    ----------
    dim:
        Embedding dimension.
    n_adls:
        Number of known ADLs; labels are ``adl_00``, ``adl_01``, ...
    separation:
        Distance between class centres in units of the typical within-class
        distance (about 4 makes classes distinct but not trivially so).
    seed:
        Seed of the generator; the same seed gives the same world.
    """

    def __init__(self, dim: int = 32, n_adls: int = 11, *, separation: float = 4.0, seed: int = 0):
        self.dim = check_positive_int(dim, "dim")
        self.n_adls = check_positive_int(n_adls, "n_adls")
        separation = check_positive_number(separation, "separation")
        self.rng = np.random.default_rng(seed)
        self.labels = [f"adl_{k:02d}" for k in range(self.n_adls)]
        self.spreads = np.exp(self.rng.normal(0.0, 0.25, self.n_adls))
        # Centres at random directions, so that neighbouring classes sit about
        # `separation` typical distances apart.
        typical = np.sqrt(self.dim) * self.spreads.mean()
        directions = self.rng.normal(size=(self.n_adls, self.dim))
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
        self.centres = directions * separation * typical / np.sqrt(2.0)
        self.motion_profiles = np.exp(self.rng.normal(np.log(0.4), 0.35, size=(self.n_adls, 19)))

    def _index(self, label: str) -> int:
        try:
            return self.labels.index(label)
        except ValueError:
            raise UnknownLabelError(
                f"Unknown ADL {label!r}; the world has {self.labels}.", label
            ) from None

    def style(self, *, offset: float = 1.0, spread: float = 0.6, motion: float = 1.0) -> Style:
        """A random personal style: a shift of ``offset`` typical distances."""
        direction = self.rng.normal(size=self.dim)
        direction /= np.linalg.norm(direction)
        typical = np.sqrt(self.dim) * self.spreads.mean()
        return Style(direction * offset * typical, float(spread), float(motion))

    def neutral(self) -> Style:
        """The population's own style."""
        return Style(np.zeros(self.dim), 1.0, 1.0)

    def _motion(self, index: int, n: int, scale: float) -> NDArray[np.float64]:
        noise = np.exp(self.rng.normal(0.0, 0.15, size=(n, 19)))
        motions: NDArray[np.float64] = self.motion_profiles[index] * scale * noise
        return motions

    def performances(
        self, label: str, n: int, style: Style | None = None, *, displacement: float = 0.0
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``n`` performances of ``label``: embeddings (n, dim), motions (n, 19).

        ``displacement`` > 0 makes them atypical: each is moved that many of
        the user's typical within-class distances away from their habit, in
        a random direction.
        """
        style = self.neutral() if style is None else style
        index = self._index(label)
        spread = self.spreads[index] * style.spread
        embeddings = (
            self.centres[index] + style.offset + self.rng.normal(size=(n, self.dim)) * spread
        )
        if displacement:
            directions = self.rng.normal(size=(n, self.dim))
            directions /= np.linalg.norm(directions, axis=1, keepdims=True)
            embeddings += directions * displacement * spread * np.sqrt(self.dim)
        return embeddings, self._motion(index, n, style.motion)

    def novel(
        self, n: int, style: Style | None = None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Performances of one new ADL unlike any known class."""
        style = self.neutral() if style is None else style
        direction = self.rng.normal(size=self.dim)
        direction /= np.linalg.norm(direction)
        centre = direction * np.linalg.norm(self.centres, axis=1).mean()
        spread = self.spreads.mean() * style.spread
        embeddings = centre + style.offset + self.rng.normal(size=(n, self.dim)) * spread
        return embeddings, self._motion(int(self.rng.integers(self.n_adls)), n, style.motion)

    def blend(
        self, first: str, second: str, n: int, style: Style | None = None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Performances of a new ADL that combines two known ones (their midpoint)."""
        style = self.neutral() if style is None else style
        i, j = self._index(first), self._index(second)
        centre = (self.centres[i] + self.centres[j]) / 2
        spread = (self.spreads[i] + self.spreads[j]) / 2 * style.spread
        embeddings = centre + style.offset + self.rng.normal(size=(n, self.dim)) * spread
        motions = (self._motion(i, n, style.motion) + self._motion(j, n, style.motion)) / 2
        return embeddings, motions

    def stillness(self, n: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Non-ADL motion: sitting or standing still (tiny path lengths)."""
        embeddings = self.rng.normal(size=(n, self.dim)) * self.spreads.mean()
        motions = np.exp(self.rng.normal(np.log(0.02), 0.3, size=(n, 19)))
        return embeddings, motions

    def seed_set(
        self, per_class: int = 50
    ) -> tuple[list[str], NDArray[np.float64], NDArray[np.float64]]:
        """Training data for :meth:`adlstate.Tracker.seed`: labels, embeddings, motions."""
        labels: list[str] = []
        embeddings, motions = [], []
        for label in self.labels:
            e, m = self.performances(label, per_class)
            labels += [label] * per_class
            embeddings.append(e)
            motions.append(m)
        return labels, np.concatenate(embeddings), np.concatenate(motions)


def covariance_root(
    rng: np.random.Generator, shape: str, dim: int, *, ranks: tuple[int, int] = (3, 9)
) -> NDArray[np.float64]:
    """A random square root R (dim, dim) of a class covariance R R' of trace ``dim``.

    ``shape`` is one of :data:`SHAPES`: every variance equal; variances
    decaying as j^-1.5; or a rank drawn from ``ranks`` (low inclusive, high
    exclusive) of unit variances over a floor of 0.02. The directions are a
    random rotation. Performances of the class are ``centre + z @ R.T`` with
    z standard normal, at RMS distance sqrt(dim) from the centre.
    """
    if shape not in SHAPES:
        raise ParameterError(
            f"The 'shape' parameter must be one of {SHAPES}; got {shape!r}.", shape
        )
    basis, _ = np.linalg.qr(rng.normal(size=(dim, dim)))
    if shape == "isotropic":
        values = np.ones(dim)
    elif shape == "anisotropic":
        values = np.arange(1, dim + 1, dtype=np.float64) ** -1.5
    else:
        values = np.full(dim, 0.02)
        values[: int(rng.integers(*ranks))] = 1.0
    root: NDArray[np.float64] = basis * np.sqrt(values / values.sum() * dim)
    return root


def history(
    world: World,
    style: Style,
    *,
    days: int,
    per_day: int = 6,
    start: float = 1_767_225_600.0,
    decline: dict[str, float] | None = None,
    still_per_day: float = 0.5,
    motion_loss: float = 0.1,
) -> tuple[NDArray[np.float64], list[str | None], NDArray[np.float64], NDArray[np.float64]]:
    """A long simulated history of one user: ``(timestamps, truths, embeddings, motions)``.

    ``per_day`` performances of random known ADLs each day from ``start``
    (UTC epoch seconds, default 2026-01-01), plus stillness (truth None) on
    about ``still_per_day`` occasions a day. ``decline`` maps an ADL to
    the shift (in the user's typical within-class distances) of their habit
    reached at the end, along one direction drawn per ADL and growing
    linearly from 0: a gradual decline in that ADL, with its motion
    shrinking by up to ``motion_loss`` (a fraction) over the same period.
    """
    decline = decline or {}
    rng = world.rng
    directions = {}
    for label in decline:
        direction = rng.normal(size=world.dim)
        directions[label] = direction / np.linalg.norm(direction)
    stamps: list[float] = []
    truths: list[str | None] = []
    embeddings: list[NDArray[np.float64]] = []
    motions: list[NDArray[np.float64]] = []
    for day in range(days):
        progress = day / max(days - 1, 1)
        for _ in range(per_day):
            label = world.labels[int(rng.integers(world.n_adls))]
            offset = style.offset
            if label in decline:
                typical = world.spreads[world.labels.index(label)] * style.spread
                shift = decline[label] * progress * typical * np.sqrt(world.dim)
                offset = offset + directions[label] * shift
            shrink = 1.0 - (motion_loss * progress if label in decline else 0.0)
            e, m = world.performances(label, 1, Style(offset, style.spread, style.motion * shrink))
            stamps.append(start + 86400.0 * (day + float(rng.random())))
            truths.append(label)
            embeddings.append(e[0])
            motions.append(m[0])
        if rng.random() < still_per_day:
            e, m = world.stillness(1)
            stamps.append(start + 86400.0 * (day + float(rng.random())))
            truths.append(None)
            embeddings.append(e[0])
            motions.append(m[0])
    order = np.argsort(stamps, kind="stable")
    return (
        np.asarray(stamps)[order],
        [truths[i] for i in order],
        np.asarray(embeddings)[order],
        np.asarray(motions)[order],
    )
