"""What differs between SQLite and PostgreSQL, in one object per backend.

A :class:`~adlstate.store.Store` picks its :class:`Dialect` once, from its
URL, and asks it for everything that is not the same SQL on both
backends: the engine and its connections' setup, how a write transaction
serialises with other writers (SQLite's write lock taken up front, ``BEGIN
IMMEDIATE``; PostgreSQL's row locks on the users written for) and inserts
observations (:class:`SqliteRounds`, :class:`PostgresRounds`), the insert
that ignores a row already present, the trend windows' SQL, and the file
maintenance SQLite needs (quick_check, WAL checkpoint, VACUUM). Nothing
else in :mod:`adlstate.store` asks which backend it runs on.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from contextlib import suppress
from pathlib import Path
from typing import Any, ClassVar

import sqlalchemy as sa
from sqlalchemy.dialects import postgresql as pg_dialects
from sqlalchemy.dialects import sqlite as sqlite_dialects
from sqlalchemy.pool import StaticPool

from adlstate.errors import StoreError
from adlstate.store.schema import observations, users
from adlstate.store.sqlite_file import check_sqlite_file

__all__ = [
    "ConcurrentWriteError",
    "Dialect",
    "PostgresDialect",
    "PostgresRounds",
    "Rounds",
    "SqliteDialect",
    "SqliteRounds",
    "dialect_for",
    "observation_insert",
]

_SYNCHRONOUS = {"normal": "NORMAL", "full": "FULL"}

#: libpq's PQTRANS_IDLE: no transaction open on the connection.
_PG_IDLE = 0
#: libpq's PQpipelineStatus of a connection out of pipeline mode.
_PG_PIPELINE_OFF = 0

#: SQLite's record of the largest id each AUTOINCREMENT table has used.
_SQLITE_SEQUENCE = sa.table("sqlite_sequence", sa.column("name"), sa.column("seq"))


class ConcurrentWriteError(StoreError):
    """Another connection wrote for a user since this writer last saw them.

    Raised by :meth:`Writer.insert_columns` on PostgreSQL, before anything is
    committed; the caller rolls back and decides again on the log as it is.
    """


class Dialect(ABC):
    """The backend-specific half of a store (see the module docstring)."""

    #: ``"sqlite"`` or ``"postgresql"``.
    name: ClassVar[str]
    #: Execution options of a connection whose reads are one report (a trend):
    #: one snapshot for all its statements.
    snapshot_options: ClassVar[dict[str, Any]] = {}

    def __init__(self, *, in_memory: bool, synchronous: str, busy_timeout: float) -> None:
        self.in_memory = in_memory
        self.synchronous = synchronous
        self.busy_timeout = busy_timeout

    @abstractmethod
    def create_engine(self, url: str) -> sa.Engine:
        """The engine of ``url``, its connections set up for this backend."""

    @abstractmethod
    def check_before_connect(self, url: str) -> None:
        """Refuse, reading it only, a database that no connection may open (one that
        connecting would write to before it is known to be an adlstate store)."""

    def compiler(self, engine: sa.Engine) -> sa.engine.Dialect:
        """The dialect compiling statements for the driver's cursor, named parameters."""
        return engine.dialect

    @abstractmethod
    def insert_ignoring(self, table: sa.Table, keys: list[str]) -> Any:
        """An INSERT that does nothing when a row with the same ``keys`` exists."""

    @abstractmethod
    def bucket(self, monthly: bool) -> Any:
        """SQL giving each observation's window index from bound parameters
        (``origin`` and ``width``, or ``first_year`` and ``first_month``)."""

    def statements(self) -> dict[str, Any]:
        """The write statements only this backend's rounds use."""
        return {}

    @abstractmethod
    def rounds(self, connection: Any, sql: Mapping[str, str]) -> Rounds:
        """The write transactions on the writer's DBAPI ``connection``."""

    def quick_check(self, connection: sa.Connection) -> list[str]:
        """What a check of the whole database found wrong (empty when sound)."""
        return []

    def checkpoint(self, engine: sa.Engine, timeout: float) -> bool:
        """Fold a write-ahead log into the file; True when complete."""
        return True

    @abstractmethod
    def vacuum(self, engine: sa.Engine, tables: Sequence[str]) -> None:
        """Reclaim the space of deleted rows (the whole file, or ``tables``)."""


