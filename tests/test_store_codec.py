"""adlstate.store.codec: every array's bytes in the database, and blobs that cannot be."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from adlstate import StoreError
from adlstate.store.codec import (
    CorruptBlobError,
    CorruptDataError,
    check_values,
    decode,
    decode_float64,
    decode_rows,
    encode,
    encode_float64,
)

# Every bit pattern, NaN payloads and signed zeros included: storage must not touch them.
float32_arrays = hnp.arrays(
    np.float32,
    st.tuples(st.integers(0, 6), st.integers(1, 9)),
    elements=st.floats(width=32, allow_nan=True, allow_infinity=True),
)
float64_arrays = hnp.arrays(
    np.float64,
    st.integers(0, 40),
    elements=st.floats(allow_nan=True, allow_infinity=True),
)


@given(float32_arrays)
def test_float32_rows_round_trip_bit_for_bit(rows: np.ndarray) -> None:
    blob = encode(rows)
    assert len(blob) == 4 * rows.size
    back = decode(blob, rows.shape[1], name="embedding")
    assert back.shape == rows.shape and back.dtype == np.float32
    assert back.tobytes() == rows.tobytes()
    blobs = [encode(row) for row in rows]
    if not np.isfinite(rows).all():
        # rows read back from the store: what it never writes is refused (below)
        with pytest.raises(CorruptDataError):
            decode_rows(blobs, rows.shape[1], name="embedding")
        return
    each = decode_rows(blobs, rows.shape[1], name="embedding")
    assert each.shape == rows.shape and each.tobytes() == rows.tobytes()


@given(float64_arrays)
def test_float64_statistics_round_trip_bit_for_bit(values: np.ndarray) -> None:
    back = decode_float64(encode_float64(values), len(values), name="centroid")
    assert back.dtype == np.float64 and back.tobytes() == values.tobytes()
    back[...] = 0.0  # a writable copy: the caller may keep and change it


def test_storage_is_little_endian_whatever_the_input() -> None:
    big = np.array([1.5, -2.0], dtype=">f8")
    assert encode(big) == np.array([1.5, -2.0], dtype="<f4").tobytes()
    assert encode_float64(big) == bytes.fromhex("000000000000f83f00000000000000c0")
    assert decode(encode([1.5, -2.0])).tolist() == [1.5, -2.0]


def test_a_float64_statistic_is_not_rounded_to_float32() -> None:
    third = np.array([1.0 / 3.0])
    assert decode_float64(encode_float64(third))[0] == third[0]
    assert float(decode(encode(third))[0]) != third[0]


def test_buffers_from_a_driver_decode_like_bytes() -> None:
    blob = encode(np.arange(6.0).reshape(2, 3))
    for given_blob in (memoryview(blob), bytearray(blob)):
        assert decode(given_blob, 3).tolist() == [[0, 1, 2], [3, 4, 5]]
    assert decode_rows([memoryview(encode([1, 2])), encode([3, 4])]).tolist() == [[1, 2], [3, 4]]


def test_no_rows_keep_their_width() -> None:
    assert decode(b"", 16).shape == (0, 16)
    assert decode_rows([], 16).shape == (0, 16)
    assert decode_rows([]).shape == (0, 0)
    assert decode_float64(b"").shape == (0,)


@pytest.mark.parametrize(
    ("read", "fragment", "value"),
    [
        (
            lambda: decode(b"\0" * 10, name="embedding"),
            "'embedding' holds 10 bytes, not whole float32 values",
            ("embedding", 10, 4),
        ),
        (
            lambda: decode(b"\0" * 40, 16, name="embedding"),
            "'embedding' holds 40 bytes, not whole rows of 16 float32 values (64 bytes each)",
            ("embedding", 40, 64),
        ),
        (
            lambda: decode(b"", 0, name="motion"),
            "cannot be rows of 0 values",
            ("motion", 0, 0),
        ),
        (
            lambda: decode_rows([encode(np.ones(19)), encode(np.ones(18))], name="motion"),
            "'motion' holds 72 bytes where each row holds 76 (19 float32 values)",
            ("motion", 72, 76),
        ),
        (
            lambda: decode_rows([encode(np.ones(15))], 16, name="embedding"),
            "'embedding' holds 60 bytes where each row holds 64 (16 float32 values)",
            ("embedding", 60, 64),
        ),
        (
            lambda: decode_rows([b"\0" * 6, b"\0" * 6], name="embedding"),
            "'embedding' holds 6 bytes: not one or more float32 values",
            ("embedding", 6, 6),
        ),
        (
            lambda: decode_rows([b""], name="embedding"),
            "'embedding' holds 0 bytes: not one or more float32 values",
            ("embedding", 0, 0),
        ),
        (
            lambda: decode_float64(b"\0" * 12, name="scores"),
            "'scores' holds 12 bytes, not whole float64 values",
            ("scores", 12, 8),
        ),
        (
            lambda: decode_float64(encode_float64(np.zeros(15)), 16, name="centroid"),
            "'centroid' holds 15 float64 values where 16 were expected (120 bytes, not 128)",
            ("centroid", 120, 128),
        ),
    ],
)
def test_a_blob_of_the_wrong_length_names_its_column_and_lengths(read, fragment, value) -> None:
    with pytest.raises(CorruptBlobError) as caught:
        read()
    assert fragment in str(caught.value)
    assert caught.value.value == value
    # a StoreError (what a store read raises) and a ValueError (a bad value)
    assert isinstance(caught.value, StoreError) and isinstance(caught.value, ValueError)


def test_a_corrupt_blob_in_the_store_is_a_store_error(make_tracker, tmp_path) -> None:
    import sqlalchemy as sa

    from adlstate.store.schema import observations

    tracker = make_tracker(str(tmp_path / "a.db"))
    made = tracker.observe("ann", np.ones(16), np.ones(19), label="adl_00")
    with tracker.store.transaction() as connection:
        connection.execute(
            sa.update(observations).where(observations.c.id == made.id).values(embedding=b"\0" * 9)
        )
    with pytest.raises(CorruptBlobError, match="'embedding' holds 9 bytes"):
        tracker.store.members(tracker.store.user_id("ann"), "adl_00", 16)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_stored_rows_that_are_not_finite_are_refused_naming_the_row(bad) -> None:
    # was: a NaN seed row or observation was decoded, and NaN distances, decisions
    # and class statistics followed (and were stored in turn)
    rows = np.ones((3, 4), dtype=np.float32)
    rows[2, 1] = bad
    blobs = [encode(row) for row in rows]
    with pytest.raises(CorruptDataError) as caught:
        decode_rows(blobs, 4, name="embedding", ids=[7, 8, 9])
    assert f"'embedding' of row 9 holds {bad} at index 1" in str(caught.value)
    assert caught.value.value[:2] == ("embedding", 9)
    assert isinstance(caught.value, StoreError) and isinstance(caught.value, ValueError)
    # no ids: the row's position in the read
    with pytest.raises(CorruptDataError, match="row 2 of the read"):
        decode_rows(blobs, 4, name="embedding")


@pytest.mark.parametrize(
    ("values", "types", "options", "fragment", "value"),
    [
        ([0, 3, 99], (int,), {"within": (0, 4)}, "is int 99", ("state", 30, 99)),
        ([0, -1], (int,), {"within": (0, 4)}, "is int -1", ("state", 20, -1)),
        ([0, "dancing"], (int,), {}, "is str 'dancing'", ("state", 20, "dancing")),
        ([1, True], (int,), {}, "is bool True", ("state", 20, True)),
        ([1.5, None], (float, int), {}, "is NoneType None", ("state", 20, None)),
        ([1.0, np.nan], (float,), {"within": (0.0, 10.0)}, "is float nan", ("state", 20, None)),
    ],
)
def test_stored_values_the_store_never_writes_are_refused(
    values, types, options, fragment, value
) -> None:
    ids = [10, 20, 30][: len(values)]
    with pytest.raises(CorruptDataError) as caught:
        check_values(values, "state", types, ids=ids, **options)
    assert fragment in str(caught.value) and "never stores" in str(caught.value)
    if value[2] is not None:
        assert caught.value.value == value
    else:
        assert caught.value.value[:2] == value[:2]


def test_stored_values_the_store_writes_pass() -> None:
    check_values([0, 1, 2, 3], "state", (int,), within=(0, 4))
    check_values([None, 1.5, 2], "s", (float, int), nullable=True)
    check_values([], "ts", (float,), within=(0.0, 1.0))
