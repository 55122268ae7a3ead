"""The decision rule: its pure functions, and its guarantee over random worlds.

The worlds here are drawn by this file, not by ``adlstate.simulate``:
isotropic, anisotropic (variances decaying as j^-1.5) and low-rank classes,
users with an offset and a tighter spread, enrolling 0, 1, 2 or 5 trials.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from adlstate import State, Tracker
from adlstate.decision import joint_scale, state_codes, unlike_known
from adlstate.simulate import SHAPES, covariance_root

NON_ADL, SEEN, UNSEEN, ATYPICAL = 0, 1, 2, 3


@pytest.mark.parametrize("correlation", [0.0, 0.5, 0.95])
def test_joint_scale_makes_the_pair_of_tests_one_at_alpha(correlation) -> None:
    rng = np.random.default_rng(5)
    m, alpha = 999, 0.05
    common = rng.standard_normal(m)
    ratios = np.exp(correlation * common + math.sqrt(1 - correlation**2) * rng.standard_normal(m))
    reaches = np.exp(common)
    order = np.argsort(ratios, kind="stable")
    ratios, reaches = ratios[order], reaches[order]
    t_unseen = float(ratios[math.ceil((1 - alpha) * (m + 1)) - 1])
    t_population = float(np.sort(reaches)[math.ceil((1 - alpha) * (m + 1)) - 1])
    scale = joint_scale(ratios, reaches, t_unseen, t_population, alpha)
    both = (ratios > scale * t_unseen) & (reaches > scale * t_population)
    assert scale <= 1.0
    # the conformal level on the draws themselves, and no lower than needed
    assert both.mean() <= alpha
    assert both.mean() >= alpha - 2 / (m + 1)
    assert joint_scale(ratios, reaches, math.inf, t_population, alpha) == 1.0


@given(
    st.lists(
        st.tuples(st.floats(0, 5), st.floats(0, 5), st.floats(0, 5), st.booleans(), st.booleans()),
        min_size=1,
        max_size=30,
    )
)
def test_batch_and_single_decisions_agree_and_follow_the_rule(rows) -> None:
    ratio, t_u, t_a, unlike, high = (np.array(c) for c in zip(*rows, strict=True))
    batch = state_codes(ratio, t_u, t_a, unlike, high)
    for i, (r, tu, ta, u, h) in enumerate(rows):
        single = state_codes(r, tu, ta, u, h)
        assert single == batch[i]
        if r > tu and u:
            assert single == (NON_ADL if h else UNSEEN)
        elif r > ta or h:
            assert single == ATYPICAL
        else:
            assert single == SEEN


def test_unlike_known_uses_the_population_range_only_for_shapeless_classes() -> None:
    assert unlike_known(3.0, 2.0, False, 0.0, 1.0)
    assert not unlike_known(1.0, 2.0, False, 9.0, 1.0)  # far, but along the class: atypical
    assert unlike_known(1.0, 2.0, True, 9.0, 1.0)  # no shape to tell by: the range decides
    assert not unlike_known(1.0, 2.0, True, 0.5, 1.0)


@given(
    st.floats(0, 5),
    st.floats(0, 5),
    st.booleans(),
    st.floats(0, 5),
    st.floats(0, 5),
    st.floats(-1, 1),
    st.floats(-1, 1) | st.just(math.inf),
)
def test_a_lean_beyond_its_split_is_unlike_whatever_the_other_numbers(
    off_span, t_shape, shapeless, reach, t_population, lean, t_lean
) -> None:
    without = unlike_known(off_span, t_shape, shapeless, reach, t_population)
    found = unlike_known(off_span, t_shape, shapeless, reach, t_population, lean, t_lean)
    # the lean only adds performances unlike the ADL, those beyond its split
    assert found == (without or lean > t_lean)
    batch = unlike_known(
        np.array([off_span]),
        t_shape,
        np.array([shapeless]),
        np.array([reach]),
        t_population,
        np.array([lean]),
        t_lean,
    )
    assert batch[0] == found


FAMILIES = SHAPES


def household(seed: int, family: str, dim: int, k: int, per_class: int, alpha: float):
    """A seeded tracker, its labels, and ``enrol(name, n)``: a new user with a style,
    n trials per ADL enrolled, returning draws of that user's performances."""
    rng = np.random.default_rng(seed)
    shapes = [covariance_root(rng, family, dim, ranks=(2, 5)) for _ in range(k)]
    directions = rng.normal(size=(k, dim))
    centres = directions / np.linalg.norm(directions, axis=1, keepdims=True) * 8 * np.sqrt(dim)

    def draw(j: int, n: int, scale: float = 1.0) -> np.ndarray:
        return rng.normal(size=(n, dim)) @ shapes[j].T * scale

    def motions(n: int) -> np.ndarray:
        return np.exp(rng.normal(np.log(0.4), 0.1, size=(n, 19)))

    labels = [f"adl_{j}" for j in range(k)]
    tracker = Tracker(":memory:", alpha_unseen=alpha, alpha_atypical=alpha)
    tracker.seed(
        [label for label in labels for _ in range(per_class)],
        np.concatenate([centres[j] + draw(j, per_class) for j in range(k)]),
        motions(k * per_class),
    )

    def enrol(name: str, n: int):
        # a user with no enrolment performs like the population; one who enrols has a style
        offset = rng.normal(size=dim)
        offset *= rng.uniform(0.3, 1.2) * np.sqrt(dim) / np.linalg.norm(offset) if n else 0.0
        spread = float(rng.uniform(0.4, 1.0)) if n else 1.0
        user = centres + offset
        for j in range(k):
            if n:
                e = user[j] + draw(j, n, spread)
                tracker.observe_many(name, e, motions(n), labels=[labels[j]] * n)

        def typical(j: int, size: int) -> tuple[np.ndarray, np.ndarray]:
            return user[j] + draw(j, size, spread), motions(size)

        def pushed(j: int, size: int, shift: float) -> tuple[np.ndarray, np.ndarray]:
            g = draw(j, size)
            push = g / np.linalg.norm(g, axis=1, keepdims=True) * shift * np.sqrt(dim) * spread
            return user[j] + draw(j, size, spread) + push, motions(size)

        def new(j: int, size: int, distance: float) -> tuple[np.ndarray, np.ndarray]:
            u = rng.normal(size=(size, dim))
            u *= distance * np.sqrt(dim) / np.linalg.norm(u, axis=1, keepdims=True)
            return user[j] + u + draw(int(rng.integers(k)), size, spread), motions(size)

        return typical, pushed, new

    return tracker, labels, enrol