class SqliteDialect(Dialect):
    """SQLite: one file in WAL mode (or in memory), one writer at a time."""

    name = "sqlite"

    def create_engine(self, url: str) -> sa.Engine:
        in_memory = self.in_memory
        kwargs: dict[str, Any] = {}
        if in_memory:
            kwargs = {"poolclass": StaticPool, "connect_args": {"check_same_thread": False}}
        engine = sa.create_engine(url, **kwargs)
        pragmas = (
            "PRAGMA foreign_keys=ON",
            f"PRAGMA busy_timeout={int(self.busy_timeout * 1000)}",
            f"PRAGMA synchronous={_SYNCHRONOUS[self.synchronous]}",
            # Deleted content is overwritten with zeros, whatever the default
            # libsqlite3 was built with: erasure leaves no bytes in free pages.
            "PRAGMA secure_delete=ON",
        )

        @sa.event.listens_for(engine, "connect")
        def _connect(dbapi_connection: Any, _: Any) -> None:
            # Autocommit at the driver: transactions are begun explicitly, so a
            # writer can take the lock up front (BEGIN IMMEDIATE).
            dbapi_connection.isolation_level = None
            if not in_memory:
                dbapi_connection.execute("PRAGMA journal_mode=WAL")
            for pragma in pragmas:
                dbapi_connection.execute(pragma)

        @sa.event.listens_for(engine, "begin")
        def _begin(connection: sa.Connection) -> None:
            # A writing transaction takes the write lock up front: a deferred
            # one that reads and then writes can fail at once with "database
            # is locked" when another writer got there first.
            writes = connection.get_execution_options().get("adlstate_write", False)
            connection.exec_driver_sql("BEGIN IMMEDIATE" if writes else "BEGIN")

        return engine

    def check_before_connect(self, url: str) -> None:
        # connecting writes a file's header (WAL mode): check it first
        if not self.in_memory:
            # the file the engine opens: SQLAlchemy's parse, %XX decoded
            database = sa.engine.make_url(url).database
            check_sqlite_file(Path(database or ""), self.busy_timeout)

    def compiler(self, engine: sa.Engine) -> sa.engine.Dialect:
        # sqlite3 takes :name parameters (SQLAlchemy's default for it is qmark)
        return sqlite_dialects.dialect(paramstyle="named")

    def insert_ignoring(self, table: sa.Table, keys: list[str]) -> Any:
        return sqlite_dialects.insert(table).on_conflict_do_nothing(index_elements=keys)

    def bucket(self, monthly: bool) -> Any:
        ts = observations.c.ts
        if monthly:
            year = sa.cast(sa.func.strftime("%Y", ts, "unixepoch"), sa.Integer)
            month = sa.cast(sa.func.strftime("%m", ts, "unixepoch"), sa.Integer)
            return _months(year, month)
        # ts >= the first start, so truncation is floor
        return sa.cast((ts - sa.bindparam("origin")) / sa.bindparam("width"), sa.Integer)

    def statements(self) -> dict[str, Any]:
        return {
            "last_assigned": sa.select(_SQLITE_SEQUENCE.c.seq).where(
                _SQLITE_SEQUENCE.c.name == sa.bindparam("table")
            ),
        }

    def rounds(self, connection: Any, sql: Mapping[str, str]) -> Rounds:
        return SqliteRounds(connection, sql, in_memory=self.in_memory)

    def quick_check(self, connection: sa.Connection) -> list[str]:
        found = [row[0] for row in connection.exec_driver_sql("PRAGMA quick_check")]
        return [] if found == ["ok"] else found

    def checkpoint(self, engine: sa.Engine, timeout: float) -> bool:
        if self.in_memory:
            return True
        with engine.connect() as connection:
            connection.exec_driver_sql(f"PRAGMA busy_timeout={int(max(0.0, timeout) * 1000)}")
            try:
                busy, _, _ = connection.exec_driver_sql("PRAGMA wal_checkpoint(TRUNCATE)").one()
            finally:
                connection.exec_driver_sql(f"PRAGMA busy_timeout={int(self.busy_timeout * 1000)}")
        return not busy

    def vacuum(self, engine: sa.Engine, tables: Sequence[str]) -> None:
        # The driver connection is in autocommit (see create_engine); a
        # SQLAlchemy connection would begin a transaction first.
        raw = engine.raw_connection()
        try:
            raw.cursor().execute("VACUUM")
        finally:
            raw.close()


