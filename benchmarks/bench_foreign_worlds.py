"""The decisions on worlds of people drawn from scratch, under eight laws (issue 13).

Run: python benchmarks/bench_foreign_worlds.py [worlds] [--variants V [V ...]]
     [--by-dimension]
(default 8 worlds of each of the eight variants; 2 processes, 124 s measured,
189 s on 2 busy cores)

The worlds are drawn independently of ``adlstate.simulate`` and of the other
benchmarks' generators (no ``covariance_root``, no shared draws), to check the
decisions on worlds they were not built with. A world has K known ADLs in
dimension D. ADL k has a centre mu_k and a covariance Sigma_k = L_k L_k' with
L_k = Q_k diag(lambda)^(1/2), Q_k a random rotation and tr(Sigma_k) = D, so a
person of spread 1 (a *population spread*) lies sqrt(D) from their centre,
RMS. A person p (a seed subject or a user) performs ADL k as

    x = mu_k + o_pk + s_p L_k z

with o_pk a personal offset of their own for each ADL (a random direction,
norm 0.3-0.7 population spreads), s_p their spread (seed subjects 0.8-1.2,
users 0.5-0.7) and z standard normal. Centres lie 6 population spreads apart
(typical pairwise distance). Motion vectors (19 joints) are log-normal about a
profile of each ADL's own (new ADLs: profiles of their own).

Per world: D in {32, 64, 96, 128}, K 6-15 ADLs, 6-10 seed subjects of 5-20 trials
of every ADL each, named to the tracker (``groups``), and lambda either a power
law (j^-1.2) or spiked (D/10 strong directions, at least 2, of 12 down to 5
times the others' variance).
The variants, each over the same number of worlds, with world seeds
1000 * (the variant's place below, from 1) + the world's index:

* household: as above.
* spiked: every world's spectrum spiked.
* heavy_t: z multivariate Student-t (3, 4 or 5 degrees of freedom, drawn per
  world; unit covariance).
* curved: each ADL lives in a latent space of 6 dimensions, mapped into the
  embedding by a fixed random tanh layer and a rotation, plus noise of 0.05.
* imbalanced: even ADLs have seed classes of 5 trials (two subjects, 3 + 2),
  odd ones 300 (over every subject).
* confusable: centres 0.9 sqrt(32 / D) population spreads apart, not 6: the
  classes overlap.
* sphere: every embedding L2-normalised (blends renormalised after mixing).
* enrol1: users enrol one trial per ADL, not five.

Three users per world enrol 5 labelled trials of every ADL (enrol1: one);
then, in one ``observe_many`` batch each (decided against the enrolment
alone), per ADL: 4 typical trials and 3 trials pushed 3 and 4 of the user's
spreads (their RMS distance to their centre) along a random combination of
the ADL's three leading directions, weighted by their standard deviations;
six new ADLs at each of 2, 3, 4 and 6 population spreads from a random known
centre (a covariance of their own, a fresh personal offset, two trials each);
and eight blends at each mix 0.3, 0.4 and 0.5 of two known ADLs' performances
(two trials each). The tracker runs at its defaults (alpha 0.05 for unseen
and atypical).

Printed: the total run time, then per variant its worlds (D, K, G seed
subjects, T trials each, spectrum, t's degrees of freedom) and: typical trials
seen with the right ADL, unseen and atypical (n), beside the guarantee's bound
alpha + 1/(m + 1), m the number of calibration scores each was decided on (the
mean of 1/(m + 1) over them; enrol1 also alpha + 1/(G + 1): at a few-shot
centre calibrated within subjects the exchangeable units are the G seed
subjects, not the draws, docs/decisions.md "Within subjects"); pushes atypical
with the right ADL, and what the rest came out as (imbalanced: also split by
seed classes of 5 and of 300); new ADLs and blends unseen; each beside issue
13's target where it sets one (pushes of 3 spreads atypical with the right
ADL, new ADLs at 3 spreads and blends unseen, each >= 90%).
``--by-dimension`` prints each variant again over its worlds of dimension 32
and over the larger ones.
"""

