"""User motion embedding and the ADL motion isolation gate (paper eq. 1-4).

The motion embedding of a window of joints is each joint's path length: the
sum over frames of the Euclidean distance it moved (eq. 1, eq. 4). Its mean
over joints (eq. 2) is the window's average motion; the gate calls a window
an ADL when that mean lies strictly between two thresholds (eq. 3).

Units are those of the joint positions per window. Feed it joints prepared
by :func:`adlstate.skeleton.prepare` (as ``adlstate_models``' encoders do:
``encode_clip`` returns this motion vector) and it is in body units of a
body frame, so that the gate's thresholds transfer across sensors, their
placement and body sizes; raw joints give sensor units (metres for
Kinect, millimetres for Nuitrack). A motion vector does not depend on the
frame rate only when windows have the same duration, so fit and apply a
gate on windows of one length.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adlstate import skeleton
from adlstate.errors import ParameterError, ShapeError
from adlstate.validation import as_float_array, check_finite_number

__all__ = ["GateExplanation", "MotionGate", "mean_motion", "motion_embedding"]


def motion_embedding(joints: Any) -> NDArray[np.float64]:
    """Per-joint path length of a window of joints (eq. 1 and eq. 4).

    ``M_{u,j} = sum_t ||J_{j,t+1} - J_{j,t}||``.

    Parameters
    ----------
    joints:
        Array of shape (T, J, 3): T >= 2 frames of J joints, xyz positions
        in any unit (adlstate's default layout is the 19 joints of
        :mod:`adlstate.skeleton`).

    Returns
    -------
    numpy.ndarray
        Shape (J,), float64, in the unit of ``joints``; every entry >= 0.

    Raises
    ------
    ShapeError
        If ``joints`` is not (T, J, 3) with T >= 2 and J >= 1.
    NonFiniteError
        If it holds NaN or infinity.

    Example
    -------
    >>> import numpy as np
    >>> walk = np.zeros((3, 2, 3)); walk[1, 0, 0] = 1.0; walk[2, 0, 0] = 3.0
    >>> motion_embedding(walk)
    array([3., 0.])
    """
    array = as_float_array(joints, "joints", ndim=3)
    if array.shape[2] != 3 or array.shape[1] < 1:
        raise ShapeError(
            f"The 'joints' parameter must have shape (T, J, 3) with J >= 1; got {array.shape} "
            "instead.",
            array.shape,
        )
    if array.shape[0] < 2:
        raise ShapeError(
            f"The 'joints' parameter needs at least 2 frames to measure motion; got "
            f"{array.shape[0]} (shape {array.shape}).",
            array.shape,
        )
    steps = np.diff(array, axis=0)
    lengths: NDArray[np.float64] = np.sqrt(np.einsum("tjd,tjd->tj", steps, steps)).sum(axis=0)
    return lengths


def _as_motion(motion: Any, name: str = "motion") -> NDArray[np.float64]:
    array = as_float_array(motion, name, ndim=(1, 2))
    if array.shape[-1] < 1:
        raise ShapeError(
            f"The {name!r} parameter must have at least one joint; got shape {array.shape}.",
            array.shape,
        )
    if (array < 0).any():
        bad = np.argwhere(array < 0)[0]
        raise ParameterError(
            f"The {name!r} parameter holds path lengths, which cannot be negative; got "
            f"{array[tuple(bad)]} at index {tuple(int(i) for i in bad)}.",
            tuple(int(i) for i in bad),
        )
    return array


def mean_motion(motion: Any) -> Any:
    """Average motion over joints (eq. 2): ``mean_j M_{u,j}``.

    Parameters
    ----------
    motion:
        A motion vector of shape (J,), or a batch of shape (N, J).

    Returns
    -------
    float or numpy.ndarray
        A float for one vector, shape (N,) for a batch.

    Example
    -------
    >>> mean_motion([1.0, 2.0, 3.0])
    2.0
    """
    array = _as_motion(motion)
    result = array.mean(axis=-1)
    return float(result) if array.ndim == 1 else result


@dataclass(frozen=True)
class GateExplanation:
    """Why the gate decided as it did for one motion vector.

    Attributes
    ----------
    is_adl:
        The decision of eq. 3.
    reason:
        ``"within"``, ``"below_min"`` (too little motion: stillness,
        fidgeting) or ``"above_max"`` (more than any ADL in training).
    mean_motion, m_min, m_max:
        The compared values, in the motion vector's unit.
    margin:
        ``mean_motion - m_min`` for ``below_min``, ``mean_motion - m_max``
        for ``above_max``, and the distance to the nearer threshold (>= 0)
        for ``within``.
    drivers:
        ``(joint name, motion, share of the total)`` for every joint, the
        joints that moved most first: the joints that drove the mean.
    """

    is_adl: bool
    reason: str
    mean_motion: float
    m_min: float
    m_max: float
    margin: float
    drivers: tuple[tuple[str, float, float], ...]


class MotionGate:
    """The ADL motion isolation gate of eq. 3.

    A motion vector is an ADL when ``m_min < mean_motion(m) < m_max``,
    strictly.

    Parameters
    ----------
    m_min, m_max:
        The thresholds, in the motion vector's unit, ``0 <= m_min < m_max``.

    Example
    -------
    >>> gate = MotionGate(0.1, 2.0)
    >>> gate.is_adl([0.5, 0.7]), gate.is_adl([0.1, 0.1])
    (True, False)
    """

    #: Default width of the band in robust standard deviations of log motion.
    DEFAULT_WIDTH = 3.0
    #: The widest band :meth:`fit` takes. For normal log motion, 20 robust
    #: standard deviations leave out less than 1e-88 of instances on each
    #: side: a wider band gates nothing more, and only pushes m_max towards
    #: float64's largest value.
    MAX_WIDTH = 20.0

    def __init__(self, m_min: float, m_max: float) -> None:
        low = check_finite_number(m_min, "m_min")
        high = check_finite_number(m_max, "m_max")
        if low < 0 or not low < high:
            raise ParameterError(
                f"The 'm_min' and 'm_max' parameters of MotionGate must satisfy "
                f"0 <= m_min < m_max; got m_min={m_min!r}, m_max={m_max!r} instead.",
                (m_min, m_max),
            )
        self.m_min = low
        self.m_max = high

    def __repr__(self) -> str:
        return f"MotionGate(m_min={self.m_min!r}, m_max={self.m_max!r})"

    def __eq__(self, other: object) -> bool:
        return (
            isinstance(other, MotionGate)
            and self.m_min == other.m_min
            and self.m_max == other.m_max
        )

    def __hash__(self) -> int:
        return hash((self.m_min, self.m_max))

    @classmethod
    def fit(cls, motions: Any, *, width: float = DEFAULT_WIDTH) -> MotionGate:
        """Fit both thresholds to the motion vectors of ADL training instances.

        The rule: mean motion is positive and right-skewed, so it is taken on
        a log scale, where it is close to symmetric. With ``mu`` the median
        and ``sigma = 1.4826 * MAD`` the robust standard deviation of the
        log mean motions,

            m_min = exp(mu - width * sigma),   m_max = exp(mu + width * sigma).

        Median and MAD ignore up to half of the instances, so a few
        mislabelled still clips or tracking glitches in the training set do
        not move the thresholds. For log-normal motion, ``width=3.0`` leaves
        about 13 in 10,000 ADL instances outside each side. On the real CITI
        clips (``tests/test_citi.py``) it accepts about 94% of held-out
        subjects' ADL clips and rejects about 80% of their still clips; a
        narrower band trades the first for the second.

        Parameters
        ----------
        motions:
            Shape (N, J), N >= 2, the motion vectors of ADL instances; every
            mean motion must be > 0.
        width:
            Half-width of the band in robust standard deviations, in
            (0, :attr:`MAX_WIDTH`] (20).

        Raises
        ------
        ShapeError, NonFiniteError, ParameterError
            For a malformed batch, too few instances, a zero mean motion or
            a bad ``width``; also when every instance has the same mean
            motion, since then no band can be fitted.
        """
        array = _as_motion(motions, "motions")
        if array.ndim != 2 or array.shape[0] < 2:
            raise ShapeError(
                f"The 'motions' parameter of MotionGate.fit must be (N, J) with N >= 2; got "
                f"shape {array.shape} instead.",
                array.shape,
            )
        band = check_finite_number(width, "width")
        if not 0 < band <= cls.MAX_WIDTH:
            raise ParameterError(
                f"The 'width' parameter of MotionGate.fit must be > 0 and <= {cls.MAX_WIDTH} "
                f"(robust standard deviations); got {width!r} instead.",
                width,
            )
        means = array.mean(axis=1)
        if (means <= 0).any():
            index = int(np.argmax(means <= 0))
            raise ParameterError(
                f"ADL training instances must move; instance {index} has mean motion "
                f"{float(means[index])!r}.",
                index,
            )
        logs = np.log(means)
        centre = float(np.median(logs))
        spread = 1.4826 * float(np.median(np.abs(logs - centre)))
        if spread == 0.0:
            raise ParameterError(
                "Cannot fit a motion gate: the median absolute deviation of the instances' "
                f"log mean motion is 0 (median mean motion {np.exp(centre)!r}).",
                float(np.exp(centre)),
            )
        # A band wider than float64 (absurd spreads) is clipped to the largest float.
        with np.errstate(over="ignore"):
            high = min(float(np.exp(centre + band * spread)), float(np.finfo(np.float64).max))
        return cls(float(np.exp(centre - band * spread)), high)

    def is_adl(self, motion: Any) -> Any:
        """Eq. 3 for a motion vector (J,) -> bool, or a batch (N, J) -> (N,) bool."""
        array = _as_motion(motion)
        means = array.mean(axis=-1)
        decision = (self.m_min < means) & (means < self.m_max)
        return bool(decision) if array.ndim == 1 else decision

    def explain(self, motion: Any) -> GateExplanation:
        """The decision for one motion vector (J,) and the joints that drove it.

        Joints are named after :data:`adlstate.skeleton.JOINT_NAMES` when J is
        19, and ``joint_<i>`` otherwise.
        """
        array = _as_motion(motion)
        if array.ndim != 1:
            raise ShapeError(
                f"MotionGate.explain takes one motion vector of shape (J,); got {array.shape}.",
                array.shape,
            )
        mean = float(array.mean())
        if mean <= self.m_min:
            reason, margin = "below_min", mean - self.m_min
        elif mean >= self.m_max:
            reason, margin = "above_max", mean - self.m_max
        else:
            reason, margin = "within", min(mean - self.m_min, self.m_max - mean)
        names = (
            skeleton.JOINT_NAMES
            if array.shape[0] == skeleton.N_JOINTS
            else tuple(f"joint_{i}" for i in range(array.shape[0]))
        )
        total = float(array.sum())
        order = np.argsort(-array, kind="stable")
        drivers = tuple(
            (names[i], float(array[i]), float(array[i]) / total if total > 0 else 0.0)
            for i in order
        )
        return GateExplanation(
            is_adl=reason == "within",
            reason=reason,
            mean_motion=mean,
            m_min=self.m_min,
            m_max=self.m_max,
            margin=margin,
            drivers=drivers,
        )
