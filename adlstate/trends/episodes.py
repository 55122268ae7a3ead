"""Similar episodes: the stored performances nearest to an embedding."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

import numpy as np

from adlstate._index import nearest_points
from adlstate.errors import ParameterError
from adlstate.store import Store
from adlstate.store.trend_reads import Scope
from adlstate.validation import as_float_array, as_stored

__all__ = ["Episode", "similar_episodes"]


@dataclass(frozen=True)
class Episode:
    """A stored observation near a query embedding."""

    id: int
    user: str
    timestamp: datetime
    label: str | None
    distance: float


def similar_episodes(
    store: Store,
    embedding: Any,
    *,
    users: str | Sequence[str] | None = None,
    adl: str | None = None,
    k: int = 10,
) -> list[Episode]:
    """The ``k`` stored observations nearest to ``embedding``, nearest first.

    Within one user's history (``users`` a name), a cohort's (a list) or
    everyone's (None), optionally one ADL. An exact search in float32, the
    storage precision (:func:`adlstate._index.nearest_points`); ties go to
    the older observation.
    """
    vector = as_float_array(embedding, "embedding", ndim=1)
    query = np.ascontiguousarray(as_stored(vector, "embedding").astype(np.float32)[None, :])
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        raise ParameterError(f"The 'k' parameter must be an int >= 1; got {k!r}.", k)
    names = [users] if isinstance(users, str) else (None if users is None else list(users))
    with store.trend_reads() as reads:
        ids = None if names is None else reads.user_ids(names)
        records, matrix = reads.episodes(Scope(ids, adl))
    if not records:
        return []
    if matrix.shape[1] != query.shape[1]:
        raise ParameterError(
            f"The 'embedding' has dimension {query.shape[1]}; the store's is {matrix.shape[1]}.",
            query.shape[1],
        )
    return [
        Episode(
            id=int(records[row]["id"]),
            user=records[row]["user"],
            timestamp=datetime.fromtimestamp(records[row]["ts"], tz=UTC),
            label=records[row]["label"],
            distance=math.sqrt(squared),
        )
        for row, squared in nearest_points(matrix, query, min(k, len(records)))
    ]
