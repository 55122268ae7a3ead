from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import sqlalchemy as sa
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext

from adlstate import ParameterError, SchemaError, StoreError, Tracker, UnknownUserError
from adlstate.simulate import World
from adlstate.store import Store, _migrate
from adlstate.store.codec import CorruptDataError, decode, encode, encode_float64
from adlstate.store.integrity import rebuild, verify
from adlstate.store.schema import (
    class_stats,
    metadata,
    observations,
    seed_calibration,
    seed_embeddings,
)

WORKERS = Path(__file__).with_name("workers.py")


def fill(tracker, n=60, names=("ann", "bob"), seed=1):
    world = World(dim=16, n_adls=4, seed=seed)
    made = []
    for i in range(n):
        label = world.labels[i % 4]
        e, m = world.performances(label, 1)
        made.append(
            tracker.observe(
                names[i % len(names)],
                e[0],
                m[0],
                timestamp=1e9 + i,
                label=label if i < 20 else None,
            )
        )
    return made


def test_a_new_store_is_at_the_newest_revision(store_url) -> None:
    with Store(store_url) as store:
        assert store.revision() == _migrate.head()
        assert store.latest_seed() is None and store.count() == 0


def test_full_upgrade_equals_the_models(durable_url) -> None:
    with Store(durable_url) as store, store.engine.connect() as connection:
        differences = compare_metadata(MigrationContext.configure(connection), metadata)
    assert differences == []


def test_sqlite_settings(tmp_path) -> None:
    for synchronous, code in (("normal", 1), ("full", 2)):
        store = Store(tmp_path / f"{synchronous}.db", synchronous=synchronous)
        with store, store.engine.connect() as connection:
            assert connection.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
            assert connection.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
            assert connection.exec_driver_sql("PRAGMA synchronous").scalar() == code
            assert connection.exec_driver_sql("PRAGMA busy_timeout").scalar() == 30000
    with pytest.raises(ParameterError, match="synchronous"):
        Store(tmp_path / "x.db", synchronous="extra")


def test_foreign_and_corrupt_files_are_refused_untouched(tmp_path) -> None:
    foreign = tmp_path / "foreign.db"
    import sqlite3

    with sqlite3.connect(foreign) as connection:
        connection.execute("CREATE TABLE invoices (id INTEGER PRIMARY KEY)")
    corrupt = tmp_path / "corrupt.db"
    corrupt.write_bytes(b"this is not a database" * 100)
    for path, fragment in ((foreign, "not an adlstate store"), (corrupt, "not a SQLite database")):
        before = path.read_bytes()
        with pytest.raises(SchemaError, match=fragment):
            Store(path)
        assert path.read_bytes() == before
        assert not Path(f"{path}-wal").exists()
    with pytest.raises(StoreError, match="No such folder"):
        Store(tmp_path / "missing" / "x.db")


def test_a_newer_schema_is_refused_untouched(durable_url) -> None:
    with Store(durable_url) as store, store.engine.begin() as connection:
        connection.exec_driver_sql("UPDATE alembic_version SET version_num = '9999'")
    engine = sa.create_engine(_url(durable_url))
    before = _dump(engine)
    with pytest.raises(SchemaError, match="'9999'"):
        Store(durable_url)
    assert _dump(engine) == before
    engine.dispose()


def test_a_foreign_postgres_schema_is_refused(postgres_url) -> None:
    engine = sa.create_engine(postgres_url)
    with engine.begin() as connection:
        connection.exec_driver_sql("CREATE TABLE invoices (id INTEGER PRIMARY KEY)")
    with pytest.raises(SchemaError, match="not an adlstate store"):
        Store(postgres_url)
    with engine.connect() as connection:
        assert sa.inspect(connection).get_table_names() == ["invoices"]
    engine.dispose()


def _url(url: str) -> str:
    return url if "://" in url else f"sqlite:///{url}"


def _dump(engine):
    with engine.connect() as connection:
        names = sorted(sa.inspect(connection).get_table_names())
        return {
            name: sorted(
                map(tuple, connection.execute(sa.text(f'SELECT * FROM "{name}"'))), key=repr
            )
            for name in names
        }


@pytest.mark.parametrize("revision", _migrate.known_revisions()[:-1])
def test_every_past_revision_upgrades_without_losing_rows(durable_url, revision) -> None:
    engine = sa.create_engine(_url(durable_url))
    with engine.begin() as connection:
        _migrate.upgrade(connection, revision)
        tables = sa.MetaData()
        tables.reflect(connection)
        connection.execute(
            tables.tables["seeds"].insert(),
            [{"created_at": 1.0, "dim": 2, "n_joints": 19, "m_min": 0.1, "m_max": 2.0, "note": ""}],
        )
        connection.execute(tables.tables["users"].insert(), [{"name": "ann", "created_at": 2.0}])
        rows = [
            {
                "user_id": 1,
                "seed_id": 1,
                "ts": float(i),
                "embedding": np.float32([i, -i]).tobytes(),
                "motion": np.ones(19, np.float32).tobytes(),
                "mean_motion": 1.0,
                "state": i % 4,
                "label": "drink",
                "entered": "drink" if i % 2 else None,
                "s": 0.5 * i,
            }
            for i in range(25)
        ]
        connection.execute(tables.tables["observations"].insert(), rows)
    engine.dispose()
    with Store(durable_url) as store:
        assert store.revision() == _migrate.head()
        history = store.history(store.user_id("ann"))
        assert len(history["id"]) == 25
        for i, original in enumerate(rows):
            for key, value in original.items():
                if key in ("embedding", "motion"):
                    assert history[key][i].tobytes() == value, key
                elif key not in ("user_id", "seed_id"):
                    assert history[key][i] == value, key