from __future__ import annotations

import argparse
import multiprocessing
import sys
import time
from collections import Counter, defaultdict
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from adlstate import Tracker

FloatArray = NDArray[np.float64]

#: In the order that gives each its world seeds (1000 * (place + 1) + world).
VARIANTS = (
    "household",
    "spiked",
    "heavy_t",
    "curved",
    "imbalanced",
    "confusable",
    "sphere",
    "enrol1",
)
WORLDS = 8
ALPHA = 0.05
N_JOINTS = 19
#: Spreads, offsets and distances in population spreads (sqrt(D) RMS each).
SUBJECT_SPREAD = (0.8, 1.2)
USER_SPREAD = (0.5, 0.7)
OFFSET_NORM = (0.3, 0.7)
SEPARATION = 6.0
#: The curved variant's latent dimension per ADL and the noise on its map.
LATENT_DIM = 6
CURVED_NOISE = 0.05
#: The imbalanced variant's seed class sizes (small: two subjects, 3 + 2).
SMALL_CLASS = (3, 2)
LARGE_CLASS = 300
USERS = 3
TYPICAL = 4  # per user per ADL
PUSHES = 3  # per user per ADL per shift
SHIFTS = (3.0, 4.0)  # user spreads
PUSH_DIRECTIONS = 3  # the ADL's leading directions a push is drawn from
NEW_DISTANCES = (2.0, 3.0, 4.0, 6.0)  # population spreads from a known centre
NEW_ADLS = 6  # per user per distance
MIXES = (0.3, 0.4, 0.5)
BLENDS = 8  # pairs per user per mix
TRIALS_EACH = 2  # trials of each new ADL and of each blend
TARGET = 0.9


@dataclass(frozen=True)
class Law:
    """How one world is drawn.

    ``trials`` is per seed subject per ADL (not read where ``imbalanced``);
    ``spectrum`` "power" or "spiked"; ``separation`` the typical distance
    between centres, in population spreads; ``tails`` Student-t's degrees of
    freedom (None: Gaussian); ``curved`` maps a latent space of each ADL
    through a tanh layer; ``sphere`` L2-normalises every embedding;
    ``imbalanced`` gives even ADLs seed classes of 5, odd ones 300;
    ``enrol`` is the trials a user enrols per ADL.
    """

    dim: int
    adls: int
    subjects: int
    trials: int
    spectrum: str
    separation: float = SEPARATION
    tails: float | None = None
    curved: bool = False
    sphere: bool = False
    imbalanced: bool = False
    enrol: int = 5

    def describe(self) -> str:
        """The law in a few characters: D dimension, K ADLs, G seed subjects, T
        trials each, the spectrum, t and Student-t's degrees of freedom."""
        tails = f" t{self.tails:g}" if self.tails is not None else ""
        return f"D{self.dim} K{self.adls} G{self.subjects} T{self.trials} {self.spectrum}{tails}"


def world_seed(variant: str, index: int) -> int:
    """The seed of world ``index`` of ``variant``; fixed by its place in VARIANTS."""
    return 1000 * (VARIANTS.index(variant) + 1) + index