class PostgresDialect(Dialect):
    """PostgreSQL: many writers at once, serialised per user by row locks."""

    name = "postgresql"
    # READ COMMITTED, the default, gives each statement its own snapshot
    snapshot_options: ClassVar[dict[str, Any]] = {
        "isolation_level": "REPEATABLE READ",
        "postgresql_readonly": True,
    }

    def create_engine(self, url: str) -> sa.Engine:
        return sa.create_engine(url, pool_pre_ping=True)

    def check_before_connect(self, url: str) -> None:
        # connecting writes nothing: the store's identity is checked on a connection
        return None

    def insert_ignoring(self, table: sa.Table, keys: list[str]) -> Any:
        return pg_dialects.insert(table).on_conflict_do_nothing(index_elements=keys)

    def bucket(self, monthly: bool) -> Any:
        ts = observations.c.ts
        if monthly:
            moment = sa.func.timezone("UTC", sa.func.to_timestamp(ts))
            return _months(sa.extract("year", moment), sa.extract("month", moment))
        # PostgreSQL's cast rounds: floor first
        offset = (ts - sa.bindparam("origin")) / sa.bindparam("width")
        return sa.cast(sa.func.floor(offset), sa.Integer)

    def statements(self) -> dict[str, Any]:
        return {
            "lock_users": (
                sa.select(users.c.id)
                .where(users.c.id == sa.any_(sa.bindparam("ids")))
                .order_by(users.c.id)
                .with_for_update()
            ),
            # one index probe per user: max(id) grouped over ``= ANY`` would
            # read every row of the users
            "last_ids": sa.text(
                "SELECT asked.id, (SELECT max(o.id) FROM observations AS o "
                "WHERE o.user_id = asked.id) FROM unnest(CAST(:ids AS INTEGER[])) AS asked(id)"
            ),
        }

    def rounds(self, connection: Any, sql: Mapping[str, str]) -> Rounds:
        return PostgresRounds(connection, sql)

    def vacuum(self, engine: sa.Engine, tables: Sequence[str]) -> None:
        with engine.connect().execution_options(isolation_level="AUTOCOMMIT") as connection:
            connection.exec_driver_sql("VACUUM " + ", ".join(tables))


def _months(year: Any, month: Any) -> Any:
    months = (year - sa.bindparam("first_year")) * 12 + (month - sa.bindparam("first_month"))
    return sa.cast(months, sa.Integer)


def dialect_for(url: str, *, in_memory: bool, synchronous: str, busy_timeout: float) -> Dialect:
    """The dialect of a normalised store URL (``sqlite://...`` or ``postgresql+psycopg://...``)."""
    kind = SqliteDialect if url.startswith("sqlite") else PostgresDialect
    return kind(in_memory=in_memory, synchronous=synchronous, busy_timeout=busy_timeout)