def test_reads_are_columns_by_name_and_snapshots_by_label(make_tracker, store_url) -> None:
    tracker = make_tracker(store_url)
    world = World(dim=16, n_adls=4, seed=5)
    e, m = world.performances("adl_00", 64)
    made = tracker.observe_many("ann", e, m, labels=["adl_00"] * 64)
    ids = [int(i) for i in made.ids]
    store = tracker.store
    ann = store.user_id("ann")
    history = store.history(ann)
    assert list(history) == [column.name for column in observations.columns]
    assert history["id"] == ids and history["entered"] == ["adl_00"] * 64
    assert history["embedding"].dtype == np.float32 and history["embedding"].shape == (64, 16)
    np.testing.assert_array_equal(history["embedding"], e.astype(np.float32))
    assert history["motion"].shape == (64, 19)
    assert store.log(ann, after=ids[9])["id"] == ids[10:]
    assert store.log(ann, after=ids[-1])["embedding"].shape == (0, 0)
    assert store.rows([ids[5], ids[2]])["id"] == [ids[2], ids[5]]
    snapshots = store.class_stats(ann)
    assert list(snapshots) == ["adl_00"]
    snapshot = snapshots["adl_00"]
    assert (snapshot.label, snapshot.n, snapshot.last_observation) == ("adl_00", 64, ids[-1])
    assert snapshot.centroid.dtype == np.float64 and snapshot.centroid.shape == (16,)
    np.testing.assert_allclose(
        snapshot.centroid, history["embedding"].astype(np.float64).mean(axis=0), rtol=1e-12
    )
    assert snapshot.mean_distance > 0 and snapshot.variance > 0
    assert store.class_stats(store.user_id("bob", create=True)) == {}
    # a class's members, oldest first, and its latest few alone (a habit window)
    member_ids, members = store.members(ann, "adl_00", 16)
    assert member_ids.tolist() == ids
    np.testing.assert_array_equal(members, history["embedding"])
    for newest in (1, 10, 64, 100):
        latest_ids, latest = store.members(ann, "adl_00", 16, newest=newest)
        assert latest_ids.tolist() == ids[-newest:]
        np.testing.assert_array_equal(latest, members[-newest:])
    for bad in (0, -1, 2.5, True):
        with pytest.raises(ParameterError, match="'newest'"):
            store.members(ann, "adl_00", 16, newest=bad)


def test_a_users_log_in_one_read_equals_its_reads_one_by_one(make_tracker, store_url) -> None:
    world = World(dim=16, n_adls=2, seed=4)
    tracker = make_tracker(store_url, world=world)
    e, m = world.performances("adl_00", 70)
    tracker.observe_many("ann", e, m, labels=["adl_00"] * 70)
    tracker.observe_many("ann", e[:5], m[:5])
    store = tracker.store
    for user_id in (store.user_id("ann"), store.user_id("bob", create=True)):
        log = store.user_log(user_id)
        assert log.last_id == store.last_id(user_id)
        assert log.classes == store.class_counts(user_id)
        assert log.labelled == store.labelled_scores(user_id)
        assert log.snapshots.keys() == store.class_stats(user_id).keys()
        for label, snapshot in store.class_stats(user_id).items():
            assert log.snapshots[label].centroid.tobytes() == snapshot.centroid.tobytes()
            assert (log.snapshots[label].n, log.snapshots[label].variance) == (
                snapshot.n,
                snapshot.variance,
            )
    assert store.user_log(store.user_id("ann")).labelled[0][0] == "adl_00"


def test_blobs_round_trip_bit_exactly(make_tracker, store_url) -> None:
    tracker = make_tracker(store_url)
    embedding = np.random.default_rng(0).normal(size=16).astype(np.float32)
    embedding[3] = np.float32(1e-38)  # subnormal-adjacent values survive too
    motion = np.abs(np.random.default_rng(1).normal(size=19)).astype(np.float32)
    made = tracker.observe("ann", embedding, motion)
    row = tracker.store.rows([made.id])
    assert row["id"] == [made.id]
    assert row["embedding"].shape == (1, 16) and row["motion"].shape == (1, 19)
    assert row["embedding"][0].tobytes() == embedding.tobytes()
    assert row["motion"][0].tobytes() == motion.tobytes()


def test_delete_user_erases_everything_of_theirs_alone(make_tracker, store_url) -> None:
    tracker = make_tracker(store_url)
    fill(tracker)
    tracker.flush()
    store = tracker.store
    bob = store.user_id("bob")
    bob_rows = len(store.history(bob)["id"])
    removed = tracker.delete_user("ann")
    assert removed == 30
    with pytest.raises(UnknownUserError):
        store.user_id("ann")
    with store.engine.connect() as connection:
        assert (
            connection.execute(
                sa.select(sa.func.count())
                .select_from(class_stats)
                .where(class_stats.c.user_id != bob)
            ).scalar()
            == 0
        )
        assert (
            connection.execute(sa.select(sa.func.count()).select_from(observations)).scalar()
            == bob_rows
        )
    tracker.close()