@settings(max_examples=8, deadline=None)
@given(
    st.integers(0, 2**31),
    st.sampled_from(FAMILIES),
    st.sampled_from([8, 24, 48]),
    st.integers(3, 6),
    st.sampled_from([40, 120]),
    st.sampled_from([0, 1, 2, 5]),
    st.sampled_from([0.05, 0.1]),
)
def test_false_alarms_stay_within_alpha_in_every_world(
    seed, family, dim, k, per_class, enrol, alpha
) -> None:
    """The guarantee of docs/decisions.md, equal alphas, with or without an own class.

    With no enrolment the user performs like the population (no offset);
    with enrolment, with an offset and a tighter spread. Typical
    performances are decided one batch per class, against the space as it
    stood after enrolment, so that each is exchangeable with the
    calibration. The guarantee is marginal over the enrolment trials, so
    twelve users enrol afresh in each world. Performances that share one
    enrolment (a user's class) are not independent: given its trials, a
    class's rate may sit above alpha, and only their mean over enrolments is
    bounded. So the unit is a (user, class) pair, and the bound is alpha, the
    finite-sample term 1/(m + 1), and four standard errors of the mean over
    the world's 12 x k pairs (a binomial sd of the performances where the
    pairs' rates do not vary). Every user shares the world's one seed, and
    the guarantee is marginal over the seed too: given a seed class of m
    members, a class's rate is about Beta-distributed with sd
    sqrt(alpha (1 - alpha) / (m + 2)) (measured on isotropic classes of 40
    in 8 dimensions: conditional rates from 0.3% to 19.7% at alpha 0.05,
    mean 6.0%), so that spread, over the k classes, enters the bound too.
    """
    tracker, labels, make_user = household(seed, family, dim, k, per_class, alpha)
    unseen_rates, atypical_rates = [], []
    for u in range(12):
        typical, _, _ = make_user(f"u{u}", enrol)
        for j in range(len(labels)):
            states = list(tracker.observe_many(f"u{u}", *typical(j, 20)).states)
            unseen_rates.append(states.count("unseen") / len(states))
            atypical_rates.append(states.count("atypical") / len(states))
    smallest = min(
        o.n_calibration for o in tracker.history("u0") if o.n_calibration and o.given_label is None
    )
    total = 20 * len(unseen_rates)
    for rates in (np.array(unseen_rates), np.array(atypical_rates)):
        within = max(
            rates.std(ddof=1) / math.sqrt(rates.size), math.sqrt(alpha * (1 - alpha) / total)
        )
        seed_spread = math.sqrt(alpha * (1 - alpha) / (per_class + 2) / len(labels))
        spread = math.hypot(within, seed_spread)
        assert rates.mean() <= alpha + 1 / (smallest + 1) + 4 * spread