class Rounds(ABC):
    """How one backend runs the writer's transactions (see :class:`~adlstate.store.Writer`)."""

    #: The DBAPI cursor for the writer's other statements.
    cursor: Any

    @abstractmethod
    def begin(self, user_ids: Sequence[int]) -> None:
        """Begin a write transaction, serialised with every other writer of ``user_ids``."""

    def usable(self) -> bool:
        """Whether the connection can run another transaction after :meth:`end`
        (a failed one can leave it unusable; the store then replaces it)."""
        return True

    @abstractmethod
    def user_exists(self, user_id: int) -> bool:
        """Whether the user exists, as this transaction sees it."""

    @abstractmethod
    def last_id(self, user_id: int) -> int:
        """The user's newest observation id (0 for none), as this transaction sees it."""

    @abstractmethod
    def data_version(self) -> int:
        """A number that changes when another connection commits."""

    @abstractmethod
    def insert_columns(
        self, columns: Mapping[str, Sequence[Any]], *, final: bool = False
    ) -> list[int]:
        """Insert the rows given column by column; their ids, in order.

        ``final``: nothing else is written in this transaction, so the backend
        may commit it with the rows (:meth:`end` then only confirms); an error
        after a final insert can no longer roll it back.
        """

    def statement_cursor(self) -> Any:
        """The DBAPI cursor for the writer's other statements, inside the
        transaction :meth:`begin` opened."""
        return self.cursor

    @abstractmethod
    def end(self, command: str) -> None:
        """``COMMIT`` or ``ROLLBACK``."""


class SqliteRounds(Rounds):
    """SQLite write transactions: the database's write lock taken up front.

    ``BEGIN IMMEDIATE`` waits (``busy_timeout``) for any other writer, so
    what the transaction reads stays true until it commits.
    """

    def __init__(self, connection: Any, sql: Mapping[str, str], *, in_memory: bool) -> None:
        # One cursor for every statement of the writer, the rounds' and the
        # others: with a second one, a clean close was seen to leave the WAL
        # file behind (test_opening_checks_the_whole_file_only_after_an_unclean_close).
        self.cursor = self._cursor = connection.cursor()
        self._sql = sql
        self._in_memory = in_memory
        # sqlite3 binds a tuple faster than a dict of names: the insert goes
        # positional, its values taken in the compiled order.
        insert = observation_insert().compile(dialect=sqlite_dialects.dialect(paramstyle="qmark"))
        self._insert = str(insert)
        self._insert_names = tuple(insert.positiontup or ())

    def begin(self, user_ids: Sequence[int]) -> None:
        self._cursor.execute("BEGIN IMMEDIATE")

    def user_exists(self, user_id: int) -> bool:
        self._cursor.execute(self._sql["user_exists"], {"user_id": user_id})
        return self._cursor.fetchone() is not None

    def last_id(self, user_id: int) -> int:
        self._cursor.execute(self._sql["last_id"], {"user_id": user_id})
        found = self._cursor.fetchone()[0]
        return 0 if found is None else int(found)

    def data_version(self) -> int:
        if self._in_memory:  # no other connection exists to commit
            return 0
        self._cursor.execute("PRAGMA data_version")
        return int(self._cursor.fetchone()[0])

    def insert_columns(
        self, columns: Mapping[str, Sequence[Any]], *, final: bool = False
    ) -> list[int]:
        n = len(columns["ts"])
        if n == 1:
            self._cursor.execute(self._insert, [columns[name][0] for name in self._insert_names])
            return [int(self._cursor.lastrowid)]
        # AUTOINCREMENT ids follow the largest id ever used (sqlite_sequence),
        # not the largest present: a deleted user's ids are never reused.
        self._cursor.execute(self._sql["last_assigned"], {"table": observations.name})
        start = int((self._cursor.fetchone() or (0,))[0] or 0)
        # The rows as tuples in the statement's order, zipped in C as they are bound.
        self._cursor.executemany(
            self._insert, zip(*(columns[name] for name in self._insert_names), strict=True)
        )
        # Under the write lock, autoincrement ids are consecutive.
        self._cursor.execute(self._sql["last_assigned"], {"table": observations.name})
        stop = int((self._cursor.fetchone() or (0,))[0] or 0)
        if stop - start != n:
            raise StoreError(
                f"{stop - start} observations were inserted where {n} were given, or their ids "
                "were not consecutive; the transaction was rolled back.",
                stop,
            )
        return list(range(start + 1, stop + 1))

    def end(self, command: str) -> None:
        self._cursor.execute(command)


