"""Hostile and malformed input (issue 15): each case refused, nothing changed.

Every case here was first reproduced against the code before the fix:
each test names the failure it guards against.
"""

from __future__ import annotations

import json
import os
import sqlite3
import stat
import subprocess
import sys
import tracemalloc
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import sqlalchemy as sa

from adlstate import (
    MotionGate,
    NonFiniteError,
    ParameterError,
    SchemaError,
    ShapeError,
    Store,
    StoreError,
    Tracker,
    UnknownUserError,
)
from adlstate.simulate import World
from adlstate.store.schema import observations, users

DIM = 16
WORLD = World(dim=DIM, n_adls=4, seed=5)


def performances(n: int, label: str = "adl_00") -> tuple[np.ndarray, np.ndarray]:
    return WORLD.performances(label, n)


def fill(tracker: Tracker, user: str = "ann", n: int = 12) -> None:
    e, m = performances(n)
    tracker.observe_many(
        user,
        e,
        m,
        timestamps=1.7e9 + np.arange(n) * 3600.0,
        labels=["adl_00"] * 6 + [None] * (n - 6),
    )


def dump(store: Store) -> dict[str, list[tuple[object, ...]]]:
    """Every row of every table, for "nothing changed" checks."""
    with store.engine.connect() as connection:
        names = sorted(sa.inspect(connection).get_table_names())
        return {
            name: sorted(
                map(tuple, connection.execute(sa.text(f'SELECT * FROM "{name}"'))), key=repr
            )
            for name in names
        }


@pytest.fixture
def tracker(make_tracker, store_url):
    tracker = make_tracker(store_url, world=WORLD)
    fill(tracker)
    yield tracker
    tracker.close()


# -- observe: timestamps, names, labels, arrays -------------------------------


@pytest.mark.parametrize("bad", [1e12, -1e12, 1.7e308, -1.0, 1e15, float("nan"), True])
def test_an_out_of_range_timestamp_is_refused_before_the_write(tracker, bad) -> None:
    # was: the row committed, then ValueError; history and trend broken for good
    before = dump(tracker.store)
    e, m = performances(1)
    with pytest.raises(ParameterError, match="timestamp") as raised:
        tracker.observe("ann", e[0], m[0], timestamp=bad)
    assert raised.value.value is bad  # the very value given, NaN and True included
    with pytest.raises(ParameterError, match=r"timestamps\[1\]"):
        tracker.observe_many(
            "ann", np.stack([e[0]] * 2), np.stack([m[0]] * 2), timestamps=[1e9, bad]
        )
    if not isinstance(bad, bool):  # as an array, True is 1.0
        with pytest.raises(ParameterError, match="timestamps"):
            tracker.observe_many("ann", e, m, timestamps=np.array([bad], dtype=np.float64))
    assert dump(tracker.store) == before
    assert len(tracker.history("ann")) == 12
    tracker.trend(None)


def test_the_timestamp_range_is_what_the_docs_say(tracker) -> None:
    e, m = performances(2)
    tracker.observe("bob", e[0], m[0], timestamp=0)
    tracker.observe("bob", e[1], m[1], timestamp=datetime(9998, 12, 31, 23, 59, tzinfo=UTC))
    with pytest.raises(ParameterError, match="9999-01-01"):
        tracker.observe("bob", e[1], m[1], timestamp=datetime(9999, 1, 1, tzinfo=UTC))
    with pytest.raises(ParameterError, match="1970-01-01"):
        tracker.observe("bob", e[1], m[1], timestamp=datetime(1969, 12, 31, tzinfo=UTC))
    assert [o.timestamp.year for o in tracker.history("bob")] == [1970, 9998]
    for by in ("day", "week", "month"):
        tracker.trend(None, by=by)


BAD_NAMES = ["", "a\x00", "x" * 201, "\ud800", "tab\there", 5, None, b"ann"]


@pytest.mark.parametrize("bad", BAD_NAMES, ids=repr)
def test_one_name_rule_for_users_and_labels_on_every_backend(tracker, bad) -> None:
    # was: NUL, > 200 characters and lone surrogates reached the driver
    # (DataError, UnicodeEncodeError), some after the user row was made
    before = dump(tracker.store)
    e, m = performances(2)
    if bad is not None:
        with pytest.raises(ParameterError):
            tracker.observe(bad, e[0], m[0])
        with pytest.raises(ParameterError):
            tracker.register(bad)
    with pytest.raises(ParameterError):
        tracker.observe("carol", e[0], m[0], label=bad) if bad is not None else tracker.observe(
            "carol", e[0], m[0], label=123
        )
    with pytest.raises(ParameterError):
        tracker.observe_many(["a", "b"], e, m, labels=[None, bad if bad is not None else 1])
    assert dump(tracker.store) == before
    assert "carol" not in tracker.users