@pytest.mark.parametrize("family", ["anisotropic", "low-rank"])
@pytest.mark.parametrize(
    "enrol", [pytest.param(1, marks=pytest.mark.slow), pytest.param(2, marks=pytest.mark.slow), 5]
)
def test_unusual_performances_are_atypical_and_new_adls_unseen(family, enrol) -> None:
    """Equal alphas, one to five enrolled trials: the split is made by b.

    Pushes of 3 of the user's spreads along the class's own directions, and
    new ADLs 3 population spreads from the user's centre. With one or two
    trials the user's (tighter) spread is unknown and the population's
    stands in, so fewer pushes are flagged at all; those flagged must still
    come out atypical, not unseen.
    """
    right = unseen_pushed = unseen = total = 0
    for seed in range(3):
        tracker, labels, make_user = household(seed, family, 32, 5, 150, 0.05)
        _, pushed, new = make_user("u", enrol)
        for j, label in enumerate(labels):
            made = tracker.observe_many("u", *pushed(j, 10, 3.0))
            right += sum(o.state is State.ATYPICAL and o.label == label for o in made)
            unseen_pushed += list(made.states).count("unseen")
            unseen += list(tracker.observe_many("u", *new(j, 10, 3.0)).states).count("unseen")
            total += 10
    print(
        f"\n{family}, {enrol} enrolled: atypical {right / total:.3f} (unseen "
        f"{unseen_pushed / total:.3f}), new ADLs unseen {unseen / total:.3f}"
    )
    # measured: at 5 trials atypical 0.97 / 0.92, unseen 0.94 / 0.97 (anisotropic /
    # low-rank); at 1 trial atypical 0.59 / 0.42, unseen 0.95 / 0.61
    assert right >= 8 * unseen_pushed
    assert unseen / total >= (0.85 if enrol == 5 else 0.5)
    if enrol == 5:
        assert right / total >= 0.85


def subjects_world(seed: int, dim: int, k: int, subjects: int, trials: int):
    """Classes whose performers differ: each subject (seed or user) has an offset of
    two class spreads, shared by all their trials, and repeats within one spread."""
    rng = np.random.default_rng(seed)
    centres = rng.normal(size=(k, dim)) * 10 * np.sqrt(dim)

    def performer() -> np.ndarray:
        offset = rng.normal(size=(k, dim))
        return centres + offset / np.linalg.norm(offset, axis=1, keepdims=True) * 2 * np.sqrt(dim)

    labels, rows, groups = [], [], []
    for s in range(subjects):
        own = performer()
        for j in range(k):
            rows.append(own[j] + rng.normal(size=(trials, dim)))
            labels += [f"adl_{j}"] * trials
            groups += [s] * trials
    return rng, performer, labels, np.concatenate(rows), groups