def observation_insert() -> Any:
    """The INSERT of one observation row, every column but the id bound by name."""
    return sa.insert(observations).values(
        {
            column.name: sa.bindparam(column.name)
            for column in observations.columns
            if column.name != "id"
        }
    )


#: The columns of an observation row besides its id, in the prepared insert's order.
_ROW_COLUMNS = tuple(column for column in observations.columns if column.name != "id")


def _prepared_statements() -> dict[str, Any]:
    """The statements a writer prepares on its PostgreSQL connection: the lock
    of one user (``$1``) and the insert of one observation row (``$1``..``$n``
    in :data:`_ROW_COLUMNS`' order), made only if the user still exists and
    their newest observation id is ``$n+1``."""
    user: sa.ColumnClause[Any] = sa.literal_column("$1")
    seen: sa.ColumnClause[Any] = sa.literal_column(f"${len(_ROW_COLUMNS) + 1}")
    newest = (
        sa.select(sa.func.coalesce(sa.func.max(observations.c.id), sa.literal_column("0")))
        .where(observations.c.user_id == user)
        .scalar_subquery()
    )
    # typed: a value of a SELECT list (a NULL, a float) has no column to take a type
    # from; text unbounded, so that the column refuses an overlong value, not the cast
    values = sa.select(
        *(
            sa.cast(
                sa.literal_column(f"${position}"),
                sa.String() if isinstance(column.type, sa.String) else column.type,
            )
            for position, column in enumerate(_ROW_COLUMNS, start=1)
        )
    ).where(newest == seen, sa.exists().where(users.c.id == user))
    return {
        "adlstate_lock": sa.select(users.c.id).where(users.c.id == user).with_for_update(),
        "adlstate_insert": sa.insert(observations)
        .from_select([column.name for column in _ROW_COLUMNS], values)
        .returning(observations.c.id),
    }