def test_export_and_import_are_lossless(make_tracker, store_url, tmp_path) -> None:
    tracker = make_tracker(store_url)
    fill(tracker)
    store = tracker.store
    before = store.history(store.user_id("ann"))
    path = tmp_path / "ann.jsonl"
    assert store.export_user("ann", path) == 30
    with pytest.raises(ParameterError, match="already has a user 'ann'"):
        store.import_user(path)
    store.delete_user("ann")
    assert store.import_user(path) == ("ann", 30)
    after = store.history(store.user_id("ann"))
    assert before.keys() == after.keys()
    for key in before:
        if key in ("embedding", "motion"):
            assert after[key].tobytes() == before[key].tobytes(), key
        elif key not in ("id", "user_id", "seed_id"):
            assert after[key] == before[key], key
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"format": "something else"}\n')
    with pytest.raises(StoreError, match="not an adlstate user export"):
        store.import_user(bad)
    tracker.close()


def test_verify_finds_tampering_and_rebuild_repairs(make_tracker, durable_url) -> None:
    tracker = make_tracker(durable_url)
    fill(tracker, n=80)
    tracker.close()
    store = Store(durable_url)
    assert verify(store) == []
    with store.engine.begin() as connection:
        connection.execute(
            sa.update(class_stats).values(mean_distance=class_stats.c.mean_distance * 1.0001)
        )
    problems = verify(store)
    assert problems and {p.field for p in problems} == {"mean_distance"}
    assert rebuild(store) > 0
    assert verify(store) == []
    store.close()


