"""The ``adlstate`` command: a thin layer over the public API.

Every command takes ``--db URL``: a path, ``sqlite:///path.db`` or a
PostgreSQL URL (default: ``$ADLSTATE_DB``, else ``adlstate.db`` in the
current folder).

Only ``seed`` creates a store, and only at a path (``observe`` could only
create an unseeded one, so it too needs a seeded store); every other command
needs an existing store and says so when there is none. On a PostgreSQL
server nothing is created by surprise: ``db upgrade`` creates the tables,
explicitly, and ``seed`` then fills them.

Output: text by default; ``--json`` prints JSON lines (one JSON object per
line: one per listed item, or a single one for a command that reports one
result), and the commands that list things also take ``--csv`` (a header
row, then one row per item). Bad input ends in one line on stderr,
``error: ...``, and exit status 2; ``observe`` names the offending line.
"""

from __future__ import annotations

import csv
import functools
import io
import json
import math
import os
import re
import sys
import zipfile
import zlib
from collections.abc import Callable, Sequence
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any, NoReturn, TypeVar

import click
import numpy as np
import sqlalchemy as sa

from adlstate.errors import (
    AdlStateError,
    AlreadySeededError,
    NotSeededError,
    UnknownLabelError,
    UnknownUserError,
)
from adlstate.state import State
from adlstate.store import Store, driver_message, engine_url, shown_url
from adlstate.store.integrity import rebuild, verify
from adlstate.tracker import Observation, Tracker
from adlstate.validation import TIMESTAMP_MAX

F = TypeVar("F", bound=Callable[..., Any])

DEFAULT_DB = "adlstate.db"
#: The columns of ``history`` and ``observe`` in text and CSV.
OBSERVATION_COLUMNS = ("id", "user", "timestamp", "state", "label", "s", "score", "p_value")


def _fail(message: str) -> NoReturn:
    # one line, whatever the message holds: a script reads the first line of stderr
    click.echo(f"error: {' '.join(message.splitlines())}", err=True)
    sys.exit(2)


def _cli_message(exc: BaseException) -> str:
    """An error as a command-line user reads it: no Python calls or types."""
    if isinstance(exc, NotSeededError):
        return "the store has no population seed yet: run `adlstate seed DATA.npz --db URL` first"
    if isinstance(exc, UnknownUserError):
        return f"unknown user {exc.value!r}; `adlstate users` lists the store's users"
    if isinstance(exc, AdlStateError):
        # "The 'embedding' parameter must ..." is Python's wording: a field or option here
        text = re.sub(r"\bThe '(\w+)' parameter\b", r"'\1'", str(exc))
        # a sentence of the library ("Unknown ADL 'x'; ...") as a line of the command's
        if re.match(r"[A-Z][a-z]", text):
            text = text[0].lower() + text[1:].removesuffix(".")
        return text
    if isinstance(exc, OSError):
        return str(exc)
    if isinstance(exc, KeyError):  # str(KeyError) is the repr of its key
        return f"missing {exc.args[0]!r}" if exc.args else "missing value"
    return str(exc)


def _guarded(function: F) -> F:
    """Turn adlstate's and the OS's errors into one line and exit status 2."""

    @functools.wraps(function)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return function(*args, **kwargs)
        except BrokenPipeError:
            # The reader went away (`adlstate history ann | head`): stop quietly,
            # and keep Python from complaining when it flushes stdout at exit.
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            sys.exit(0)
        except (AdlStateError, OSError, ValueError, KeyError) as exc:
            _fail(_cli_message(exc))

    return wrapper  # type: ignore[return-value]


# -- opening a store ----------------------------------------------------------


def _is_server(url: str) -> bool:
    return "://" in url and not url.startswith("sqlite")


def _sqlite_path(url: str) -> Path | None:
    """The file of a SQLite URL or path, the one a Store opens; None for an
    in-memory store."""
    database = sa.engine.make_url(engine_url(url)).database
    return None if database is None else Path(database)


