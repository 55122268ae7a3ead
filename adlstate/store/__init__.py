"""The persistent embedding store: SQLite by default, PostgreSQL for fleets.

A :class:`Store` holds the population seeds, the users, every observation
(the log) and per-user class statistics snapshots. It is opened by URL:

* ``":memory:"``: an in-process SQLite database, gone on close;
* a plain path or ``"sqlite:///path.db"`` (without a query): a SQLite
  file, in WAL mode with foreign keys on and a busy timeout;
* ``"postgresql+psycopg://user@host/db"``: PostgreSQL.

Opening applies the shipped Alembic migrations; a database that is not an
adlstate store (another application's, even an empty one that carries an
``application_id``), a corrupt file (the whole ``PRAGMA quick_check``
when it was not closed cleanly, cheap probes when it was; see
:meth:`Store.check_file`), one written by a newer adlstate, or a store whose
schema revision or one of whose tables is gone, is refused with
:class:`~adlstate.SchemaError`: it is read, never written, and nothing is
created beside it, before it is known to be an adlstate store. A missing or
zero-byte file, or an empty database no program claimed (its
``application_id`` and ``user_version`` 0), becomes a new store: SQLite
itself takes a zero-byte file for an empty database, and nothing is lost.

Names and labels follow one rule on both backends
(:func:`adlstate.validation.check_name`: 1 to 200 characters, no control
characters, valid UTF-8), and timestamps lie in [0, 253370764800) UTC
epoch seconds (1970-01-01 to 9999-01-01); anything else is refused before
it is written.

What SQLite's ``synchronous`` setting promises (WAL mode): with
``"normal"`` (the default) a committed observation survives a crash of the
process at any moment (``kill -9``), but the last transactions before a
power loss or OS crash may roll back (the database stays consistent);
``"full"`` also syncs the WAL at every commit, so a committed observation
survives power loss too, at the cost of one fsync per transaction.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import AbstractContextManager, ExitStack, contextmanager, suppress
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Generic, TypeVar

import numpy as np
import sqlalchemy as sa
from numpy.typing import NDArray

from adlstate.errors import (
    AdlStateError,
    ParameterError,
    SchemaError,
    StoreError,
    UnknownUserError,
)
from adlstate.state import STATES, State, code_of
from adlstate.store import _export, _migrate
from adlstate.store.codec import (
    CorruptDataError,
    check_values,
    decode_float64,
    decode_rows,
    encode,
    encode_float64,
)
from adlstate.store.dialect import (
    ConcurrentWriteError,
    Dialect,
    Rounds,
    dialect_for,
    observation_insert,
)
from adlstate.store.schema import (
    STORED_RANGES,
    class_stats,
    meta,
    metadata,
    observations,
    seed_calibration,
    seed_embeddings,
    seeds,
    users,
)
from adlstate.store.trend_reads import TrendReads, open_trend_reads
from adlstate.validation import (
    check_choice,
    check_name,
    check_path,
    check_positive_int,
    check_sequence,
    check_text,
)

__all__ = [
    "ClassSnapshot",
    "ConcurrentWriteError",
    "LogColumns",
    "SeedRecord",
    "Store",
    "UserLog",
    "Writer",
    "driver_message",
    "engine_url",
    "shown_url",
]

_T = TypeVar("_T")
#: Rows inserted per statement by an import (one transaction for all).
_IMPORT_CHUNK = 512


@dataclass(frozen=True)
class SeedRecord:
    """One version of the population seed."""

    id: int
    created_at: float
    dim: int
    n_joints: int
    m_min: float
    m_max: float
    note: str


@dataclass(frozen=True)
class ClassSnapshot:
    """A user's class ``label`` as last snapshotted: its ``n`` members, their
    float64 centroid (dim,), mean distance and variance, and the newest
    observation among them (``last_observation``)."""

    label: str
    n: int
    centroid: NDArray[np.float64]
    mean_distance: float
    variance: float
    last_observation: int


@dataclass(frozen=True)
class UserLog:
    """What a user's profile is built from (:meth:`Store.user_log`), read in one
    read transaction, the newest id first.

    Attributes
    ----------
    last_id:
        The user's newest observation id (0 for none), as :meth:`Store.last_id`.
    snapshots:
        Their class statistics snapshots by label, as :meth:`Store.class_stats`.
    classes:
        ``(label, members, newest id)`` of each class their observations
        joined, as :meth:`Store.class_counts`.
    labelled:
        ``(label, score)`` of their labelled performances scored against
        their own class, oldest first, as :meth:`Store.labelled_scores`.
    """

    last_id: int
    snapshots: dict[str, ClassSnapshot]
    classes: list[tuple[str, int, int]]
    labelled: list[tuple[str, float]]


#: Observations read from the log, one entry per column by name: every
#: column but ``embedding`` and ``motion`` a list of the rows' values (None
#: where null), those two (n, width) float32 arrays (``decode_rows``).
LogColumns = dict[str, Any]


#: Query parameters of a URL that hold secrets (libpq takes the password there too).
_SECRET_QUERY = frozenset({"password", "sslpassword"})


def shown_url(url: str) -> str:
    """``url`` as a message may show it: its password hidden (``***``).

    A plain path is shown as it is; a URL that cannot be parsed shows only
    its scheme, since any part of it may be the password.
    """
    if "://" not in url:
        return url
    hidden = url.split("://", 1)[0] + "://..."
    try:
        parsed = sa.engine.make_url(url)
    except (sa.exc.ArgumentError, ValueError):
        return hidden
    if parsed.host is not None and "@" in parsed.host:
        # an @ in the password, not percent-encoded: the parser took part of it for the host
        return hidden
    query = {
        key: "***" if key.lower() in _SECRET_QUERY else value for key, value in parsed.query.items()
    }
    return parsed.set(query=query).render_as_string(hide_password=True)


def driver_message(exc: BaseException) -> str:
    """The first line of a database error's own message, for a one-line message.

    A driver adds hints on further lines ("Is the server running ...?") and
    SQLAlchemy adds the SQL and a link; the cause is the first line.
    """
    cause = exc.orig if isinstance(exc, sa.exc.DBAPIError) and exc.orig is not None else exc
    lines = str(cause).strip().splitlines()
    return lines[0] if lines else type(cause).__name__


#: What each kind of column of the log holds when read back, as the drivers
#: return it; every value is checked (:func:`~adlstate.store.codec.check_values`),
#: since a row changed outside adlstate would otherwise fail far from the read.
_KINDS: dict[type[Any], tuple[type, ...]] = {
    sa.Float: (float, int),
    sa.Integer: (int,),
    sa.Boolean: (bool,),
    sa.String: (str,),
}


def _kind(column: sa.Column[Any]) -> tuple[type, ...]:
    return next(types for kind, types in _KINDS.items() if isinstance(column.type, kind))


def _log_columns(result: sa.CursorResult[Any]) -> LogColumns:
    keys, rows = list(result.keys()), result.all()
    values = list(zip(*rows, strict=True)) if rows else [()] * len(keys)
    columns: LogColumns = {key: list(column) for key, column in zip(keys, values, strict=True)}
    ids = columns["id"]
    for key in keys:
        column = observations.c[key]
        if key in ("embedding", "motion"):
            columns[key] = decode_rows(columns[key], name=key, ids=ids)
        else:
            check_values(
                columns[key],
                key,
                _kind(column),
                nullable=column.nullable,
                within=STORED_RANGES.get(key),
                ids=ids,
            )
    return columns


def engine_url(url: str | os.PathLike[str]) -> str:
    """The SQLAlchemy URL that :class:`Store` connects to for ``url`` (its
    :attr:`Store.url`), without connecting.

    ``":memory:"`` is ``"sqlite://"``; a path an absolute ``sqlite:///`` URL
    (``~`` expanded, ``%`` and ``?`` percent-encoded, so that the URL names
    that file); ``postgres://``, ``postgresql://`` and
    ``postgresql+psycopg://`` URLs name the psycopg driver; a ``sqlite:///``
    URL without a query is kept. The URL returned keeps any password in
    ``url``: show it through :func:`shown_url`.

    Raises
    ------
    ParameterError
        ``url`` is none of those (a ``sqlite:///`` URL with a query included:
        the store sets SQLite's options), as :class:`Store` refuses it; the
        message shows no URL, which may hold a password.

    Example
    -------
    >>> engine_url("postgres://ann@db.example/care")
    'postgresql+psycopg://ann@db.example/care'
    """
    return _normalise_url(url)[0]


def _normalise_url(url: Any) -> tuple[str, bool]:
    """:func:`engine_url` of ``url``, and whether it is an in-memory database."""
    text = os.fspath(url) if isinstance(url, (str, os.PathLike)) else None
    if not isinstance(text, str) or not text or "\x00" in text:
        # a URL is not echoed: it may hold a password
        url_like = isinstance(text, str) and "://" in text
        raise ParameterError(
            "The 'url' parameter of Store must be ':memory:', a path, or a sqlite:// or "
            "postgresql:// URL; got "
            + ("a URL with a NUL character" if url_like else f"{url!r}")
            + " instead.",
            None if url_like else url,
        )
    if text in (":memory:", "sqlite://", "sqlite:///:memory:"):
        return "sqlite://", True
    if "://" not in text:
        # SQLAlchemy decodes %XX in a URL's database and ends it at "?": encoded,
        # the path names the file that is opened (and checked), not another
        path = str(Path(text).expanduser().resolve())
        return "sqlite:///" + path.replace("%", "%25").replace("?", "%3F"), False
    scheme, rest = text.split("://", 1)
    if scheme in ("postgresql", "postgres", "postgresql+psycopg"):
        normalised = "postgresql+psycopg://" + rest
        try:
            host = sa.engine.make_url(normalised).host
            if host is not None and "@" in host:
                raise ValueError("an @ in the password")
        except (sa.exc.ArgumentError, ValueError):
            # not the parser's message: it may quote part of the password
            raise ParameterError(
                "The 'url' parameter of Store is not a PostgreSQL URL that can be parsed (a "
                "port that is not a number, or an @, : or / in the password that is not "
                "percent-encoded).",
                scheme,
            ) from None
        return normalised, False
    if scheme == "sqlite" and rest.startswith("/"):
        query = sorted(sa.engine.make_url(text).query)
        if query:
            # the driver takes them (uri=true reads the path as another file's
            # URI): the file checked before opening would not be the one opened
            raise ParameterError(
                "The 'url' parameter of Store must be a sqlite:/// URL without a query (the "
                f"store sets SQLite's options itself); got one with {query} instead.",
                text,
            )
        return text, False
    raise ParameterError(
        "The 'url' parameter of Store must be ':memory:', a path, a sqlite:/// URL or a "
        f"postgresql:// URL (driver psycopg); got scheme {scheme!r}.",
        scheme,  # not the URL: it may hold a password
    )


def _calibration_rows(
    seed_id: int, scores: Mapping[tuple[str, str | None, int], NDArray[np.float64]]
) -> list[dict[str, Any]]:
    """The rows of table seed_calibration for ``scores``, keyed (kind, label or None, size)."""
    return [
        {
            "seed_id": seed_id,
            "kind": kind,
            "label": "" if label is None else label,
            "size": size,
            "scores": encode_float64(values),
        }
        for (kind, label, size), values in scores.items()
    ]


class Store:
    """An adlstate store at ``url`` (see the module docstring).

    Parameters
    ----------
    url:
        ``":memory:"``, a path, or a SQLAlchemy URL (SQLite or PostgreSQL).
    synchronous:
        SQLite only: ``"normal"`` (default) or ``"full"``; see above.
    busy_timeout:
        SQLite only: seconds a writer waits for another to finish.

    Raises
    ------
    SchemaError
        The database is not an adlstate store, is corrupt, was written by a
        newer adlstate, or lacks its schema revision or one of its tables.
        Nothing is written to it.
    StoreError
        The database cannot be reached.
    """

    def __init__(
        self,
        url: str | os.PathLike[str] = ":memory:",
        *,
        synchronous: str = "normal",
        busy_timeout: float = 30.0,
    ) -> None:
        check_choice(synchronous, "synchronous", ("normal", "full"))
        self.url, in_memory = _normalise_url(url)
        if isinstance(busy_timeout, bool) or not (
            isinstance(busy_timeout, (int, float)) and 0 <= busy_timeout <= 86400
        ):
            raise ParameterError(
                "The 'busy_timeout' parameter of Store must be seconds in [0, 86400]; got "
                f"{busy_timeout!r} instead.",
                busy_timeout,
            )
        #: An in-process database no other connection can reach.
        self.in_memory = in_memory
        self.synchronous = synchronous
        self._busy_timeout = float(busy_timeout)
        #: What differs between SQLite and PostgreSQL (adlstate.store.dialect).
        self.dialect: Dialect = dialect_for(
            self.url, in_memory=in_memory, synchronous=synchronous, busy_timeout=self._busy_timeout
        )
        self.dialect.check_before_connect(self.url)
        self._closed = False
        self.engine = self.dialect.create_engine(self.url)
        try:
            with self.engine.connect() as connection:
                self._check_identity(connection)
            self.upgrade()
            self._writer = self.engine.raw_connection()
        except sa.exc.DBAPIError as exc:
            self.engine.dispose()
            raise StoreError(
                f"Cannot open the store at {self._shown()!r}: {driver_message(exc)}",
                self._shown(),
            ) from None
        except BaseException:
            self.engine.dispose()
            raise
        self._writer_state: Writer | None = None
        # the writer's connection was discarded; the next write opens another
        self._writer_lost = False
        #: What the database can raise through the store: the driver's errors (on
        #: its cursors) and SQLAlchemy's (on its connections, one that cannot be
        #: opened included).
        self._database_errors: tuple[type[BaseException], ...] = (
            self.engine.dialect.loaded_dbapi.Error,
            sa.exc.DBAPIError,
        )
        #: The driver SQL of the per-user reads (_user_reads), compiled on first use.
        self._user_sql: dict[str, str] | None = None
        #: The trend statements, compiled once per shape (adlstate.store.trend_reads).
        self._trend_statements: dict[Any, tuple[str, dict[str, Any]]] = {}

    def _shown(self) -> str:
        """The URL without its password, for messages and errors' values."""
        return shown_url(self.url)

    # -- opening -------------------------------------------------------------

    def _check_identity(self, connection: sa.Connection) -> None:
        inspector = sa.inspect(connection)
        names = set(inspector.get_table_names())
        if not names:
            return
        where = self._shown()
        if "adlstate_meta" not in names:
            raise SchemaError(
                f"The database at {where!r} is not an adlstate store (it has tables "
                f"{sorted(names)[:5]}); it was left untouched.",
                where,
            )
        try:
            application = connection.execute(
                sa.select(meta.c.value).where(meta.c.key == "application")
            ).scalar()
        except sa.exc.DBAPIError:  # a table of that name with other columns
            application = None
        if application != "adlstate":
            raise SchemaError(
                f"The database at {where!r} is not an adlstate store; it was left untouched.",
                where,
            )
        if "alembic_version" not in names:
            raise SchemaError(
                f"The store at {where!r} has no schema revision (the alembic_version table is "
                "missing); it was left untouched.",
                where,
            )
        revision = _migrate.current(connection)
        if revision is None:
            # The first migration writes its revision in its own transaction: a
            # store without one was emptied by hand, and migrating it again would
            # try to create tables it has.
            raise SchemaError(
                f"The store at {where!r} has no schema revision (the alembic_version table is "
                "empty); it was left untouched.",
                where,
            )
        if revision not in _migrate.known_revisions():
            raise SchemaError(
                f"The store at {where!r} has schema revision {revision!r}, unknown to this "
                f"adlstate (newest known: {_migrate.head()!r}); upgrade adlstate. The store "
                "was left untouched.",
                revision,
            )
        missing = sorted(set(metadata.tables) - names)
        if revision == _migrate.head() and missing:
            # at an older revision the migrations create what is missing
            raise SchemaError(
                f"The store at {where!r} lacks its tables {missing}; it was left untouched.",
                missing,
            )

    def transaction(self) -> AbstractContextManager[sa.Connection]:
        """A write transaction for SQLAlchemy statements, on a connection of its own.

        The same :class:`_Write` as :meth:`writing` (commit on exit, rollback
        on error, a driver error becomes :class:`~adlstate.StoreError`); on
        SQLite it takes the write lock up front too (``BEGIN IMMEDIATE``).
        """
        self._check_open()
        opened: list[sa.Connection] = []

        def begin() -> sa.Connection:
            connection = self.engine.connect().execution_options(adlstate_write=True)
            try:
                connection.begin()
            except BaseException:
                connection.close()
                raise
            opened.append(connection)
            return connection

        def end(command: str) -> None:
            connection = opened.pop()
            try:
                if command == "COMMIT":
                    connection.commit()
                else:
                    connection.rollback()
            finally:
                connection.close()

        return _Write(self, begin, end, (sa.exc.DBAPIError,))

    def check_file(self) -> list[str]:
        """SQLite: ``PRAGMA quick_check`` of the whole file (every page read
        once); what it found wrong, empty when sound. Opening a store that was
        closed cleanly checks only what is cheap (see ``docs/store.md``).
        PostgreSQL: nothing to check here (empty)."""
        with self.reading() as connection:
            return self.dialect.quick_check(connection)

    @contextmanager
    def trend_reads(self) -> Iterator[TrendReads]:
        """The trend queries (:mod:`adlstate.store.trend_reads`) in one read transaction."""
        self._check_open()
        try:
            with open_trend_reads(self.engine, self.dialect, self._trend_statements) as reads:
                yield reads
        except self._database_errors as exc:
            raise StoreError(
                f"The store at {self._shown()!r} could not be read: {driver_message(exc)}",
                self._shown(),
            ) from None

    @contextmanager
    def reading(self) -> Iterator[sa.Connection]:
        """A connection for SQLAlchemy reads; a driver error (a table that is not
        there included) becomes :class:`~adlstate.StoreError`."""
        self._check_open()
        try:
            with self.engine.connect() as connection:
                yield connection
        except sa.exc.DBAPIError as exc:
            raise StoreError(
                f"The store at {self._shown()!r} could not be read: {driver_message(exc)}",
                self._shown(),
            ) from None

    @contextmanager
    def _user_reads(self) -> Iterator[Callable[..., Sequence[Any]]]:
        """``rows(statement, **values)``: the rows of the per-user read ``statement`` of
        :func:`_user_statements`, on the driver's cursor of one connection in
        one read transaction (on SQLite one snapshot; PostgreSQL's READ
        COMMITTED gives each statement its own); a driver error becomes
        :class:`~adlstate.StoreError`.

        Loading a user is several of these reads: through SQLAlchemy's
        execution each cost more than its SQL, on a connection of its own.
        """
        sql = self._user_sql
        if sql is None:
            compiler = self.dialect.compiler(self.engine)
            sql = self._user_sql = {
                name: str(statement.compile(dialect=compiler))
                for name, statement in _user_statements().items()
            }
        try:
            with ExitStack() as stack:
                self._check_open()
                shared = self._writer.driver_connection if self.in_memory else None
                if shared is not None and shared.in_transaction:
                    # An in-memory database is one connection: a read inside its open
                    # write transaction (a profile loading a class's members while
                    # it applies a row) runs in that transaction; a second BEGIN on
                    # it would fail.
                    cursor = self._writer.cursor()
                else:
                    connection = stack.enter_context(self.engine.connect())
                    stack.enter_context(connection.begin())
                    cursor = connection.connection.cursor()
                stack.callback(cursor.close)

                def rows(statement: str, /, **values: Any) -> Sequence[Any]:
                    cursor.execute(sql[statement], values)
                    return cursor.fetchall()

                yield rows
        except self._database_errors as exc:
            raise StoreError(
                f"The store at {self._shown()!r} could not be read: {driver_message(exc)}",
                self._shown(),
            ) from None

    def revision(self) -> str | None:
        """The schema revision the store is at."""
        with self.reading() as connection:
            return _migrate.current(connection)

    @staticmethod
    def newest_revision() -> str:
        """The newest schema revision this adlstate knows (what :meth:`upgrade` reaches)."""
        return _migrate.head()

    def upgrade(self) -> None:
        """Apply every shipped migration the store lacks (done on open)."""
        if self.revision() == _migrate.head():
            return
        with self.transaction() as connection:
            _migrate.upgrade(connection)

    def _lose_writer(self) -> None:
        """Discard the writer's connection, left unusable by a failed transaction or
        closed by the server (closing it ends its transaction on the server); the
        next :meth:`writing` opens a new one."""
        self._writer_state = None
        self._writer_lost = True
        with suppress(Exception):  # already broken: nothing to save in closing it
            self._writer.invalidate()

    def _current_writer(self) -> Writer:
        """The :class:`Writer`, on a new connection where the last one was lost
        (a failure to open it is the write's: refused, and tried again next time)."""
        if self._writer_lost:
            self._writer = self.engine.raw_connection()
            self._writer_lost = False
        if self._writer_state is None:
            self._writer_state = Writer(self, self._writer)
        return self._writer_state

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called: every read and write then refuses."""
        return self._closed

    def _check_open(self) -> None:
        # a disposed engine would open new connections: a closed store stays closed
        if self._closed:
            raise StoreError("The store is closed.", self._shown())

    def close(self) -> None:
        """Release every connection."""
        self._closed = True
        if self._writer is not None:
            if not self._writer_lost:
                self._writer.close()
            self._writer = None  # type: ignore[assignment]
        self.engine.dispose()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Store({self._shown()!r})"

    # -- seeds ---------------------------------------------------------------

    def add_seed(
        self,
        *,
        dim: int,
        n_joints: int,
        m_min: float,
        m_max: float,
        labels: Sequence[str],
        embeddings: NDArray[Any],
        motions: NDArray[Any],
        note: str = "",
        calibration: Mapping[tuple[str, str | None, int], NDArray[np.float64]] | None = None,
    ) -> int:
        """Store a new seed version; returns its id.

        Labels follow the name rule and the note must be storable text
        (:class:`~adlstate.ParameterError` otherwise, nothing stored); the
        arrays are the tracker's, already checked. ``calibration``: entries
        of :meth:`put_calibration` known before the seed is calibrated (its
        subjects), stored in the seed's own transaction.
        """
        checked = [check_name(label, "labels") for label in labels]
        note = check_text(note, "note")
        with self.transaction() as connection:
            seed_id = connection.execute(
                sa.insert(seeds).values(
                    created_at=time.time(),
                    dim=dim,
                    n_joints=n_joints,
                    m_min=m_min,
                    m_max=m_max,
                    note=note,
                )
            ).inserted_primary_key[0]  # type: ignore[index]
            connection.execute(
                sa.insert(seed_embeddings),
                [
                    {
                        "seed_id": seed_id,
                        "position": i,
                        "label": label,
                        "embedding": encode(embeddings[i]),
                        "motion": encode(motions[i]),
                    }
                    for i, label in enumerate(checked)
                ],
            )
            if calibration:
                connection.execute(
                    sa.insert(seed_calibration), _calibration_rows(seed_id, calibration)
                )
        return int(seed_id)

    def latest_seed(self) -> SeedRecord | None:
        """The newest seed version, None before the first."""
        with self.reading() as connection:
            row = connection.execute(sa.select(seeds).order_by(seeds.c.id.desc()).limit(1)).first()
        return None if row is None else SeedRecord(**row._mapping)

    def seed_data(self, seed_id: int) -> tuple[list[str], NDArray[np.float32], NDArray[np.float32]]:
        """``(labels, embeddings (N, dim), motions (N, J))`` of one seed version."""
        seed_id = check_positive_int(seed_id, "seed_id")
        with self.reading() as connection:
            record = connection.execute(sa.select(seeds).where(seeds.c.id == seed_id)).first()
            rows = connection.execute(
                sa.select(
                    seed_embeddings.c.position,
                    seed_embeddings.c.label,
                    seed_embeddings.c.embedding,
                    seed_embeddings.c.motion,
                )
                .where(seed_embeddings.c.seed_id == seed_id)
                .order_by(seed_embeddings.c.position)
            ).all()
        if record is None:
            raise StoreError(f"No seed {seed_id!r} in the store.", seed_id)

        def names(position: int) -> str:
            # made only for the row an error names: a seed has tens of thousands
            return f"seed {seed_id} position {rows[position].position}"

        labels = [row.label for row in rows]
        for label in dict.fromkeys(labels):  # each label once: a seed repeats them
            try:
                check_name(label, "label")
            except AdlStateError:
                # a label no seed can be given would fail later as a missing class
                where = names(labels.index(label))
                raise CorruptDataError(
                    f"The stored 'label' of {where} is {label!r}, which breaks the name rule; "
                    "the store was changed outside adlstate.",
                    ("label", where, label),
                ) from None
        embeddings = decode_rows(
            [row.embedding for row in rows], record.dim, name="embedding", ids=names
        )
        motions = decode_rows(
            [row.motion for row in rows], record.n_joints, name="motion", ids=names
        )
        return labels, embeddings, motions

    def put_calibration(
        self, seed_id: int, scores: Mapping[tuple[str, str | None, int], NDArray[np.float64]]
    ) -> None:
        """Store calibration scores of seed ``seed_id``, keyed (kind, label or None, size).

        A no-op where another process stored them first.
        """
        rows = _calibration_rows(seed_id, scores)
        if not rows:
            return
        # Another process may have stored this seed's calibration first: the
        # same numbers, since it is deterministic in the seed, so keep theirs.
        keys = ["seed_id", "kind", "label", "size"]
        with self.transaction() as connection:
            connection.execute(self.dialect.insert_ignoring(seed_calibration, keys), rows)

    def calibration(self, seed_id: int) -> dict[tuple[str, str | None, int], NDArray[np.float64]]:
        """The calibration scores stored for seed ``seed_id`` (see :meth:`put_calibration`)."""
        with self.reading() as connection:
            rows = connection.execute(
                sa.select(seed_calibration).where(seed_calibration.c.seed_id == seed_id)
            ).all()
        return {
            (row.kind, row.label or None, row.size): decode_float64(
                # a damaged entry named by its key, not only by the column
                row.scores,
                name=f"scores of seed {seed_id} ({row.kind!r}, {row.label!r}, {row.size})",
                finite=True,
            )
            for row in rows
        }

    # -- users ---------------------------------------------------------------

    def user_id(
        self, name: str, *, create: bool = False, connection: sa.Connection | None = None
    ) -> int:
        """The id of user ``name``; created when ``create``, else UnknownUserError.

        With ``connection``, the look-up runs on it (inside the caller's reads).
        """
        check_name(name, "user")
        if connection is not None:
            found = connection.execute(sa.select(users.c.id).where(users.c.name == name)).scalar()
        else:
            with self._user_reads() as rows:
                found = next(iter(rows("user_id", name=name)), (None,))[0]
        if found is not None:
            return int(found)
        if not create:
            raise UnknownUserError(f"Unknown user {name!r}.", name)
        with self.transaction() as connection:
            # Another process may create the same user at once (PostgreSQL):
            # the insert then does nothing, and the select finds theirs.
            insert = self.dialect.insert_ignoring(users, ["name"])
            connection.execute(insert.values(name=name, created_at=time.time()))
            found = connection.execute(
                sa.select(users.c.id).where(users.c.name == name)
            ).scalar_one()
        return int(found)

    def users(self) -> dict[str, int]:
        """Every user's name and id."""
        with self.reading() as connection:
            return {
                row.name: row.id for row in connection.execute(sa.select(users.c.name, users.c.id))
            }

    # -- reads ---------------------------------------------------------------

    def class_stats(self, user_id: int) -> dict[str, ClassSnapshot]:
        """A user's class statistics snapshots, by label."""
        user_id = check_positive_int(user_id, "user_id", minimum=0)
        with self._user_reads() as rows:
            return _snapshots(rows("class_stats", user_id=user_id))

    def members(
        self, user_id: int, label: str, dim: int, *, newest: int | None = None
    ) -> tuple[NDArray[np.intp], NDArray[np.float32]]:
        """Ids and embeddings (n, dim) of the observations that joined class ``label``,
        oldest first; with ``newest`` (an int >= 1), only the latest ``newest`` of them."""
        user_id = check_positive_int(user_id, "user_id", minimum=0)
        label = check_name(label, "label")
        dim = check_positive_int(dim, "dim")
        if newest is not None:
            newest = check_positive_int(newest, "newest")
        with self._user_reads() as rows:
            if newest is None:
                found = rows("members", user_id=user_id, label=label)
            else:
                latest = dict(user_id=user_id, label=label, newest=newest, skip=0)
                found = rows("newest_members", **latest)[::-1]
        ids = np.array([row[0] for row in found], dtype=np.intp)
        return ids, decode_rows([row[1] for row in found], dim, name="embedding", ids=ids)

    def class_counts(self, user_id: int) -> list[tuple[str, int, int]]:
        """``(label, members, newest id)`` of each class a user's observations joined."""
        user_id = check_positive_int(user_id, "user_id", minimum=0)
        with self._user_reads() as rows:
            return _class_counts(rows("class_counts", user_id=user_id))

    def labelled_scores(self, user_id: int) -> list[tuple[str, float]]:
        """``(label, score)`` of a user's labelled performances scored against their own class."""
        user_id = check_positive_int(user_id, "user_id", minimum=0)
        with self._user_reads() as rows:
            return _labelled(rows("labelled_scores", user_id=user_id))

    def last_id(self, user_id: int) -> int:
        """The newest observation id of a user (0 when none)."""
        user_id = check_positive_int(user_id, "user_id", minimum=0)
        with self._user_reads() as rows:
            return _newest(rows("last_id", user_id=user_id))

    def user_log(self, user_id: int) -> UserLog:
        """What user ``user_id``'s profile is built from (:class:`UserLog`), in one
        read transaction.

        The newest id is read first: on SQLite every part is as of one
        commit; on PostgreSQL a later part may hold a newer commit, and
        :attr:`UserLog.last_id` is then behind the log, which the writer's
        check under the user's lock sees (the profile is reloaded).
        """
        user_id = check_positive_int(user_id, "user_id", minimum=0)
        with self._user_reads() as rows:
            return UserLog(
                last_id=_newest(rows("last_id", user_id=user_id)),
                snapshots=_snapshots(rows("class_stats", user_id=user_id)),
                classes=_class_counts(rows("class_counts", user_id=user_id)),
                labelled=_labelled(rows("labelled_scores", user_id=user_id)),
            )

    def unseen_pool(self, user_id: int, dim: int) -> tuple[NDArray[np.intp], NDArray[np.float32]]:
        """Ids and embeddings of a user's unseen observations that joined no class."""
        user_id, dim = (
            check_positive_int(user_id, "user_id", minimum=0),
            check_positive_int(dim, "dim"),
        )
        with self.reading() as connection:
            rows = connection.execute(
                sa.select(observations.c.id, observations.c.embedding)
                .where(
                    observations.c.user_id == user_id,
                    observations.c.state == code_of(State.UNSEEN),
                    observations.c.entered.is_(None),
                )
                .order_by(observations.c.id)
            ).all()
        ids = np.array([row.id for row in rows], dtype=np.intp)
        return ids, decode_rows([row.embedding for row in rows], dim, name="embedding", ids=ids)

    def rows(self, ids: Sequence[int]) -> LogColumns:
        """Observations by id, in id order, as :data:`LogColumns`."""
        wanted = [check_positive_int(i, "ids") for i in check_sequence(ids, "ids")]
        with self.reading() as connection:
            return _log_columns(
                connection.execute(
                    sa.select(observations)
                    .where(observations.c.id.in_(wanted))
                    .order_by(observations.c.id)
                )
            )

    def log(self, user_id: int, *, after: int = 0) -> LogColumns:
        """A user's observations with id > ``after``, in the order they were made,
        as :data:`LogColumns`."""
        user_id = check_positive_int(user_id, "user_id", minimum=0)
        after = check_positive_int(after, "after", minimum=0)
        with self.reading() as connection:
            return _log_columns(
                connection.execute(
                    sa.select(observations)
                    .where(observations.c.user_id == user_id, observations.c.id > after)
                    .order_by(observations.c.id)
                )
            )

    def history(self, user_id: int) -> LogColumns:
        """A user's observations, oldest first (by timestamp, then id), as
        :data:`LogColumns`."""
        user_id = check_positive_int(user_id, "user_id", minimum=0)
        with self.reading() as connection:
            return _log_columns(connection.execute(_history(user_id)))

    def state_counts(self) -> dict[str, dict[State, int]]:
        """Each user's observations counted by decision, every state present (0 if none)."""
        with self.reading() as connection:
            rows = connection.execute(
                sa.select(
                    users.c.name,
                    observations.c.state,
                    sa.func.count(observations.c.id),
                    # an observation of each count, to name in an error
                    sa.func.min(observations.c.id),
                )
                .select_from(users.outerjoin(observations, observations.c.user_id == users.c.id))
                .group_by(users.c.name, observations.c.state)
            ).all()
        codes = [row[1] for row in rows]
        ids = [row[3] for row in rows]
        check_values(codes, "state", (int,), nullable=True, within=STORED_RANGES["state"], ids=ids)
        counts: dict[str, dict[State, int]] = {}
        for name, code, count, _ in rows:
            found = counts.setdefault(name, dict.fromkeys(STATES, 0))
            if code is not None:
                found[STATES[code]] = int(count)
        return counts

    def count(self) -> int:
        """Number of observations over all users."""
        with self.reading() as connection:
            return int(
                connection.execute(
                    sa.select(sa.func.count()).select_from(observations)
                ).scalar_one()
            )

    # -- writes --------------------------------------------------------------

    def writing(self, user_ids: Sequence[int]) -> AbstractContextManager[Writer]:
        """One write transaction, serialised with every other writer of these users,
        on the store's :class:`Writer` (the hot path of observe).

        SQLite takes the database's write lock up front (BEGIN IMMEDIATE);
        PostgreSQL locks the users' rows. Commits on exit, rolls back on error
        (:class:`_Write`, as :meth:`transaction`).
        """
        self._check_open()
        ids = sorted(set(user_ids))
        began: list[Writer] = []

        def begin() -> Writer:
            writer = self._current_writer()
            writer.begin(ids)
            began.append(writer)
            return writer

        def end(command: str) -> None:
            began[0].end(command)

        return _Write(self, begin, end, self._database_errors)

    def delete_user(self, name: str) -> int:
        """Erase user ``name`` and all their data, atomically; returns rows removed.

        SQLite: every connection runs with ``secure_delete`` on, so the
        freed pages are zeroed, and the WAL is checkpointed and truncated
        before this returns: no byte of the user is left in the file or its
        WAL. A reader that holds a read transaction open at that moment
        (another process mid-query) for longer than :meth:`checkpoint`
        waits (2 s) keeps the old pages in the WAL alive until it ends;
        call :meth:`checkpoint` then to finish the erasure.
        PostgreSQL: the rows are gone for every query at once, but their
        bytes stay in the table files until VACUUM reuses the space (see
        :meth:`vacuum` and ``docs/store.md``).
        """
        user_id = self.user_id(name)
        with self.transaction() as connection:
            removed = connection.execute(
                sa.delete(observations).where(observations.c.user_id == user_id)
            ).rowcount
            connection.execute(sa.delete(class_stats).where(class_stats.c.user_id == user_id))
            connection.execute(sa.delete(users).where(users.c.id == user_id))
        self.checkpoint()
        return int(removed)

    def checkpoint(self, *, timeout: float = 2.0) -> bool:
        """SQLite: copy the WAL into the file and truncate it; True when complete.

        Waits up to ``timeout`` seconds for readers; False when another
        connection's open read transaction still keeps part of the WAL
        alive (call again once it ends). PostgreSQL: does nothing (True).
        """
        try:
            return self.dialect.checkpoint(self.engine, timeout)
        except sa.exc.DBAPIError as exc:
            raise StoreError(
                f"The store at {self._shown()!r} could not be read: {driver_message(exc)}",
                self._shown(),
            ) from None

    def vacuum(self) -> None:
        """Rewrite the database to reclaim (and, on SQLite, zero) free space.

        SQLite: ``VACUUM``, then a WAL checkpoint. PostgreSQL: ``VACUUM`` of
        the store's tables, which makes deleted rows' space reusable (it
        does not overwrite it; ``VACUUM FULL``, which rewrites the tables
        and takes an exclusive lock, is the operator's call, see
        ``docs/store.md``).
        """
        tables = [table.name for table in (observations, class_stats, users, seeds)]
        try:
            self.dialect.vacuum(self.engine, tables)
        except self._database_errors as exc:
            raise StoreError(
                f"The store at {self._shown()!r} could not be vacuumed: {driver_message(exc)}",
                self._shown(),
            ) from None
        self.checkpoint()

    def export_user(self, name: str, path: str | os.PathLike[str]) -> int:
        """Write user ``name``'s observations to a portable JSON-lines file.

        Blobs are hex of the stored float32 bytes, so the round trip is
        lossless. Returns the number of observations written.
        """
        user_id = self.user_id(name)
        columns = list(_export.COLUMNS)
        where = check_path(path, "path")
        count = 0
        try:
            with open(where, "w", encoding="utf-8") as handle, self.reading() as connection:
                header = {
                    "format": _export.FORMAT,
                    "version": _export.VERSION,
                    "user": name,
                    "columns": columns,
                }
                handle.write(json.dumps(header) + "\n")
                rows = connection.execution_options(yield_per=1000).execute(
                    sa.select(observations)
                    .where(observations.c.user_id == user_id)
                    .order_by(observations.c.id)
                )
                for row in rows:
                    record = {c: getattr(row, c) for c in columns}
                    for blob in ("embedding", "motion"):
                        record[blob] = record[blob].hex()
                    record["original_id"] = row.id
                    handle.write(json.dumps(record) + "\n")
                    count += 1
        except OSError as exc:
            raise StoreError(f"Cannot write the export to {where!r}: {exc}", where) from None
        return count

    def import_user(
        self, path: str | os.PathLike[str], *, name: str | None = None
    ) -> tuple[str, int]:
        """Add the user in an export file (as ``name``, if given); all or nothing.

        The whole file is checked first, one line at a time (see
        :mod:`adlstate.store._export`: every field against its column, the
        name rule, the timestamp range, the seed's sizes), then applied in
        one transaction. Observations keep their order, values and decisions
        and get this store's new ids; they are attached to this store's
        newest seed, which must have the same embedding dimension and
        joints. Returns the user's name and the count.

        Raises
        ------
        StoreError
            The file is not a valid export (naming the line and the field),
            or the store has no seed. Nothing is imported.
        ParameterError
            ``name`` breaks the name rule, or the store already has the user.
        """
        if name is not None:
            check_name(name, "name")
        seed = self.latest_seed()
        if seed is None:
            raise StoreError("Cannot import into a store without a seed: seed it first.", path)
        exported, records = _export.read(path, seed.dim, seed.n_joints)
        count = sum(1 for _ in records)  # the whole file is valid: apply it
        user = exported if name is None else name
        with self.transaction() as connection:
            if connection.execute(sa.select(users.c.id).where(users.c.name == user)).first():
                raise ParameterError(
                    f"The store already has a user {user!r}; import under another name.", user
                )
            user_id = connection.execute(
                sa.insert(users).values(name=user, created_at=time.time())
            ).inserted_primary_key[0]  # type: ignore[index]
            # Read and checked again: the file may have changed since.
            _, records = _export.read(path, seed.dim, seed.n_joints)
            applied = 0
            for chunk in _chunks(records, _IMPORT_CHUNK):
                for row in chunk:
                    row.update(user_id=user_id, seed_id=seed.id)
                connection.execute(sa.insert(observations), chunk)
                applied += len(chunk)
            if applied != count:
                raise StoreError(
                    f"{os.fspath(path)!r} changed while it was imported; nothing was imported.",
                    os.fspath(path),
                )
        return user, count

    def read_export(self, path: str | os.PathLike[str]) -> tuple[str, list[dict[str, Any]]]:
        """The user name and checked observation records of an export file.

        Blobs are checked against this store's newest seed. Holds every
        record in memory: :meth:`import_user` streams instead.
        """
        seed = self.latest_seed()
        if seed is None:
            raise StoreError("Cannot read an export without a seed to check it against.", path)
        user, records = _export.read(path, seed.dim, seed.n_joints)
        return user, list(records)


def _user_statements() -> dict[str, Any]:
    """The per-user reads of :meth:`Store._user_reads`, by name."""
    user = observations.c.user_id == sa.bindparam("user_id")
    return {
        "user_id": sa.select(users.c.id).where(users.c.name == sa.bindparam("name")),
        "last_id": sa.select(sa.func.max(observations.c.id)).where(user),
        "class_stats": sa.select(
            class_stats.c.label,
            class_stats.c.n,
            class_stats.c.centroid,
            class_stats.c.mean_distance,
            class_stats.c.variance,
            class_stats.c.last_observation,
        ).where(class_stats.c.user_id == sa.bindparam("user_id")),
        "class_counts": sa.select(
            observations.c.entered, sa.func.count(), sa.func.max(observations.c.id)
        )
        .where(user, observations.c.entered.is_not(None))
        .group_by(observations.c.entered),
        "labelled_scores": sa.select(observations.c.given_label, observations.c.calibration_score)
        .where(user, observations.c.calibration_score.is_not(None))
        .order_by(observations.c.id),
        "members": sa.select(observations.c.id, observations.c.embedding)
        .where(user, observations.c.entered == sa.bindparam("label"))
        .order_by(observations.c.id),
        "newest_members": sa.select(observations.c.id, observations.c.embedding)
        .where(user, observations.c.entered == sa.bindparam("label"))
        .order_by(observations.c.id.desc())
        # an explicit offset: SQLite's compiler adds one of its own, unnamed, with a limit
        .limit(sa.bindparam("newest", type_=sa.Integer))
        .offset(sa.bindparam("skip", type_=sa.Integer)),
    }


def _newest(rows: Sequence[Any]) -> int:
    found = rows[0][0]
    return 0 if found is None else int(found)


#: The columns of the class_stats read (_user_statements) after the label, None
#: for the centroid (a blob).
_SNAPSHOT_NUMBERS = ("n", None, "mean_distance", "variance", "last_observation")
#: What a snapshot's statistics can be: a class of at least one member, finite
#: distances and variances of at least 0 (NaN and infinity fail the range).
_SNAPSHOT_RANGES: dict[str, tuple[float, float]] = {
    "n": (1, math.inf),
    "mean_distance": (0.0, math.inf),
    "variance": (0.0, math.inf),
}


def _snapshots(rows: Sequence[Any]) -> dict[str, ClassSnapshot]:
    names = [f"the snapshot of class {row[0]!r}" for row in rows]
    for position, column in enumerate(_SNAPSHOT_NUMBERS, start=1):
        if column is not None:
            kind = _kind(class_stats.c[column])
            within = _SNAPSHOT_RANGES.get(column)
            check_values([row[position] for row in rows], column, kind, within=within, ids=names)
    return {
        label: ClassSnapshot(
            label=label,
            n=int(n),
            centroid=decode_float64(
                centroid, name=f"centroid of the snapshot of class {label!r}", finite=True
            ),
            mean_distance=float(mean_distance),
            variance=float(variance),
            last_observation=int(last),
        )
        for label, n, centroid, mean_distance, variance, last in rows
    }


def _class_counts(rows: Sequence[Any]) -> list[tuple[str, int, int]]:
    return [(label, int(count), int(newest)) for label, count, newest in rows]


def _labelled(rows: Sequence[Any]) -> list[tuple[str, float]]:
    check_values(
        [row[1] for row in rows], "calibration_score", _kind(observations.c.calibration_score)
    )
    return [(label, float(score)) for label, score in rows]


def _history(user_id: int) -> sa.Select[Any]:
    """A user's observations, oldest first (by timestamp, then id)."""
    return (
        sa.select(observations)
        .where(observations.c.user_id == user_id)
        .order_by(observations.c.ts, observations.c.id)
    )


def _chunks(items: Iterable[dict[str, Any]], size: int) -> Iterator[list[dict[str, Any]]]:
    chunk: list[dict[str, Any]] = []
    for item in items:
        chunk.append(item)
        if len(chunk) == size:
            yield chunk
            chunk = []
    if chunk:
        yield chunk


class _Write(Generic[_T]):
    """The one write transaction of a store, whatever runs inside it.

    ``begin()`` opens it (taking the dialect's locks) and gives what the
    caller writes with; leaving commits (``end("COMMIT")``), an error rolls
    back (``end("ROLLBACK")``), and an error of the driver (one of
    ``errors``), raised by any of them, becomes :class:`~adlstate.StoreError`.
    A class rather than a generator: it is entered once per observe.
    """

    __slots__ = ("_begin", "_end", "_errors", "_store")

    def __init__(
        self,
        store: Store,
        begin: Callable[[], _T],
        end: Callable[[str], None],
        errors: tuple[type[BaseException], ...],
    ) -> None:
        self._store = store
        self._begin = begin
        self._end = end
        self._errors = errors

    def __enter__(self) -> _T:
        try:
            return self._begin()
        except self._errors as exc:
            raise self._refused(exc) from None

    def __exit__(
        self, kind: type[BaseException] | None, error: BaseException | None, _: Any
    ) -> None:
        try:
            if kind is None:
                self._end("COMMIT")
                return
            # A failed statement may have ended the transaction already
            # (SQLite does on a full disk): the rollback's own error ("no
            # transaction is active") must not hide the cause.
            with suppress(*self._errors):
                self._end("ROLLBACK")
        except self._errors as exc:
            raise self._refused(exc) from None
        if isinstance(error, self._errors):
            raise self._refused(error) from None

    def _refused(self, exc: BaseException) -> StoreError:
        where = self._store._shown()
        return StoreError(f"The store at {where!r} refused a write: {driver_message(exc)}", where)


class Writer:
    """The raw DBAPI side of write transactions (the hot path of observe).

    One per store: its statements are compiled once, from the SQLAlchemy
    tables, and its cursor is reused. How a transaction serialises with
    other writers and inserts observations is the dialect's
    (:class:`~adlstate.store.dialect.Rounds`).
    """

    def __init__(self, store: Store, connection: Any) -> None:
        compiler = store.dialect.compiler(store.engine)
        statements = {**_statements(), **store.dialect.statements()}
        self._sql = {
            name: str(statement.compile(dialect=compiler)) for name, statement in statements.items()
        }
        self._rounds: Rounds = store.dialect.rounds(connection, self._sql)
        self._store = store

    def begin(self, user_ids: Sequence[int]) -> None:
        try:
            self._rounds.begin(user_ids)
        except BaseException:
            if not self._rounds.usable():  # closed by the server since the last write
                self._store._lose_writer()
            raise

    def user_exists(self, user_id: int) -> bool:
        """Whether user ``user_id`` is still in the store (another process may
        have deleted them); PostgreSQL answers from the rows it locked."""
        return self._rounds.user_exists(user_id)

    def end(self, command: str) -> None:
        """``"COMMIT"`` or ``"ROLLBACK"`` the transaction :meth:`begin` opened."""
        try:
            self._rounds.end(command)
        finally:
            if not self._rounds.usable():
                self._store._lose_writer()

    def data_version(self) -> int | None:
        """A value that changes whenever another connection may have written.

        A caller that saw the same value when it last checked a user (with
        :meth:`user_exists` and :meth:`last_id`) knows nobody else wrote
        since, and need not check again. SQLite: its ``data_version``, which
        changes exactly when another connection commits. PostgreSQL: a
        constant, because :meth:`insert_columns` itself verifies, under the user's
        lock, that the user's newest observation is still the one this
        writer last saw, and raises :class:`ConcurrentWriteError` (the
        transaction rolls back; decide again on the log as it is) otherwise.
        """
        return self._rounds.data_version()

    def last_id(self, user_id: int) -> int:
        """The newest observation id of a user (0 when none)."""
        return self._rounds.last_id(user_id)

    def insert_columns(
        self, columns: Mapping[str, Sequence[Any]], *, final: bool = False
    ) -> list[int]:
        """Insert observation rows given as one sequence per column; returns their ids.

        ``final``: nothing else is written in this transaction, so it may be
        committed with the rows (PostgreSQL: one round trip); an error after
        a final insert can no longer roll it back.
        """
        return self._rounds.insert_columns(columns, final=final)

    def put_stats(self, rows: list[dict[str, Any]]) -> None:
        """Write class statistics snapshots (replacing older ones)."""
        if not rows:
            return
        cursor = self._rounds.statement_cursor()
        cursor.executemany(
            self._sql["delete_stats"],
            [{"user_id": r["user_id"], "label": r["label"]} for r in rows],
        )
        cursor.executemany(self._sql["insert_stats"], rows)

    def set_entered(self, ids: Sequence[int], label: str) -> None:
        """Record that observations ``ids`` joined class ``label``."""
        self._rounds.statement_cursor().executemany(
            self._sql["set_entered"], [{"id": int(i), "label": label} for i in ids]
        )


def _statements() -> dict[str, Any]:
    """The writer's statements common to both backends (the dialect adds its own)."""
    return {
        "last_id": sa.select(sa.func.max(observations.c.id)).where(
            observations.c.user_id == sa.bindparam("user_id")
        ),
        "user_exists": sa.select(users.c.id).where(users.c.id == sa.bindparam("user_id")),
        "insert_returning": observation_insert().returning(observations.c.id),
        "delete_stats": sa.delete(class_stats).where(
            class_stats.c.user_id == sa.bindparam("user_id"),
            class_stats.c.label == sa.bindparam("label"),
        ),
        "insert_stats": sa.insert(class_stats).values(
            {column.name: sa.bindparam(column.name) for column in class_stats.columns}
        ),
        "set_entered": sa.update(observations)
        .where(observations.c.id == sa.bindparam("id"))
        .values(entered=sa.bindparam("label")),
    }