def test_names_at_the_limit_work_on_every_backend(tracker) -> None:
    e, m = performances(1)
    name = "é" * 200  # 200 characters, 400 bytes
    label = "ラベル" * 66 + "ab"
    made = tracker.observe(name, e[0], m[0], label=label, new_activity=True)
    assert made.user == name and made.given_label == label
    assert tracker.history(name)[0].entered == label


def test_multi_user_observe_many_is_atomic(tracker) -> None:
    # was: rows of "a" and "b" committed before "" was refused
    before = dump(tracker.store)
    e, m = performances(3)
    with pytest.raises(ParameterError):
        tracker.observe_many(["a", "b", ""], e, m)
    assert dump(tracker.store) == before
    made = tracker.observe_many(["a", "b", "a"], e, m, timestamps=[1e9, 1e9 + 1, 1e9 + 2])
    assert [o.user for o in made] == ["a", "b", "a"]
    assert len(tracker.history("a")) == 2 and len(tracker.history("b")) == 1


def test_multi_user_observe_many_rolls_back_every_user_on_a_store_error(
    make_tracker, durable_url
) -> None:
    tracker = make_tracker(durable_url, world=WORLD)
    fill(tracker, "a")
    fill(tracker, "b")
    before = dump(tracker.store)
    e, m = performances(4)
    original = tracker._insert
    calls = []

    def failing(user, *args):
        calls.append(user.name)
        if len(calls) == 2:
            raise StoreError("injected failure of the second user's insert")
        return original(user, *args)

    tracker._insert = failing  # type: ignore[method-assign]
    with pytest.raises(StoreError, match="injected"):
        tracker.observe_many(["a", "b", "a", "b"], e, m, timestamps=1e9 + np.arange(4.0))
    tracker._insert = original  # type: ignore[method-assign]
    assert calls == ["a", "b"]
    assert dump(tracker.store) == before
    # and the tracker decides on the log as it is (spaces were dropped)
    tracker.observe_many(["a", "b", "a", "b"], e, m, timestamps=1e9 + np.arange(4.0))
    assert len(tracker.history("a")) == 14
    tracker.close()


def test_labels_and_users_must_be_sequences_not_strings(tracker) -> None:
    # was: observe_many(labels="adl_0") took each character as a label
    e, m = performances(5)
    before = dump(tracker.store)
    with pytest.raises(ParameterError, match=r"'labels'.*sequence"):
        tracker.observe_many("ann", e, m, labels="adl_0")
    with pytest.raises(ParameterError, match=r"'timestamps'.*sequence"):
        tracker.observe_many("ann", e, m, timestamps="12345")
    with pytest.raises(ParameterError, match="'user'"):
        tracker.observe_many(5, e, m)  # type: ignore[arg-type]
    assert dump(tracker.store) == before


@pytest.mark.parametrize(
    ("embedding", "error", "says"),
    [
        (np.ones(DIM) + 1j, ShapeError, "complex"),
        (1.0, ShapeError, "1-d"),
        (["1.0"] * DIM, ShapeError, "str"),
        (np.full(DIM, 1e200), NonFiniteError, "float32"),
        ([object()] * DIM, ShapeError, "numeric"),
    ],
    ids=["complex", "0-d", "strings", "1e200", "objects"],
)
def test_arrays_that_are_not_real_vectors_are_refused(tracker, embedding, error, says) -> None:
    # was: complex lost its imaginary part silently; 0-d was taken as length 1
    before = dump(tracker.store)
    _, m = performances(1)
    with pytest.raises(error, match=says):
        tracker.observe("ann", embedding, m[0])
    assert dump(tracker.store) == before


def test_motion_gate_and_space_refuse_scalars_and_huge_vectors() -> None:
    # was: MotionGate.is_adl(1.0) was True; score of a 1e200 vector gave d_min = inf
    gate = MotionGate(0.1, 5.0)
    with pytest.raises(ShapeError, match="1-d"):
        gate.is_adl(1.0)
    with pytest.raises(ShapeError, match="complex"):
        gate.is_adl(np.ones(3) * 1j)
    from adlstate import EmbeddingSpace

    space = EmbeddingSpace(DIM)
    labels, embeddings, _ = WORLD.seed_set(per_class=5)
    for label, row in zip(labels, embeddings, strict=True):
        space.add(label, row)
    with pytest.raises(NonFiniteError, match="float32"):
        space.score(np.full(DIM, 1e200))
    with pytest.raises(NonFiniteError, match="float32"):
        space.score_many(np.full((2, DIM), 1e200))


# -- seed --------------------------------------------------------------------