@pytest.mark.parametrize("enrol", [1, 2])
def test_within_subject_calibration_keeps_the_guarantee_and_tightens_it(enrol) -> None:
    """A user enrolling one or two trials is judged against how far a seed subject's own
    repetition falls: false alarms within alpha, and far more power than the
    calibration from pairs of different subjects, which carries their offsets."""
    alpha, k, dim = 0.05, 4, 16
    rng, performer, labels, rows, groups = subjects_world(3 + enrol, dim, k, subjects=8, trials=4)
    motions = np.exp(rng.normal(np.log(0.4), 0.1, size=(len(labels), 19)))
    flagged: dict[bool, list[float]] = {True: [], False: []}
    unseen: dict[bool, list[float]] = {True: [], False: []}
    atypical: dict[bool, list[float]] = {True: [], False: []}
    thresholds: dict[bool, float] = {}
    calibrated: dict[bool, int] = {}
    for grouped in (True, False):
        # a few-shot centre of two, however the seed is named (not a class of the user's)
        tracker = Tracker(":memory:", alpha_unseen=alpha, alpha_atypical=alpha, personal_min=5)
        tracker.seed(labels, rows, motions, groups=groups if grouped else None)
        for u in range(30):
            own = performer()
            name = f"u{u}"
            for j in range(k):
                e = own[j] + rng.normal(size=(enrol, dim))
                tracker.observe_many(name, e, motions[:enrol], labels=[f"adl_{j}"] * enrol)
            for j in range(k):
                made = tracker.observe_many(name, own[j] + rng.normal(size=(10, dim)), motions[:10])
                states = list(made.states)
                unseen[grouped].append(states.count("unseen") / 10)
                atypical[grouped].append(states.count("atypical") / 10)
                flagged[grouped].append(unseen[grouped][-1] + atypical[grouped][-1])
                # r's conformal threshold (t_unseen may be scaled by the joint test of a
                # class without a shape; with equal alphas t_atypical is r's own)
                thresholds[grouped] = made[0].t_atypical
                calibrated[grouped] = made[0].n_calibration
        tracker.close()
    # within-subject: every (held-out trial, enrolled trials) of a subject, 8 x 4 x 3 per class
    assert calibrated[True] == 96
    m = calibrated[True]
    for rates in (np.array(unseen[True]), np.array(atypical[True])):
        spread = max(
            rates.std(ddof=1) / math.sqrt(rates.size), math.sqrt(alpha * (1 - alpha) / 1200)
        )
        assert rates.mean() <= alpha + 1 / (m + 1) + 4 * spread
    print(
        f"unseen {np.mean(unseen[True]):.3f} atypical {np.mean(atypical[True]):.3f} grouped, "
        f"flagged {np.mean(flagged[False]):.3f} not; t {thresholds}"
    )
    assert thresholds[True] < 0.7 * thresholds[False]
    assert np.mean(flagged[False]) < np.mean(flagged[True])


def repeating_world(seed: int, dim: int, k: int, subjects: int, trials: int):
    """Classes whose repetitions vary along three directions of their own, while people
    differ from one another in every direction (an offset not shaped like the class)."""
    rng = np.random.default_rng(seed)
    centres = rng.normal(size=(k, dim)) * 10 * np.sqrt(dim)
    scales = np.full(dim, 0.3)
    scales[:3] = 3.0
    bases = [np.linalg.qr(rng.normal(size=(dim, dim)))[0] for _ in range(k)]

    def performer():
        offset = rng.normal(size=(k, dim))
        own = centres + offset / np.linalg.norm(offset, axis=1, keepdims=True) * 6.0

        def repeat(j: int, n: int) -> np.ndarray:
            return own[j] + rng.normal(size=(n, dim)) * scales @ bases[j].T

        return own, repeat

    labels, rows, groups = [], [], []
    for s in range(subjects):
        _, repeat = performer()
        for j in range(k):
            rows.append(repeat(j, trials))
            labels += [f"adl_{j}"] * trials
            groups += [s] * trials
    return rng, performer, labels, np.concatenate(rows), groups