def _require_store(url: str) -> None:
    """Fail unless an adlstate store exists at ``url``; creates nothing."""
    if _is_server(url):
        connect_to = engine_url(url)  # the schemes Store takes, named otherwise
        shown = shown_url(url)  # never the password
        try:
            engine = sa.create_engine(connect_to)
            try:
                with engine.connect() as connection:
                    exists = sa.inspect(connection).has_table("adlstate_meta")
            finally:
                engine.dispose()
        except sa.exc.SQLAlchemyError as exc:
            _fail(f"cannot reach the store at {shown!r}: {driver_message(exc)}")
        if not exists:
            # The URL is shown only to say which store; with its password
            # hidden it is no command to copy, so none is written out.
            _fail(
                f"no adlstate store at {shown!r}; create its tables by running "
                "`adlstate db upgrade` with the same --db URL as here, then seed it"
            )
        return
    path = _sqlite_path(url)
    if path is not None and (not path.is_file() or path.stat().st_size == 0):
        _fail(f"no store at {str(path)!r}; only `adlstate seed` creates one (seed it first)")


def _claim_a_new_store(url: str) -> list[Path]:
    """Create the database file at ``url`` if there is none, exclusively, and return
    it with SQLite's side files not there yet: what a failed ``seed`` may remove.
    None where a database is there already, or another process made it first."""
    path = None if _is_server(url) else _sqlite_path(url)
    if path is None:
        return []
    side = [Path(f"{path}-wal"), Path(f"{path}-shm")]
    try:
        os.close(os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644))
    except FileExistsError:
        return []
    except OSError:
        return []  # opening the store reports why the path cannot be written
    return [path, *(candidate for candidate in side if not candidate.exists())]


def _unseeded(url: str) -> bool:
    """Whether the store at ``url`` holds no seed (False where it cannot be read)."""
    try:
        with Store(url) as store:
            return store.latest_seed() is None
    except AdlStateError:
        return False


def _open_store(url: str, *, create: bool = False) -> Store:
    """The store at ``url``; with ``create``, a new one at a path (never on a server)."""
    if not create or _is_server(url):
        _require_store(url)
    return Store(url)


def _open_tracker(url: str, *, create: bool = False) -> Tracker:
    return Tracker(_open_store(url, create=create))


# -- output -------------------------------------------------------------------

db_option = click.option(
    "--db",
    "url",
    default=lambda: os.environ.get("ADLSTATE_DB", DEFAULT_DB),
    show_default="$ADLSTATE_DB or adlstate.db",
    help="The store: a path, sqlite:///path.db or a PostgreSQL URL.",
)
json_option = click.option(
    "--json", "as_json", is_flag=True, help="Print JSON lines (one object per line)."
)


def _listing(function: F) -> F:
    """The output options of a command that lists things: --json or --csv."""
    function = click.option(
        "--csv", "as_csv", is_flag=True, help="Print CSV: a header row, then one row per item."
    )(function)
    return json_option(function)


def _json_line(payload: Any) -> str:
    return json.dumps(_jsonable(payload), default=str, allow_nan=False)