@pytest.mark.parametrize(
    ("change", "error", "says"),
    [
        ({"embeddings": np.ones((12, 0))}, ShapeError, "at least one column"),
        ({"motions": np.ones((12, 0))}, ShapeError, "at least one column"),
        ({"labels": ["a\x00"] * 12}, ParameterError, "control"),
        ({"labels": "abcdefghijkl"}, ParameterError, "sequence"),
        ({"note": None}, ParameterError, "note"),
        ({"note": "a\x00b"}, ParameterError, "NUL"),
        ({"gate": "x"}, ParameterError, "gate"),
    ],
    ids=["dim-0", "joints-0", "NUL-label", "str-labels", "note-None", "note-NUL", "gate-str"],
)
def test_a_bad_seed_is_refused_before_it_is_stored(durable_url, change, error, says) -> None:
    # was: a dimension-0 seed or NUL labels were stored, then raised: the
    # store could never be seeded or reopened; note=None IntegrityError,
    # gate="x" AttributeError
    arguments = {
        "labels": ["p"] * 4 + ["q"] * 4 + ["r"] * 4,
        "embeddings": np.random.default_rng(0).normal(size=(12, 4)),
        "motions": np.ones((12, 19)),
    }
    options = {k: v for k, v in change.items() if k in ("note", "gate")}
    arguments.update({k: v for k, v in change.items() if k not in options})
    tracker = Tracker(durable_url)
    with pytest.raises(error, match=says):
        tracker.seed(arguments.pop("labels"), **arguments, **options)
    assert tracker.store.latest_seed() is None
    tracker.close()
    reopened = Tracker(durable_url)
    reopened.seed(*WORLD.seed_set(per_class=20))
    reopened.close()


# -- the store: opening --------------------------------------------------------


def _foreign(path: Path, *statements: str) -> bytes:
    with sqlite3.connect(path) as connection:
        for statement in statements:
            connection.execute(statement)
    connection.close()
    return path.read_bytes()


@pytest.mark.parametrize(
    ("statements", "says"),
    [
        (
            (
                "CREATE TABLE adlstate_meta (key TEXT PRIMARY KEY, value TEXT)",
                "INSERT INTO adlstate_meta VALUES ('application', 'invoices')",
            ),
            "not an adlstate store",
        ),
        (("CREATE TABLE adlstate_meta (id INTEGER)",), "not an adlstate store"),
        (("PRAGMA application_id = 1234",), "another application"),
        (("PRAGMA user_version = 7",), "another application"),
        (("CREATE VIEW v AS SELECT 1",), "not an adlstate store"),
        (
            ("PRAGMA journal_mode = WAL", "CREATE TABLE invoices (id INTEGER)"),
            r"not an adlstate store \(it has \['invoices'\]\)",
        ),
    ],
    ids=["other-meta", "meta-without-columns", "application_id", "user_version", "a-view", "wal"],
)
def test_a_foreign_sqlite_file_is_never_written_or_adopted(tmp_path, statements, says) -> None:
    # was: a foreign adlstate_meta file was switched to WAL (header changed);
    # an empty database with application_id set was taken over
    path = tmp_path / "foreign.db"
    before = _foreign(path, *statements)
    with pytest.raises(SchemaError, match=says):
        Store(path)
    with pytest.raises(SchemaError):
        Tracker(path)
    assert path.read_bytes() == before
    assert not Path(f"{path}-wal").exists() and not Path(f"{path}-shm").exists()


def _listing(folder: Path) -> dict[str, bytes]:
    """Every file in ``folder`` and its bytes."""
    return {path.name: path.read_bytes() for path in sorted(folder.iterdir())}


