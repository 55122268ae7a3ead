"""How arrays are stored: every encoding of an array to and from the database.

Two formats, both little-endian whatever the machine:

* float32 (``"<f4"``): embeddings and motion vectors (the observation log,
  the seeds), what the tracker stores and searches (:func:`encode`,
  :func:`decode`);
* float64 (``"<f8"``): statistics, which must reload bit for bit (a class
  snapshot's centroid, a seed's sorted calibration scores;
  :func:`encode_float64`, :func:`decode_float64`).

A blob that cannot be what it claims (a length that is not whole values,
or whole rows of the width asked for) raises :class:`CorruptBlobError`
naming the column and the lengths, instead of numpy's reshape error or a
silently shorter array. Rows read back from the store (:func:`decode_rows`)
must also be finite, and the scalar columns read with them must be what
the store writes (:func:`check_values`: state codes 0-3, numbers where
numbers are stored, timestamps in the documented range): anything else
raises :class:`CorruptDataError` naming the column, the row and the value,
before it can reach a decision or a statistic.

Example
-------
>>> import numpy as np
>>> decode(encode(np.ones((2, 3))), 3, name="embedding").shape
(2, 3)
>>> try:
...     decode(bytes(10), 3, name="embedding")
... except CorruptBlobError as error:
...     print(error.value)
('embedding', 10, 12)
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adlstate.errors import StoreError

__all__ = [
    "CorruptBlobError",
    "CorruptDataError",
    "RowIds",
    "check_values",
    "decode",
    "decode_float64",
    "decode_rows",
    "encode",
    "encode_float64",
]

#: What names the rows of a read in an error, by position: one id (or str) per
#: row, or a function of the position, called only for the row an error names
#: (a read whose names cost more to build than the read itself); None: the
#: position.
RowIds = Sequence[Any] | NDArray[Any] | Callable[[int], Any] | None

_FLOAT32 = np.dtype("<f4")
_FLOAT64 = np.dtype("<f8")


class CorruptDataError(StoreError, ValueError):
    """The store holds a value adlstate never writes: it was changed outside
    adlstate, or damaged.

    ``value`` is ``(column, row, the stored value)``; ``row`` is the row's id
    where the read has one, what names it otherwise (a str), else its
    position in the read.
    """


class CorruptBlobError(CorruptDataError):
    """A stored blob's length is not that of the array it should hold.

    ``value`` is ``(name, bytes in the blob, bytes of one row)``.
    """


def encode(array: Any) -> bytes:
    """float32 little-endian bytes of ``array`` (embeddings, motions), in C order."""
    return np.ascontiguousarray(array, dtype=_FLOAT32).tobytes()


def decode(blob: Any, width: int | None = None, *, name: str = "blob") -> NDArray[np.float32]:
    """The float32 array behind :func:`encode`: (n, width) when ``width`` is
    given, else flat; a read-only view of ``blob`` (bytes or a buffer).

    Raises
    ------
    CorruptBlobError
        ``blob`` is not whole rows of ``width`` values (naming ``name``).
    """
    return _decode(blob, _FLOAT32, width, name)


def decode_rows(
    blobs: Sequence[Any],
    width: int | None = None,
    *,
    name: str = "blob",
    ids: RowIds = None,
) -> NDArray[np.float32]:
    """(n, width) float32 from n blobs of one row each (one per stored row,
    as a query returns them); ``width`` is taken from the first when None,
    and (0, width or 0) comes back for no blobs. ``ids`` (one per blob, or
    a function of a blob's position; see :data:`RowIds`) name a row in an
    error (an id, or a str that names it); its position in ``blobs``
    otherwise.

    Raises
    ------
    CorruptBlobError
        A blob is not one row of ``width`` values (naming ``name``).
    CorruptDataError
        A row holds NaN or infinity, which the store never writes (naming
        ``name`` and the row).
    """
    if not blobs:
        return np.zeros((0, width or 0), dtype=np.float32)
    row = len(blobs[0]) if width is None else _FLOAT32.itemsize * width
    if width is None and (row == 0 or row % _FLOAT32.itemsize):
        raise CorruptBlobError(
            f"A stored {name!r} holds {row} bytes: not one or more float32 values.",
            (name, row, row),
        )
    wrong = next((len(blob) for blob in blobs if len(blob) != row), None)
    if wrong is not None:
        raise CorruptBlobError(
            f"A stored {name!r} holds {wrong} bytes where each row holds {row} "
            f"({row // _FLOAT32.itemsize} float32 values).",
            (name, wrong, row),
        )
    array = _decode(b"".join(blobs), _FLOAT32, row // _FLOAT32.itemsize, name)
    # Every stored vector was checked finite when written: one that is not
    # would make NaN distances, decisions and statistics, stored in turn.
    finite = np.isfinite(array)
    if not finite.all():
        position = int(np.flatnonzero(~finite.all(axis=1))[0])
        column = int(np.flatnonzero(~finite[position])[0])
        found = float(array[position, column])
        raise _not_finite(
            f"{name!r} of {_row(ids, position)}", found, column, (name, _key(ids, position), found)
        )
    return array


def check_values(
    values: Sequence[Any],
    column: str,
    types: tuple[type, ...],
    *,
    nullable: bool = False,
    within: tuple[float, float] | None = None,
    ids: RowIds = None,
) -> None:
    """Refuse a stored column whose values the store never writes.

    Each of ``values`` (one column of rows, as the driver returns them) must
    be of one of ``types`` exactly (``bool`` is not an ``int`` here), or
    None when ``nullable``; with ``within`` ``(low, high)``, a number in
    ``[low, high)``. ``ids`` name a row in the error, as in :func:`decode_rows`.

    Raises
    ------
    CorruptDataError
        Naming ``column``, the first offending row and its value.

    Example
    -------
    >>> try:
    ...     check_values([1, 2, 99], "state", (int,), within=(0, 4), ids=[7, 8, 9])
    ... except CorruptDataError as error:
    ...     print(error.value)
    ('state', 9, 99)
    """
    allowed = {*types, type(None)} if nullable else set(types)
    if set(map(type, values)) <= allowed and (within is None or _within(values, within)):
        return
    expected = " or ".join(kind.__name__ for kind in types)
    if within is not None:
        expected += f" in [{within[0]:.12g}, {within[1]:.12g})"
    if nullable:
        expected += " or null"
    for position, value in enumerate(values):
        if type(value) in allowed and (value is None or within is None or _within([value], within)):
            continue
        raise CorruptDataError(
            f"The stored {column!r} of {_row(ids, position)} is {type(value).__name__} "
            f"{value!r}, which adlstate never stores (it stores {expected}); the store was "
            "changed outside adlstate.",
            (column, _key(ids, position), value),
        )


def _within(values: Sequence[Any], bounds: tuple[float, float]) -> bool:
    numbers = np.array([value for value in values if value is not None], dtype=np.float64)
    # NaN fails both comparisons
    return bool(np.all((numbers >= bounds[0]) & (numbers < bounds[1])))


def _key(ids: RowIds, position: int) -> Any:
    if ids is None:
        return position
    key = ids(position) if callable(ids) else ids[position]
    return int(key) if isinstance(key, np.integer) else key


def _row(ids: RowIds, position: int) -> str:
    if ids is None:
        return f"row {position} of the read"
    key = _key(ids, position)
    return key if isinstance(key, str) else f"row {key!r}"


def encode_float64(array: Any) -> bytes:
    """float64 little-endian bytes of ``array`` (statistics), in C order."""
    return np.ascontiguousarray(array, dtype=_FLOAT64).tobytes()


def decode_float64(
    blob: Any, width: int | None = None, *, name: str = "blob", finite: bool = False
) -> NDArray[np.float64]:
    """The float64 array behind :func:`encode_float64` (a writable copy):
    ``width`` values when given, else every value in ``blob``. With
    ``finite``, a value that is not finite is refused (what a decision reads;
    :mod:`adlstate.store.integrity` reads without it, to report a mismatch).

    Raises
    ------
    CorruptBlobError
        ``blob`` does not hold exactly ``width`` values (naming ``name``).
    CorruptDataError
        With ``finite``, ``blob`` holds NaN or infinity (naming ``name``).
    """
    array = _decode(blob, _FLOAT64, None, name)
    if width is not None and array.shape[0] != width:
        raise CorruptBlobError(
            f"The stored {name!r} holds {array.shape[0]} float64 values where {width} "
            f"were expected ({len(array) * _FLOAT64.itemsize} bytes, not "
            f"{width * _FLOAT64.itemsize}).",
            (name, array.shape[0] * _FLOAT64.itemsize, width * _FLOAT64.itemsize),
        )
    if finite and not np.isfinite(array).all():
        index = int(np.flatnonzero(~np.isfinite(array))[0])
        found = float(array[index])
        raise _not_finite(repr(name), found, index, (name, index, found))
    return array.copy()


def _not_finite(stored: str, found: float, index: int, value: Any) -> CorruptDataError:
    """The error for a stored value that is not finite: ``stored`` names what
    holds it, ``found`` at ``index``."""
    return CorruptDataError(
        f"The stored {stored} holds {found} at index {index}, which adlstate never stores "
        "(it stores finite values); the store was changed outside adlstate.",
        value,
    )


def _decode(blob: Any, dtype: np.dtype[Any], width: int | None, name: str) -> NDArray[Any]:
    size = len(blob)
    row = dtype.itemsize * (1 if width is None else width)
    if width is not None and width < 1:
        raise CorruptBlobError(
            f"A stored {name!r} cannot be rows of {width} values; the width must be >= 1.",
            (name, size, row),
        )
    if size % row:
        rows = f"{dtype.name} values" if width is None else f"rows of {width} {dtype.name} values"
        each = f" ({row} bytes each)" if width is not None else ""
        raise CorruptBlobError(
            f"The stored {name!r} holds {size} bytes, not whole {rows}{each}.",
            (name, size, row),
        )
    array = np.frombuffer(blob, dtype=dtype)
    return array if width is None else array.reshape(-1, width)