def _jsonable(value: Any) -> Any:
    """``value`` with NaN and infinity (which JSON lacks) as None, in lists and dicts too."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {key: _jsonable(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(item) for item in value]
    return value


def _emit(as_json: bool, payload: dict[str, Any], text: str) -> None:
    """One result: a JSON object on one line, or text."""
    click.echo(_json_line(payload) if as_json else text)


def _emit_rows(
    rows: Sequence[dict[str, Any]],
    columns: Sequence[str],
    *,
    as_json: bool,
    as_csv: bool,
    empty: str,
    cell: Callable[[str, Any], str] | None = None,
) -> None:
    """A listing: JSON lines, CSV, or a tab-separated table with a header."""
    if as_json and as_csv:
        _fail("--json and --csv exclude each other; choose one")
    if as_json:
        for row in rows:
            click.echo(_json_line(row))
        return
    if as_csv:
        click.echo(_csv_line(columns), nl=False)
        for row in rows:
            click.echo(_csv_line([_csv_value(row.get(c)) for c in columns]), nl=False)
        return
    if not rows:
        click.echo(empty)
        return
    show = cell or _cell
    click.echo("\t".join(columns))
    for row in rows:
        click.echo("\t".join(show(c, row.get(c)) for c in columns))


def _csv_line(values: Sequence[Any]) -> str:
    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\n").writerow(values)
    return buffer.getvalue()


def _csv_value(value: Any) -> Any:
    """A CSV cell: empty for None, NaN or infinity; the full value otherwise."""
    value = _jsonable(value)
    return "" if value is None else value


def _cell(_: str, value: Any) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def _observation_dict(observation: Observation) -> dict[str, Any]:
    out = {k: getattr(observation, k) for k in observation.__dataclass_fields__}
    out["timestamp"] = observation.timestamp.isoformat()
    out["state"] = observation.state.value
    return out


def _observation_cell(column: str, value: Any) -> str:
    if column == "timestamp" and value is not None:
        return str(value)[:16].replace("T", " ")
    return _cell(column, value)


def _known_adls(tracker: Tracker, user: str | None) -> str:
    try:
        return ", ".join(repr(label) for label in tracker.activities(user))
    except UnknownUserError:
        return ", ".join(repr(label) for label in tracker.activities())


# -- commands -----------------------------------------------------------------


@click.group()
@click.version_option(package_name="adlstate")
def main() -> None:
    """Seen, unseen, atypical or no ADL: per-user activity tracking from motion.

    Output is text by default; --json prints JSON lines (one object per
    line) and listings also take --csv. Only `seed` creates a store, and
    only at a path (`db upgrade` creates the tables on a server).
    """


@main.command()
@click.option(
    "--out",
    "folder",
    default="adlstate-demo",
    show_default=True,
    help="Folder for the demo's database and plot.",
)
@click.option(
    "--days",
    type=click.IntRange(min=30),
    default=180,
    show_default=True,
    help="Days of simulated life (at least 30).",
)
@json_option
@_guarded
def demo(folder: str, days: int, as_json: bool) -> None:
    """Seed a population, simulate a household for months, and explain the decisions."""
    from adlstate import _demo

    summary = _demo.run(Path(folder), days=days, quiet=as_json)
    if as_json:
        click.echo(_json_line(summary))


#: How a file starts: a .npz is a zip archive (numpy.savez), a .npy one array.
_ZIP_STARTS = (b"PK\x03\x04", b"PK\x05\x06")
_NPY_START = b"\x93NUMPY"
#: The .npy header readers of numpy's public API, by format version.
_NPY_HEADERS = {
    (1, 0): np.lib.format.read_array_header_1_0,
    (2, 0): np.lib.format.read_array_header_2_0,
}
#: Errors of reading a damaged zip member, whose messages say what is wrong (numpy's
#: ValueErrors are not quoted: some advise loading the file unsafely).
_DAMAGED = (OSError, EOFError, zipfile.BadZipFile, zlib.error)


def _open_npz(data: str) -> Any:
    """The archive at ``data``, members unread; numpy's own dispatch on the first bytes,
    so that nothing but an archive is read (a .npy would be loaded whole, and numpy's
    message for other files advises loading them unsafely)."""
    with open(data, "rb") as handle:
        start = handle.read(len(_NPY_START))
    if start.startswith(_NPY_START):
        _fail(f"{data} holds one array, not an .npz file with labels, embeddings and motions")
    if not start.startswith(_ZIP_STARTS):
        _fail(f"{data} is not a NumPy .npz file; write one with numpy.savez")
    try:
        return np.load(data, allow_pickle=False)
    except (OSError, EOFError, zipfile.BadZipFile) as exc:
        _fail(f"{data} is not a NumPy .npz file ({exc}); write one with numpy.savez")
    except ValueError:
        _fail(f"{data} is not a NumPy .npz file; write one with numpy.savez")


def _check_member(arrays: Any, name: str, data: str) -> None:
    """Refuse the array ``name`` of ``arrays`` from its header, before it is read: not
    an array, Python objects, or more data claimed than the member holds (an
    allocation of the claimed shape would fail, or take the memory)."""
    archive = arrays.zip
    member = name if name in archive.namelist() else f"{name}.npy"  # numpy's own lookup
    try:
        with archive.open(member) as handle:
            try:
                version = np.lib.format.read_magic(handle)
            except ValueError:
                _fail(
                    f"the array {name!r} of {data} is not a NumPy array; write the file with "
                    "numpy.savez"
                )
            read = _NPY_HEADERS.get(version)
            if read is None:
                _fail(
                    f"the array {name!r} of {data} is in .npy format {version[0]}.{version[1]}, "
                    "which is not read here; save it as plain numbers or strings"
                )
            shape, _, dtype = read(handle)
            header = handle.tell()
    except _DAMAGED as exc:
        _fail(f"the array {name!r} of {data} cannot be read ({exc}): the file is damaged")
    except ValueError:
        _fail(f"the array {name!r} of {data} has a damaged header: the file is damaged")
    text = name in ("labels", "groups")
    if dtype.hasobject:
        _fail(
            f"the array {name!r} of {data} holds Python objects; save it as "
            f"{'strings' if text else 'numbers'}, e.g. numpy.savez(path, {name}=numpy.array("
            f"{name}, dtype={'str' if text else 'float'}))"
        )
    claimed = math.prod(shape) * dtype.itemsize
    held = archive.getinfo(member).file_size - header
    if claimed > held:
        _fail(
            f"the array {name!r} of {data} claims shape {shape} of {dtype} ({claimed:,} "
            f"bytes) but holds {held:,} bytes: the file is damaged"
        )


def _load_seed_file(data: str) -> tuple[list[str], Any, Any, list[str | int] | None]:
    arrays = _open_npz(data)
    with arrays:
        missing = {"labels", "embeddings", "motions"} - set(arrays.files)
        if missing:
            _fail(
                f"{data} lacks the arrays {', '.join(sorted(missing))} (it has "
                f"{', '.join(arrays.files) or 'none'})"
            )
        loaded = {}
        for name in ("labels", "embeddings", "motions", "groups"):
            if name not in arrays.files:  # only groups may be missing here
                continue
            _check_member(arrays, name, data)
            try:
                loaded[name] = arrays[name]
            except _DAMAGED as exc:  # a damaged member's data
                _fail(f"the array {name!r} of {data} cannot be read ({exc}): the file is damaged")
            except ValueError:
                _fail(f"the array {name!r} of {data} cannot be read: the file is damaged")
            except MemoryError:
                _fail(f"the array {name!r} of {data} is too large to load into memory")
    labels = loaded["labels"]
    if labels.dtype.kind == "S":
        # bytes are not text: str() of them would store "b'...'" as the label
        _fail(
            f"the array 'labels' of {data} holds bytes ({labels.dtype}), not strings; save "
            "them as str, e.g. numpy.char.decode(labels, 'utf-8')"
        )
    if labels.ndim != 1 or labels.dtype.kind not in "iuU":
        _fail(
            f"the array 'labels' of {data} must name each row's ADL, as strings or integers "
            f"in one dimension; got {labels.dtype} of shape {labels.shape}"
        )
    groups = loaded.get("groups")
    named: list[str | int] | None = None
    if groups is not None:
        kind = groups.dtype.kind
        if groups.ndim != 1 or kind not in "iuU":
            _fail(
                f"the array 'groups' of {data} must name each row's subject, as strings or "
                f"integers in one dimension; got {groups.dtype} of shape {groups.shape}"
            )
        named = [str(x) if kind == "U" else int(x) for x in groups]
        if len(named) != len(labels):  # before a store is made for it
            _fail(
                f"the array 'groups' of {data} names {len(named)} rows' subjects; the seed "
                f"has {len(labels)} rows"
            )
    return [str(x) for x in labels], loaded["embeddings"], loaded["motions"], named


def _gate_text(tracker: Tracker) -> str:
    gate = tracker.gate
    return (
        f"motion gate: mean joint motion <= M_min = {gate.m_min:.4g} is non-ADL, >= M_max = "
        f"{gate.m_max:.4g} is atypical or non-ADL (in the motion vectors' unit: joint path "
        "length per window)"
    )


@main.command()
@click.argument("data", type=click.Path(exists=True, dir_okay=False))
@click.option("--reseed", is_flag=True, help="Add a new seed version to a seeded store.")
@db_option
@json_option
@_guarded
def seed(data: str, reseed: bool, url: str, as_json: bool) -> None:
    """Seed the store from an .npz file with arrays labels, embeddings, motions.

    An array groups, if there is one, names who performed each row (strings or
    integers): users are then calibrated on how a seed person repeats themselves
    (see Tracker.seed). Creates the store at a path if there is none.
    """
    labels, embeddings, motions, groups = _load_seed_file(data)
    made = _claim_a_new_store(url)
    try:
        with _open_tracker(url, create=True) as tracker:
            try:
                version = tracker.seed(labels, embeddings, motions, reseed=reseed, groups=groups)
            except AlreadySeededError as error:
                _fail(
                    f"the store already has seed version {error.value}; use --reseed to add a "
                    "new version"
                )
            text = (
                f"seed version {version}: {len(labels)} embeddings of {len(set(labels))} ADLs; "
                f"{_gate_text(tracker)}"
            )
            gate = tracker.gate
    except BaseException:
        # A store this command made and could not seed is no store (only `seed` makes
        # one), unless another process seeded it meanwhile: theirs, kept.
        if made and _unseeded(url):
            for path in made:
                path.unlink(missing_ok=True)
        raise
    _emit(as_json, {"seed_version": version, "m_min": gate.m_min, "m_max": gate.m_max}, text)


class _BadLineError(Exception):
    """A line of ``observe``'s input that cannot be decided."""


