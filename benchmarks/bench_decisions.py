"""The decision over random worlds: detection against shift and mix, beside an oracle (issue 13).

Run: python benchmarks/bench_decisions.py [worlds] [--subjects S] [--enrol N]
     [--personal-min P]
(default 100 worlds; 2 processes, 43 min measured)

Each world draws (not with ``simulate.World``; class shapes from
``simulate.covariance_root``): a dimension in
16-256, 5-30 ADLs, a class shape (isotropic; anisotropic with variances
decaying as j^-1.5; low-rank, 3-8 directions plus a 2% floor), seed class
sizes in 5-500, and one user with a personal offset (0.5-1.5 typical
distances) and spread (0.4-1.0 of the population's). The user enrols
``ENROL`` trials per ADL, then performs, per ADL: typical trials; atypical
trials pushed 1-4 spreads (the user's RMS distance to their centre) along
a direction drawn from the class's own covariance; new ADLs whose centre
lies 1-4 class spreads from the nearest known centre in a random
direction; and blends at mixes 0.3-0.5 between two known centres.

``--enrol N`` enrols N trials per ADL instead of 5, and ``--personal-min
P`` makes the tracker's ``personal_min`` P (default: the tracker's own, 2
with ``--subjects``, whose seed names them, and 5 without).

With ``--subjects S`` the seed is S people too, each with a personal
offset and spread drawn as the user's are (offsets in random directions,
not shaped like the classes), each performing every ADL about size / S
times (at least twice), and the seed names them (``groups``): the user is
one more person of the same law.

Printed: per family and overall, the atypical rate (with the right ADL)
against the shift, the unseen rate against the new ADL's distance and the
blend's mix, false unseen and false atypical rates against alpha (0.01,
0.05, 0.1), the AUROC of r (flagged vs typical), and the power at alpha
0.05 of r against that of an oracle that knows the user's true typical law
N(mu_u, s^2 Sigma) and flags by its likelihood (the Mahalanobis distance
under the true covariance; the most powerful test against a diffuse
alternative; made comparable across dimensions by the Wilson-Hilferty
transform of its chi-square), thresholded at its 95% typical quantile
pooled over the worlds of a family; ours is the tracker's own decision
(anything but seen) at alpha 0.05.
"""

from __future__ import annotations

import multiprocessing
import sys
import time
from collections import defaultdict

import numpy as np

from adlstate import Tracker
from adlstate.policy import PERSONAL_MIN_NAMED, PERSONAL_MIN_UNNAMED
from adlstate.simulate import SHAPES, covariance_root

FAMILIES = SHAPES
ENROL = 5
TYPICAL = 20
SHIFTS = (1.0, 2.0, 3.0, 4.0)
DISTANCES = (1.0, 2.0, 3.0, 4.0)
MIXES = (0.3, 0.4, 0.5)
ALPHAS = (0.01, 0.05, 0.1)
#: Seed subjects (``--subjects``); 0: a seed of anonymous members.
SUBJECTS = 0
#: The tracker's personal_min (``--personal-min``).
PERSONAL_MIN: int | None = None


def world(index: int):
    rng = np.random.default_rng(index)
    family = FAMILIES[index % 3]
    dim = int(rng.choice([16, 32, 64, 128, 256]))
    k = int(rng.integers(5, 31))
    roots = [covariance_root(rng, family, dim) for _ in range(k)]
    scale = np.exp(rng.normal(0, 0.2, k))
    directions = rng.normal(size=(k, dim))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    centres = directions * 6.0 * np.sqrt(dim) * scale.mean()
    sizes = np.exp(rng.uniform(np.log(5), np.log(500), k)).astype(int)
    return rng, family, dim, k, roots, scale, centres, sizes


def draw(rng, root, scale, n):
    return rng.normal(size=(n, root.shape[0])) @ root.T * scale


def oracle_score(x, centre, root, spread):
    """The typical law's likelihood score, as a standard normal under that law in any dim.

    The squared Mahalanobis distance under N(centre, spread^2 root root') is
    chi-square with dim degrees of freedom; its Wilson-Hilferty transform is
    N(0, 1), so scores of worlds of different dimensions can be pooled.
    """
    z = np.linalg.solve(root * spread, (x - centre).T).T
    dim = x.shape[1]
    ratio = np.einsum("ij,ij->i", z, z) / dim
    return (np.cbrt(ratio) - (1 - 2 / (9 * dim))) / np.sqrt(2 / (9 * dim))