def test_a_class_of_the_users_own_is_calibrated_on_repetitions_not_on_people() -> None:
    """Five enrolled trials make the user's own class: its r is calibrated on a seed
    subject's repetition against a class of their own other repetitions. Draws of
    the whole seed class mix people, whose offsets (here in every direction) make
    such a class rounder than one person's, and its r's threshold too tight: 12% of
    typical performances were flagged atypical at alpha 0.05 in a household with
    such offsets (issue 13)."""
    alpha, k, dim = 0.05, 4, 32
    rng, performer, labels, rows, groups = repeating_world(11, dim, k, subjects=8, trials=12)
    motions = np.exp(rng.normal(np.log(0.4), 0.1, size=(len(labels), 19)))
    tracker = Tracker(":memory:", alpha_unseen=alpha, alpha_atypical=alpha)
    tracker.seed(labels, rows, motions, groups=groups)
    flagged = []
    for u in range(12):
        _, repeat = performer()
        for j in range(k):
            tracker.observe_many(f"u{u}", repeat(j, 5), motions[:5], labels=[f"adl_{j}"] * 5)
        for j in range(k):
            made = tracker.observe_many(f"u{u}", repeat(j, 20), motions[:20])
            # equal alphas, one threshold: unseen or atypical is r beyond it
            flagged.append(sum(state != "seen" for state in made.states) / 20)
            m = made[0].n_calibration
    rates = np.array(flagged)
    spread = max(rates.std(ddof=1) / math.sqrt(rates.size), math.sqrt(alpha * (1 - alpha) / 960))
    assert rates.mean() <= alpha + 1 / (m + 1) + 4 * spread
    print(f"flagged {rates.mean():.3f}, m {m}")


def spread_world(seed: int, dim: int, k: int):
    """Six seed subjects, each with an offset of their own and a spread of 0.6-1.0,
    named to the tracker; ``user(spread)``: a new person, as offset, of that spread."""
    rng = np.random.default_rng(seed)
    directions = rng.normal(size=(k, dim))
    centres = directions / np.linalg.norm(directions, axis=1, keepdims=True) * 8 * np.sqrt(dim)

    def performer(spread: float):
        offset = rng.normal(size=dim)
        own = centres + offset / np.linalg.norm(offset) * rng.uniform(0.5, 1.5) * np.sqrt(dim)
        return lambda j, n: own[j] + rng.normal(size=(n, dim)) * spread

    labels, rows, groups = [], [], []
    for s in range(6):
        repeat = performer(float(rng.uniform(0.6, 1.0)))
        for j in range(k):
            rows.append(repeat(j, 10))
            labels += [f"adl_{j}"] * 10
            groups += [s] * 10
    return rng, performer, labels, np.concatenate(rows), groups