def _timestamp(value: Any) -> Any:
    if isinstance(value, str):
        try:
            return datetime.fromisoformat(value)
        except ValueError:
            raise _BadLineError(
                f"'timestamp' must be ISO 8601 (e.g. 2026-03-01T10:00:00+00:00) or epoch "
                f"seconds; got {value!r}"
            ) from None
    if value is not None and (isinstance(value, bool) or not isinstance(value, int | float)):
        raise _BadLineError(f"'timestamp' must be ISO 8601 or epoch seconds; got {value!r}")
    return value


def _parse_line(line: str) -> dict[str, Any]:
    try:
        record = json.loads(line)
    except json.JSONDecodeError as exc:
        raise _BadLineError(f"not JSON ({exc.msg} at column {exc.colno})") from None
    if not isinstance(record, dict):
        raise _BadLineError(f"expected a JSON object with user, embedding and motion; got {line!r}")
    missing = [key for key in ("user", "embedding", "motion") if key not in record]
    if missing:
        raise _BadLineError(f"missing {', '.join(repr(k) for k in missing)}")
    unknown = sorted(set(record) - {"user", "embedding", "motion", "timestamp", "label"})
    if unknown:
        raise _BadLineError(
            f"unknown field {unknown[0]!r}; a line has user, embedding, motion and optionally "
            "timestamp and label"
        )
    record["timestamp"] = _timestamp(record.get("timestamp"))
    return record