class PostgresRounds(Rounds):
    """PostgreSQL write transactions: one round trip for a writer's usual
    observe, two whatever else they check.

    The connection runs in autocommit at the driver. Each transaction locks
    its users' rows (``SELECT ... FOR UPDATE``, in id order, so writers never
    deadlock) and checks, in a statement of its own (so that under READ
    COMMITTED it sees every commit made before the locks were granted), that
    each user's newest observation id is the one this writer last saw or
    wrote: a user another connection wrote for (or deleted) meanwhile makes
    the insert raise :class:`ConcurrentWriteError`, before anything is
    committed.

    * The usual observe (one user this writer has seen, one row, nothing else
      written: a *final* insert) is one message, one round trip: ``BEGIN``,
      the lock, an insert that takes place only if the user's newest id is
      the one this writer saw (and the user exists), and ``COMMIT``, bound on
      the client; the lock and the insert are statements the writer prepared
      on its connection, planned once. An insert that did not take place
      commits nothing.
    * Otherwise the statements go out in psycopg's pipeline mode: ``BEGIN``,
      the locks, the newest ids and the first insert go out together and
      come back together; ``COMMIT`` is the second round trip. A one-row
      insert that is not final goes out as the message without its
      ``COMMIT``; the other statements and ``COMMIT`` follow it.
    """

    def __init__(self, connection: Any, sql: Mapping[str, str]) -> None:
        import psycopg  # the postgres extra's: needed once a PostgreSQL writer is made

        self.cursor = connection.cursor()
        self._driver = connection.driver_connection
        self._driver.autocommit = True
        # psycopg prepares statements of its own after a few runs, and drops every
        # prepared statement of the connection (DEALLOCATE ALL) when one of its
        # transactions rolls back: ours with them. So this connection prepares ours alone.
        self._driver.prepare_threshold = None
        self._sql = sql
        self._cursors = [self._driver.cursor() for _ in range(3)]
        # bound on the client: several statements in one message, each of them
        # prepared (planned once per connection)
        self._message = psycopg.ClientCursor(self._driver)
        dialect = pg_dialects.dialect()  # type: ignore[no-untyped-call]
        for name, statement in _prepared_statements().items():
            self._driver.execute(f"PREPARE {name} AS {statement.compile(dialect=dialect)}")
        row = ", ".join(f"%({column.name})s" for column in _ROW_COLUMNS)
        self._one_message = (
            f"BEGIN; EXECUTE adlstate_lock(%(locked)s); EXECUTE adlstate_insert({row}, %(seen)s)"
        )
        self._pipeline: Any = None
        self._ids: list[int] = []
        self._locked: set[int] | None = None
        self._newest: dict[int, int] | None = None
        # per user: the newest observation id this writer saw or wrote
        self._seen: dict[int, int] = {}
        self._unverified: set[int] = set()
        # "deferred": begun, nothing sent yet; "pipeline"; "open": the message
        # went out without COMMIT; "committed": the message committed
        self._phase = "deferred"

    def begin(self, user_ids: Sequence[int]) -> None:
        self._ids = list(user_ids)
        self._locked = self._newest = None
        self._unverified = set(self._ids)
        self._phase = "deferred"
        if len(self._ids) != 1 or self._ids[0] not in self._seen:
            self._send_checks()

    def _send_checks(self) -> None:
        """Enter the pipeline: ``BEGIN``, the locks and the newest ids, sent."""
        self._phase = "pipeline"
        try:
            self._pipeline = self._driver.pipeline()
            self._pipeline.__enter__()
            lock, newest, _ = self._cursors
            lock.execute("BEGIN")
            lock.execute(self._sql["lock_users"], {"ids": self._ids})
            newest.execute(self._sql["last_ids"], {"ids": self._ids})
        except BaseException:
            # a connection the server closed between transactions fails here:
            # leave the pipeline, so that usable() says so
            pipeline, self._pipeline = self._pipeline, None
            with suppress(self._driver.Error):
                self._abandon(pipeline)
            raise

    def statement_cursor(self) -> Any:
        if self._phase == "committed":  # it would run outside the transaction
            raise RuntimeError("a statement after a final insert: the transaction is committed")
        if self._phase == "deferred":
            self._send_checks()
        return self.cursor

    def _results(self) -> tuple[set[int], dict[int, int]]:
        if self._phase == "deferred":
            self._send_checks()
        if self._locked is None or self._newest is None:
            lock, newest, _ = self._cursors
            self._locked = {int(row[0]) for row in lock.fetchall()}
            self._newest = {
                int(user): int(last) for user, last in newest.fetchall() if last is not None
            }
        return self._locked, self._newest

    def user_exists(self, user_id: int) -> bool:
        """Answered from the rows this transaction locked."""
        return user_id in self._results()[0]

    def last_id(self, user_id: int) -> int:
        """The user's newest id, under the lock; what later inserts are checked against."""
        found = self._results()[1].get(user_id, 0)
        self._seen[user_id] = found
        self._unverified.discard(user_id)
        return found

    def data_version(self) -> int:
        # constant: every insert verifies, under the user's lock, that the
        # user's newest observation is still the one this writer last saw
        return 0

    def insert_columns(
        self, columns: Mapping[str, Sequence[Any]], *, final: bool = False
    ) -> list[int]:
        names = list(columns)
        rows = [
            dict(zip(names, values, strict=True)) for values in zip(*columns.values(), strict=True)
        ]
        if self._phase == "deferred" and len(rows) == 1 and rows[0]["user_id"] == self._ids[0]:
            return [self._insert_in_one_message(rows[0], final)]
        if self._phase == "deferred":
            self._send_checks()
        return self.insert_many(rows)

    def _insert_in_one_message(self, row: dict[str, Any], final: bool) -> int:
        """The transaction's lock and ``row``'s insert, checked against the newest
        id this writer saw of its user, in one message (with ``COMMIT`` if
        ``final``)."""
        user_id = self._ids[0]
        message = f"{self._one_message}; COMMIT" if final else self._one_message
        cursor = self._message
        self._phase = "open"
        cursor.execute(message, {**row, "locked": user_id, "seen": self._seen[user_id]})
        cursor.nextset()  # BEGIN's status, then the lock's rows
        cursor.nextset()
        found = cursor.fetchone()
        if found is None:
            # nothing inserted: their newest observation is not the one this writer
            # saw, or they were deleted (a final message committed nothing)
            raise self._stale(user_id)
        if final:
            self._phase = "committed"
        row_id = int(found[0])
        self._seen[user_id] = row_id
        return row_id

    def insert(self, row: dict[str, Any]) -> int:
        insert = self._cursors[2]
        user_id = int(row["user_id"])
        try:
            insert.execute(self._sql["insert_returning"], row)
            found = insert.fetchone()  # the pipeline's one wait, for every statement so far
        except self._driver.Error:
            # a user deleted meanwhile fails the insert's foreign key: say so
            if user_id in self._unverified:
                with suppress(self._driver.Error):
                    self._verify(user_id)
            raise
        if user_id in self._unverified:
            self._verify(user_id)
        row_id = int(found[0])
        self._seen[user_id] = row_id
        return row_id

    def insert_many(self, rows: list[dict[str, Any]]) -> list[int]:
        """:meth:`insert` of each row, in order: the first checked and waited
        for alone, the rest sent together (``executemany``, returning ids)."""
        if not rows:
            return []
        ids = [self.insert(rows[0])]
        rest = rows[1:]
        if rest:
            insert = self._cursors[2]
            insert.executemany(self._sql["insert_returning"], rest, returning=True)
            while True:
                ids.append(int(insert.fetchone()[0]))
                if not insert.nextset():
                    break
            for row, row_id in zip(rest, ids[1:], strict=True):
                self._seen[int(row["user_id"])] = row_id
        return ids

    def _verify(self, user_id: int) -> None:
        """ConcurrentWriteError unless the user's newest id, under the lock, is
        the one this writer last saw."""
        locked, newest = self._results()
        if user_id not in locked or newest.get(user_id, 0) != self._seen.get(user_id):
            raise self._stale(user_id)
        self._unverified.discard(user_id)

    def _stale(self, user_id: int) -> ConcurrentWriteError:
        """Forget what this writer saw of user ``user_id``, whose log moved under it;
        the error to raise."""
        self._seen.pop(user_id, None)
        return ConcurrentWriteError(
            f"Another connection wrote for (or deleted) user id {user_id} since this "
            "one last read them; the transaction was rolled back.",
            user_id,
        )

    def end(self, command: str) -> None:
        """``COMMIT`` or ``ROLLBACK``, and leave the pipeline (a failed commit rolls back)."""
        phase, self._phase = self._phase, "deferred"
        pipeline, self._pipeline = self._pipeline, None
        if phase == "committed" or (phase == "deferred" and command == "COMMIT"):
            return  # committed with the message, or nothing was sent
        try:
            if command == "COMMIT" and phase == "open":
                self._driver.execute("COMMIT")
                return
            if command == "COMMIT" and phase == "pipeline":
                self._cursors[0].execute("COMMIT")
                pipeline.__exit__(None, None, None)  # the second wait; raises what failed
                return
        except BaseException:
            self._abandon(None)
            raise
        self._abandon(pipeline)

    def _abandon(self, pipeline: Any) -> None:
        """Roll back whatever is open; what it saw may not have been committed."""
        self._seen.clear()
        if pipeline is not None:
            with suppress(self._driver.Error):
                pipeline.__exit__(None, None, None)
        if not self.usable():
            return  # the rollback cannot be sent; closing the connection ends the transaction
        if self._driver.pgconn.transaction_status != _PG_IDLE:
            self._driver.execute("ROLLBACK")

    def usable(self) -> bool:
        """False when the connection was left in pipeline mode: leaving a pipeline
        whose statement failed can miss results still on their way (psycopg stops
        reading when none has arrived yet), and a connection left in that mode
        answers every later statement with the aborted pipeline's error."""
        connection = self._driver.pgconn
        return not self._driver.closed and connection.pipeline_status == _PG_PIPELINE_OFF