def test_two_performances_give_the_user_their_own_spread() -> None:
    """From the second performance of an ADL on (personal_min 2) r takes the user's
    own spread, so users who vary more or less than every seed subject are judged
    alike: those 1.3 times as spread as the seed's loosest are flagged at most at
    alpha, and 3-spread pushes of those 0.4 times as spread are flagged. With the
    population's spread standing in (personal_min 5) the loose are
    flagged far above alpha and the tight pushes mostly missed (isotropic classes
    in 32 dimensions, where distances concentrate; measured: 2.3% vs 90.4% of the
    loose users' typical performances flagged, 100% vs 38.5% of the tight users'
    pushes; printed)."""
    alpha, k, dim = 0.05, 5, 32
    found = {}
    for personal_min in (None, 5):  # None: the default, 2 for a seed that names its subjects
        rng, performer, labels, rows, groups = spread_world(21, dim, k)
        motions = np.exp(rng.normal(np.log(0.4), 0.1, size=(40, 19)))
        tracker = Tracker(":memory:", personal_min=personal_min)
        tracker.seed(labels, rows, np.resize(motions, (len(labels), 19)), groups=groups)
        personal_min = tracker.personal_min
        flagged, pushes = [], []
        for u in range(10):
            loose, tight = performer(1.3), performer(0.4)
            for j in range(k):
                for name, repeat in ((f"loose{u}", loose), (f"tight{u}", tight)):
                    e = repeat(j, 2)
                    tracker.observe_many(name, e, motions[:2], labels=[f"adl_{j}"] * 2)
            for j in range(k):
                made = tracker.observe_many(f"loose{u}", loose(j, 20), motions[:20])
                flagged.append(sum(state != "seen" for state in made.states) / 20)
                m = made[0].n_calibration
                push = rng.normal(size=(4, dim))
                push *= 3 * 0.4 * np.sqrt(dim) / np.linalg.norm(push, axis=1, keepdims=True)
                made = tracker.observe_many(f"tight{u}", tight(j, 4) + push, motions[:4])
                pushes.extend(state != "seen" for state in made.states)
        tracker.close()
        found[personal_min] = (np.array(flagged), float(np.mean(pushes)), m)
    for personal_min, (rates, caught, _) in found.items():
        print(f"personal_min {personal_min}: flagged {rates.mean():.3f}, pushes {caught:.3f}")
    assert sorted(found) == [2, 5]  # the default took the seed's subjects
    rates, caught, m = found[2]
    spread = max(rates.std(ddof=1) / math.sqrt(rates.size), math.sqrt(alpha * 0.95 / 1000))
    assert rates.mean() <= alpha + 1 / (m + 1) + 4 * spread
    assert caught >= 0.9


def confusable_world(seed: int, dim: int = 24, k: int = 5, shared: int = 4):
    """Classes as an encoder trained to tell activities apart places them: their
    centres in a few shared directions, each class varying mostly towards the others
    (its confusions; the known ones towards the new ADL too, as an encoder trained on
    it as well would place them), a little in every direction. Returns the rng, the
    known labels, and a function drawing n performances of class j (j = k: the new
    ADL)."""
    rng = np.random.default_rng(seed)
    basis = np.linalg.qr(rng.normal(size=(dim, shared)))[0]
    centres = rng.normal(size=(k, shared)) * 4.0
    # a new ADL's centre: of 20 drawn alike, the farthest from the known ones
    candidates = rng.normal(size=(20, shared)) * 4.0
    nearest = np.linalg.norm(candidates[:, None] - centres[None], axis=2).min(axis=1)
    centres = np.vstack([centres, candidates[np.argmax(nearest)]])
    labels = [f"adl_{j}" for j in range(k)]

    def performances(j: int, n: int) -> np.ndarray:
        towards = np.delete(centres, j, axis=0)[:k] - centres[j]
        towards /= np.linalg.norm(towards, axis=1, keepdims=True)
        spread = rng.normal(size=(n, k)) @ towards  # along the confusions
        return (centres[j] + spread) @ basis.T + rng.normal(size=(n, dim)) * 0.05

    return rng, labels, performances


def moving(rng: np.random.Generator, n: int) -> np.ndarray:
    """Motion embeddings (n, 19) of performances the motion gate passes."""
    return np.exp(rng.normal(np.log(0.4), 0.1, size=(n, 19)))


def seed_and_enrol(rng, labels, performances, seeded, more_labels=(), more_rows=()):
    """A tracker seeded with ``seeded`` performances of each class (and ``more_rows``,
    one array per label of ``more_labels``), user "u" enrolling 5 of each class, then
    performing 20 typical ones of each; with how many of those were flagged."""
    k = len(labels)
    tracker = Tracker(alpha_unseen=0.05, alpha_atypical=0.05)
    names = [label for label in labels for _ in range(seeded)]
    names += [label for label, rows in zip(more_labels, more_rows, strict=True) for _ in rows]
    tracker.seed(
        names,
        np.concatenate([performances(j, seeded) for j in range(k)] + list(more_rows)),
        moving(rng, len(names)),
    )
    tracker.observe_many(
        "u",
        np.concatenate([performances(j, 5) for j in range(k)]),
        moving(rng, 5 * k),
        labels=[label for label in labels for _ in range(5)],
    )
    typical = tracker.observe_many(
        "u", np.concatenate([performances(j, 20) for j in range(k)]), moving(rng, 20 * k)
    )
    return tracker, sum(o.state is not State.SEEN for o in typical)