def auroc(negatives, positives):
    negatives = np.asarray(negatives, dtype=float)
    positives = np.asarray(positives, dtype=float)
    negatives, positives = negatives[~np.isnan(negatives)], positives[~np.isnan(positives)]
    both = np.concatenate([negatives, positives])
    ranks = both.argsort().argsort() + 1.0
    return (
        ranks[negatives.shape[0] :].sum() - positives.shape[0] * (positives.shape[0] + 1) / 2
    ) / (negatives.shape[0] * positives.shape[0])


def run_world(index: int) -> dict:
    table: dict = defaultdict(list)
    rng, family, dim, k, roots, scale, centres, sizes = world(index)
    labels = [f"adl_{j:02d}" for j in range(k)]
    motions = lambda n: np.exp(rng.normal(np.log(0.4), 0.2, size=(n, 19)))  # noqa: E731
    seed_labels, seed_e, groups = [], [], []

    def person() -> tuple[np.ndarray, float]:
        direction = rng.normal(size=dim)
        offset = direction / np.linalg.norm(direction) * rng.uniform(0.5, 1.5) * np.sqrt(dim)
        return offset, float(rng.uniform(0.4, 1.0))

    if SUBJECTS:
        for subject in range(SUBJECTS):
            own, own_spread = person()
            for j in range(k):
                n = max(2, int(sizes[j]) // SUBJECTS)
                rows = draw(rng, roots[j], scale[j] * own_spread, n)
                seed_e.append(centres[j] + own * scale[j] + rows)
                seed_labels += [labels[j]] * n
                groups += [subject] * n
    else:
        for j in range(k):
            seed_e.append(centres[j] + draw(rng, roots[j], scale[j], int(sizes[j])))
            seed_labels += [labels[j]] * int(sizes[j])
    seed_embeddings = np.concatenate(seed_e)
    offset, spread = person()
    # alpha 0.05 in every world; the other alphas (false alarms only) in every fifth
    for alpha in ALPHAS if index % 5 == 0 else (0.05,):
        tracker = Tracker(
            ":memory:", alpha_unseen=alpha, alpha_atypical=alpha, personal_min=PERSONAL_MIN
        )
        tracker.seed(seed_labels, seed_embeddings, motions(len(seed_labels)), groups=groups or None)
        sub = np.random.default_rng([index, int(alpha * 1000)])
        user_centres = centres + offset * scale[:, None]
        for j in range(k):
            e = user_centres[j] + draw(sub, roots[j], scale[j] * spread, ENROL)
            tracker.observe_many("u", e, motions(ENROL), labels=[labels[j]] * ENROL)
        key = (family, alpha)
        for j in range(k):
            e = user_centres[j] + draw(sub, roots[j], scale[j] * spread, TYPICAL)
            made = tracker.observe_many("u", e, motions(TYPICAL))
            states = list(made.states)
            table["typical", key].extend(states)
            if alpha == 0.05:
                table["r typical", family].extend(made.column("score"))
                table["oracle typical", family].extend(
                    oracle_score(e, user_centres[j], roots[j], scale[j] * spread)
                )
            for shift in SHIFTS:
                g = draw(sub, roots[j], 1.0, 1)[0]
                push = g / np.linalg.norm(g) * shift * np.sqrt(dim) * scale[j] * spread
                e = user_centres[j] + draw(sub, roots[j], scale[j] * spread, 1) + push
                made = tracker.observe("u", e[0], motions(1)[0])
                table["atypical", key, shift].append(
                    made.state.value == "atypical" and made.label == labels[j]
                )
                table["flag atypical", key, shift].append(made.state.value != "seen")
                table["flag", key, "atypical", shift].append(made.state.value != "seen")
                if alpha == 0.05:
                    table["r atypical", family, shift].append(made.score)
                    table["oracle atypical", family, shift].append(
                        oracle_score(e, user_centres[j], roots[j], scale[j] * spread)[0]
                    )
        for distance in DISTANCES:
            for _ in range(max(3, k // 3)):
                j = int(sub.integers(k))
                u = sub.normal(size=dim)
                u /= np.linalg.norm(u)
                centre = user_centres[j] + u * distance * np.sqrt(dim) * scale[j]
                root = roots[int(sub.integers(k))]
                e = centre + draw(sub, root, scale[j] * spread, 1)
                made = tracker.observe("u", e[0], motions(1)[0])
                table["new", key, distance].append(made.state.value == "unseen")
                table["flag", key, "new", distance].append(made.state.value != "seen")
                if alpha == 0.05:
                    table["r new", family, distance].append(made.score)
                    table["oracle new", family, distance].append(
                        oracle_score(e, user_centres[j], roots[j], scale[j] * spread)[0]
                    )
        for mix in MIXES:
            for _ in range(max(3, k // 3)):
                i, j = sub.choice(k, 2, replace=False)
                centre = (1 - mix) * user_centres[i] + mix * user_centres[j]
                e = centre + draw(sub, roots[i], scale[i] * spread, 1)
                made = tracker.observe("u", e[0], motions(1)[0])
                table["blend", key, mix].append(made.state.value == "unseen")
        tracker.close()
    return table


def rate(values) -> str:
    values = np.asarray(values, dtype=float)
    return f"{values.mean():6.1%} (n={values.shape[0]})" if values.size else "   -"


def power(null, alternative) -> float:
    threshold = np.nanquantile(np.asarray(null, dtype=float), 0.95)
    return float((np.asarray(alternative, dtype=float) > threshold).mean())


def main() -> None:
    global SUBJECTS, ENROL, PERSONAL_MIN
    arguments = sys.argv[1:]
    options = {"--subjects": SUBJECTS, "--enrol": ENROL, "--personal-min": PERSONAL_MIN}
    for name in options:
        if name in arguments:
            at = arguments.index(name)
            options[name] = int(arguments[at + 1])
            del arguments[at : at + 2]
    SUBJECTS, ENROL, PERSONAL_MIN = options.values()
    worlds = int(arguments[0]) if arguments else 100
    table: dict = defaultdict(list)
    start = time.perf_counter()
    # the workers read the options from their copy of the module: fork keeps them
    with multiprocessing.get_context("fork").Pool(2) as pool:
        for done, part in enumerate(pool.imap_unordered(run_world, range(worlds)), start=1):
            for key, values in part.items():
                table[key].extend(values)
            print(
                f"{done} worlds, {time.perf_counter() - start:.0f} s", file=sys.stderr, flush=True
            )
    print(
        f"{worlds} worlds in {time.perf_counter() - start:.0f} s; enrolment {ENROL} per ADL; "
        f"seed subjects {SUBJECTS or 'not named'}; personal_min "
        f"{PERSONAL_MIN or (PERSONAL_MIN_NAMED if SUBJECTS else PERSONAL_MIN_UNNAMED)}"
    )
    for family in (*FAMILIES, "all"):
        fams = FAMILIES if family == "all" else (family,)

        def pooled(*key_tail, kind, alpha=0.05, fams=fams):
            out = []
            for f in fams:
                out += table[(kind, (f, alpha), *key_tail)]
            return out

        print(f"\n== {family} ==")
        for shift in SHIFTS:
            print(
                f"atypical, right ADL, shift {shift:.0f} spreads: "
                f"{rate(pooled(shift, kind='atypical'))}   flagged at all: "
                f"{rate(pooled(shift, kind='flag atypical'))}"
                + ("   (target >= 90%)" if shift == 3.0 else "")
            )
        for distance in DISTANCES:
            new = rate(pooled(distance, kind="new"))
            target = "   (target >= 90%)" if distance == 3.0 else ""
            print(f"unseen, new ADL at {distance:.0f} spreads:     {new}{target}")
        for mix in MIXES:
            print(
                f"unseen, blend at mix {mix:.1f}:           {rate(pooled(mix, kind='blend'))}"
                "   (target >= 90%)"
            )
        for alpha in ALPHAS:
            typical = np.asarray(pooled(kind="typical", alpha=alpha), dtype=str)
            print(
                f"alpha {alpha:.2f}: false unseen {np.mean(typical == 'unseen'):6.2%}, "
                f"false atypical {np.mean(typical == 'atypical'):6.2%} (n={typical.shape[0]})"
                f"   (target <= {alpha:.2f} + the finite-sample term)"
            )
        r_null = [x for f in fams for x in table["r typical", f]]
        o_null = [x for f in fams for x in table["oracle typical", f]]
        for kind, values, what in (
            ("atypical", SHIFTS, "atypical shift {:.0f}"),
            ("new", DISTANCES, "new ADL at {:.0f}"),
        ):
            for value in values:
                r_alt = [x for f in fams for x in table[f"r {kind}", f, value]]
                o_alt = [x for f in fams for x in table[f"oracle {kind}", f, value]]
                ours = float(np.mean(pooled(kind, value, kind="flag")))
                po = power(o_null, o_alt)
                print(
                    f"{what.format(value)}: AUROC of r {auroc(r_null, r_alt):.3f} (oracle "
                    f"{auroc(o_null, o_alt):.3f}); flagged at alpha 0.05: ours {ours:.3f}, "
                    f"oracle {po:.3f}, ratio {ours / po if po else float('nan'):.2f}"
                    " (target: median ratio >= 0.8)"
                )


if __name__ == "__main__":
    main()
