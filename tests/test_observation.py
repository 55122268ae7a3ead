"""adlstate.observation: the one mapping of a stored row to an Observation, and batches."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from adlstate import Observation, ParameterError, State
from adlstate.observation import DECISION_COLUMNS
from adlstate.simulate import World
from adlstate.store.schema import observations

WORLD = World(dim=6, n_adls=2, seed=3)


@pytest.fixture
def tracker(make_tracker, tmp_path):
    return make_tracker(tmp_path / "o.db", world=WORLD)


def test_every_decision_column_and_field_is_a_stored_column() -> None:
    stored = set(observations.columns.keys())
    assert set(DECISION_COLUMNS) <= stored
    renamed = {"user": "user_id", "timestamp": "ts"}
    fields = {renamed.get(f.name, f.name) for f in dataclasses.fields(Observation)}
    assert fields <= stored


def test_what_observe_returns_is_what_history_reads_back(tracker) -> None:
    e, m = WORLD.performances("adl_00", 6)
    still_e, still_m = WORLD.stillness(1)
    made = [tracker.observe("ann", e[i], m[i], timestamp=1e9 + i) for i in range(6)]
    made.append(tracker.observe("ann", still_e[0], still_m[0], timestamp=2e9))
    batch = tracker.observe_many("ann", e, m, timestamps=[3e9 + i for i in range(6)])
    history = tracker.history("ann")
    assert list(history) == [*made, *batch]
    assert made[-1].state is State.NON_ADL and made[-1].score is None
    assert history.states.tolist() == [o.state.value for o in history]


def test_a_batch_indexes_like_a_sequence(tracker) -> None:
    e, m = WORLD.performances("adl_01", 4)
    batch = tracker.observe_many("bob", e, m)
    assert batch[-1] == batch[3] and batch[1:3] == [batch[1], batch[2]]
    with pytest.raises(IndexError, match="index 4 is out of range for 4"):
        batch[4]
    with pytest.raises(IndexError, match="index -5 is out of range for 4"):
        batch[-5]
    assert batch[np.int64(2)] == batch[2]
    for index in (None, 1.0, True, np.nan, "0"):  # a list's rules: not a bool, not a float
        with pytest.raises(TypeError, match="indices must be int or slice"):
            batch[index]
    assert batch.ids.tolist() == [o.id for o in batch]
    assert batch.column("score").tolist() == [o.score for o in batch]
    with pytest.raises(ParameterError, match="Unknown numeric column 'label'"):
        batch.column("label")


def test_explain_says_which_number_split_a_far_performance(tracker) -> None:
    e, m = WORLD.performances("adl_00", 1)
    made = tracker.observe("ann", e[0], m[0])
    off = dataclasses.replace(made, state=State.UNSEEN, off_span=3.0, t_shape=2.0)
    assert "b = 3 against 2: off the ADL's own directions" in off.explain()
    along = dataclasses.replace(made, state=State.ATYPICAL, off_span=1.0, t_shape=2.0)
    assert "b = 1 against 2: along the ADL's own directions" in along.explain()
    # a class without a usable shape: b was not read, and the explanation must not
    # say "along" of an unseen performance
    shapeless = dataclasses.replace(made, state=State.UNSEEN, off_span=0.5, t_shape=np.inf)
    assert "the population's range decided" in shapeless.explain()
    assert "b =" not in shapeless.explain()
    alone = dataclasses.replace(made, state=State.UNSEEN, off_span=np.inf, t_shape=-np.inf)
    assert "an ADL of this user alone" in alone.explain()
    assert "population's range" not in alone.explain() and "b =" not in alone.explain()
    assert "b =" not in made.explain()  # b is stored only beyond t_unseen
    # the lean: named where it can tell, and where it decided for a shapeless class
    blend = dataclasses.replace(off, lean=0.9, t_lean=0.7)
    assert "lean 0.9 against 0.7: towards another known ADL" in blend.explain()
    unusual = dataclasses.replace(along, lean=0.2, t_lean=0.7)
    assert "lean 0.2 against 0.7: towards no other known ADL" in unusual.explain()
    leaning = dataclasses.replace(shapeless, lean=0.9, t_lean=0.7)
    assert "towards another known ADL" in leaning.explain()
    assert "the population's range decided" not in leaning.explain()
    # a shapeless class's lean that did not decide is named, and the range decided
    level = dataclasses.replace(shapeless, state=State.ATYPICAL, lean=0.2, t_lean=0.7)
    assert "lean 0.2 against 0.7: towards no other" in level.explain()
    assert level.explain().endswith("so the population's range decided")
    assert "lean" not in dataclasses.replace(off, lean=0.9, t_lean=np.inf).explain()
    assert "lean" not in made.explain()