def draw_law(variant: str, seed: int) -> Law:
    """The law of world ``seed`` of ``variant``, from its own generator.

    The draws come in a fixed order, which fixes the worlds (their first
    figures were measured so): the spectrum is drawn even where the variant
    sets it, and heavy_t draws its degrees of freedom first.
    """
    rng = np.random.default_rng([seed, 99])
    tails = float(rng.choice([3.0, 4.0, 5.0])) if variant == "heavy_t" else None
    dim = int(rng.choice([32, 64, 96, 128]))
    adls = int(rng.integers(6, 16))
    subjects = int(rng.integers(6, 11))
    trials = int(rng.integers(5, 21))
    spectrum = str(rng.choice(["power", "spiked"]))
    return Law(
        dim=dim,
        adls=adls,
        subjects=subjects,
        trials=trials,
        spectrum="spiked" if variant == "spiked" else spectrum,
        separation=0.9 * np.sqrt(32 / dim) if variant == "confusable" else SEPARATION,
        tails=tails,
        curved=variant == "curved",
        sphere=variant == "sphere",
        imbalanced=variant == "imbalanced",
        enrol=1 if variant == "enrol1" else 5,
    )


def unit_vectors(rng: np.random.Generator, dim: int, n: int | None = None) -> FloatArray:
    """Uniformly random unit vectors, shape (n, dim), or (dim,) where n is None."""
    v = rng.normal(size=(dim,) if n is None else (n, dim))
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def random_rotation(rng: np.random.Generator, dim: int) -> FloatArray:
    """A Haar-random orthogonal matrix, shape (dim, dim)."""
    q, r = np.linalg.qr(rng.normal(size=(dim, dim)))
    return q * np.sign(np.diag(r))


