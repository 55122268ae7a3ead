"""The seen / atypical / unseen / non-ADL decision, as pure functions over batches.

A performance (embedding e, mean motion M) is judged against its nearest
class k of the user's space with two numbers and a third for blends, each
calibrated on the population seed when the seed is made
(:mod:`adlstate.population`):

* r, how far e is from the user's centre of k in units of the class's
  spread (:mod:`adlstate.calibration`): *is it unusual?*
* b, the off-span ratio of e's offset from that centre
  (:func:`adlstate.population.off_span_ratio`): *is it unusual along the
  ADL's own directions of variation, or off them?*
* the lean of that offset towards another known ADL
  (:func:`adlstate.population.lean_towards`): *does it point at another
  ADL, as a blend of the two does?*

The rule (as the codes 0 non_adl, 1 seen, 2 unseen, 3 atypical of
:class:`adlstate.State`):

1. **non_adl** when M <= M_min (eq. 3);
2. **unseen** when r > t_unseen and the performance is unlike the known
   ADL (:func:`unlike_known`): off the directions this ADL varies in
   (b > t_shape), or leaning towards another known ADL as this ADL's
   performances do not (lean > t_lean: a blend of the two), or, for a
   class with no directions of its own (nearly isotropic, or varying
   towards the other ADLs, where b cannot tell), beyond the population's
   range of the ADL (around the population's centre); with M >= M_max as
   well, **non_adl** (movement unlike any ADL).
   At a user's few-shot centre of a class without a shape, both thresholds
   are scaled by :func:`joint_scale`, so that the pair is one test at
   alpha_unseen;
3. **atypical** when r > t_atypical (the right ADL, performed unusually:
   out along its own directions), or M >= M_max;
4. **seen** otherwise.

t_unseen and t_atypical are conformal thresholds of r at alpha_unseen and
alpha_atypical; t_shape is the equal-error split of b between a typical
offset's law and those of a random direction and of an offset towards another
known ADL (:func:`adlstate.population.equal_error_split`); t_lean the same
split (at its middle) of the lean between the class's members' offsets and
offsets towards the other classes' members. For a typical performance of k
exchangeable with the calibration: P(unseen) <= P(r > t_unseen) <=
alpha_unseen and P(atypical) <= P(r > t_atypical) + P(M >= M_max) <=
alpha_atypical + the gate's rate (at a few-shot centre of a class without a
shape, where both thresholds are scaled, the lean may add to P(unseen):
measured in docs/decisions.md). Equal alphas are fine: the split between
atypical and unseen is made by b and the lean, not by a gap between the
thresholds, and it needs no class of the user's own.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adlstate import calibration

__all__ = ["joint_scale", "state_codes", "unlike_known"]


def unlike_known(
    off_span: Any,
    t_shape: Any,
    shapeless: Any,
    population_ratio: Any,
    t_population: Any,
    lean: Any = -math.inf,
    t_lean: Any = math.inf,
) -> Any:
    """Whether a far performance is unlike its nearest known ADL (step 2).

    ``off_span`` is b and ``t_shape`` its threshold; ``shapeless`` marks a
    class whose b cannot separate (the equal error of its split exceeds
    :data:`adlstate.population.SHAPELESS_ERROR`);
    there ``population_ratio`` (r against the population's own class: the
    distance to the population's centre in its D_k) above
    ``t_population`` (the population's own t_unseen) decides. Whatever the
    class's shape, a ``lean`` towards another known ADL above ``t_lean``
    (:func:`adlstate.population.lean_towards`; a blend of the two) is unlike
    it too. Scalars or arrays of one shape.
    """
    return (off_span > t_shape) | (lean > t_lean) | (shapeless & (population_ratio > t_population))


def joint_scale(
    ratios: NDArray[np.float64],
    reaches: NDArray[np.float64],
    t_unseen: float,
    t_population: float,
    alpha: float,
) -> float:
    """The factor lambda <= 1 on both thresholds of step 2 for a class without a shape:
    the conformal threshold at ``alpha`` of ``min(r / t_unseen, p / t_population)`` over
    calibration draws of r (``ratios``) and of the same held-out performance's ratio to
    the population's range (``reaches``, in the same order).

    Step 2 asks for both r > t_unseen and the range beyond t_population, each a
    test at level alpha; both at once are passed by typical performances far
    more rarely than alpha (on CITI's users 0.3% at alpha 0.05). Scaling both
    thresholds by lambda makes the pair a test at level alpha itself:
    P(r > lambda t_unseen and p > lambda t_population) <= alpha for a typical
    performance exchangeable with the draws. 1 where a threshold is infinite.
    """
    if not (0.0 < t_unseen < math.inf and 0.0 < t_population < math.inf):
        return 1.0
    joint = np.sort(np.minimum(ratios / t_unseen, reaches / t_population))
    found = calibration.conformal_thresholds(joint, alpha, alpha)[0]
    return min(found, 1.0)


def state_codes(ratio: Any, t_unseen: Any, t_atypical: Any, unlike: Any, high: Any) -> Any:
    """Steps 2-4 of the rule as state codes.

    ``ratio`` is r, ``unlike`` the result of :func:`unlike_known` (anything
    where r <= t_unseen: it is not read there), ``high`` whether M >= M_max. Python scalars or numpy
    arrays of one shape, with one arithmetic for both, so a batch decides
    exactly as its rows one by one.
    """
    # Operators that mean the same on Python bools and numpy bool arrays
    # (x ^ True is "not x" for both); a numpy call would cost a single
    # observation more than the rest of its decision.
    unseen = (ratio > t_unseen) & unlike
    flagged = (ratio > t_atypical) | high
    return 2 * (unseen & (high ^ True)) + (unseen ^ True) * (1 + 2 * flagged)
