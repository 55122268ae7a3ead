"""The user export file: JSON lines, checked field by field before any import.

Line 1 is the header ``{"format": "adlstate-user-export", "version": 1,
"user": name, "columns": [...]}``; every further line is one observation,
an object with exactly the header's columns and ``original_id``. An
import trusts nothing in the file: every value is checked against the
observation table's column (type, range, the name rule for labels, the
seed's sizes for blobs), ``original_id`` must increase strictly (so none
is repeated), and ids, user ids and seed ids are never taken from the file.
The file is read one bounded line at a time, so memory does not grow with it.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterator
from typing import Any, TextIO

import numpy as np
import sqlalchemy as sa

from adlstate.errors import AdlStateError, StoreError
from adlstate.state import STATES
from adlstate.store.codec import decode
from adlstate.store.schema import observations
from adlstate.validation import (
    TIMESTAMP_MAX,
    TIMESTAMP_MIN,
    VALUE_MAX,
    check_name,
    check_path,
)

FORMAT = "adlstate-user-export"
VERSION = 1
#: Columns of the log an export never carries: the importing store assigns them.
ASSIGNED = ("id", "user_id", "seed_id")
#: Exported columns, in table order.
COLUMNS = tuple(c.name for c in observations.columns if c.name not in ASSIGNED)
_REQUIRED = frozenset(c.name for c in observations.columns if c.name in COLUMNS and not c.nullable)
#: Integer columns fit PostgreSQL's INTEGER.
_INT_MAX = 2**31 - 1
#: Bytes of a line beyond its two blobs' hex (the other fields, with room).
_LINE_SLACK = 16384


def _refuse_nan(constant: str) -> float:
    if constant == "NaN":
        raise ValueError("NaN is not a valid value")
    return float(constant)


_DECODER = json.JSONDecoder(parse_constant=_refuse_nan)


def _loads(line: str) -> Any:
    try:
        return _DECODER.decode(line)
    except RecursionError:
        raise ValueError("nested too deeply") from None


def _float(value: Any, column: str, *, finite: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{column!r} must be a number; got {value!r}")
    number = float(value)  # an int too large for a float raises OverflowError
    if finite and not math.isfinite(number):
        raise ValueError(f"{column!r} must be finite; got {value!r}")
    return number


def _blob(value: Any, column: str, width: int, *, nonnegative: bool) -> bytes:
    if not isinstance(value, str) or len(value) != 8 * width:
        shown = f"{len(value)} hex digits" if isinstance(value, str) else repr(value)
        raise ValueError(
            f"{column!r} must be {8 * width} hex digits ({width} float32); got {shown}"
        )
    blob = bytes.fromhex(value)
    if len(blob) != 4 * width:  # fromhex skips spaces
        raise ValueError(f"{column!r} must be {8 * width} hex digits without spaces")
    array = decode(blob, width, name=column)
    if not (np.abs(array) <= VALUE_MAX).all():  # NaN fails too
        raise ValueError(
            f"{column!r} holds NaN, infinity or a value beyond {VALUE_MAX:g} in magnitude, "
            "which adlstate no longer takes"
        )
    if nonnegative and (array < 0).any():
        raise ValueError(f"{column!r} holds negative path lengths")
    return blob


def _value(column: sa.Column[Any], value: Any, dim: int, n_joints: int) -> Any:
    """One field, checked against its column; returns the value to insert."""
    name = column.name
    if value is None:
        if not column.nullable:
            raise ValueError(f"{name!r} must not be null")
        return None
    if name == "embedding":
        return _blob(value, name, dim, nonnegative=False)
    if name == "motion":
        return _blob(value, name, n_joints, nonnegative=True)
    if name == "ts":
        number = _float(value, name)
        if not TIMESTAMP_MIN <= number < TIMESTAMP_MAX:
            raise ValueError(
                f"'ts' must be in [{TIMESTAMP_MIN:.0f}, {TIMESTAMP_MAX:.0f}); got {value!r}"
            )
        return number
    kind = column.type
    if isinstance(kind, sa.Boolean):
        if not isinstance(value, bool):
            raise ValueError(f"{name!r} must be true, false or null; got {value!r}")
        return value
    if isinstance(kind, sa.Integer):  # SmallInteger too
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{name!r} must be an integer; got {value!r}")
        top = len(STATES) - 1 if name == "state" else _INT_MAX
        if not 0 <= value <= top:
            raise ValueError(f"{name!r} must be in [0, {top}]; got {value!r}")
        return value
    if isinstance(kind, sa.Float):
        finite = name in ("mean_motion", "p_value")
        number = _float(value, name, finite=finite)
        if name == "mean_motion" and number < 0:
            raise ValueError(f"'mean_motion' must be >= 0; got {value!r}")
        if name == "p_value" and not 0.0 <= number <= 1.0:
            raise ValueError(f"'p_value' must be in [0, 1]; got {value!r}")
        return number
    if isinstance(kind, sa.String):
        try:
            return check_name(value, name)
        except AdlStateError as exc:
            raise ValueError(str(exc)) from None
    raise ValueError(f"{name!r} cannot be imported")  # a column of a kind unknown here


def _header(line: str) -> tuple[str, list[str]]:
    header = _loads(line)
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise ValueError("missing adlstate export header")
    if header.get("version") != VERSION:
        raise ValueError(f"export version {header.get('version')!r} is not supported")
    extra = set(header) - {"format", "version", "user", "columns"}
    if extra:
        raise ValueError(f"unknown header fields {sorted(extra)}")
    try:
        user = check_name(header.get("user"), "user")
    except AdlStateError as exc:
        raise ValueError(f"the header's user: {exc}") from None
    columns = header.get("columns")
    if not isinstance(columns, list) or not all(isinstance(c, str) for c in columns):
        raise ValueError(f"the header's 'columns' must be a list of names; got {columns!r}")
    unknown = sorted(set(columns) - set(COLUMNS))
    missing = sorted(_REQUIRED - set(columns))
    if unknown or missing or len(set(columns)) != len(columns):
        raise ValueError(
            f"the header's columns must be distinct names of {list(COLUMNS)} including "
            f"{sorted(_REQUIRED)}; unknown {unknown}, missing {missing}"
        )
    return user, columns


def _line(handle: TextIO, limit: int, number: int) -> str:
    line = handle.readline(limit + 1)
    if len(line) > limit:
        raise ValueError(f"line {number} is longer than {limit} characters")
    return line


def read(
    path: str | os.PathLike[str], dim: int, n_joints: int
) -> tuple[str, Iterator[dict[str, Any]]]:
    """The user name of an export and an iterator over its checked records.

    Each record maps every exported column to a checked value (absent
    nullable columns are None). The header is checked at once; a record
    when it is reached. Raises :class:`~adlstate.StoreError` naming the file, the
    line and the field.
    """
    where = check_path(path, "path")
    limit = 8 * (dim + n_joints) + _LINE_SLACK
    try:
        handle = open(where, encoding="utf-8", newline="\n")  # noqa: SIM115 (closed by records)
    except OSError as exc:
        raise StoreError(f"{where!r} is not an adlstate user export: {exc}", where) from None
    try:
        user, columns = _header(_line(handle, _LINE_SLACK, 1))
    except (ValueError, OverflowError) as exc:
        handle.close()
        raise StoreError(f"{where!r} is not an adlstate user export: {exc}", where) from None
    except BaseException:
        handle.close()
        raise
    table = [observations.c[name] for name in COLUMNS]
    keys = {*columns, "original_id"}

    def records() -> Iterator[dict[str, Any]]:
        number, previous = 1, 0
        with handle:
            while True:
                number += 1
                try:
                    line = _line(handle, limit, number)
                    if not line:
                        return
                    if not line.strip():
                        continue
                    record = _loads(line)
                    if not isinstance(record, dict):
                        raise ValueError("a record must be a JSON object")
                    if set(record) != keys:
                        unknown, missing = sorted(set(record) - keys), sorted(keys - set(record))
                        raise ValueError(
                            (f"unknown fields {unknown}" if unknown else "")
                            + (" and " if unknown and missing else "")
                            + (f"missing fields {missing}" if missing else "")
                        )
                    original = record["original_id"]
                    if isinstance(original, bool) or not isinstance(original, int):
                        raise ValueError(f"'original_id' must be an integer; got {original!r}")
                    if original <= previous:
                        raise ValueError(
                            f"'original_id' {original} does not follow {previous}: ids must "
                            "increase (none repeated)"
                        )
                    previous = original
                    yield {
                        column.name: _value(column, record.get(column.name), dim, n_joints)
                        for column in table
                    }
                except (ValueError, OverflowError) as exc:
                    raise StoreError(
                        f"{where!r} line {number} is not a valid adlstate export record: {exc}",
                        (where, number),
                    ) from None

    return user, records()
