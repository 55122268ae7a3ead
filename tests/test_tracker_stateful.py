"""A stateful test of the Tracker against a plain model of what it should hold.

The model is a dict: user -> the observations given for them, in order
(embedding and motion as float32, timestamp, label). A twin tracker over an
in-memory store gets the same observations and nothing else: reopening,
rebuilding the snapshots, or moving a user out and back in through an
export must never change a decision, so every decision of the tracker
under test must equal the twin's. Hostile calls must raise the error
their bad value calls for, naming it, and change nothing. Runs on a SQLite file and on PostgreSQL.
"""

from __future__ import annotations

import re
import shutil
import tempfile
import uuid
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest
import sqlalchemy as sa
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from hypothesis.stateful import (
    RuleBasedStateMachine,
    initialize,
    invariant,
    rule,
    run_state_machine_as_test,
)

from adlstate import (
    NonFiniteError,
    ParameterError,
    ShapeError,
    Tracker,
    UnknownUserError,
)
from adlstate.simulate import World
from adlstate.store.integrity import rebuild, verify

DIM = 8
LABELS, EMBEDDINGS, MOTIONS = World(dim=DIM, n_adls=3, seed=3).seed_set(per_class=20)
USERS = ("ann", "bob", "cy")

#: One performance: a seed row, a noise seed, a scale (3: unusual, 8: new),
#: whether it is still (non-ADL), and a label given with it, if any.
performance = st.tuples(
    st.integers(0, len(LABELS) - 1),
    st.integers(0, 2**16),
    st.sampled_from([0.3, 1.0, 3.0, 8.0]),
    st.booleans(),
    st.sampled_from([None, None, None, "adl_00", "adl_01", "own"]),
)
timestamps = st.floats(0, 4e9, allow_nan=False)


def _make(item: tuple[int, int, float, bool, str | None]) -> tuple[np.ndarray, np.ndarray]:
    row, noise, scale, still, _ = item
    rng = np.random.default_rng(noise)
    embedding = EMBEDDINGS[row] + rng.normal(size=DIM) * 0.3 * scale
    motion = MOTIONS[row] * (0.001 if still else 1.0)
    return embedding, motion


def _decision(observation) -> tuple[object, ...]:
    return (
        observation.state,
        observation.label,
        observation.entered,
        observation.score,
        observation.n_k,
        observation.t_unseen,
        observation.personal,
    )


