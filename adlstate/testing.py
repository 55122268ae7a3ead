"""Hypothesis strategies for property-testing scoring rules and spaces.

Shaped like ``hypothesis.extra.numpy``: plain functions returning
strategies, keyword-only options that take either a value or a strategy,
and arguments checked at once with a clear message.

By default values lie on a dyadic grid (multiples of 1/16 within
[-64, 64]): sums, differences and power-of-two scalings of such values are
exact in float64, so an invariant that fails is the rule's fault, not
rounding's. Pass ``elements=`` to draw from anything else.

Example
-------
>>> from hypothesis import given
>>> from adlstate import testing
>>> @given(testing.embedding_spaces(dim=4))
... def test_every_class_has_members(space):
...     assert all(space.count(label) >= 2 for label in space.labels)
>>> test_every_class_has_members()
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

try:
    from hypothesis import strategies as st
    from hypothesis.extra import numpy as hnp
except ImportError as error:
    raise ImportError(
        f"adlstate.testing needs hypothesis ({error}): pip install 'adlstate[testing]' "
        "(or pip install hypothesis)"
    ) from None

from adlstate.errors import ParameterError
from adlstate.space import EmbeddingSpace
from adlstate.validation import VALUE_MAX, check_positive_int, check_positive_number

__all__ = [
    "dyadic_values",
    "embedding_spaces",
    "embeddings",
    "labelled_embeddings",
    "motion_vectors",
    "skeleton_windows",
]


def _strategy(value: Any, name: str, kind: type) -> st.SearchStrategy[Any]:
    if isinstance(value, st.SearchStrategy):
        return value
    if isinstance(value, bool) or not isinstance(value, kind):
        raise ParameterError(
            f"The {name!r} parameter must be a {kind.__name__} or a strategy; got {value!r}.",
            value,
        )
    return st.just(value)


#: The largest size given as an int: beyond it the arrays would not fit a test.
_MAX_SIZE = 10_000


def _size(value: Any, name: str, minimum: int) -> st.SearchStrategy[int]:
    if not isinstance(value, st.SearchStrategy):
        check_positive_int(value, name, minimum=minimum, maximum=_MAX_SIZE)
    return _strategy(value, name, int).filter(lambda n: n >= minimum)


def _values(
    elements: Any, default: st.SearchStrategy[float], name: str = "elements"
) -> st.SearchStrategy[float]:
    """``elements`` (a strategy of floats), or ``default`` when None."""
    if elements is None:
        return default
    if not isinstance(elements, st.SearchStrategy):
        raise ParameterError(
            f"The {name!r} parameter must be a strategy of floats or None; got "
            f"{type(elements).__name__} {elements!r}.",
            elements,
        )
    return elements


def dyadic_values(*, bound: float = 64.0, step: float = 1 / 16) -> st.SearchStrategy[float]:
    """Floats ``i * step`` in [-bound, bound]; exact under ``+``, ``-`` and ``* 2``.

    ``bound`` is at most :data:`adlstate.validation.VALUE_MAX` (1e13), the
    largest magnitude a space and a tracker take.
    """
    bound, step = check_positive_number(bound, "bound"), check_positive_number(step, "step")
    if not (step <= bound <= VALUE_MAX and bound / step <= 2.0**52):
        raise ParameterError(
            f"dyadic_values needs 0 < step <= bound <= 2**52 step and bound <= {VALUE_MAX:g} "
            f"(the largest value a space takes); got bound={bound!r}, step={step!r}.",
            (bound, step),
        )
    limit = int(bound / step)
    return st.integers(-limit, limit).map(lambda i: i * step)


def embeddings(
    *,
    dim: int | st.SearchStrategy[int] = 8,
    count: int | st.SearchStrategy[int] | None = None,
    elements: st.SearchStrategy[float] | None = None,
) -> st.SearchStrategy[NDArray[np.float64]]:
    """Embeddings: shape (dim,) when ``count`` is None, else (count, dim)."""
    dims = _size(dim, "dim", 1)
    counts = None if count is None else _size(count, "count", 0)
    values = _values(elements, dyadic_values())

    @st.composite
    def draw(data: st.DrawFn) -> NDArray[np.float64]:
        d = data(dims)
        shape: tuple[int, ...] = (d,) if counts is None else (data(counts), d)
        return data(hnp.arrays(np.float64, shape, elements=values))

    return draw()


def motion_vectors(
    *,
    joints: int | st.SearchStrategy[int] = 19,
    batch: int | st.SearchStrategy[int] | None = None,
    max_value: float = 5.0,
) -> st.SearchStrategy[NDArray[np.float64]]:
    """Motion vectors (per-joint path lengths >= 0): (joints,) or (batch, joints)."""
    max_value = check_positive_number(max_value, "max_value")
    joint_counts = _size(joints, "joints", 1)
    batches = None if batch is None else _size(batch, "batch", 0)
    values = st.floats(0.0, max_value, allow_nan=False, allow_subnormal=False)

    @st.composite
    def draw(data: st.DrawFn) -> NDArray[np.float64]:
        j = data(joint_counts)
        shape: tuple[int, ...] = (j,) if batches is None else (data(batches), j)
        return data(hnp.arrays(np.float64, shape, elements=values))

    return draw()


def skeleton_windows(
    *,
    frames: int | st.SearchStrategy[int] = st.integers(2, 24),
    joints: int | st.SearchStrategy[int] = 19,
    elements: st.SearchStrategy[float] | None = None,
) -> st.SearchStrategy[NDArray[np.float64]]:
    """Windows of joint positions, shape (frames, joints, 3), frames >= 2."""
    frame_counts = _size(frames, "frames", 2)
    joint_counts = _size(joints, "joints", 1)
    values = _values(elements, dyadic_values(bound=4.0))

    @st.composite
    def draw(data: st.DrawFn) -> NDArray[np.float64]:
        shape = (data(frame_counts), data(joint_counts), 3)
        return data(hnp.arrays(np.float64, shape, elements=values))

    return draw()


def labelled_embeddings(
    *,
    dim: int | st.SearchStrategy[int] = st.integers(1, 12),
    classes: int | st.SearchStrategy[int] = st.integers(1, 5),
    members: int | st.SearchStrategy[int] = st.integers(2, 12),
    elements: st.SearchStrategy[float] | None = None,
) -> st.SearchStrategy[tuple[list[str], NDArray[np.float64]]]:
    """``(labels, embeddings)``: N labels ``"adl_<i>"`` and an (N, dim) array.

    Every class has a number of members drawn from ``members`` (>= 1) and
    its own centre, so classes are usually, not always, apart. Rows come
    shuffled, classes interleaved.
    """
    dims = _size(dim, "dim", 1)
    class_counts = _size(classes, "classes", 1)
    member_counts = _size(members, "members", 1)
    values = _values(elements, dyadic_values())

    @st.composite
    def draw(data: st.DrawFn) -> tuple[list[str], NDArray[np.float64]]:
        d = data(dims)
        labels: list[str] = []
        rows = []
        for k in range(data(class_counts)):
            n = data(member_counts)
            centre = data(hnp.arrays(np.float64, (d,), elements=values))
            spread = data(hnp.arrays(np.float64, (n, d), elements=values))
            rows.append(centre + spread / 4)
            labels += [f"adl_{k}"] * n
        array = np.concatenate(rows)
        order = data(st.permutations(range(len(labels))))
        return [labels[i] for i in order], array[list(order)]

    return draw()


def embedding_spaces(
    *,
    dim: int | st.SearchStrategy[int] = st.integers(1, 12),
    classes: int | st.SearchStrategy[int] = st.integers(1, 5),
    members: int | st.SearchStrategy[int] = st.integers(2, 12),
    elements: st.SearchStrategy[float] | None = None,
) -> st.SearchStrategy[EmbeddingSpace]:
    """:class:`EmbeddingSpace` objects filled from :func:`labelled_embeddings`."""

    def build(drawn: tuple[list[str], NDArray[np.float64]]) -> EmbeddingSpace:
        labels, array = drawn
        space = EmbeddingSpace(array.shape[1])
        space.add_many(labels, array)
        return space

    return labelled_embeddings(dim=dim, classes=classes, members=members, elements=elements).map(
        build
    )
