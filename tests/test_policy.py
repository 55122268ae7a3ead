"""adlstate.policy: the tracker's parameters, checked once."""

from __future__ import annotations

import inspect

import pytest

from adlstate import ParameterError, State, Tracker
from adlstate.policy import (
    NEW_CLASS_MIN,
    PERSONAL_MIN_LEAST,
    PERSONAL_MIN_NAMED,
    PERSONAL_MIN_UNNAMED,
    Policy,
)

GOOD = {
    "alpha_unseen": 0.05,
    "alpha_atypical": 0.05,
    "personal_min": None,
    "own_calibration_min": 20,
    "calibration_window": 200,
    "update_on": ("seen",),
    "adapt": True,
    "calibration": "auto",
    "habit_window": None,
}


def test_the_defaults_are_the_trackers() -> None:
    defaults = {
        name: parameter.default
        for name, parameter in inspect.signature(Tracker).parameters.items()
        if name in GOOD
    }
    assert defaults == GOOD
    # a personal_min of None is left to the seed: 5 until one is loaded
    assert Policy.checked(**GOOD) == Policy(personal_min_from_seed=True)


def test_a_personal_min_left_to_the_seed_follows_whether_it_names_its_subjects() -> None:
    left = Policy.checked(**GOOD)
    assert left.personal_min == PERSONAL_MIN_UNNAMED
    assert left.for_seed(named=True).personal_min == PERSONAL_MIN_NAMED == 2
    assert left.for_seed(named=False).personal_min == PERSONAL_MIN_UNNAMED == 5
    given = Policy.checked(**dict(GOOD, personal_min=7))
    assert given.for_seed(named=True) is given and given.personal_min == 7
    # a window must hold a class at activation, whichever the seed gives
    with pytest.raises(ParameterError, match=r"habit_window.*>= 5.*got 4"):
        Policy.checked(**dict(GOOD, habit_window=4))


@pytest.mark.parametrize(
    ("name", "bad", "match"),
    [
        ("alpha_unseen", 1.5, "alpha_unseen"),
        ("alpha_atypical", -0.1, "alpha_atypical"),
        ("alpha_unseen", 0.6, "sum to less than 1"),
        ("personal_min", PERSONAL_MIN_LEAST - 1, "personal_min"),
        ("own_calibration_min", 0, "own_calibration_min"),
        ("calibration_window", 2.5, "calibration_window"),
        ("update_on", "seen", "update_on"),
        ("update_on", ("seen", "non_adl"), "update_on"),
        ("calibration", "median", "calibration"),
        ("habit_window", 4, r"habit_window.*>= 5.*got 4"),  # below personal_min
        ("habit_window", 1025, r"habit_window.*<= 1024.*got 1025"),
        ("habit_window", 50.0, "habit_window"),
        ("habit_window", True, "habit_window"),
    ],
)
def test_a_bad_parameter_is_named_with_its_value(name, bad, match) -> None:
    options = dict(GOOD, **{name: bad})
    if match == "sum to less than 1":
        options["alpha_atypical"] = 0.5
    with pytest.raises(ParameterError, match=match):
        Policy.checked(**options)
    with pytest.raises(ParameterError, match=match):
        Tracker(**options)


def test_class_min_is_personal_min_for_a_seed_class_and_three_for_a_new_one() -> None:
    policy = Policy.checked(**dict(GOOD, personal_min=7, update_on=("seen", "atypical")))
    assert (policy.class_min(True), policy.class_min(False)) == (7, NEW_CLASS_MIN)
    assert policy.update_on == frozenset({State.SEEN, State.ATYPICAL})


def test_a_habit_window_from_personal_min_to_1024() -> None:
    assert Policy.checked(**dict(GOOD, personal_min=7, habit_window=7)).habit_window == 7
    assert Policy.checked(**dict(GOOD, habit_window=1024)).habit_window == 1024
    with pytest.raises(ParameterError, match="got 6"):
        Policy.checked(**dict(GOOD, personal_min=7, habit_window=6))