def spectrum_of(kind: str, dim: int) -> FloatArray:
    """The class covariance's eigenvalues, descending, shape (dim,), summing to dim."""
    if kind == "power":
        variances = np.arange(1, dim + 1, dtype=float) ** -1.2
    else:
        strong = max(2, dim // 10)
        variances = np.ones(dim)
        variances[:strong] = np.linspace(12, 5, strong)
    return variances / variances.sum() * dim


@dataclass
class Person:
    """A seed subject or a user: their spread and their offset for each ADL,
    shape (K, d), in the space the classes live in (d: D, or the latent dim)."""

    spread: float
    offsets: FloatArray


class Trial(NamedTuple):
    """What a test trial is: kind, its level (shift, distance or mix; 0 for
    typical), the ADL it performs (None: none known) and its seed class
    ("small" or "large" in the imbalanced variant, else "")."""

    kind: str
    level: float
    truth: str | None
    seed_class: str


class Outcome(NamedTuple):
    """A test trial and how it was decided: the tracker's state, and whether
    its nearest ADL was the one performed (None: a new ADL or a blend)."""

    kind: str
    level: float
    seed_class: str
    state: str
    right_adl: bool | None


class World:
    """One world's ADLs and seed subjects, and the draws of its trials.

    Every draw comes from one generator, in the order the methods are called.
    Embeddings have shape (n, D), motion vectors (n, 19).
    """

    def __init__(self, law: Law, seed: int) -> None:
        self.law = law
        self.rng = np.random.default_rng(seed)
        rng = self.rng
        # a curved world's classes live in a latent space that a fixed map embeds
        self.space_dim = LATENT_DIM if law.curved else law.dim
        d = self.space_dim
        self.variances = spectrum_of(law.spectrum, d)
        self.roots = [random_rotation(rng, d) * np.sqrt(self.variances) for _ in range(law.adls)]
        # the roots' columns normalised: each class's eigendirections, leading first
        self.axes = [root / np.linalg.norm(root, axis=0) for root in self.roots]
        self.unit_spread = np.sqrt(d)
        if law.curved:
            self.hidden_weights = rng.normal(size=(law.dim, d)) / np.sqrt(d) * 1.2
            self.hidden_bias = rng.normal(size=law.dim) * 0.5
            self.readout = random_rotation(rng, law.dim) * 3.0
        # unit vectors are sqrt(2) apart on average: this puts centres `separation` apart
        self.centres = (
            unit_vectors(rng, d, law.adls) * law.separation / np.sqrt(2) * self.unit_spread
        )
        # one motion profile per known ADL and 200 for new ones
        self.motion_profiles = np.exp(
            rng.normal(np.log(0.4), 0.35, size=(law.adls + 200, N_JOINTS))
        )
        self.labels = [f"adl_{k:02d}" for k in range(law.adls)]
        self.subjects = [self.person(rng.uniform(*SUBJECT_SPREAD)) for _ in range(law.subjects)]
        self.new_adls = 0

    def person(self, spread: float) -> Person:
        """A new person of ``spread``, with offsets of their own."""
        offsets = [
            unit_vectors(self.rng, self.space_dim)
            * self.rng.uniform(*OFFSET_NORM)
            * self.unit_spread
            for _ in range(self.law.adls)
        ]
        return Person(float(spread), np.array(offsets))

    def standard(self, n: int) -> FloatArray:
        """n draws of z, shape (n, d): standard normal, or Student-t of unit covariance."""
        z = self.rng.normal(size=(n, self.space_dim))
        df = self.law.tails
        if df is not None:
            w = self.rng.chisquare(df, size=(n, 1)) / df
            z = z / np.sqrt(w) * np.sqrt((df - 2) / df)
        return z

    def around(
        self, centre: FloatArray, offset: FloatArray, spread: float, root: FloatArray, n: int
    ) -> FloatArray:
        """n performances in the class space, shape (n, d), before embedding."""
        return centre + offset + spread * self.standard(n) @ root.T

    def embed(self, latent: FloatArray) -> FloatArray:
        """Class-space points, shape (n, d), as embeddings, shape (n, D)."""
        if self.law.curved:
            hidden = np.tanh(latent @ self.hidden_weights.T + self.hidden_bias)
            embeddings = hidden @ self.readout.T
            embeddings = embeddings + CURVED_NOISE * self.rng.normal(size=embeddings.shape)
        else:
            embeddings = latent
        if self.law.sphere:
            embeddings = embeddings / np.linalg.norm(embeddings, axis=1, keepdims=True)
        return embeddings

    def motion(self, profile: int, n: int) -> FloatArray:
        """n motion vectors about motion profile ``profile``, shape (n, 19)."""
        noise = np.exp(
            self.rng.normal(0, 0.12, size=(n, 1)) + self.rng.normal(0, 0.1, size=(n, N_JOINTS))
        )
        return self.motion_profiles[profile] * noise

    def performances(self, k: int, person: Person, n: int) -> FloatArray:
        """n of ``person``'s performances of ADL k in the class space, shape (n, d)."""
        return self.around(self.centres[k], person.offsets[k], person.spread, self.roots[k], n)

    def seed_set(self) -> tuple[list[str], FloatArray, FloatArray, list[str]]:
        """The seed: labels, embeddings (N, D), motions (N, 19), subjects."""
        law = self.law
        labels: list[str] = []
        embeddings, motions = [], []
        groups: list[str] = []
        for k in range(law.adls):
            if not law.imbalanced:
                plan = [(s, law.trials) for s in range(law.subjects)]
            elif k % 2 == 0:
                who = self.rng.choice(law.subjects, 2, replace=False)
                plan = list(zip(who, SMALL_CLASS, strict=True))
            else:
                per = np.full(law.subjects, LARGE_CLASS // law.subjects)
                per[: LARGE_CLASS - per.sum()] += 1
                plan = list(enumerate(per))
            for s, n in plan:
                embeddings.append(self.embed(self.performances(k, self.subjects[s], n)))
                motions.append(self.motion(k, n))
                labels += [self.labels[k]] * n
                groups += [f"s{s}"] * n
        return labels, np.concatenate(embeddings), np.concatenate(motions), groups

    def typical(self, k: int, user: Person, n: int) -> tuple[FloatArray, FloatArray]:
        """n typical trials of ADL k by ``user``: embeddings (n, D), motions (n, 19)."""
        return self.embed(self.performances(k, user, n)), self.motion(k, n)

    def pushed(self, k: int, user: Person, n: int, shift: float) -> tuple[FloatArray, FloatArray]:
        """n typical trials of ADL k pushed ``shift`` user spreads (their RMS
        distance, spread * sqrt(d)) along a random combination of the ADL's
        leading directions, weighted by their standard deviations (in the
        latent space, for curved worlds): unusual, but the ADL's own way."""
        axes = self.axes[k][:, :PUSH_DIRECTIONS]
        weights = np.sqrt(self.variances[:PUSH_DIRECTIONS])
        direction = (self.rng.normal(size=(n, PUSH_DIRECTIONS)) * weights) @ axes.T
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        push = direction * shift * user.spread * np.sqrt(self.space_dim)
        return self.embed(self.performances(k, user, n) + push), self.motion(k, n)

    def new_adl(self, user: Person, n: int, distance: float) -> tuple[FloatArray, FloatArray]:
        """n trials by ``user`` of a new ADL whose centre lies ``distance``
        population spreads from a random known centre, with a covariance and
        a personal offset of its own, and a motion profile of its own."""
        d = self.space_dim
        near = self.rng.integers(self.law.adls)
        centre = self.centres[near] + unit_vectors(self.rng, d) * distance * self.unit_spread
        root = random_rotation(self.rng, d) * np.sqrt(self.variances)
        offset = unit_vectors(self.rng, d) * self.rng.uniform(*OFFSET_NORM) * self.unit_spread
        latent = self.around(centre, offset, user.spread, root, n)
        self.new_adls += 1
        profile = self.law.adls + self.new_adls % 200
        return self.embed(latent), self.motion(profile, n)

    def blend(
        self, k: int, j: int, user: Person, n: int, mix: float
    ) -> tuple[FloatArray, FloatArray]:
        """n mixes (1 - mix) a + mix b of performances a of ADL k and b of j,
        embedded; their motions averaged."""
        a = self.embed(self.performances(k, user, n))
        b = self.embed(self.performances(j, user, n))
        embeddings = (1 - mix) * a + mix * b
        if self.law.sphere:
            embeddings = embeddings / np.linalg.norm(embeddings, axis=1, keepdims=True)
        return embeddings, (self.motion(k, n) + self.motion(j, n)) / 2


@dataclass
class WorldResult:
    """One world's outcomes, counted, and the calibration size m of each
    typical trial's decision (None where the observation has none)."""

    variant: str
    index: int
    law: Law
    outcomes: Counter[Outcome]
    calibration_sizes: list[int | None]


def draw_trials(world: World, user: Person) -> tuple[FloatArray, FloatArray, list[Trial]]:
    """A user's test trials, in the order drawn: embeddings (n, D), motions
    (n, 19), and what each trial is."""
    embeddings, motions, trials = [], [], []

    def add(drawn: tuple[FloatArray, FloatArray], trial: Trial) -> None:
        embeddings.append(drawn[0])
        motions.append(drawn[1])
        trials.extend([trial] * drawn[0].shape[0])

    law = world.law
    for k in range(law.adls):
        seed_class = ("large" if k % 2 else "small") if law.imbalanced else ""
        truth = world.labels[k]
        add(world.typical(k, user, TYPICAL), Trial("typical", 0.0, truth, seed_class))
        for shift in SHIFTS:
            add(world.pushed(k, user, PUSHES, shift), Trial("push", shift, truth, seed_class))
    for distance in NEW_DISTANCES:
        for _ in range(NEW_ADLS):
            add(world.new_adl(user, TRIALS_EACH, distance), Trial("new", distance, None, ""))
    for mix in MIXES:
        for _ in range(BLENDS):
            k, j = world.rng.choice(law.adls, 2, replace=False)
            add(world.blend(k, j, user, TRIALS_EACH, mix), Trial("blend", mix, None, ""))
    return np.concatenate(embeddings), np.concatenate(motions), trials


def run_world(task: tuple[str, int]) -> WorldResult:
    """Seed a tracker in world ``task`` = (variant, index) and decide its users' trials."""
    variant, index = task
    seed = world_seed(variant, index)
    law = draw_law(variant, seed)
    world = World(law, seed)
    labels, embeddings, motions, groups = world.seed_set()
    tracker = Tracker(":memory:", alpha_unseen=ALPHA, alpha_atypical=ALPHA)
    tracker.seed(labels, embeddings, motions, groups=groups)
    outcomes: Counter[Outcome] = Counter()
    calibration_sizes: list[int | None] = []
    for user_index in range(USERS):
        user = world.person(world.rng.uniform(*USER_SPREAD))
        name = f"u{user_index}"
        for k in range(law.adls):
            e, m = world.typical(k, user, law.enrol)
            tracker.observe_many(name, e, m, labels=[world.labels[k]] * law.enrol)
        embeddings, motions, trials = draw_trials(world, user)
        # one batch: every trial is decided against the enrolment alone, none
        # against a class that an earlier test trial joined
        made = tracker.observe_many(name, embeddings, motions)
        for observation, trial in zip(made, trials, strict=True):
            right = None if trial.truth is None else observation.label == trial.truth
            outcome = Outcome(
                trial.kind, trial.level, trial.seed_class, observation.state.value, right
            )
            outcomes[outcome] += 1
            if trial.kind == "typical":
                calibration_sizes.append(observation.n_calibration)
    tracker.close()
    return WorldResult(variant, index, law, outcomes, calibration_sizes)


#: A decision as counted: the state, and whether its ADL was the right one
#: (None: the trial performs no known ADL).
Decision = tuple[str, bool | None]


def share(count: int, n: int) -> str:
    """count / n as a percentage, "-" where n is 0."""
    return f"{count / n:6.1%}" if n else "     -"


def rest(decisions: Counter[Decision], counted: set[Decision]) -> str:
    """The decisions outside ``counted``, most frequent first, as "state (wrong ADL) n"."""
    others = sorted(
        ((d, n) for d, n in decisions.items() if d not in counted),
        key=lambda dn: (-dn[1], dn[0][0], dn[0][1] is False),
    )
    if not others:
        return ""
    named = ", ".join(
        f"{state}{' (wrong ADL)' if right is False else ''} {n}" for (state, right), n in others
    )
    return f"   rest: {named}"


def print_variant(variant: str, results: list[WorldResult], part: str = "") -> None:
    """The variant's shares, pooled over its worlds (``part`` names which), beside
    issue 13's targets."""
    outcomes: Counter[Outcome] = Counter()
    sizes: list[int] = []
    for result in results:
        outcomes.update(result.outcomes)
        sizes += [m for m in result.calibration_sizes if m is not None]
    laws = "; ".join(result.law.describe() for result in results)
    print(f"\n== {variant}{part}: {len(results)} worlds ({laws})")

    def decisions(kind: str, level: float, seed_class: str | None = None) -> Counter[Decision]:
        """The decisions of one kind and level (of one seed class; None: any)."""
        found: Counter[Decision] = Counter()
        for o, n in outcomes.items():
            if o.kind == kind and o.level == level and seed_class in (None, o.seed_class):
                found[o.state, o.right_adl] += n
        return found

    def line(name: str, text: str) -> None:
        print(f"{name + ':':44s} {text}")

    typical = decisions("typical", 0.0)
    n = typical.total()
    unseen = {d for d in typical if d[0] == "unseen"}
    atypical = {d for d in typical if d[0] == "atypical"}
    target = ""
    if sizes:
        # the guarantee's finite-sample term, 1/(m + 1), averaged over the trials'
        # calibrations
        bound = ALPHA + float(np.mean(1 / (np.array(sizes) + 1)))
        m = f"{min(sizes)}" if min(sizes) == max(sizes) else f"{min(sizes)}-{max(sizes)}"
        target = f"   (target: each <= {ALPHA} + 1/(m+1) = {bound:.1%}, m {m}"
        if any(result.law.enrol == 1 for result in results):
            # one trial: the draws are within-subject, so the subjects are the sample
            subjects = np.array([result.law.subjects for result in results])
            few_shot = ALPHA + float(np.mean(1 / (subjects + 1)))
            target += f"; within subjects {ALPHA} + 1/(G+1) = {few_shot:.1%}"
        target += ")"
    line(
        f"typical, n={n}",
        f"seen, right ADL {share(typical['seen', True], n)}"
        f"   unseen {share(sum(typical[d] for d in unseen), n)}"
        f"   atypical {share(sum(typical[d] for d in atypical), n)}"
        + target
        + rest(typical, {("seen", True)} | unseen | atypical),
    )
    splits: tuple[tuple[str, str | None], ...] = (("", None),)
    if variant == "imbalanced":
        splits += (
            (f", seed classes of {sum(SMALL_CLASS)}", "small"),
            (f", seed classes of {LARGE_CLASS}", "large"),
        )
    for tag, seed_class in splits:
        for shift in SHIFTS:
            pushes = decisions("push", shift, seed_class)
            target = f"   (target >= {TARGET:.0%})" if shift == 3.0 else ""
            line(
                f"push {shift:.0f} spreads{tag}, n={pushes.total()}",
                f"atypical, right ADL {share(pushes['atypical', True], pushes.total())}{target}"
                + rest(pushes, {("atypical", True)}),
            )
    for kind, levels, name in (
        ("new", NEW_DISTANCES, "new ADL at {:.0f} spreads"),
        ("blend", MIXES, "blend at mix {:.1f}"),
    ):
        for level in levels:
            trials = decisions(kind, level)
            # the issue sets the new ADLs' target at 3 spreads, the blends' at every mix
            target = f"   (target >= {TARGET:.0%})" if kind == "blend" or level == 3.0 else ""
            line(
                f"{name.format(level)}, n={trials.total()}",
                f"unseen {share(trials['unseen', None], trials.total())}{target}"
                + rest(trials, {("unseen", None)}),
            )


def main() -> None:
    parser = argparse.ArgumentParser(description="adlstate's decisions on foreign worlds")
    parser.add_argument("worlds", nargs="?", type=int, default=WORLDS, help="worlds per variant")
    parser.add_argument("--variants", nargs="+", choices=VARIANTS, default=list(VARIANTS))
    parser.add_argument(
        "--by-dimension",
        action="store_true",
        help="also print each variant's worlds of dimension 32 apart from the larger ones",
    )
    arguments = parser.parse_args()
    variants = [v for v in VARIANTS if v in arguments.variants]
    tasks = [(variant, index) for variant in variants for index in range(arguments.worlds)]
    results: dict[str, list[WorldResult]] = defaultdict(list)
    start = time.perf_counter()
    with multiprocessing.get_context("fork").Pool(2) as pool:
        for done, result in enumerate(pool.imap_unordered(run_world, tasks), start=1):
            results[result.variant].append(result)
            print(
                f"{done}/{len(tasks)} worlds, {time.perf_counter() - start:.0f} s",
                file=sys.stderr,
                flush=True,
            )
    print(
        f"{len(variants)} variants x {arguments.worlds} worlds in "
        f"{time.perf_counter() - start:.0f} s; {USERS} users per world; alpha {ALPHA} "
        "(unseen and atypical); issue 13's targets in brackets"
    )
    for variant in variants:
        ordered = sorted(results[variant], key=lambda result: result.index)
        print_variant(variant, ordered)
        if arguments.by_dimension:
            for part, chosen in (
                (", dimension 32", [r for r in ordered if r.law.dim == 32]),
                (", dimension 64-128", [r for r in ordered if r.law.dim > 32]),
            ):
                if chosen:
                    print_variant(variant, chosen, part)


if __name__ == "__main__":
    main()
