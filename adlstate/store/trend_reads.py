"""The trend queries: windowed aggregates and the columns trends read, as arrays.

The store owns the SQL of :mod:`adlstate.trends`: the window expression
(:meth:`Dialect.bucket <adlstate.store.dialect.Dialect.bucket>`, the one
place the trends differ between SQLite and PostgreSQL), the
aggregate grouped by window, and the column reads behind percentiles,
per-joint motion, drift and similar episodes. Statements are compiled once
per shape and run on the driver's cursor of one connection inside one
read transaction (one snapshot), and come back as numpy arrays or
records, never as rows in schema order: the cost of a trend is that of
its SQL plus a few array operations.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, NoReturn

import numpy as np
import sqlalchemy as sa
from numpy.typing import NDArray

from adlstate.errors import UnknownUserError
from adlstate.store.codec import CorruptDataError, check_values, decode_rows
from adlstate.store.dialect import Dialect
from adlstate.store.schema import (
    STATE_CODES,
    STORED_RANGES,
    observations,
    seed_embeddings,
    seeds,
    users,
)
from adlstate.validation import check_name

__all__ = ["Scope", "TrendReads", "Windows", "open_trend_reads"]

#: The aggregate's columns, by name, in the order the statement selects them.
AGGREGATE_COLUMNS = ("bucket", "count", *STATE_CODES, "s_mean", "mean_motion")
_ENDS = ("the oldest observation in scope", "the newest observation in scope")


@dataclass(frozen=True)
class Windows:
    """Consecutive windows over ``[low, high)`` (UTC epoch seconds).

    Fixed windows have ``width`` seconds counted from ``origin``; calendar
    months (``width`` None) are counted from ``first_year``/``first_month``.
    A row's window index is computed in SQL, the same way for every query.
    """

    low: float
    high: float
    origin: float = 0.0
    width: float | None = None
    first_year: int = 1970
    first_month: int = 1

    @property
    def monthly(self) -> bool:
        return self.width is None

    def params(self) -> dict[str, Any]:
        if self.width is None:
            return {"first_year": self.first_year, "first_month": self.first_month}
        return {"origin": self.origin, "width": self.width}


@dataclass(frozen=True)
class Scope:
    """Whose observations: user ids (None: everyone) and one nearest ADL (None: all)."""

    user_ids: tuple[int, ...] | None
    adl: str | None


def _where(scope: Scope, n_users: int, period: bool = True) -> list[Any]:
    where: list[Any] = []
    if period:
        where += [
            observations.c.ts >= sa.bindparam("low"),
            observations.c.ts < sa.bindparam("high"),
        ]
    if scope.user_ids is not None:
        # one named placeholder per user: the driver's cursor takes plain
        # named parameters on both backends
        where.append(
            observations.c.user_id.in_([sa.bindparam(f"u_{i}") for i in range(1, n_users + 1)])
        )
    if scope.adl is not None:
        where.append(observations.c.label == sa.bindparam("adl"))
    return where


def _aggregate(dialect: Dialect, monthly: bool, scope: Scope, n_users: int) -> Any:
    bucket = dialect.bucket(monthly).label("bucket")
    state = observations.c.state
    return (
        sa.select(
            bucket,
            sa.func.count(),
            *(sa.func.sum(sa.case((state == code, 1), else_=0)) for code in STATE_CODES.values()),
            sa.func.avg(observations.c.s),
            sa.func.avg(observations.c.mean_motion),
        )
        .where(*_where(scope, n_users))
        .group_by(bucket)
    )


class TrendReads:
    """The trend queries on one connection, in one read transaction."""

    def __init__(
        self,
        connection: sa.Connection,
        dialect: Dialect,
        cache: dict[Any, tuple[str, dict[str, Any]]],
    ):
        self._connection = connection
        self._dialect = dialect
        self._cache = cache
        self._cursor = connection.connection.cursor()

    # -- execution -----------------------------------------------------------

    def _run(self, key: Any, build: Any, values: dict[str, Any]) -> list[tuple[Any, ...]]:
        """Run the statement cached under ``key`` (made by ``build()``) with ``values``."""
        compiled = self._cache.get(key)
        if compiled is None:
            statement = build()
            done = statement.compile(dialect=self._dialect.compiler(self._connection.engine))
            # the constants SQLAlchemy binds (state codes, format strings)
            constants = {
                name: value
                for name, value in done.construct_params(_check=False).items()
                if value is not None
            }
            compiled = self._cache[key] = (str(done), constants)
        sql, constants = compiled
        # both drivers ignore the values a statement does not name
        self._cursor.execute(sql, {**constants, **values})
        return list(self._cursor.fetchall())

    @staticmethod
    def _values(scope: Scope, windows: Windows | None) -> dict[str, Any]:
        values: dict[str, Any] = {}
        if windows is not None:
            values.update(low=windows.low, high=windows.high, **windows.params())
        if scope.user_ids is not None:
            values.update({f"u_{i}": uid for i, uid in enumerate(scope.user_ids, start=1)})
        if scope.adl is not None:
            values["adl"] = scope.adl
        return values

    @staticmethod
    def _shape(scope: Scope) -> tuple[int | None, bool]:
        return (None if scope.user_ids is None else len(scope.user_ids), scope.adl is not None)

    # -- users ---------------------------------------------------------------

    def user_ids(self, names: Sequence[str]) -> tuple[int, ...]:
        """The ids of ``names``, in their order; UnknownUserError names a missing one."""
        for name in names:
            check_name(name, "user")
        n = len(names)
        # on the driver's cursor, compiled once per count of names, as the reads below
        rows = self._run(
            ("user_ids", n),
            lambda: sa.select(users.c.name, users.c.id).where(
                users.c.name.in_([sa.bindparam(f"name_{i}") for i in range(n)])
            ),
            {f"name_{i}": name for i, name in enumerate(names)},
        )
        found = dict(rows)
        for name in names:
            if name not in found:
                raise UnknownUserError(f"Unknown user {name!r}.", name)
        return tuple(int(found[name]) for name in names)

    def user_names(self) -> tuple[str, ...]:
        """Every user's name, sorted."""
        return tuple(sorted(self._connection.execute(sa.select(users.c.name)).scalars()))

    def seed_adls(self) -> set[str]:
        """The ADLs of the newest population seed."""
        newest = sa.select(sa.func.max(seeds.c.id)).scalar_subquery()
        return set(
            self._connection.execute(
                sa.select(seed_embeddings.c.label)
                .where(seed_embeddings.c.seed_id == newest)
                .distinct()
            ).scalars()
        )

    def own_adls(self, user_ids: Sequence[int] | None) -> set[str]:
        """The classes the users' observations joined (None: every user's)."""
        query = sa.select(observations.c.entered).where(observations.c.entered.is_not(None))
        if user_ids is not None:
            query = query.where(observations.c.user_id.in_(list(user_ids)))
        return set(self._connection.execute(query.distinct()).scalars())

    # -- reads ---------------------------------------------------------------

    def period(self, scope: Scope) -> tuple[float, float] | None:
        """The oldest and newest timestamps in ``scope`` (None when it is empty)."""
        n = self._shape(scope)
        rows = self._run(
            ("period", *n),
            lambda: sa.select(sa.func.min(observations.c.ts), sa.func.max(observations.c.ts)).where(
                *_where(scope, n[0] or 0, period=False)
            ),
            self._values(scope, None),
        )
        low, high = rows[0]
        if low is None:
            return None
        # The period's ends are every timestamp's bounds (text sorts after every
        # number on SQLite): a value the store never writes is named here, not
        # blamed on a period the caller did not give.
        check_values([low, high], "ts", (float, int), within=STORED_RANGES["ts"], ids=_ENDS)
        return float(low), float(high)

    def aggregates(self, scope: Scope, windows: Windows) -> dict[str, NDArray[np.float64]]:
        """Per window with data: its index (``bucket``), ``count``, the count of
        each state (by its name), ``s_mean`` and ``mean_motion`` (NaN for none).

        Raises
        ------
        CorruptDataError
            A row in scope and period holds a state that is none of the codes
            (``schema.STATE_CODES``), naming the column, the row's id and the value.
        """
        n = self._shape(scope)
        rows = self._run(
            ("aggregate", windows.monthly, *n),
            lambda: _aggregate(self._dialect, windows.monthly, scope, n[0] or 0),
            self._values(scope, windows),
        )
        table = np.array(rows, dtype=np.float64).reshape(len(rows), len(AGGREGATE_COLUMNS))
        found = {name: table[:, i] for i, name in enumerate(AGGREGATE_COLUMNS)}
        # A row whose state is none of the codes counts in `count` and in no
        # state's sum: the difference finds it at no cost to the statement.
        if np.any(found["count"] != sum(found[state] for state in STATE_CODES)):
            self._refuse_unknown_state(scope, windows)
        return found

    def refuse_unknown_states(self, scope: Scope, windows: Windows) -> None:
        """Raise CorruptDataError naming the oldest row in scope and in
        ``windows``' span whose state is none of the codes.

        :meth:`aggregates` finds such rows of its period at no cost; a read
        over another span (drift's baseline outside the period) asks here.
        """
        n = self._shape(scope)

        def build() -> Any:
            state = observations.c.state
            # literal codes: the statement is compiled once, without expanding binds
            codes = state.not_in([sa.literal_column(str(c)) for c in STATE_CODES.values()])
            # by time, not id: PostgreSQL walked the whole table by its primary
            # key, in search of the one row a clean store does not have
            return (
                sa.select(observations.c.id, state)
                .where(*_where(scope, n[0] or 0), sa.or_(codes, state.is_(None)))
                .order_by(observations.c.ts, observations.c.id)
                .limit(1)
            )

        rows = self._run(("unknown_state", *n), build, self._values(scope, windows))
        if rows:
            row_id, state = rows[0]
            check_values([state], "state", (int,), within=STORED_RANGES["state"], ids=[row_id])

    def _refuse_unknown_state(self, scope: Scope, windows: Windows) -> NoReturn:
        """:meth:`refuse_unknown_states`, run once the aggregate has counted a row
        of no known state."""
        self.refuse_unknown_states(scope, windows)
        # not reached: the two statements read one snapshot, which holds the row
        raise CorruptDataError(
            "A stored 'state' in scope was none of the codes "
            f"{sorted(STATE_CODES.values())} when the trend was counted; the store was "
            "changed outside adlstate.",
            ("state", None, None),
        )

    def s_by_window(
        self, scope: Scope, windows: Windows
    ) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
        """Window index and S of every row in scope with an S, sorted by (window, S)."""
        n = self._shape(scope)

        def build() -> Any:
            bucket = self._dialect.bucket(windows.monthly).label("bucket")
            return (
                sa.select(bucket, observations.c.s)
                .where(*_where(scope, n[0] or 0), observations.c.s.is_not(None))
                .order_by(bucket, observations.c.s)
            )

        rows = self._run(("s", windows.monthly, *n), build, self._values(scope, windows))
        table = np.array(rows, dtype=np.float64).reshape(len(rows), 2)
        return table[:, 0].astype(np.intp), table[:, 1]

    def blobs_by_window(
        self, scope: Scope, windows: Windows, column: str, states: Sequence[int] | None = None
    ) -> tuple[NDArray[np.intp], NDArray[np.float64], NDArray[np.float32]]:
        """Window index, timestamp and the float32 vectors of ``column``
        (``"embedding"`` or ``"motion"``) of every row in scope, oldest first;
        only rows in ``states`` when given."""
        n = self._shape(scope)
        codes = None if states is None else tuple(sorted(states))

        def build() -> Any:
            bucket = self._dialect.bucket(windows.monthly).label("bucket")
            where = _where(scope, n[0] or 0)
            if codes is not None:
                where.append(
                    observations.c.state.in_([sa.literal_column(str(int(c))) for c in codes])
                )
            return (
                sa.select(bucket, observations.c.ts, observations.c[column])
                .where(*where)
                .order_by(observations.c.ts, observations.c.id)
            )

        rows = self._run(
            ("blobs", windows.monthly, column, codes, *n),
            build,
            self._values(scope, windows),
        )
        if not rows:
            return np.zeros(0, np.intp), np.zeros(0), np.zeros((0, 0), np.float32)
        index = np.fromiter((row[0] for row in rows), np.intp, len(rows))
        stamps = np.fromiter((row[1] for row in rows), np.float64, len(rows))
        return index, stamps, decode_rows([row[2] for row in rows], name=column)

    def episodes(self, scope: Scope) -> tuple[list[dict[str, Any]], NDArray[np.float32]]:
        """Every observation in scope, by id: records (``id``, ``user``, ``ts``,
        ``label``) and their float32 embeddings (n, dim)."""
        n = self._shape(scope)

        def build() -> Any:
            return (
                sa.select(
                    observations.c.id,
                    users.c.name,
                    observations.c.ts,
                    observations.c.label,
                    observations.c.embedding,
                )
                .join(users, users.c.id == observations.c.user_id)
                .where(*_where(scope, n[0] or 0, period=False))
                .order_by(observations.c.id)
            )

        rows = self._run(("episodes", *n), build, self._values(scope, None))
        ids = [r[0] for r in rows]
        check_values([r[2] for r in rows], "ts", (float, int), within=STORED_RANGES["ts"], ids=ids)
        check_values([r[3] for r in rows], "label", (str,), nullable=True, ids=ids)
        records = [{"id": r[0], "user": r[1], "ts": r[2], "label": r[3]} for r in rows]
        if not rows:
            return records, np.zeros((0, 0), np.float32)
        return records, decode_rows([r[4] for r in rows], name="embedding", ids=ids)


@contextmanager
def open_trend_reads(
    engine: sa.Engine, dialect: Dialect, cache: dict[Any, tuple[str, dict[str, Any]]]
) -> Iterator[TrendReads]:
    """:class:`TrendReads` on a connection of ``engine``, in one read transaction
    that sees one snapshot (SQLite's deferred transaction; PostgreSQL's
    REPEATABLE READ)."""
    with engine.connect() as connection:
        connection = connection.execution_options(**dialect.snapshot_options)
        with connection.begin():
            yield TrendReads(connection, dialect, cache)
