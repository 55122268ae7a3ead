"""Checking a SQLite file before a store opens it, reading it only.

A store writes a file as soon as it connects (switching to WAL mode
rewrites the header), so a file that is not a sound adlstate store must be
refused before that: :func:`check_sqlite_file` reads the header, the
tables, the marker row, the schema revision's table and the file's
soundness through a read-only connection, which creates no file beside it.
"""

from __future__ import annotations

import os
import sqlite3
from pathlib import Path
from urllib.parse import quote

from adlstate.errors import SchemaError, StoreError

__all__ = ["check_sqlite_file"]

_SQLITE_MAGIC = b"SQLite format 3\x00"
#: Files up to this size get the whole quick_check at every open (~30 ms).
_FULL_CHECK_BYTES = 16 << 20
#: The small tables checked in full (``PRAGMA quick_check(table)``) at every open.
_SMALL_TABLES = ("adlstate_meta", "alembic_version", "seeds", "users", "class_stats")


def _file_problems(
    probe: sqlite3.Connection, header: bytes, path: Path, tables: set[str]
) -> list[str]:
    """What is wrong with the SQLite file at ``path`` (empty when sound), read only.

    A file whose write-ahead log is not empty was not closed cleanly (a
    crash, a kill, or another process has it open), and a file of at most
    16 MiB: they get the whole ``PRAGMA quick_check``, which reads every
    page (~150 ms for 87 MiB). A larger file closed cleanly gets cheap
    probes instead, in milliseconds
    whatever its size: the header's page count against the file's size,
    ``quick_check`` of the small tables, and a read of both ends of the
    observation log through its primary key and each of its (full) indexes. That
    refuses a truncated, extended or overwritten file and a damaged b-tree
    on the paths read at once; damage confined to pages in the middle of
    the log is found by :meth:`adlstate.store.Store.check_file` (``PRAGMA
    quick_check``), on demand.
    """
    wal = Path(f"{path}-wal")
    unclean = wal.exists() and wal.stat().st_size > 0
    if unclean or path.stat().st_size <= _FULL_CHECK_BYTES:
        found = [row[0] for row in probe.execute("PRAGMA quick_check(5)")]
        return [] if found == ["ok"] else [f"quick_check: {found}"]
    page_size = int.from_bytes(header[16:18], "big")
    page_size = 65536 if page_size == 1 else page_size
    pages = int.from_bytes(header[28:32], "big")
    # the header's page count is valid when its change counter says so
    counted = header[24:28] == header[92:96] and pages > 0
    if counted and pages * page_size != path.stat().st_size:
        return [f"{path.stat().st_size} bytes where the header counts {pages} pages"]
    problems = []
    for table in sorted(tables.intersection(_SMALL_TABLES)):
        found = [row[0] for row in probe.execute(f"PRAGMA quick_check({table})")]
        if found != ["ok"]:
            problems.append(f"{table}: {found[:3]}")
    # (seq, name, unique, origin, partial): a partial index cannot serve a
    # query without its WHERE, and only the whole check reads it
    indexes = [row[1] for row in probe.execute("PRAGMA index_list(observations)") if not row[4]]
    for order in ("ASC", "DESC"):
        probe.execute(f"SELECT * FROM observations ORDER BY id {order} LIMIT 1").fetchall()
    for index in indexes:
        info = probe.execute(f"PRAGMA index_info({_quoted(index)})").fetchall()
        if not info or info[0][2] is None:
            continue
        first = _quoted(info[0][2])
        for order in ("ASC", "DESC"):
            probe.execute(
                f"SELECT {first} FROM observations INDEXED BY {_quoted(index)} "
                f"ORDER BY {first} {order} LIMIT 1"
            ).fetchall()
    return problems


def _quoted(name: str) -> str:
    """``name`` as a SQLite identifier."""
    return '"' + name.replace('"', '""') + '"'


def _has_side_files(path: Path) -> bool:
    """Whether SQLite's files beside ``path`` are there: its write-ahead log, the
    log's index or a rollback journal (the file is open, or was not closed
    cleanly)."""
    return any(Path(f"{path}{suffix}").exists() for suffix in ("-wal", "-shm", "-journal"))