@main.command()
@click.option(
    "--new-activity",
    is_flag=True,
    help="Let a label nobody knows start a new ADL (else it is refused as a likely typo).",
)
@click.option(
    "--skip-bad-lines",
    is_flag=True,
    help="Report a bad line on stderr and go on; a count of skipped lines comes at the end.",
)
@db_option
@_listing
@_guarded
def observe(
    new_activity: bool, skip_bad_lines: bool, url: str, as_json: bool, as_csv: bool
) -> None:
    """Decide observations read as JSON lines on stdin, and store them.

    Each line: {"user": ..., "embedding": [...], "motion": [...]}, with
    optional "timestamp" (ISO 8601, naive meaning UTC, or epoch seconds)
    and "label" (a known ADL: enrolment or confirmation). Each line is
    stored when its output is printed; on a bad line the command stops,
    the lines before it kept, unless --skip-bad-lines. The store must be
    seeded (`adlstate seed`).
    """
    if as_json and as_csv:
        _fail("--json and --csv exclude each other; choose one")
    stored = skipped = 0
    with _open_tracker(url) as tracker:
        tracker.gate  # noqa: B018  (fails at once, before reading stdin, when not seeded)
        if as_csv:
            click.echo(_csv_line(OBSERVATION_COLUMNS), nl=False)
        for number, line in enumerate(sys.stdin, start=1):
            if not line.strip():
                continue
            try:
                record = _parse_line(line)
                made = tracker.observe(
                    record["user"],
                    record["embedding"],
                    record["motion"],
                    timestamp=record["timestamp"],
                    label=record.get("label"),
                    new_activity=new_activity,
                )
            except (_BadLineError, AdlStateError) as exc:
                if isinstance(exc, UnknownLabelError):
                    message = (
                        f"unknown ADL {exc.value!r} for user {record['user']!r}; known: "
                        f"{_known_adls(tracker, record['user'])}; use --new-activity to start "
                        "a new one"
                    )
                else:
                    message = _cli_message(exc) if isinstance(exc, AdlStateError) else str(exc)
                if not skip_bad_lines:
                    kept = f"; the {stored} line(s) before it were stored" if stored else ""
                    _fail(f"line {number}: {message}{kept}")
                skipped += 1
                click.echo(f"skipped line {number}: {message}", err=True)
                continue
            stored += 1
            row = _observation_dict(made)
            if as_json:
                click.echo(_json_line(row))
            elif as_csv:
                click.echo(_csv_line([_csv_value(row[c]) for c in OBSERVATION_COLUMNS]), nl=False)
            else:
                click.echo(f"{made.id}\t{made.user}\t{made.state.value}\t{made.label or '-'}")
    if skip_bad_lines:
        click.echo(f"stored {stored} observation(s); skipped {skipped} bad line(s)", err=True)