def test_a_new_adl_among_classes_that_vary_towards_each_other_is_unseen() -> None:
    """Where the classes vary towards one another, an offset towards an activity lies
    along a class's own directions, and b cannot tell a new ADL from an unusual
    performance; random directions, the old alternative law, cannot show that
    (their b is far above a typical offset's). With offsets towards the other
    classes in b's alternative law the class has no usable shape there, and the
    population's range decides: the new ADL, beyond it, comes out unseen."""
    unseen = atypical = typical_flagged = total = 0
    for seed in range(3):
        rng, labels, performances = confusable_world(seed)
        k = len(labels)
        tracker, flagged = seed_and_enrol(rng, labels, performances, 60)
        typical_flagged += flagged
        new = tracker.observe_many("u", performances(k, 30), moving(rng, 30))
        unseen += list(new.states).count("unseen")
        atypical += list(new.states).count("atypical")
        total += 30
        tracker.close()
    print(
        f"\nnew ADL unseen {unseen / total:.3f}, atypical {atypical / total:.3f}; "
        f"typical flagged {typical_flagged / (3 * 20 * 5):.3f}"
    )
    # measured: unseen 0.989, atypical 0.000, typical flagged 0.067 (random directions
    # alone: unseen 0.000, atypical 1.000)
    assert unseen / total >= 0.9
    assert typical_flagged / (3 * 20 * 5) <= 0.05 + 0.05  # alpha and four binomial deviations


def blend_world(seed: int, dim: int = 64, k: int = 8, rank: int = 3):
    """Low-rank classes (``rank`` directions of variance 1 over a floor of 0.15^2) whose
    centres lie 6 spreads apart in random directions. A blend at mix 0.3 is 1.8
    spreads out, partly along its class's directions (the performance's own
    variation), so b sits between a typical offset's and a random direction's.
    Returns the rng, the centres, a function drawing n performances of class j, and
    one drawing a push of 3 spreads along class j's own directions."""
    rng = np.random.default_rng(seed)
    roots = [
        np.hstack([np.linalg.qr(rng.normal(size=(dim, rank)))[0], np.eye(dim) * 0.15])
        for _ in range(k)
    ]
    spread = math.sqrt(rank + dim * 0.15**2)
    directions = rng.normal(size=(k, dim))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    centres = directions * 6.0 * spread / math.sqrt(2)

    def performances(j: int, n: int) -> np.ndarray:
        return centres[j] + rng.normal(size=(n, roots[j].shape[1])) @ roots[j].T

    def push(j: int) -> np.ndarray:
        along = rng.normal(size=roots[j].shape[1]) @ roots[j].T
        return along / np.linalg.norm(along) * 3 * spread

    return rng, centres, performances, push


def test_a_blend_leaning_towards_another_adl_is_unseen_and_a_push_along_its_own_atypical() -> None:
    """A blend of two ADLs points at the other's centre; a performance pushed out along
    its ADL's own directions points at no other ADL. b alone left half the blends
    atypical here; the lean (:func:`adlstate.population.lean_towards`) tells them
    apart, and the unusual performances stay atypical."""
    blends_unseen = pushes_atypical = typical_flagged = 0
    worlds, k, each = 4, 8, 5
    for seed in range(worlds):
        rng, centres, performances, push = blend_world(seed, k=k)
        labels = [f"adl_{j}" for j in range(k)]
        tracker, flagged = seed_and_enrol(rng, labels, performances, 80)
        typical_flagged += flagged
        for j in range(k):
            for _ in range(each):
                other = (j + 1 + int(rng.integers(k - 1))) % k
                blend = performances(j, 1)[0] + 0.3 * (centres[other] - centres[j])
                made = tracker.observe("u", blend, moving(rng, 1)[0])
                blends_unseen += made.state is State.UNSEEN
                unusual = performances(j, 1)[0] + push(j)
                made = tracker.observe("u", unusual, moving(rng, 1)[0])
                pushes_atypical += made.state is State.ATYPICAL and made.label == labels[j]
                if made.state is State.UNSEEN:
                    assert made.lean is not None and made.t_lean is not None
        tracker.close()
    n = worlds * k * each
    print(
        f"\nblends unseen {blends_unseen / n:.3f}, pushes atypical {pushes_atypical / n:.3f}, "
        f"typical flagged {typical_flagged / (worlds * k * 20):.3f}"
    )
    # measured: blends unseen 0.994 (b alone: 0.531), pushes atypical 0.963 (0.963),
    # typical flagged 0.059
    assert blends_unseen / n >= 0.9
    assert pushes_atypical / n >= 0.9
    assert typical_flagged / (worlds * k * 20) <= 0.05 + 0.05  # alpha and 5.8 binomial sds


