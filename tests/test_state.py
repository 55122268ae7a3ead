"""adlstate.state: the four decisions and their storage codes, written once."""

from __future__ import annotations

import pytest

from adlstate import State, Store, Tracker
from adlstate.simulate import World
from adlstate.state import STATES, code_of


def test_codes_are_the_enum_order_and_round_trip() -> None:
    assert [code_of(state) for state in STATES] == [0, 1, 2, 3]
    assert STATES[code_of("non_adl")] is State.NON_ADL
    assert [STATES[code_of(state.value)] for state in State] == list(State)
    with pytest.raises(ValueError, match="bogus"):
        code_of("bogus")


def test_state_counts_agree_with_each_users_history(tmp_path) -> None:
    world = World(dim=8, n_adls=3, seed=2)
    path = tmp_path / "counts.db"
    with Tracker(path) as tracker:
        tracker.seed(*world.seed_set(per_class=20))
        for name, label in (("ann", "adl_00"), ("bob", "adl_01")):
            e, m = world.performances(label, 10)
            tracker.observe_many(name, e, m)
        still_e, still_m = world.stillness(3)
        tracker.observe_many("ann", still_e, still_m)
        tracker.register("cid")  # no observations: every count 0
        histories = {name: tracker.history(name).states.tolist() for name in tracker.users}
    with Store(path) as store:
        counts = store.state_counts()
    assert set(counts) == {"ann", "bob", "cid"}
    for name, found in counts.items():
        assert list(found) == list(STATES)
        assert found == {state: histories[name].count(state.value) for state in STATES}
    assert counts["ann"][State.NON_ADL] >= 3 and sum(counts["cid"].values()) == 0