@main.command()
@click.argument("user")
@click.option(
    "--limit",
    type=click.IntRange(min=0),
    default=None,
    help="Only the last LIMIT observations (LIMIT >= 0).",
)
@db_option
@_listing
@_guarded
def history(user: str, limit: int | None, url: str, as_json: bool, as_csv: bool) -> None:
    """A user's observations, oldest first."""
    with _open_tracker(url) as tracker:
        items = list(tracker.history(user))
    if limit is not None:
        items = items[len(items) - limit :] if limit else []
    rows = [_observation_dict(o) for o in items]
    _emit_rows(
        rows,
        OBSERVATION_COLUMNS,
        as_json=as_json,
        as_csv=as_csv,
        empty=f"no observations of {user!r}",
        cell=_observation_cell,
    )


@main.command()
@click.argument("user", required=False)
@db_option
@_listing
@_guarded
def adls(user: str | None, url: str, as_json: bool, as_csv: bool) -> None:
    """The ADLs the store knows, and with USER that user's own classes.

    Columns: the ADL, its members in the population seed, and with USER the
    user's own performances of it and where the user's space takes it from
    ("population" until the user has enough of their own, then "own"; "none"
    for a new ADL of theirs not yet in their space).
    """
    with _open_tracker(url) as tracker:
        rows = tracker.activity_table(user)
    columns = ("adl", "population", "own", "space") if user is not None else ("adl", "population")
    _emit_rows(
        rows,
        columns,
        as_json=as_json,
        as_csv=as_csv,
        empty="no ADLs: the store has no seed yet (`adlstate seed DATA.npz`)",
    )


def _name_option(item: str, count: int) -> tuple[int, str]:
    index, _, label = item.partition("=")
    if not count:
        _fail(f"--name {item!r}: there is no candidate to name")
    if not index.isdigit() or not label or int(index) >= count:
        last = "0" if count == 1 else f"0 to {count - 1}"
        _fail(
            f"--name takes INDEX=LABEL with INDEX a listed candidate ({last}) and a "
            f"non-empty LABEL; got {item!r}"
        )
    return int(index), label


@main.command()
@click.argument("user")
@click.option(
    "--min-size",
    type=click.IntRange(min=3),
    default=3,
    show_default=True,
    help="Smallest group reported (at least 3).",
)
@click.option(
    "--name",
    "names",
    multiple=True,
    metavar="INDEX=LABEL",
    help="Name candidate INDEX as ADL LABEL (repeatable).",
)
@db_option
@_listing
@_guarded
def discover(
    user: str, min_size: int, names: tuple[str, ...], url: str, as_json: bool, as_csv: bool
) -> None:
    """Group a user's unseen performances into candidate new ADLs; optionally name them."""
    with _open_tracker(url) as tracker:
        candidates = tracker.discover(user, min_size=min_size)
        wanted = [_name_option(item, len(candidates)) for item in names]
        named: dict[int, str] = {}
        for index, label in wanted:
            tracker.name_activity(user, candidates[index], label)
            named[index] = label
    rows: list[dict[str, Any]] = [
        {
            "index": c.index,
            "size": c.size,
            "nearest_known": None if c.nearest_known is None else c.nearest_known[0],
            "spreads": None if c.nearest_known is None else c.nearest_known[1],
            # a list in JSON; ids separated by spaces in a table or CSV cell
            "representatives": (
                list(c.representatives) if as_json else " ".join(map(str, c.representatives))
            ),
            "named": named.get(c.index),
        }
        for c in candidates
    ]
    _emit_rows(
        rows,
        ("index", "size", "nearest_known", "spreads", "representatives", "named"),
        as_json=as_json,
        as_csv=as_csv,
        empty=f"no candidate new ADL among {user}'s unseen performances",
    )


