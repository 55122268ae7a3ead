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
from adlstate.trends.metrics import check_adl, check_users
from adlstate.validation import as_float_array, as_stored, check_name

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

    Raises
    ------
    UnknownUserError
        A user is not in the store.
    UnknownLabelError
        ``adl`` is none of the users' ADLs, as for :func:`~adlstate.trends.trend`.
    ParameterError
        A bad embedding, ``k``, or an empty list of ``users``.
    """
    vector = as_float_array(embedding, "embedding", ndim=1)
    query = np.ascontiguousarray(as_stored(vector, "embedding").astype(np.float32)[None, :])
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        raise ParameterError(f"The 'k' parameter must be an int >= 1; got {k!r}.", k)
    names = check_users(users, "similar_episodes")
    adl = None if adl is None else check_name(adl, "adl")
    with store.trend_reads() as reads:
        ids = None if names is None else reads.user_ids(names)
        scope = Scope(ids, adl)
        records, matrix = reads.episodes(scope)
        if not records:
            # none found, or an ADL nobody has: a typo must not look like no episode
            check_adl(reads, scope, "every user" if names is None else ", ".join(names))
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