def test_a_new_adl_near_confusable_classes_is_unseen_among_many_unrelated_ones() -> None:
    """The world above with 20 unrelated isotropic classes added far away: b's law for
    an offset towards another ADL is read off each class's nearest few
    (:data:`adlstate.population.NEAREST_OTHERS`), so the confusable neighbours still
    take the classes' shapes away. With every class weighing alike they weighed 4 in
    24, and the new ADL came out atypical."""
    unseen = total = typical_flagged = 0
    extra, dim = 20, 24
    for seed in range(3):
        rng, labels, performances = confusable_world(seed, dim=dim)
        k = len(labels)
        far = rng.normal(size=(extra, dim)) * 4.0  # ~20 from the origin; the classes ~8
        unrelated = [centre + rng.normal(size=(60, dim)) for centre in far]
        tracker, flagged = seed_and_enrol(
            rng, labels, performances, 60, [f"other_{i}" for i in range(extra)], unrelated
        )
        typical_flagged += flagged
        new = tracker.observe_many("u", performances(k, 30), moving(rng, 30))
        unseen += list(new.states).count("unseen")
        total += 30
        tracker.close()
    print(f"\nnew ADL unseen {unseen / total:.3f}; typical flagged {typical_flagged / 300:.3f}")
    # measured: unseen 1.000, typical flagged 0.070 (every other class alike: 0.000, 0.070)
    assert unseen / total >= 0.9
    assert typical_flagged / 300 <= 0.05 + 0.05  # alpha and four binomial deviations


def test_other_peoples_habit_of_an_adl_is_not_a_blend_for_a_user_displaced_from_it() -> None:
    """A user whose habit of an ADL lies away from a neighbouring ADL: from their centre,
    other people's habit of it points at that neighbour. The lean is the smaller of
    the leans from the user's and from the population's centre, so the population's
    range still decides there (atypical, not unseen)."""
    rng = np.random.default_rng(3)
    dim, k = 16, 4
    centres = rng.normal(size=(k, dim)) * 6.0 / math.sqrt(2)
    labels = [f"adl_{j}" for j in range(k)]
    tracker = Tracker(alpha_unseen=0.05, alpha_atypical=0.05)
    tracker.seed(
        [label for label in labels for _ in range(100)],
        np.concatenate([centres[j] + rng.normal(size=(100, dim)) for j in range(k)]),
        moving(rng, 100 * k),
    )
    away = (centres[0] - centres[1]) / np.linalg.norm(centres[0] - centres[1])
    own = centres + away * 3.0 * math.sqrt(dim) * 0.5  # their habits, 1.5 spreads away
    tracker.observe_many(
        "u",
        np.concatenate([own[j] + rng.normal(size=(5, dim)) * 0.5 for j in range(k)]),
        moving(rng, 5 * k),
        labels=[label for label in labels for _ in range(5)],
    )
    others = tracker.observe_many("u", centres[0] + rng.normal(size=(200, dim)), moving(rng, 200))
    unseen = list(others.states).count("unseen") / 200
    print(f"\nother people's habit unseen {unseen:.3f}")
    # measured: 0.090, as without the lean (the lean from the user's centre alone: 0.825)
    assert unseen <= 0.1