#: The longest window of N days: the span of time a store holds (1970 to 9999).
MAX_WINDOW_DAYS = int(TIMESTAMP_MAX // 86400)


def _window(value: str) -> str | timedelta:
    if value in ("day", "week", "month"):
        return value
    # isdecimal: the digits int() reads as they look (isdigit takes superscripts too)
    if value.endswith("d") and value[:-1].isdecimal() and value[:-1].isascii():
        days = int(value[:-1])
        if 1 <= days <= MAX_WINDOW_DAYS:
            return timedelta(days=days)
    raise click.BadParameter(
        f"use day, week, month or Nd (N days, 1 to {MAX_WINDOW_DAYS}); got {value!r}"
    )


def _moment(option: str, value: str | None) -> datetime | None:
    if value is None:
        return None
    try:
        moment = datetime.fromisoformat(value)
    except ValueError:
        _fail(f"{option} must be an ISO 8601 date or time (e.g. 2026-03-01); got {value!r}")
    return moment if moment.tzinfo else moment.replace(tzinfo=UTC)


@main.command()
@click.argument("users", nargs=-1, required=True)
@click.option(
    "--adl", "adls", multiple=True, help="An ADL (repeatable: one panel each); all by default."
)
@click.option("--by", "window", default="week", show_default=True, help="day, week, month or Nd.")
@click.option(
    "--metric", "metrics", multiple=True, help="Metrics to show (repeatable); all by default."
)
@click.option("--start", default=None, help="Start (ISO 8601, UTC when no zone is given).")
@click.option("--end", default=None, help="End, excluded (ISO 8601).")
@click.option(
    "--per-user",
    is_flag=True,
    help="One trend per user (a breakdown of the cohort) on common windows.",
)
@click.option(
    "--detect/--no-detect",
    default=True,
    show_default=True,
    help="Mark change points (CUSUM) on the metrics shown.",
)
@click.option(
    "--format",
    "output",
    type=click.Choice(["table", "json", "csv"]),
    default="table",
    show_default=True,
    help="table, json (JSON lines, the same as --json) or csv (the same as --csv).",
)
@click.option(
    "--plot",
    "plot_path",
    default=None,
    metavar="FILE.png",
    help="Also draw the first metric to this PNG file (needs the 'plot' extra).",
)
@db_option
@_listing
@_guarded
def trend(
    users: tuple[str, ...],
    adls: tuple[str, ...],
    window: str,
    metrics: tuple[str, ...],
    start: str | None,
    end: str | None,
    per_user: bool,
    detect: bool,
    output: str,
    plot_path: str | None,
    url: str,
    as_json: bool,
    as_csv: bool,
) -> None:
    """Windowed trends of USERS (one, several, or 'all'): rates, S, motion, drift.

    JSON lines: one object per trend (an ADL, and with --per-user a user),
    holding its windows and change points. CSV: one row per window.
    """
    from adlstate import trends as trends_module

    flag = "json" if as_json else "csv" if as_csv else None
    if (as_json and as_csv) or (flag and output not in ("table", flag)):
        _fail("choose one output: --json, --csv or --format")
    output = flag or output
    by = _window(window)
    shown = list(metrics) or list(trends_module.METRICS)
    unknown = [m for m in shown if m not in trends_module.METRICS]
    if unknown:
        _fail(f"unknown metric {unknown[0]!r}; choose from {', '.join(trends_module.METRICS)}")
    period = {"start": _moment("--start", start), "end": _moment("--end", end)}
    cohort = None if users == ("all",) else list(users)
    options: dict[str, Any] = {"by": by, "detect": shown if detect else (), **period}
    results: list[tuple[str | None, Any]] = []
    asked: list[str | None] = list(adls) or [None]
    # the library refuses an unknown user or ADL (naming the ADLs it knows)
    with _open_store(url) as store:
        for one in asked:
            if per_user:
                each = trends_module.trend_per_user(store, cohort, adl=one, **options)
                if len(each) < 2:
                    _fail("--per-user breaks a cohort down: give several users, or 'all'")
                results += list(each.items())
            else:
                results.append((None, trends_module.trend(store, cohort, adl=one, **options)))
    if output == "json":
        for _, result in results:
            click.echo(_json_line(result.to_dict()))
    elif output == "csv":
        click.echo(_csv_line(["users", "adl", "start", *shown]), nl=False)
        for user, result in results:
            who = user or ("all" if users == ("all",) else "+".join(result.users))
            for record in result.to_records():
                cells = [who, result.adl or "", record["start"][:10]]
                cells += [_csv_value(record[m]) for m in shown]
                click.echo(_csv_line(cells), nl=False)
    else:
        for user, result in results:
            who = user or ", ".join(result.users)
            click.echo(f"# {who}: {result.adl or 'all ADLs'}, by {result.by}")
            click.echo("\t".join(["start", *shown]))
            for record in result.to_records():
                cells = [record["start"][:10]] + [
                    "-" if record[m] is None else f"{record[m]:.4g}" for m in shown
                ]
                click.echo("\t".join(cells))
            for change in result.changes:
                click.echo(
                    f"change point: {change.metric} went {change.direction} from the "
                    f"window of {change.when:%Y-%m-%d}"
                )
    if plot_path:
        try:
            trends_module.plot([result for _, result in results], shown[0], plot_path)
        except ImportError:
            click.echo(
                "error: --plot needs matplotlib: pip install 'adlstate[plot]' (the 'plot' "
                "extra); the trend above was printed without the plot",
                err=True,
            )
            sys.exit(1)
        if output == "table":
            click.echo(f"plot written to {plot_path}")


@main.command("verify")
@db_option
@json_option
@_guarded
def verify_command(url: str, as_json: bool) -> None:
    """Recompute every class statistic from the log and report mismatches (exit 1 if any)."""
    with _open_store(url) as store:
        problems = verify(store)
    _emit(
        as_json,
        {"ok": not problems, "mismatches": [p.__dict__ for p in problems]},
        "ok: every class statistic matches the log"
        if not problems
        else "\n".join(
            f"mismatch: user {p.user!r} class {p.label!r} {p.field}: stored {p.stored}, "
            f"log gives {p.recomputed}"
            for p in problems
        ),
    )
    if problems:
        sys.exit(1)


@main.command("rebuild")
@db_option
@json_option
@_guarded
def rebuild_command(url: str, as_json: bool) -> None:
    """Rewrite every class statistic from the observation log."""
    with _open_store(url) as store:
        count = rebuild(store)
    _emit(as_json, {"rebuilt": count}, f"rebuilt {count} class statistics from the log")


@main.group()
def db() -> None:
    """Schema migrations."""


@db.command("upgrade")
@db_option
@json_option
@_guarded
def db_upgrade(url: str, as_json: bool) -> None:
    """Apply every migration the store lacks; on a server, creates a new store's tables."""
    if not _is_server(url):
        _require_store(url)  # at a path only `seed` creates a store
    with Store(url) as store:
        store.upgrade()
        revision = store.revision()
    _emit(as_json, {"revision": revision}, f"at revision {revision} (newest known)")


@db.command("current")
@db_option
@json_option
@_guarded
def db_current(url: str, as_json: bool) -> None:
    """Print the store's schema revision."""
    with _open_store(url) as store:
        revision = store.revision()
    _emit(
        as_json,
        {"revision": revision, "head": Store.newest_revision()},
        f"{revision} (newest known: {Store.newest_revision()})",
    )


@main.command("export-user")
@click.argument("user")
@click.argument("path", type=click.Path(dir_okay=False))
@db_option
@json_option
@_guarded
def export_user(user: str, path: str, url: str, as_json: bool) -> None:
    """Write one user's data to a portable file."""
    with _open_store(url) as store:
        count = store.export_user(user, path)
    _emit(
        as_json,
        {"user": user, "observations": count, "path": path},
        f"exported {count} observations of {user!r} to {path}",
    )


@main.command("import-user")
@click.argument("path", type=click.Path(exists=True, dir_okay=False))
@click.option("--as", "name", default=None, help="Import under another name.")
@db_option
@json_option
@_guarded
def import_user(path: str, name: str | None, url: str, as_json: bool) -> None:
    """Add a user from an export file to a seeded store."""
    with _open_store(url) as store:
        user, count = store.import_user(path, name=name)
    _emit(
        as_json, {"user": user, "observations": count}, f"imported {count} observations as {user!r}"
    )


@main.command("delete-user")
@click.argument("user")
@click.option("--yes", is_flag=True, help="Do not ask for confirmation.")
@db_option
@json_option
@_guarded
def delete_user(user: str, yes: bool, url: str, as_json: bool) -> None:
    """Erase a user and all their data, atomically."""
    with _open_store(url) as store:
        store.user_id(user)  # an unknown user is refused before the question
        if not yes and not click.confirm(f"Erase all data of {user!r}?", default=False):
            _fail("not confirmed; nothing was deleted")
        count = store.delete_user(user)
    _emit(as_json, {"user": user, "deleted": count}, f"erased {user!r}: {count} observations")


#: The states' columns of ``adlstate users``, most common first.
STATES = (State.SEEN, State.ATYPICAL, State.UNSEEN, State.NON_ADL)


@main.command()
@db_option
@_listing
@_guarded
def users(url: str, as_json: bool, as_csv: bool) -> None:
    """The users in the store and how their observations were decided."""
    with _open_store(url) as store:
        counts = store.state_counts()
    rows = [
        {"user": name, "observations": sum(found.values())}
        | {state.value: found[state] for state in STATES}
        for name, found in sorted(counts.items())
    ]
    columns = ("user", "observations", *(state.value for state in STATES))
    _emit_rows(rows, columns, as_json=as_json, as_csv=as_csv, empty="no users")


if __name__ == "__main__":  # pragma: no cover
    main()