def check_sqlite_file(path: Path, busy_timeout: float) -> None:
    """Refuse a file that is not a sound adlstate store, reading it only.

    Runs before any connection that could write (switching to WAL mode
    rewrites the header): the header, the tables, the marker row, the
    schema revision's table, and the file's soundness
    (``_file_problems``: all of ``PRAGMA quick_check`` when the file
    was not closed cleanly, a few cheap probes when it was).

    A missing or zero-byte file is adopted: it is an empty database in
    SQLite's own terms, and a new store loses nothing in it. So is a
    database with no table, index, view or trigger whose ``application_id``
    and ``user_version`` are both 0: nothing tells it from one that SQLite
    made for an empty file. Anything else without the ``adlstate_meta``
    marker row is another program's and is refused; so is a non-empty file
    whose first 16 bytes are not SQLite's header (another program's, or cut
    short), and a SQLite file cut short or damaged is refused as corrupt.
    Our own stores carry no ``application_id`` (see ``docs/store.md``,
    Opening).

    Nothing is created or changed beside a refused file. Even a read-only
    connection to a file in WAL mode creates its ``-wal`` and ``-shm``, so a
    file without side files (closed cleanly, open nowhere) is read as
    immutable, which creates none; one with them is read through them, as
    SQLite's locks require (another connection may be writing).

    Raises
    ------
    SchemaError
        Another program's file, a foreign, truncated or corrupt one; it was
        left untouched (the message names the path and what was found).
    StoreError
        The path is a folder or not a regular file, its folder is missing or
        cannot be written, the file cannot be read and written by this
        process, or it cannot be read (busy or locked).
    """
    # SQLite follows a link and keeps the side files beside the file it names:
    # they are looked for there, or a live log would be read past
    path = path.resolve()
    where = str(path)
    if path.is_dir():
        raise StoreError(f"{where!r} is a folder, not a store file.", where)
    if path.exists() and not path.is_file():
        raise StoreError(f"{where!r} is not a regular file; it was left untouched.", where)
    if not path.exists() or path.stat().st_size == 0:
        if not path.parent.is_dir():
            raise StoreError(f"No such folder for the store: {str(path.parent)!r}", where)
        if not os.access(path.parent, os.W_OK):
            raise StoreError(f"The folder {str(path.parent)!r} cannot be written.", where)
        return
    if not os.access(path, os.R_OK | os.W_OK):
        raise StoreError(
            f"{where!r} cannot be read and written (check its permissions); adlstate "
            "needs to write its store. It was left untouched.",
            where,
        )
    with open(path, "rb") as handle:
        header = handle.read(100)
    if len(header) < 100 or not header.startswith(_SQLITE_MAGIC):
        raise SchemaError(
            f"{where!r} is not a SQLite database (no SQLite header); it was left untouched.",
            where,
        )
    alone = not _has_side_files(path)
    before = _fingerprint(path)
    try:
        _check_contents(path, header, busy_timeout, immutable=alone)
    except SchemaError:
        if not (alone and (_has_side_files(path) or _fingerprint(path) != before)):
            raise
        # Another connection opened or wrote the file while it was read without
        # locks (a writer that closed meanwhile took its side files with it):
        # what was read may be torn. Read it again, through its locks.
        _check_contents(path, header, busy_timeout, immutable=False)


def _fingerprint(path: Path) -> tuple[int, int, int]:
    """What changes when the file is written or replaced: inode, size, mtime (ns)."""
    status = path.stat()
    return status.st_ino, status.st_size, status.st_mtime_ns


def _check_contents(path: Path, header: bytes, busy_timeout: float, *, immutable: bool) -> None:
    """:func:`check_sqlite_file` past the header, on a read-only connection
    (``immutable``: without locks or side files)."""
    where = str(path)
    options = "mode=ro&immutable=1" if immutable else "mode=ro"
    try:
        # quoted: a path holding "?", "#" or "%" would otherwise name another file
        uri = f"file:{quote(str(path))}?{options}"
        probe = sqlite3.connect(uri, uri=True, timeout=busy_timeout)
        try:
            names = {row[0] for row in probe.execute("SELECT name FROM sqlite_master")}
            if not names:
                # An empty database is adopted only if nothing has claimed it. The
                # pragmas, not the header's bytes: a change still in the WAL is
                # not in the file's header yet.
                application = probe.execute("PRAGMA application_id").fetchone()[0]
                version = probe.execute("PRAGMA user_version").fetchone()[0]
                if application or version:
                    raise SchemaError(
                        f"{where!r} is an empty SQLite database of another application "
                        f"(application_id {application}, user_version {version}); it was "
                        "left untouched.",
                        where,
                    )
                return
            if "adlstate_meta" not in names:
                raise SchemaError(
                    f"{where!r} is a SQLite database but not an adlstate store "
                    f"(it has {sorted(names)[:5]}); it was left untouched.",
                    where,
                )
            try:
                marker = probe.execute(
                    "SELECT value FROM adlstate_meta WHERE key = 'application'"
                ).fetchone()
            except sqlite3.DatabaseError:
                marker = None
            if marker is None or marker[0] != "adlstate":
                raise SchemaError(
                    f"{where!r} has an adlstate_meta table but is not an adlstate store; "
                    "it was left untouched.",
                    where,
                )
            if "alembic_version" not in names:
                raise SchemaError(
                    f"{where!r} is an adlstate store without its schema revision (the "
                    "alembic_version table is missing); it was left untouched.",
                    where,
                )
            problems = _file_problems(probe, header, path, names)
            if problems:
                raise SchemaError(
                    f"{where!r} is a corrupt adlstate store ({problems}); it was left untouched.",
                    where,
                )
        finally:
            probe.close()
    except sqlite3.OperationalError as exc:
        # Busy, locked, or not openable: nothing said about what the file is.
        raise StoreError(f"Cannot read {where!r} to check it: {exc}", where) from None
    except sqlite3.DatabaseError as exc:
        raise SchemaError(
            f"{where!r} is not a readable SQLite database ({exc}); it was left untouched.",
            where,
        ) from None
