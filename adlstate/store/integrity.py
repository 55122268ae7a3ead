"""Checking and repairing the class statistics against the observation log.

The log is the truth: a user's class k is the sequence of their
observations that joined k, in id order. Each snapshot in ``class_stats``
records the class as it stood at its ``last_observation``; :func:`verify`
rebuilds every snapshot from the log prefix it claims and compares bits,
and :func:`rebuild` rewrites every snapshot from the whole log.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sqlalchemy as sa

from adlstate._members import ClassMembers
from adlstate.store import Store
from adlstate.store.codec import decode_float64, decode_rows, encode_float64
from adlstate.store.schema import class_stats, observations, users

__all__ = ["Mismatch", "rebuild", "verify"]


@dataclass(frozen=True)
class Mismatch:
    """A snapshot that disagrees with the log."""

    user: str
    label: str
    field: str
    stored: object
    recomputed: object


def _members(
    connection: sa.Connection, user_id: int, label: str, upto: int | None, dim: int
) -> ClassMembers:
    query = sa.select(observations.c.embedding).where(
        observations.c.user_id == user_id, observations.c.entered == label
    )
    if upto is not None:
        query = query.where(observations.c.id <= upto)
    blobs = [row[0] for row in connection.execute(query.order_by(observations.c.id))]
    members = ClassMembers(dim)
    members.add_many(decode_rows(blobs, dim, name="embedding").astype(np.float64))
    return members


def _dim(store: Store) -> int | None:
    seed = store.latest_seed()
    return None if seed is None else seed.dim


def verify(store: Store) -> list[Mismatch]:
    """Every disagreement between the snapshots and the log (empty when sound)."""
    dim = _dim(store)
    if dim is None:
        return []
    found = []
    with store.reading() as connection:
        names = dict(connection.execute(sa.select(users.c.id, users.c.name)).all())
        for row in connection.execute(sa.select(class_stats)).all():
            members = _members(connection, row.user_id, row.label, row.last_observation, dim)
            user = names.get(row.user_id, str(row.user_id))
            if members.count != row.n:
                found.append(Mismatch(user, row.label, "n", row.n, members.count))
                continue
            if members.count == 0:
                continue
            # a centroid of the wrong length is a mismatch to report, not an error
            centroid = decode_float64(row.centroid, name="centroid")
            mean_distance, variance = members.statistics()
            if not np.array_equal(centroid, members.centroid()):
                found.append(Mismatch(user, row.label, "centroid", centroid, members.centroid()))
            if row.mean_distance != mean_distance:
                found.append(
                    Mismatch(user, row.label, "mean_distance", row.mean_distance, mean_distance)
                )
            if row.variance != variance:
                found.append(Mismatch(user, row.label, "variance", row.variance, variance))
    return found


def rebuild(store: Store) -> int:
    """Rewrite every user's class snapshots from the whole log; returns how many."""
    dim = _dim(store)
    if dim is None:
        return 0
    written = 0
    with store.transaction() as connection:
        connection.execute(sa.delete(class_stats))
        classes = connection.execute(
            sa.select(
                observations.c.user_id, observations.c.entered, sa.func.max(observations.c.id)
            )
            .where(observations.c.entered.is_not(None))
            .group_by(observations.c.user_id, observations.c.entered)
        ).all()
        for user_id, label, last in classes:
            members = _members(connection, user_id, label, None, dim)
            mean_distance, variance = members.statistics()
            connection.execute(
                sa.insert(class_stats).values(
                    user_id=user_id,
                    label=label,
                    n=members.count,
                    centroid=encode_float64(members.centroid()),
                    mean_distance=mean_distance,
                    variance=variance,
                    last_observation=last,
                )
            )
            written += 1
    return written