class TrackerMachine(RuleBasedStateMachine):
    """Each run gets a fresh store: a SQLite file, or a PostgreSQL schema of
    the server behind ``admin`` (an engine the test sets)."""

    admin: sa.Engine | None = None
    #: The Tracker options of the tracker under test and its twin.
    options: ClassVar[dict[str, Any]] = {}

    def __init__(self) -> None:
        super().__init__()
        self.folder = Path(tempfile.mkdtemp(prefix="adlstate-stateful-"))
        self.schema: str | None = None
        if self.admin is None:
            self.url = str(self.folder / "store.db")
        else:
            self.schema = f"s_{uuid.uuid4().hex[:12]}"
            with self.admin.connect() as connection:
                connection.exec_driver_sql(f'CREATE SCHEMA "{self.schema}"')
            base = self.admin.url.render_as_string(hide_password=False)
            separator = "&" if "?" in base else "?"
            self.url = f"{base}{separator}options=-csearch_path%3D{self.schema}"
        self.model: dict[str, list[tuple[bytes, bytes, float, str | None]]] = {}
        self.tracker: Tracker | None = None
        self.twin: Tracker | None = None

    @initialize()
    def seed(self) -> None:
        self.tracker = Tracker(self.url, **self.options)
        self.tracker.seed(LABELS, EMBEDDINGS, MOTIONS)
        self.twin = Tracker(":memory:", **self.options)
        self.twin.seed(LABELS, EMBEDDINGS, MOTIONS)

    def _record(self, user: str, embedding, motion, when: float, label) -> None:
        self.model.setdefault(user, []).append(
            (
                np.asarray(embedding, "<f4").tobytes(),
                np.asarray(motion, "<f4").tobytes(),
                when,
                label,
            )
        )

    @rule(user=st.sampled_from(USERS), item=performance, when=timestamps)
    def observe(self, user, item, when) -> None:
        embedding, motion = _make(item)
        made = self.tracker.observe(
            user, embedding, motion, timestamp=when, label=item[4], new_activity=True
        )
        expected = self.twin.observe(
            user, embedding, motion, timestamp=when, label=item[4], new_activity=True
        )
        assert _decision(made) == _decision(expected)
        self._record(user, embedding, motion, when, item[4])

    @rule(
        batch=st.lists(
            st.tuples(st.sampled_from(USERS), performance, timestamps), min_size=1, max_size=6
        ),
        one_user=st.booleans(),
    )
    def observe_many(self, batch, one_user) -> None:
        names = [batch[0][0]] * len(batch) if one_user else [b[0] for b in batch]
        made_rows = [_make(b[1]) for b in batch]
        embeddings = np.stack([e for e, _ in made_rows])
        motions = np.stack([m for _, m in made_rows])
        whens = [b[2] for b in batch]
        labels = [b[1][4] for b in batch]
        user = names[0] if one_user else names
        made = self.tracker.observe_many(
            user, embeddings, motions, timestamps=whens, labels=labels, new_activity=True
        )
        expected = self.twin.observe_many(
            user, embeddings, motions, timestamps=whens, labels=labels, new_activity=True
        )
        assert [_decision(o) for o in made] == [_decision(o) for o in expected]
        for name, e, m, when, label in zip(names, embeddings, motions, whens, labels, strict=True):
            self._record(name, e, m, when, label)

    @rule(
        user=st.sampled_from(USERS),
        hostile=st.sampled_from(
            [
                ({"timestamp": 1e12}, ParameterError, "'timestamp'"),
                ({"timestamp": -1.0}, ParameterError, "'timestamp'"),
                ({"timestamp": float("nan")}, ParameterError, "'timestamp'"),
                ({"label": ""}, ParameterError, "'label' parameter must not be empty"),
                ({"label": "a\x00"}, ParameterError, "'label' parameter must hold no control"),
                ({"label": "\ud800"}, ParameterError, "'label' parameter must be valid UTF-8"),
                ({"label": "x" * 201}, ParameterError, "'label' parameter must have at most 200"),
                ({"user": ""}, ParameterError, "'user' parameter must not be empty"),
                ({"user": "n\x00"}, ParameterError, "'user' parameter must hold no control"),
                ({"embedding": np.full(DIM, 1e39)}, NonFiniteError, "overflow float32"),
                ({"embedding": np.ones(DIM) * 1j}, ShapeError, "real numeric array"),
                ({"embedding": 1.0}, ShapeError, "must be a 1-d array"),
                ({"motion": -np.ones(19)}, ParameterError, "cannot be negative"),
            ]
        ),
        item=performance,
    )
    def hostile_observe(self, user, hostile, item) -> None:
        embedding, motion = _make(item)
        given, error, says = hostile
        arguments = {"user": user, "embedding": embedding, "motion": motion, **given}
        with pytest.raises(error, match=re.escape(says)):
            self.tracker.observe(
                arguments.pop("user"),
                arguments.pop("embedding"),
                arguments.pop("motion"),
                **arguments,
            )

    @rule()
    def reopen(self) -> None:
        self.tracker.close()
        self.tracker = Tracker(self.url, **self.options)

    @rule()
    def rebuild_snapshots(self) -> None:
        self.tracker.flush()
        assert verify(self.tracker.store) == []
        rebuild(self.tracker.store)
        assert verify(self.tracker.store) == []

    @rule(user=st.sampled_from(USERS))
    def delete_user(self, user) -> None:
        if user not in self.model:
            with pytest.raises(UnknownUserError) as caught:
                self.tracker.delete_user(user)
            assert caught.value.value == user
            return
        assert self.tracker.delete_user(user) == len(self.model.pop(user))
        self.twin.delete_user(user)

    @rule(user=st.sampled_from(USERS))
    def export_and_import(self, user) -> None:
        if user not in self.model:
            return
        path = self.folder / f"{user}.jsonl"
        assert self.tracker.store.export_user(user, path) == len(self.model[user])
        self.tracker.delete_user(user)
        assert self.tracker.store.import_user(path) == (user, len(self.model[user]))

    @invariant()
    def holds_what_was_given(self) -> None:
        if self.tracker is None:
            return
        store = self.tracker.store
        assert sorted(self.tracker.users) == sorted(self.model)
        for user, given in self.model.items():
            # oldest first: by timestamp, then in the order they were given
            order = sorted(range(len(given)), key=lambda i: (given[i][2], i))
            log = store.history(store.user_id(user))
            stored = [
                (embedding.tobytes(), motion.tobytes(), ts, given_label)
                for embedding, motion, ts, given_label in zip(
                    log["embedding"], log["motion"], log["ts"], log["given_label"], strict=True
                )
            ]
            assert stored == [given[i] for i in order]
            assert len(self.tracker.history(user)) == len(given)

    def teardown(self) -> None:
        for tracker in (self.tracker, self.twin):
            if tracker is not None:
                tracker.close()
        shutil.rmtree(self.folder, ignore_errors=True)
        if self.schema is not None and self.admin is not None:
            with self.admin.connect() as connection:
                connection.exec_driver_sql(f'DROP SCHEMA "{self.schema}" CASCADE')


SETTINGS = settings(
    max_examples=25,
    stateful_step_count=20,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)


class SQLiteTrackerMachine(TrackerMachine):
    admin = None


def test_tracker_matches_its_model_on_sqlite() -> None:
    run_state_machine_as_test(SQLiteTrackerMachine, settings=SETTINGS)


def test_tracker_matches_its_model_on_postgres(postgres_admin) -> None:
    # postgres_admin skips, saying why, when no server answers
    machine = type("PostgresTrackerMachine", (TrackerMachine,), {"admin": postgres_admin})
    # fewer runs: each step is a round trip to the server
    run_state_machine_as_test(machine, settings=settings(SETTINGS, max_examples=10))


def test_a_tracker_with_a_habit_window_matches_its_model_on_sqlite() -> None:
    # a window of personal_min: exports, imports, reopening and snapshot rebuilds
    # change no windowed decision either (tests/test_tracker.py rolls one over a reopen)
    machine = type("WindowedTrackerMachine", (TrackerMachine,), {"options": {"habit_window": 5}})
    run_state_machine_as_test(machine, settings=SETTINGS)