def _spawn(*args: str) -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen(
        [sys.executable, str(WORKERS), *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )


def test_acknowledged_observations_survive_kill_9(make_tracker, tmp_path) -> None:
    path = tmp_path / "crash.db"
    make_tracker(str(path)).close()
    rng = np.random.default_rng(9)
    acknowledged: set[int] = set()
    for round_ in range(8):
        worker = _spawn("observe", str(path), str(round_), "100000", "ann", "bob")
        assert worker.stdout is not None
        first = worker.stdout.readline()  # start-up is over once one is acknowledged
        assert first, worker.communicate()[1]
        time.sleep(rng.random() * 0.8)  # then a random moment of the loop
        os.kill(worker.pid, signal.SIGKILL)
        out, _ = worker.communicate()
        acknowledged |= {int(line) for line in (first + out).split()}
    assert len(acknowledged) > 50
    store = Store(path)
    with store.engine.connect() as connection:
        stored = set(connection.execute(sa.select(observations.c.id)).scalars())
    assert acknowledged <= stored
    assert verify(store) == []
    store.close()
    # and the tracker decides on it as on an uninterrupted log
    tracker = Tracker(path)
    tracker.observe("ann", np.zeros(16), np.ones(19))
    tracker.close()


def test_concurrent_writers_and_a_reader_equal_a_serial_run(make_tracker, durable_url) -> None:
    path = durable_url
    make_tracker(str(path)).close()
    writers = [_spawn("observe", str(path), str(i), "150", "ann", "bob", "carol") for i in range(4)]
    reader = _spawn("read", str(path), "4")
    for process in writers:
        _, err = process.communicate(timeout=300)
        assert process.returncode == 0, err[-2000:]
    reads, err = reader.communicate(timeout=300)
    assert reader.returncode == 0 and int(reads) > 0, err[-2000:]
    store = Store(path)
    assert store.count() == 600
    assert verify(store) == []
    store.close()
    # Replaying the log in commit (id) order through one tracker reproduces
    # every stored decision: no update was lost or applied twice.
    replay = make_tracker(":memory:")
    with Store(path) as original:
        names = {v: k for k, v in original.users().items()}
        with original.engine.connect() as connection:
            rows = connection.execute(sa.select(observations).order_by(observations.c.id)).all()
    for row in rows:
        made = replay.observe(
            names[row.user_id],
            decode(row.embedding),
            decode(row.motion),
            timestamp=row.ts,
            label=row.given_label,
        )
        assert (made.state.value, made.entered, made.score, made.n_k) == (
            ["non_adl", "seen", "unseen", "atypical"][row.state],
            row.entered,
            row.score,
            row.n_k,
        )


def test_two_trackers_taking_turns_decide_on_each_others_writes(make_tracker, durable_url) -> None:
    """Each tracker's next observe finds the other's write (on PostgreSQL the
    insert's own check, under the user's lock, refuses the stale decision and
    it is made again), so the log replays through one tracker as written."""
    first = make_tracker(durable_url)
    second = Tracker(durable_url)
    rng = np.random.default_rng(4)
    for i in range(12):
        tracker = (first, second)[i % 2]
        label = "adl_00" if i < 6 else None  # enrolment, then decisions on it
        tracker.observe("ann", rng.normal(size=16), rng.random(19) + 0.1, label=label)
    first.close()
    second.close()
    replay = make_tracker(":memory:")
    with Store(durable_url) as original, original.engine.connect() as connection:
        rows = connection.execute(sa.select(observations).order_by(observations.c.id)).all()
    assert len(rows) == 12
    for row in rows:
        made = replay.observe(
            "ann",
            decode(row.embedding),
            decode(row.motion),
            timestamp=row.ts,
            label=row.given_label,
        )
        assert (made.entered, made.score, made.n_k) == (row.entered, row.score, row.n_k)
    replay.close()


def _middle_leaf(path) -> tuple[int, int]:
    """A leaf page of the observation log that is neither its first nor its last."""
    import sqlite3

    with sqlite3.connect(path) as connection:
        page_size = connection.execute("PRAGMA page_size").fetchone()[0]
        leaves = [
            row[0]
            for row in connection.execute(
                "SELECT pageno FROM dbstat WHERE name = 'observations' AND pagetype = 'leaf' "
                "ORDER BY path"
            )
        ]
    assert len(leaves) >= 3
    return leaves[len(leaves) // 2], page_size


def test_opening_checks_the_whole_file_only_after_an_unclean_close(
    make_tracker, tmp_path, monkeypatch
) -> None:
    """A large cleanly closed store opens with cheap probes (header, small tables,
    both ends of every b-tree of the log): damage deep inside the log is found by
    check_file() on demand. A store whose WAL is not empty (a crash, or a writer
    still open) gets the whole quick_check at open and is refused."""
    import sqlite3

    import adlstate.store.sqlite_file

    # as if this store were large
    monkeypatch.setattr(adlstate.store.sqlite_file, "_FULL_CHECK_BYTES", 0)

    path = tmp_path / "store.db"
    tracker = make_tracker(path)
    fill(tracker, n=300)
    tracker.close()
    assert not Path(f"{path}-wal").exists()  # a clean close leaves no WAL
    page, size = _middle_leaf(path)
    data = bytearray(path.read_bytes())
    data[(page - 1) * size + 8 : page * size] = bytes(size - 8)  # cells gone, header kept
    path.write_bytes(bytes(data))
    with Store(path) as store:
        assert store.check_file() != []  # found on demand
    assert path.read_bytes() == bytes(data)
    with Store(tmp_path / "sound.db") as sound:
        assert sound.check_file() == []
    # the same damage while another connection holds the WAL open
    writer = sqlite3.connect(path, isolation_level=None)
    writer.execute("PRAGMA journal_mode=WAL")
    writer.execute("INSERT INTO adlstate_meta (key, value) VALUES ('unclean', 'yes')")
    assert Path(f"{path}-wal").stat().st_size > 0
    with pytest.raises(SchemaError, match="quick_check"):
        Store(path)
    writer.close()


def test_a_small_store_gets_the_whole_check_at_every_open(make_tracker, tmp_path) -> None:
    path = tmp_path / "store.db"
    tracker = make_tracker(path)
    fill(tracker, n=300)
    tracker.close()
    page, size = _middle_leaf(path)
    data = bytearray(path.read_bytes())
    data[(page - 1) * size + 8 : page * size] = bytes(size - 8)
    path.write_bytes(bytes(data))
    with pytest.raises(SchemaError, match="quick_check"):
        Store(path)


def stats_row(user: int, n: int = 1) -> dict:
    """A class_stats row of user ``user``'s class "walk" of n members."""
    return {
        "user_id": user,
        "label": "walk",
        "n": n,
        "centroid": b"\x00" * 8,
        "mean_distance": 0.0,
        "variance": 0.0,
        "last_observation": 0,
    }


def test_a_failed_write_never_leaves_the_writer_unable_to_write(postgres_url) -> None:
    # On PostgreSQL a statement that fails inside the writer's pipeline could leave
    # the connection in pipeline mode with results unread, and every later write
    # failed with the aborted pipeline's error (first after about 150 rounds here,
    # then for good); the store now replaces such a connection.
    with Store(postgres_url) as store:
        user = store.user_id("ann", create=True)
        stats = stats_row(user)
        for n in range(1, 601):
            with pytest.raises(StoreError, match="refused a write"), store.writing([user]) as w:
                w.put_stats([{**stats, "n": -n}])
                w.put_stats([{**stats, "user_id": -1}])  # no such user: the foreign key fails
            with pytest.raises(KeyError), store.writing([user]) as writer:
                writer.put_stats([{**stats, "n": -n}])
                raise KeyError("the caller's own error: rolled back")
            with store.writing([user]) as writer:
                writer.put_stats([{**stats, "n": n}])
            assert store.class_stats(user)["walk"].n == n


def _write_stats(store: Store, user: int, n: int) -> None:
    with store.writing([user]) as writer:
        writer.put_stats([stats_row(user, n)])


def test_a_writer_whose_connection_the_server_closed_gets_a_new_one(
    postgres_admin, postgres_url
) -> None:
    with Store(postgres_url) as store:
        user = store.user_id("ann", create=True)
        _write_stats(store, user, 1)
        pid = store._writer.driver_connection.info.backend_pid
        with postgres_admin.connect() as connection:  # a server restart, an idle timeout
            connection.exec_driver_sql(f"SELECT pg_terminate_backend({pid})")
        with pytest.raises(StoreError, match="refused a write"):
            _write_stats(store, user, 2)
        _write_stats(store, user, 3)  # on a new connection
        assert store.class_stats(user)["walk"].n == 3


def test_a_writer_connection_that_cannot_be_opened_is_refused_and_tried_again(
    postgres_admin, postgres_url, monkeypatch
) -> None:
    with Store(postgres_url) as store:
        user = store.user_id("ann", create=True)
        _write_stats(store, user, 1)
        pid = store._writer.driver_connection.info.backend_pid
        with postgres_admin.connect() as connection:
            connection.exec_driver_sql(f"SELECT pg_terminate_backend({pid})")
        with pytest.raises(StoreError):
            _write_stats(store, user, 2)
        opened = store.engine.raw_connection
        attempts = []

        def unreachable():
            attempts.append(1)
            if len(attempts) == 1:
                raise sa.exc.OperationalError("connect", {}, OSError("server unreachable"))
            return opened()

        monkeypatch.setattr(store.engine, "raw_connection", unreachable)
        with pytest.raises(StoreError, match="refused a write: server unreachable"):
            _write_stats(store, user, 3)
        _write_stats(store, user, 4)  # the server is back
        assert len(attempts) == 2  # one refused, one opened
        assert store.class_stats(user)["walk"].n == 4


def test_both_write_paths_commit_roll_back_and_refuse_alike(store_url) -> None:
    """transaction() (SQLAlchemy statements) and writing() (the Writer) are one
    write path: what fails inside is rolled back, a driver's error becomes a
    StoreError naming the store, and the next write works."""
    with Store(store_url) as store:
        user = store.user_id("ann", create=True)
        stats = stats_row(user)
        with pytest.raises(StoreError, match="refused a write"), store.transaction() as connection:
            connection.execute(sa.insert(class_stats).values(**stats))
            connection.execute(sa.insert(class_stats).values(**{**stats, "user_id": -1}))
        with pytest.raises(StoreError, match="refused a write"), store.writing([user]) as writer:
            writer.put_stats([stats])
            writer.put_stats([{**stats, "user_id": -1}])
        assert store.class_stats(user) == {}
        with pytest.raises(KeyError), store.writing([user]) as writer:
            writer.put_stats([stats])
            raise KeyError("not the store's")
        assert store.class_stats(user) == {}
        with store.writing([user]) as writer:
            writer.put_stats([stats])
        with store.transaction() as connection:
            connection.execute(sa.delete(class_stats).where(class_stats.c.label == "walk"))
        assert store.class_stats(user) == {}


def _count_round_trips(rounds, monkeypatch) -> dict[str, int]:
    """How often a PostgreSQL writer sends its one message, and enters its pipeline."""
    counts = {"message": 0, "pipeline": 0}
    execute, send_checks = rounds._message.execute, rounds._send_checks

    def message(*args, **kwargs):
        counts["message"] += 1
        return execute(*args, **kwargs)

    def pipeline():
        counts["pipeline"] += 1
        send_checks()

    monkeypatch.setattr(rounds._message, "execute", message)
    monkeypatch.setattr(rounds, "_send_checks", pipeline)
    return counts


def test_a_usual_observe_on_postgresql_is_one_message_and_stores_exactly(
    make_tracker, postgres_url, monkeypatch
) -> None:
    world = World(dim=16, n_adls=2, seed=8)
    tracker = make_tracker(postgres_url, world=world)
    e, m = world.performances("adl_00", 70)
    label = "λ" * 200  # the longest label, in two-byte characters
    whens = 1.7e9 + np.arange(70) / 3.0  # no short decimal: a text float must be repr-exact
    # the first write of a user checks the log (the pipeline)
    tracker.observe("ann", e[0], m[0], label=label, new_activity=True, timestamp=whens[0])
    counts = _count_round_trips(tracker.store._current_writer()._rounds, monkeypatch)
    made = [
        tracker.observe("ann", e[i], m[i], label=label, timestamp=whens[i]) for i in range(1, 70)
    ]
    # one message each (BEGIN, the lock, the checked insert, COMMIT), but where a
    # snapshot fell due (the 64th member): that message leaves the transaction open
    # for the snapshot, and its COMMIT follows
    assert counts == {"message": 69, "pipeline": 0}

    snapshot = tracker.store.class_stats(tracker.store.user_id("ann"))[label]
    assert (snapshot.n, snapshot.last_observation) == (64, made[62].id)
    history = tracker.history("ann")
    assert list(history.ids[1:]) == [o.id for o in made]
    with Store(postgres_url) as other, other.engine.connect() as connection:
        rows = connection.execute(sa.select(observations).order_by(observations.c.id)).all()
    for row, observation, i in zip(rows[1:], made, range(1, 70), strict=True):
        assert decode(row.embedding).tobytes() == e[i].astype(np.float32).tobytes()
        assert decode(row.motion).tobytes() == m[i].astype(np.float32).tobytes()
        assert row.given_label == label and row.entered == label
        # floats bound into the message as text come back bit for bit
        assert row.ts == whens[i]
        for name in ("s", "d_min", "d_k", "var_k", "score", "p_value", "t_unseen", "mean_motion"):
            assert getattr(row, name) == getattr(observation, name), name
        # a labelled row's score against its class, once the class is scorable (3 members)
        assert (row.calibration_score is not None) == (i >= 3)


def test_a_failed_one_message_write_commits_nothing_and_the_next_write_works(
    make_tracker, postgres_url, monkeypatch
) -> None:
    world = World(dim=16, n_adls=2, seed=8)
    tracker = make_tracker(postgres_url, world=world)
    e, m = world.performances("adl_00", 4)
    user = tracker.store.user_id("ann", create=True)
    row = {column.name: None for column in observations.columns if column.name != "id"}
    row.update(
        user_id=user, seed_id=10**6, ts=0.0, embedding=b"", motion=b"", mean_motion=0.0, state=0
    )  # no such seed: the insert's foreign key fails inside the message
    # batches go through the pipeline: psycopg would prepare their statements, and on
    # the rollback below drop every prepared statement, the message's too
    stored = [int(i) for _ in range(6) for i in tracker.observe_many("ann", e[:2], m[:2]).ids]
    counts = _count_round_trips(tracker.store._current_writer()._rounds, monkeypatch)
    for i, final in enumerate((True, False)):
        stored.append(tracker.observe("ann", e[i], m[i]).id)  # this writer has seen the user
        sent = counts["message"]
        with pytest.raises(StoreError, match="refused a write"), tracker.store.writing([user]) as w:
            w.insert_columns({name: [value] for name, value in row.items()}, final=final)
        assert counts["message"] == sent + 1  # the failure was the message's
        assert sorted(tracker.history("ann").ids) == stored
    # after a failure the writer checks the log again (its pipeline), then writes;
    # the next observe is one message again
    pipelines, sent = counts["pipeline"], counts["message"]
    stored.append(tracker.observe("ann", e[3], m[3]).id)
    assert counts["pipeline"] > pipelines and counts["message"] == sent
    stored.append(tracker.observe("ann", e[2], m[2]).id)
    assert counts["message"] == sent + 1
    assert sorted(tracker.history("ann").ids) == stored


def test_a_one_message_write_refuses_a_stale_decision_and_decides_again(
    make_tracker, postgres_url
) -> None:
    world = World(dim=16, n_adls=2, seed=8)
    first = make_tracker(postgres_url, world=world)
    second = make_tracker(postgres_url, seed=False)
    e, m = world.performances("adl_00", 8)
    labels = ["adl_00"] * 8
    first.observe_many("ann", e[:5], m[:5], labels=labels[:5])
    first.observe("ann", e[5], m[5], label="adl_00")  # steady: the next one is one message
    second.observe("ann", e[6], m[6], label="adl_00")  # behind the first's back
    made = first.observe("ann", e[7], m[7], label="adl_00")
    # the first's message inserted nothing (its user's newest id had moved), and the
    # observation was decided again on the log as it is: 7 members before it
    assert made.n_k == 7
    assert len(first.history("ann")) == 8
    second.store.delete_user("ann")
    # gone under the first's lock: nothing inserted, and (users registering on first
    # use) the observation is the first of a new "ann", as on SQLite
    again = first.observe("ann", e[0], m[0])
    assert list(first.history("ann").ids) == [again.id]


def test_an_observe_whose_connection_the_server_closed_is_refused_then_written(
    make_tracker, postgres_admin, postgres_url
) -> None:
    world = World(dim=16, n_adls=2, seed=8)
    tracker = make_tracker(postgres_url, world=world)
    e, m = world.performances("adl_00", 4)
    stored = [tracker.observe("ann", e[i], m[i]).id for i in range(2)]  # the next: one message
    pid = tracker.store._writer.driver_connection.info.backend_pid
    with postgres_admin.connect() as connection:
        connection.exec_driver_sql(f"SELECT pg_terminate_backend({pid})")
    with pytest.raises(StoreError, match="refused a write"):
        tracker.observe("ann", e[2], m[2])
    stored.append(tracker.observe("ann", e[3], m[3]).id)  # on a new connection
    assert list(tracker.history("ann").ids) == stored


def test_nothing_may_follow_a_final_insert(make_tracker, postgres_url) -> None:
    world = World(dim=16, n_adls=2, seed=8)
    tracker = make_tracker(postgres_url, world=world)
    e, m = world.performances("adl_00", 1)
    made = tracker.observe("ann", e[0], m[0])
    stored = tracker.store.rows([made.id])
    row = {name: list(values) for name, values in stored.items() if name != "id"}
    row.update(embedding=[encode(e[0])], motion=[encode(m[0])])
    user = tracker.store.user_id("ann")
    refused = pytest.raises(RuntimeError, match="after a final insert")
    with refused, tracker.store.writing([user]) as writer:
        writer.insert_columns(row, final=True)
        writer.put_stats([stats_row(user)])  # would run outside the committed transaction
    # the final insert is committed, as documented: an error after it cannot undo it
    assert len(tracker.history("ann")) == 2
    assert tracker.store.class_stats(user) == {}


#: A password the server never checks (the test server trusts its clients):
#: carried in the URL, it must reach no message and no error's value.
PASSWORD = "s3cret-pw"


def _tamper(url: str, *statements: Any) -> dict[str, Any]:
    """Run ``statements`` on the database at ``url`` behind the store's back; the dump after."""
    engine = sa.create_engine(_url(url))
    with engine.begin() as connection:
        for statement in statements:
            if isinstance(statement, str):
                connection.exec_driver_sql(statement)
            else:
                connection.execute(statement)
    dump = _dump(engine)
    engine.dispose()
    return dump


def _dump_of(url: str) -> dict[str, Any]:
    engine = sa.create_engine(_url(url))
    dump = _dump(engine)
    engine.dispose()
    return dump


def test_a_password_reaches_no_message_and_no_errors_value(postgres_url) -> None:
    # was: a newer schema's SchemaError printed the URL with its password, and a
    # closed store's StoreError kept it as its value
    url = sa.engine.make_url(postgres_url).set(password=PASSWORD)
    url = url.render_as_string(hide_password=False)
    store = Store(url)
    assert PASSWORD not in repr(store)
    store.close()
    caught = []
    for call in (store.count, store.users, lambda: Tracker(store)):
        with pytest.raises(StoreError, match="closed") as closed:
            call()
        caught.append(closed.value)
    with Store(url) as store, store.engine.begin() as connection:
        connection.exec_driver_sql("UPDATE alembic_version SET version_num = '9999'")
    with pytest.raises(SchemaError, match="'9999'") as newer:
        Store(url)
    caught.append(newer.value)
    for error in caught:
        assert PASSWORD not in str(error) and PASSWORD not in repr(error.value), error
        assert "***" in str(error) or "***" in repr(error.value), error


def test_an_unreachable_or_unparsable_server_is_refused_in_one_line_without_its_password() -> None:
    # was: the driver's hint on a second line ("Is the server running ...?"), and a
    # raw ValueError from SQLAlchemy's URL parser
    with pytest.raises(StoreError, match="Cannot open the store") as refused:
        Store(f"postgresql://ann:{PASSWORD}@127.0.0.1:1/adl")  # nothing listens on port 1
    message = str(refused.value)
    assert len(message.splitlines()) == 1, message
    assert PASSWORD not in message and PASSWORD not in refused.value.value
    assert "ann:***@127.0.0.1:1" in message
    with pytest.raises(ParameterError, match="not a PostgreSQL URL that can be parsed") as bad:
        Store(f"postgresql://ann:{PASSWORD}@db.example:port/adl")
    assert PASSWORD not in str(bad.value) and PASSWORD not in repr(bad.value.value)


@pytest.mark.parametrize(
    "url",
    [
        # was: parsed as password "se", host "cret@127.0.0.1", shown "ann:***@cret@..."
        f"postgresql://ann:se@{PASSWORD}@127.0.0.1:1/adl",
        # was: render_as_string hides the password, not a password in the query
        f"postgresql://ann@127.0.0.1:1/adl?password={PASSWORD}",
        # was: the whole URL in the message and the value
        f"postgresql://ann:{PASSWORD}@127.0.0.1:1/adl\x00",
    ],
    ids=["at-in-password", "password-in-query", "nul"],
)
def test_no_form_of_a_server_url_shows_its_password(url) -> None:
    with pytest.raises((StoreError, ParameterError)) as refused:
        Store(url)
    shown = str(refused.value) + repr(refused.value.value)
    assert PASSWORD not in shown, shown
    assert len(str(refused.value).splitlines()) == 1


def test_an_emptied_revision_table_is_refused_untouched(durable_url) -> None:
    # was: the migrations ran again, a write that failed on "table adlstate_meta
    # already exists"
    Store(durable_url).close()
    before = _tamper(durable_url, "DELETE FROM alembic_version")
    with pytest.raises(SchemaError, match=r"no schema revision .*alembic_version table is empty"):
        Store(durable_url)
    assert _dump_of(durable_url) == before


@pytest.mark.parametrize("table", ["observations", "class_stats", "seed_calibration"])
def test_a_store_without_one_of_its_tables_is_refused_untouched(durable_url, table) -> None:
    # was: it opened, and the first read of the table (verify's, history's) raised
    # the driver's OperationalError
    Store(durable_url).close()
    before = _tamper(durable_url, f"DROP TABLE {table}")
    with pytest.raises(SchemaError, match=rf"lacks its tables \['{table}'\]"):
        Store(durable_url)
    assert _dump_of(durable_url) == before


def test_verify_of_a_table_dropped_while_open_is_a_store_error(make_tracker, durable_url) -> None:
    # was: sqlalchemy's OperationalError, its SQL on the lines after
    tracker = make_tracker(durable_url)
    fill(tracker, n=8)
    tracker.flush()
    _tamper(durable_url, "DROP TABLE observations")
    with pytest.raises(StoreError, match="could not be read") as caught:
        verify(tracker.store)
    assert len(str(caught.value).splitlines()) == 1


#: Rows changed behind the store's back, what the error names, and whether both
#: backends can hold the change (text in a number column, or a fraction in an
#: integer one, only SQLite stores as given).
TAMPERED_ROWS = [
    ("state = 99", "'state' of row {id} is int 99", True),
    ("state = -1", "'state' of row {id} is int -1", True),  # was: read as atypical
    ("state = 'dancing'", "'state' of row {id} is str 'dancing'", False),
    ("ts = 'yesterday'", "'ts' of row {id} is str 'yesterday'", False),
    ("ts = 1e300", r"'ts' of row {id} is float 1e\+300", True),
    ("ts = -5", "'ts' of row {id} is float -5.0", True),
    ("d_min = 'far'", "'d_min' of row {id} is str 'far'", False),
    ("n_k = 2.5", "'n_k' of row {id} is float 2.5", False),
]


@pytest.mark.parametrize(
    ("change", "names", "both"), TAMPERED_ROWS, ids=[t[0] for t in TAMPERED_ROWS]
)
def test_a_row_changed_outside_adlstate_is_refused_when_read(
    make_tracker, durable_url, change, names, both
) -> None:
    # was: IndexError (a state of 99), TypeError or ValueError (text where a number is
    # stored) from history and state_counts, and a state of -1 read as atypical
    if not both and "://" in durable_url:
        pytest.skip("PostgreSQL's column types refuse or convert the value itself")
    tracker = make_tracker(durable_url)
    made = fill(tracker, n=6)
    target = made[2].id  # ann's
    before = _tamper(durable_url, f"UPDATE observations SET {change} WHERE id = {target}")
    user = tracker.store.user_id("ann")
    reads = [
        lambda: tracker.history("ann"),
        lambda: tracker.store.log(user),
        lambda: tracker.store.rows([target]),
    ]
    if change.startswith("state"):
        reads.append(tracker.store.state_counts)
    for read in reads:
        with pytest.raises(CorruptDataError, match=names.format(id=target)) as caught:
            read()
        assert "changed outside adlstate" in str(caught.value)
        assert caught.value.value[:2] == (change.split()[0], target)
        assert isinstance(caught.value, StoreError) and isinstance(caught.value, ValueError)
    assert _dump_of(durable_url) == before


def _observe_after_reopening(url: str, embedding: np.ndarray, motion: np.ndarray) -> None:
    """Reopen the store at ``url`` and observe ann once: reads the seed and ann's classes."""
    reopened = Tracker(url)
    try:
        reopened.observe("ann", embedding, motion)
    finally:
        reopened.close()


@pytest.mark.parametrize("table", ["seed_embeddings", "observations"])
def test_a_stored_vector_that_is_not_finite_is_refused_and_nothing_is_written(
    make_tracker, durable_url, table
) -> None:
    # was: a NaN seed row opened, and the next observe stored NaN d_min and d_k;
    # a NaN member of a class gave NaN class statistics
    world = World(dim=16, n_adls=4, seed=5)
    tracker = make_tracker(durable_url, world=world)
    e, m = world.performances("adl_00", 9)
    # a class of the user's own, whose members its statistics are made of
    made = tracker.observe_many("ann", e[:8], m[:8], labels=["adl_00"] * 4 + [None] * 4)
    tracker.close()
    nan = encode(np.full(16, np.nan))
    if table == "seed_embeddings":
        change = sa.update(seed_embeddings).where(seed_embeddings.c.position == 3)
        names = "'embedding' of seed 1 position 3 holds nan"
    else:
        change = sa.update(observations).where(observations.c.id == made[2].id)
        names = f"'embedding' of row {made[2].id} holds nan"
    before = _tamper(durable_url, change.values(embedding=nan))
    with pytest.raises(CorruptDataError, match=names):
        _observe_after_reopening(durable_url, e[8], m[8])
    assert _dump_of(durable_url) == before


@pytest.mark.parametrize(
    ("change", "named"),
    [
        ({"centroid": encode_float64(np.full(16, np.nan))}, "centroid of the snapshot"),
        ({"mean_distance": math.inf}, "'mean_distance' of the snapshot"),
        ({"variance": -1.0}, "'variance' of the snapshot"),
        ({"n": 0}, "'n' of the snapshot"),
    ],
    ids=["centroid-nan", "mean-distance-inf", "variance-negative", "n-0"],
)
def test_a_class_snapshot_adlstate_never_writes_is_refused_and_nothing_is_written(
    make_tracker, durable_url, change, named
) -> None:
    # was: a NaN centroid and an infinite D_k opened, and observe stored a "seen"
    # with d_min nan and d_k inf
    world = World(dim=16, n_adls=4, seed=5)
    tracker = make_tracker(durable_url, world=world)
    e, m = world.performances("adl_00", 9)
    tracker.observe_many("ann", e[:8], m[:8], labels=["adl_00"] * 8)
    tracker.close()  # writes the class's snapshot
    before = _tamper(durable_url, sa.update(class_stats).values(**change))
    with pytest.raises(CorruptDataError, match=named):
        _observe_after_reopening(durable_url, e[8], m[8])
    assert _dump_of(durable_url) == before


def test_stored_calibration_scores_that_are_not_finite_are_refused(
    make_tracker, durable_url
) -> None:
    # was: read as they were, into the thresholds of every decision
    world = World(dim=16, n_adls=4, seed=5)
    make_tracker(durable_url, world=world).close()
    before = _tamper(
        durable_url, sa.update(seed_calibration).values(scores=encode_float64(np.full(9, np.nan)))
    )
    with pytest.raises(CorruptDataError, match=r"scores of seed 1 .* holds nan at index 0"):
        Tracker(durable_url).close()
    assert _dump_of(durable_url) == before