@pytest.mark.parametrize("size", [10, 100, 4096, "half", "one page short"])
def test_a_store_cut_short_is_refused_creating_nothing_beside_it(tmp_path, size) -> None:
    # was: refused, after its read-only check had made its -wal and -shm (a store
    # is in WAL mode: SQLite makes them for a reader too)
    whole = tmp_path / "whole.db"
    Store(whole).close()
    data = whole.read_bytes()
    cut = {"half": len(data) // 2, "one page short": len(data) - 4096}.get(size, size)
    assert isinstance(cut, int) and 0 < cut < len(data)
    folder = tmp_path / "cut"
    folder.mkdir()
    (folder / "store.db").write_bytes(data[:cut])
    before = _listing(folder)
    says = "no SQLite header" if cut < 100 else "corrupt|not a readable SQLite database"
    with pytest.raises(SchemaError, match=says) as caught:
        Store(folder / "store.db")
    assert caught.value.value == str(folder / "store.db")
    with pytest.raises(SchemaError, match=says):
        Tracker(folder / "store.db")
    assert _listing(folder) == before


def test_a_file_that_is_no_sqlite_database_is_refused_creating_nothing(tmp_path) -> None:
    # the first 16 bytes are read before any connection
    path = tmp_path / "notes.db"
    path.write_bytes(b"SQLite format 2\x00" + bytes(range(256)) * 16)
    before = _listing(tmp_path)
    with pytest.raises(SchemaError, match="no SQLite header") as caught:
        Store(path)
    assert caught.value.value == str(path)
    assert _listing(tmp_path) == before


@pytest.mark.parametrize("named", ["path", "url through a link"])
def test_a_claim_on_an_empty_database_still_in_its_wal_is_refused(tmp_path, named) -> None:
    # was: adopted, the application_id read from the file's header, which a
    # change still in the write-ahead log has not reached; through a link, the
    # side files were looked for beside the link, the log skipped and the file
    # adopted
    path = tmp_path / "real" / "other.db"
    path.parent.mkdir()
    given: Any = path
    if named == "url through a link":
        link = tmp_path / "link.db"
        link.symlink_to(path)
        given = f"sqlite:///{link}"
    claim = (
        "import os, sqlite3, sys\n"
        "connection = sqlite3.connect(sys.argv[1], isolation_level=None)\n"
        "connection.execute('PRAGMA journal_mode = WAL')\n"
        "connection.execute('PRAGMA wal_autocheckpoint = 0')\n"
        "connection.execute('PRAGMA application_id = 1234')\n"
        "os._exit(0)  # no close: no checkpoint\n"
    )
    subprocess.run([sys.executable, "-c", claim, str(path)], check=True)
    assert int.from_bytes(path.read_bytes()[68:72], "big") == 0
    assert Path(f"{path}-wal").stat().st_size > 0
    names = sorted(_listing(path.parent))
    kept = {n: d for n, d in _listing(path.parent).items() if not n.endswith("-shm")}
    with pytest.raises(SchemaError, match=r"another application \(application_id 1234"):
        Store(given)
    # the -shm is the log's index, which a reader may rebuild; the database is the rest
    assert sorted(_listing(path.parent)) == names
    assert {n: d for n, d in _listing(path.parent).items() if not n.endswith("-shm")} == kept


@pytest.mark.parametrize("made", ["zero bytes", "empty database"])
def test_an_empty_file_no_program_claimed_is_adopted_as_a_new_store(tmp_path, made) -> None:
    # decided: SQLite itself takes a zero-byte file for an empty database, and a
    # database without any schema, application_id or user_version cannot be told
    # from one; a new store in either loses nothing
    path = tmp_path / "new.db"
    if made == "zero bytes":
        path.write_bytes(b"")
    else:
        _foreign(path, "CREATE TABLE scratch (a)", "DROP TABLE scratch")
        assert path.stat().st_size > 0
    tracker = Tracker(path)
    tracker.seed(*WORLD.seed_set(per_class=20))
    tracker.close()
    with Store(path) as store:
        assert store.latest_seed() is not None and store.check_file() == []


@pytest.mark.parametrize("folder", ["a?b", "a%41b", "a#b"])
def test_a_path_opens_and_checks_the_file_it_names(tmp_path, folder) -> None:
    # was: "a?b/store.db" opened the file "a" and "a%41b/store.db" the file "aAb/store.db"
    # (SQLAlchemy ends a URL's path at "?" and decodes %41), while the check before
    # opening read the path as given: another file was opened, and never checked
    (tmp_path / folder).mkdir()
    path = tmp_path / folder / "store.db"
    Store(path).close()
    assert sorted(p.name for p in tmp_path.iterdir()) == [folder]
    assert sorted(p.name for p in path.parent.iterdir()) == ["store.db"]
    with Store(path) as store:
        assert store.count() == 0
    path.write_bytes(path.read_bytes()[:4096])
    before = _listing(path.parent)
    with pytest.raises(SchemaError, match=r"corrupt|not a readable") as caught:
        Store(path)
    assert caught.value.value == str(path)
    assert _listing(path.parent) == before


def test_a_sqlite_url_with_a_query_is_refused_before_anything_is_opened(tmp_path) -> None:
    # was: "sqlite:///other.db?timeout=5" skipped the check of other.db (the path
    # checked held the query), and opening switched another program's file to WAL
    path = tmp_path / "other.db"
    before = _foreign(path, "CREATE TABLE invoices (id INTEGER)")
    for query in ("timeout=5", "mode=ro&uri=true"):
        with pytest.raises(ParameterError, match=r"without a query .* got one with \["):
            Store(f"sqlite:///{path}?{query}")
    assert _listing(tmp_path) == {"other.db": before}


def test_a_store_without_its_revision_table_is_refused(make_tracker, durable_url) -> None:
    # was: opening leaked OperationalError (the migrations ran again)
    make_tracker(durable_url, world=WORLD).close()
    url = durable_url if "://" in durable_url else f"sqlite:///{durable_url}"
    engine = sa.create_engine(url)
    with engine.begin() as connection:
        connection.exec_driver_sql("DROP TABLE alembic_version")
    engine.dispose()
    with pytest.raises(SchemaError, match="alembic_version"):
        Store(durable_url)


def test_a_corrupt_store_is_refused_at_open(make_tracker, tmp_path) -> None:
    # was: DatabaseError from history(), though the docs promised SchemaError at open
    path = tmp_path / "store.db"
    tracker = make_tracker(path, world=WORLD)
    fill(tracker, n=200)
    tracker.close()
    data = bytearray(path.read_bytes())
    page = 4096
    assert len(data) > 8 * page
    for offset in range(3 * page + 200, len(data) - page, page):  # every page's cells
        data[offset : offset + 64] = bytes(range(64))
    path.write_bytes(bytes(data))
    with pytest.raises(SchemaError, match=r"corrupt|not a readable"):
        Store(path)
    assert path.read_bytes() == bytes(data)


def test_a_read_only_store_is_refused_with_a_store_error(make_tracker, tmp_path) -> None:
    # was: OperationalError on the first write
    if os.geteuid() == 0:
        pytest.skip("root writes to read-only files; the permission check cannot be seen")
    path = tmp_path / "store.db"
    make_tracker(path, world=WORLD).close()
    path.chmod(stat.S_IRUSR)
    try:
        with pytest.raises(StoreError, match="cannot be read and written"):
            Tracker(path)
    finally:
        path.chmod(stat.S_IRUSR | stat.S_IWUSR)


def test_a_read_only_store_file_is_refused_for_this_process(
    make_tracker, tmp_path, monkeypatch
) -> None:
    # the same check as above, seen where this process may not write the file
    path = tmp_path / "store.db"
    make_tracker(path, world=WORLD).close()
    real = os.access
    monkeypatch.setattr(
        os, "access", lambda p, mode: False if Path(p) == path and mode & os.W_OK else real(p, mode)
    )
    before = path.read_bytes()
    with pytest.raises(StoreError, match="cannot be read and written"):
        Store(path)
    assert path.read_bytes() == before


@pytest.mark.parametrize(
    "url",
    [5, None, b"x.db", "mysql://u@h/db", "sqlite://relative.db", "postgresql+psycopg2://u@h/db"],
    ids=repr,
)
def test_bad_urls_are_refused_by_name(url) -> None:
    # was: TypeError (Tracker(5)) and ModuleNotFoundError (mysql://)
    with pytest.raises(ParameterError, match="'url'"):
        Tracker(url)  # type: ignore[arg-type]


def test_export_to_a_folder_is_a_store_error(tracker, tmp_path) -> None:
    # was: IsADirectoryError
    folder = tmp_path / "exports"
    folder.mkdir()
    with pytest.raises(StoreError, match="Cannot write the export"):
        tracker.store.export_user("ann", folder)
    assert list(folder.iterdir()) == []


# -- concurrency: a user deleted under a tracker that cached them ---------------


def test_a_user_deleted_by_another_tracker_is_not_written_for(make_tracker, durable_url) -> None:
    # was: IntegrityError / ForeignKeyViolation from the cached user id
    first = make_tracker(durable_url, world=WORLD)
    fill(first)
    second = Tracker(durable_url)
    second.delete_user("ann")
    e, m = performances(2)
    made = first.observe("ann", e[0], m[0], timestamp=2e9)  # a new "ann", as for any new name
    assert [o.id for o in first.history("ann")] == [made.id]
    assert second.history("ann")[0].id == made.id
    strict = Tracker(durable_url, register_users=False)
    strict.observe("ann", e[1], m[1], timestamp=2e9 + 1)
    first.delete_user("ann")
    with pytest.raises(UnknownUserError, match="ann"):
        strict.observe("ann", e[1], m[1], timestamp=2e9 + 2)
    for tracker in (first, second, strict):
        tracker.close()


# -- erasure ----------------------------------------------------------------


def test_delete_user_leaves_no_byte_of_them_in_the_file_or_its_wal(make_tracker, tmp_path) -> None:
    # was: the WAL held the name, labels and embeddings until a checkpoint, and
    # the main file was clean only where libsqlite3 was built with SECURE_DELETE
    path = tmp_path / "store.db"
    tracker = make_tracker(path, world=WORLD)
    name, label = "Zebulon-Quartermaine", "tango-dancing-zq"
    e, m = performances(80)
    e = e + np.float32(0.123456)
    tracker.observe_many(
        name, e, m, labels=[label] * 80, timestamps=1e9 + np.arange(80.0), new_activity=True
    )
    fill(tracker, "bob")
    tracker.flush()  # class snapshots of the user too
    secrets = [name.encode(), label.encode()]
    secrets += [e[i].astype("<f4").tobytes()[:16] for i in (0, 37, 79)]
    files = lambda: b"".join(  # noqa: E731
        p.read_bytes() for p in (path, Path(f"{path}-wal")) if p.exists()
    )
    assert all(secret in files() for secret in secrets)  # the scan can see them
    with tracker.store.engine.connect() as connection:
        assert connection.exec_driver_sql("PRAGMA secure_delete").scalar() == 1
    assert tracker.delete_user(name) == 80
    found = [secret for secret in secrets if secret in files()]
    assert found == []
    assert len(tracker.history("bob")) == 12
    tracker.close()


def test_delete_user_reports_a_reader_that_holds_the_wal(make_tracker, tmp_path) -> None:
    path = tmp_path / "store.db"
    tracker = make_tracker(path, world=WORLD)
    fill(tracker, "ann")
    reader = sqlite3.connect(path)
    reader.execute("BEGIN")
    reader.execute("SELECT count(*) FROM observations").fetchone()  # holds a snapshot
    tracker.delete_user("ann")
    assert tracker.store.checkpoint(timeout=0.1) is False  # the reader keeps the old pages
    reader.rollback()
    reader.close()
    assert tracker.store.checkpoint() is True
    assert b"ann" not in Path(f"{path}-wal").read_bytes() if Path(f"{path}-wal").exists() else True
    tracker.close()


def test_vacuum_runs_on_every_backend(tracker) -> None:
    tracker.delete_user("ann")
    tracker.store.vacuum()
    assert tracker.users == []


# -- imports -----------------------------------------------------------------


def _export(tracker: Tracker, path: Path) -> tuple[dict, list[dict]]:
    tracker.store.export_user("ann", path)
    lines = path.read_text().splitlines()
    return json.loads(lines[0]), [json.loads(line) for line in lines[1:]]


def _write(path: Path, header: object, records: list[object]) -> Path:
    path.write_text("\n".join(json.dumps(x) for x in [header, *records]) + "\n")
    return path


def test_an_imported_id_never_reaches_the_store(tracker, tmp_path) -> None:
    # was: id 2**63-1 made every later insert fail for everyone (SQLite), and
    # an id ahead of the sequence broke another user's next observe (PostgreSQL)
    header, records = _export(tracker, tmp_path / "ann.jsonl")
    records[0]["id"] = 2**63 - 1
    bad = _write(tmp_path / "bad.jsonl", header, records)
    before = dump(tracker.store)
    with pytest.raises(StoreError, match=r"line 2.*unknown.*'id'"):
        tracker.store.import_user(bad, name="eve")
    assert dump(tracker.store) == before
    # the file's original ids are replaced: far-ahead ones break nothing
    del records[0]["id"]
    for i, record in enumerate(records):
        record["original_id"] = 2**62 + i
    good = _write(tmp_path / "good.jsonl", header, records)
    assert tracker.store.import_user(good, name="eve") == ("eve", 12)
    e, m = performances(1)
    tracker.observe("bob", e[0], m[0])
    assert max(o.id for o in tracker.history("eve")) < 2**31


def _corpus() -> list[tuple[str, object]]:
    """Malformed exports: (id, change), the change applied to a valid export."""

    def record(key, value):
        return lambda h, r: r[0].__setitem__(key, value)

    def header(key, value):
        return lambda h, r: h.__setitem__(key, value)

    def drop(key):
        return lambda h, r: r[0].pop(key)

    return [
        ("state-99", record("state", 99)),
        ("state-negative", record("state", -1)),
        ("state-str", record("state", "seen")),
        ("state-bool", record("state", True)),
        ("ts-1e20", record("ts", 1e20)),
        ("ts-negative", record("ts", -5.0)),
        ("ts-str", record("ts", "2026-01-01")),
        ("ts-null", record("ts", None)),
        ("ts-huge-int", record("ts", 10**400)),
        ("ts-infinity", lambda h, r: r[0].__setitem__("ts", float("inf"))),
        ("mean-motion-negative", record("mean_motion", -1.0)),
        ("p-value-2", record("p_value", 2.0)),
        ("n_k-huge", record("n_k", 2**40)),
        ("n_k-float", record("n_k", 3.5)),
        ("personal-int", record("personal", 1)),
        ("label-empty", record("label", "")),
        ("label-NUL", record("given_label", "a\x00")),
        ("label-long", record("entered", "x" * 201)),
        ("label-number", record("label", 7)),
        ("embedding-non-hex", record("embedding", "zz" * 32)),
        ("embedding-short", record("embedding", "00" * 60)),
        ("embedding-spaces", record("embedding", ("00 " * 64)[: 8 * DIM])),
        ("embedding-nan", record("embedding", np.full(DIM, np.nan, "<f4").tobytes().hex())),
        ("embedding-number", record("embedding", 12)),
        # finite in float32, but beyond the bound within which squared distances stay finite
        ("embedding-1e20", record("embedding", np.full(DIM, 1e20, "<f4").tobytes().hex())),
        ("motion-negative", record("motion", np.full(19, -1.0, "<f4").tobytes().hex())),
        ("missing-field", drop("ts")),
        ("missing-original-id", drop("original_id")),
        ("extra-field", record("user_id", 1)),
        ("seed-id", record("seed_id", 999)),
        ("original-id-str", record("original_id", "1")),
        (
            "duplicate-original-id",
            lambda h, r: r[1].__setitem__("original_id", r[0]["original_id"]),
        ),
        ("decreasing-original-id", lambda h, r: r[1].__setitem__("original_id", -3)),
        ("record-list", lambda h, r: r.__setitem__(0, [1, 2, 3])),
        ("record-null", lambda h, r: r.__setitem__(0, None)),
        ("header-user-empty", header("user", "")),
        ("header-user-NUL", header("user", "a\x00b")),
        ("header-user-number", header("user", 3)),
        ("header-no-user", lambda h, r: h.pop("user")),
        ("header-format", header("format", "csv")),
        ("header-version", header("version", 2)),
        ("header-extra", header("owner", "x")),
        ("header-columns-str", header("columns", "ts")),
        ("header-columns-unknown", lambda h, r: h["columns"].append("id")),
        ("header-columns-missing", lambda h, r: h["columns"].remove("embedding")),
        ("header-columns-duplicate", lambda h, r: h["columns"].append("ts")),
        ("header-list", lambda h, r: h.clear() or h.update({"format": ["x"]})),
    ]


CORPUS = _corpus()


@pytest.mark.parametrize(("case", "change"), CORPUS, ids=[c for c, _ in CORPUS])
def test_a_malformed_export_imports_nothing(
    make_tracker, durable_url, tmp_path, case, change
) -> None:
    tracker = make_tracker(durable_url, world=WORLD)
    fill(tracker)
    header, records = _export(tracker, tmp_path / "ann.jsonl")
    change(header, records)
    text = "\n".join(json.dumps(x) for x in [header, *records]) + "\n"
    path = tmp_path / f"{case}.jsonl"
    path.write_text(text)
    before = dump(tracker.store)
    with pytest.raises(
        StoreError, match=r"not a valid adlstate export|not an adlstate user export"
    ):
        tracker.store.import_user(path, name="mallory")
    assert dump(tracker.store) == before
    tracker.observe("ann", *(x[0] for x in performances(1)))  # the store still works
    tracker.close()


@pytest.mark.parametrize(
    "text",
    [
        b"",
        b"\xff\xfe not utf-8\n",
        b'{"format": "adlstate-user-export", "version": 1, "user": "a", "columns": []}',
        b"[" * 100000 + b"\n",
        b'{"format": NaN}\n',
        b"x" * (1 << 20),
    ],
    ids=["empty", "not-utf8", "no-columns", "deep-nesting", "nan-header", "one-long-line"],
)
def test_a_file_that_is_no_export_at_all_is_refused(tracker, tmp_path, text) -> None:
    path = tmp_path / "x.jsonl"
    path.write_bytes(text)
    before = dump(tracker.store)
    with pytest.raises(StoreError, match="not an adlstate user export"):
        tracker.store.import_user(path)
    assert dump(tracker.store) == before


def test_import_refuses_a_bad_name_and_a_missing_file(tracker, tmp_path) -> None:
    path = tmp_path / "ann.jsonl"
    tracker.store.export_user("ann", path)
    with pytest.raises(ParameterError, match="'name'"):
        tracker.store.import_user(path, name="")
    with pytest.raises(StoreError, match="not an adlstate user export"):
        tracker.store.import_user(tmp_path / "missing.jsonl")
    with pytest.raises(ParameterError, match="already has a user 'ann'"):
        tracker.store.import_user(path)


def test_an_export_between_backends_round_trips(tracker, tmp_path) -> None:
    # an export with the longest names and labels imports on every backend
    e, m = performances(3)
    name, label = "ü" * 200, "λ" * 200
    tracker.observe_many(
        name, e, m, labels=[label] * 3, timestamps=[0.0, 1.0, 2.0], new_activity=True
    )
    path = tmp_path / "long.jsonl"
    tracker.store.export_user(name, path)
    with Store(":memory:") as other:
        target = Tracker(other)
        target.seed(*WORLD.seed_set(per_class=20))
        assert other.import_user(path) == (name, 3)
        assert [o.given_label for o in target.history(name)] == [label] * 3


def test_a_long_line_is_refused_without_reading_it_whole(tracker, tmp_path) -> None:
    # was: a 40 MiB file was read whole (+289 MiB)
    header, _ = _export(tracker, tmp_path / "ann.jsonl")
    path = tmp_path / "huge.jsonl"
    with open(path, "w") as handle:
        handle.write(json.dumps(header) + "\n")
        handle.write('{"label": "' + "x" * (40 << 20) + '"}\n')
    tracemalloc.start()
    with pytest.raises(StoreError, match="line 2 is longer than"):
        tracker.store.import_user(path, name="eve")
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < 4 << 20, peak


@pytest.mark.slow
def test_a_large_import_is_streamed_in_bounded_memory(make_tracker, tmp_path) -> None:
    tracker = make_tracker(tmp_path / "a.db", world=WORLD)
    n = 20000
    e, m = performances(n)
    tracker.observe_many("ann", e, m, timestamps=1e9 + np.arange(float(n)))
    path = tmp_path / "ann.jsonl"
    tracker.store.export_user("ann", path)
    tracker.delete_user("ann")
    size = path.stat().st_size
    assert size > 5 << 20
    tracemalloc.start()
    assert tracker.store.import_user(path) == ("ann", n)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < size / 4, (peak, size)
    tracker.close()


def test_an_import_applies_in_one_transaction(make_tracker, durable_url, tmp_path) -> None:
    # a record failing at the database rolls back the user and every earlier row
    tracker = make_tracker(durable_url, world=WORLD)
    fill(tracker, n=12)
    path = tmp_path / "ann.jsonl"
    tracker.store.export_user("ann", path)
    before = dump(tracker.store)
    store = tracker.store
    original = sa.Connection.execute
    calls = {"n": 0}

    def failing(self, statement, *args, **kwargs):
        if getattr(statement, "table", None) is observations and statement.is_insert:
            calls["n"] += 1
            raise sa.exc.OperationalError("INSERT", {}, Exception("disk full (injected)"))
        return original(self, statement, *args, **kwargs)

    sa.Connection.execute = failing  # type: ignore[method-assign]
    try:
        with pytest.raises(StoreError, match="injected"):
            store.import_user(path, name="eve")
    finally:
        sa.Connection.execute = original  # type: ignore[method-assign]
    assert calls["n"] == 1
    assert dump(store) == before
    with store.engine.connect() as connection:
        assert (
            connection.execute(sa.select(users.c.id).where(users.c.name == "eve")).first() is None
        )
    tracker.close()


def test_observe_many_after_the_newest_rows_were_deleted(make_tracker, store_url) -> None:
    # found by the stateful test: ids follow the largest id ever used, so a
    # batch after deleting the user with the newest rows was refused
    tracker = make_tracker(store_url, world=WORLD)
    fill(tracker, "ann")
    fill(tracker, "bob")
    tracker.delete_user("bob")
    e, m = performances(3)
    made = tracker.observe_many("ann", e, m, timestamps=[1e9, 1e9 + 1, 1e9 + 2])
    assert [o.id for o in tracker.history("ann")][:3] == list(made.ids)
    tracker.close()


def test_a_sqlite_export_imports_into_postgresql(make_tracker, tmp_path, postgres_url) -> None:
    # was: SQLite accepted NUL and over-long names that PostgreSQL refused
    source = make_tracker(tmp_path / "a.db", world=WORLD)
    e, m = performances(3)
    name = "ü" * 200
    source.observe_many(
        name, e, m, labels=["λ" * 200] * 3, timestamps=[0.0, 1.0, 2.0], new_activity=True
    )
    path = tmp_path / "long.jsonl"
    source.store.export_user(name, path)
    target = make_tracker(postgres_url, world=WORLD)
    assert target.store.import_user(path) == (name, 3)
    assert [o.given_label for o in target.history(name)] == ["λ" * 200] * 3
    source.close()
    target.close()


def test_a_failed_write_names_its_cause_not_the_rollback(make_tracker, tmp_path) -> None:
    # was: "cannot rollback - no transaction is active" hid "database or disk is full"
    path = tmp_path / "small.db"
    tracker = make_tracker(path, world=WORLD)
    fill(tracker)
    pages = tracker.store.engine.connect()
    page_count = pages.exec_driver_sql("PRAGMA page_count").scalar()
    pages.close()
    with tracker.store.writing([]) as writer:  # cap the file where it stands
        writer._rounds.statement_cursor().execute(f"PRAGMA max_page_count = {page_count}")
    e, m = performances(400)
    with pytest.raises(StoreError, match="full") as raised:
        tracker.observe_many("ann", e, m, timestamps=1e9 + np.arange(400.0))
    assert "rollback" not in str(raised.value)
    tracker.close()


def test_a_locked_store_is_a_store_error_not_a_foreign_file(make_tracker, tmp_path) -> None:
    path = tmp_path / "store.db"
    make_tracker(path, world=WORLD).close()
    holder = sqlite3.connect(path, isolation_level=None)
    holder.execute("PRAGMA locking_mode = EXCLUSIVE")
    holder.execute("BEGIN EXCLUSIVE")
    try:
        with pytest.raises(StoreError, match="Cannot read") as raised:
            Store(path, busy_timeout=0.2)
        assert not isinstance(raised.value, SchemaError)
    finally:
        holder.execute("ROLLBACK")
        holder.close()
    Store(path).close()


@pytest.fixture
def both_backends(tmp_path, postgres_url):
    stores = [Store(tmp_path / "names.db"), Store(postgres_url)]
    yield stores
    for store in stores:
        store.close()


def test_the_name_rule_is_exactly_what_both_backends_store(both_backends) -> None:
    # A name the rule accepts is stored and read back unchanged by SQLite and
    # PostgreSQL alike; one it refuses reaches neither.
    from hypothesis import given, settings
    from hypothesis import strategies as st

    from adlstate.validation import check_name

    @settings(max_examples=80, deadline=None)
    @given(st.text(max_size=210) | st.sampled_from(["\x00", "a\ud800", "é" * 200, "x" * 201]))
    def check(name: str) -> None:
        try:
            check_name(name, "user")
        except ParameterError:
            for store in both_backends:
                with pytest.raises(ParameterError):
                    store.user_id(name, create=True)
            return
        for store in both_backends:
            store.user_id(name, create=True)
            assert name in store.users()

    check()
