"""The command line: every command documented, errors in CLI terms on one
line, validated options, JSON lines and CSV everywhere, no store created by
surprise."""

from __future__ import annotations

import csv
import io
import json
import sqlite3
import subprocess
import sys
import zipfile
from pathlib import Path

import click
import numpy as np
import pytest
import sqlalchemy as sa
from click.testing import CliRunner

from adlstate import Tracker
from adlstate.cli import main
from adlstate.simulate import World
from adlstate.store import _migrate, shown_url

README = (Path(__file__).resolve().parent.parent / "README.md").read_text()
#: Words of Python, not of the command line: no error message may show them.
PYTHONIC = (
    "Traceback", "reseed=True", "Tracker.", "KeyError", "pickled", "INDEX below", "Error:",
    "' parameter",
)  # fmt: skip


def all_commands(group: click.Group, prefix: str = ""):
    for name, command in group.commands.items():
        yield f"{prefix}{name}", command
        if isinstance(command, click.Group):
            yield from all_commands(command, f"{prefix}{name} ")


COMMANDS = [name for name, _ in all_commands(main)]


@pytest.mark.parametrize("name", COMMANDS)
def test_every_command_has_help_and_is_in_the_readme(name) -> None:
    command = dict(all_commands(main))[name]
    assert command.help and command.help.strip(), f"`adlstate {name}` has no help text"
    result = CliRunner().invoke(main, [*name.split(), "--help"])
    assert result.exit_code == 0 and "Usage" in result.output
    if not isinstance(command, click.Group):
        assert f"`{name}`" in README, f"README.md leaves out `{name}`"


def _invoke(args, stdin=None):
    return CliRunner().invoke(main, args, input=stdin)


def _lines(e, m, user="ann", **extra) -> str:
    return "\n".join(
        json.dumps(
            {"user": user, "embedding": e[i].tolist(), "motion": m[i].tolist()}
            | {key: value[i] if isinstance(value, list) else value for key, value in extra.items()}
        )
        for i in range(len(e))
    )


@pytest.fixture
def seeded_db(tmp_path):
    world = World(dim=8, n_adls=3, seed=4)
    labels, embeddings, motions = world.seed_set(per_class=20)
    data = tmp_path / "seed.npz"
    np.savez(data, labels=np.array(labels), embeddings=embeddings, motions=motions)
    db = str(tmp_path / "cli.db")
    result = _invoke(["seed", str(data), "--db", db, "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.output)["seed_version"] == 1
    return db, world


def test_seed_prints_the_gate_with_its_units(tmp_path) -> None:
    world = World(dim=8, n_adls=3, seed=4)
    labels, embeddings, motions = world.seed_set(per_class=20)
    data = tmp_path / "seed.npz"
    np.savez(data, labels=np.array(labels), embeddings=embeddings, motions=motions)
    result = _invoke(["seed", str(data), "--db", str(tmp_path / "new.db")])
    assert result.exit_code == 0, result.output
    assert "M_min = " in result.output and "joint path length per window" in result.output
    assert "MotionGate(" not in result.output


def test_seed_takes_who_performed_each_row(tmp_path) -> None:
    world = World(dim=8, n_adls=3, seed=4)
    labels, embeddings, motions = world.seed_set(per_class=20)
    people = np.array([f"p{i % 4}" for i in range(len(labels))])
    data, db = tmp_path / "seed.npz", str(tmp_path / "named.db")
    np.savez(data, labels=np.array(labels), embeddings=embeddings, motions=motions, groups=people)
    assert _invoke(["seed", str(data), "--db", db]).exit_code == 0
    with Tracker(db) as tracker:
        assert tracker.personal_min == 2  # a user's class is theirs from two performances
        assert tracker._require_population().groups is not None
    for bad in (np.ones((len(labels), 2), dtype=int), np.linspace(0, 1, len(labels))):
        np.savez(data, labels=np.array(labels), embeddings=embeddings, motions=motions, groups=bad)
        refused = _invoke(["seed", str(data), "--db", str(tmp_path / "other.db")])
        assert refused.exit_code != 0 and "the array 'groups' of" in refused.stderr
    np.savez(data, labels=np.array(labels), embeddings=embeddings, motions=motions, groups=[1, 2])
    refused = _invoke(["seed", str(data), "--db", str(tmp_path / "other.db")])
    assert refused.exit_code == 2 and "names 2 rows' subjects; the seed has 60 rows" in (
        refused.stderr
    )
    assert not (tmp_path / "other.db").exists()  # refused before a store was made
    blank = people.copy()
    blank[7] = " "
    np.savez(data, labels=np.array(labels), embeddings=embeddings, motions=motions, groups=blank)
    refused = _invoke(["seed", str(data), "--db", str(tmp_path / "other.db")])
    assert refused.exit_code == 2 and "names no subject at row 7 (' ')" in refused.stderr


def test_observe_history_and_users_in_text_json_lines_and_csv(seeded_db) -> None:
    db, world = seeded_db
    e, m = world.performances("adl_01", 3)
    stamps = [f"2026-03-0{i + 1}T10:00:00+00:00" for i in range(3)]
    result = _invoke(["observe", "--db", db, "--json"], _lines(e, m, timestamp=stamps))
    assert result.exit_code == 0, result.output
    made = [json.loads(line) for line in result.output.splitlines()]
    assert [o["label"] for o in made] == ["adl_01"] * 3
    history = _invoke(["history", "ann", "--db", db, "--json"]).output.splitlines()
    assert [json.loads(line)["id"] for line in history] == [o["id"] for o in made]
    assert [
        json.loads(line)["id"]
        for line in _invoke(
            ["history", "ann", "--limit", "2", "--db", db, "--json"]
        ).output.splitlines()
    ] == [o["id"] for o in made[1:]]
    assert _invoke(["history", "ann", "--limit", "0", "--db", db, "--json"]).output == ""
    rows = list(
        csv.DictReader(io.StringIO(_invoke(["history", "ann", "--db", db, "--csv"]).output))
    )
    assert [int(r["id"]) for r in rows] == [o["id"] for o in made]
    assert rows[0]["state"] == made[0]["state"] and rows[0]["timestamp"].startswith("2026-03-01")
    text = _invoke(["history", "ann", "--db", db]).output.splitlines()
    assert text[0].split("\t")[:4] == ["id", "user", "timestamp", "state"] and len(text) == 4
    users = [
        json.loads(line) for line in _invoke(["users", "--db", db, "--json"]).output.splitlines()
    ]
    assert users == [
        {"user": "ann", "observations": 3}
        | {s: sum(o["state"] == s for o in made) for s in ("seen", "atypical", "unseen", "non_adl")}
    ]
    table = _invoke(["users", "--db", db]).output
    assert table.splitlines()[0] == "user\tobservations\tseen\tatypical\tunseen\tnon_adl"
    assert "{" not in table  # not a Python dict
    rows = list(csv.DictReader(io.StringIO(_invoke(["users", "--db", db, "--csv"]).output)))
    assert rows[0]["user"] == "ann" and rows[0]["observations"] == "3"


def test_errors_speak_the_command_line(seeded_db, tmp_path) -> None:
    db, world = seeded_db
    e, m = world.performances("adl_00", 2)
    good = _lines(e[:1], m[:1])
    pickled = tmp_path / "objects.npz"
    np.savez(pickled, labels=np.array(["a", 1], dtype=object), embeddings=e, motions=m)
    (tmp_path / "foreign.txt").write_text("hello")
    seed_file = tmp_path / "seed.npz"
    (tmp_path / "not_a_zip.npz").write_bytes(b"PK\x03\x04 and then nothing of a zip")
    damaged = bytearray(seed_file.read_bytes())
    damaged[len(damaged) // 2 : len(damaged) // 2 + 40] = bytes(
        40
    )  # a member's data, not its header
    (tmp_path / "damaged.npz").write_bytes(bytes(damaged))
    cases = [
        (
            ["observe"],
            '{"user": "ann", "embedding": [1, 2], "motion": []}',
            "line 1: 'embedding' must have dimension 8",
        ),
        (["observe"], "not json", "line 1: not JSON"),
        (["observe"], "[1, 2]", "line 1: expected a JSON object"),
        (
            ["observe"],
            good + '\n{"user": "ann", "embedding": [1]}',
            "line 2: missing 'motion'; the 1 line(s) before it were stored",
        ),
        (["observe"], _lines(e[:1], m[:1], timestamp="yesterday"), "line 1: 'timestamp' must be"),
        (["observe"], _lines(e[:1], m[:1], mood="happy"), "line 1: unknown field 'mood'"),
        (
            ["observe"],
            _lines(e[:1], m[:1], label="adl_1"),
            "line 1: unknown ADL 'adl_1' for user 'ann'; known: 'adl_00', 'adl_01', 'adl_02'; "
            "use --new-activity",
        ),
        (["history", "nobody"], None, "unknown user 'nobody'; `adlstate users` lists"),
        (["adls", "nobody"], None, "unknown user 'nobody'"),
        (["verify", "--db", str(tmp_path / "foreign.txt")], None, "not a SQLite database"),
        (["delete-user", "nobody", "--yes"], None, "unknown user 'nobody'"),
        (["seed", str(pickled)], None, "the array 'labels' of"),
        (["seed", str(tmp_path / "not_a_zip.npz"), "--reseed"], None, "is not a NumPy .npz file"),
        (["seed", str(tmp_path / "damaged.npz"), "--reseed"], None, "the file is damaged"),
        (["users", "--db", "mysql://somebody@somewhere/adl"], None, "got scheme 'mysql'"),
        (["seed", str(seed_file)], None, "the store already has seed version 1; use --reseed"),
        (["discover", "ann", "--name", "0=new"], None, "--name '0=new': there is no candidate"),
        (["trend", "ann", "--adl", "wash hnds"], None, "unknown ADL 'wash hnds'; the ADLs of ann:"),
        (["trend", "ann", "--start", "yesterday"], None, "--start must be an ISO 8601 date"),
        (["trend", "ann", "--metric", "mood"], None, "unknown metric 'mood'"),
        (["trend", "nobody"], None, "unknown user 'nobody'; `adlstate users` lists"),
        (["trend", "ann", "nobody"], None, "unknown user 'nobody'; `adlstate users` lists"),
        (["trend", "ann", "--per-user"], None, "--per-user breaks a cohort down"),
        (["history", "ann", "--json", "--csv"], None, "--json and --csv exclude each other"),
    ]
    _invoke(["observe", "--db", db], good)  # ann exists
    before = _invoke(["history", "ann", "--db", db, "--json"]).output
    for args, stdin, expected in cases:
        full = args if "--db" in args else [*args, "--db", db]
        result = CliRunner().invoke(main, full, input=stdin)
        assert result.exit_code == 2, (args, result.output)
        assert result.stdout == "" or args[0] == "observe", (args, result.stdout)
        message = result.stderr.strip()
        assert len(message.splitlines()) == 1 and message.startswith("error: "), (args, message)
        assert expected in message, (args, message)
        assert not any(word in message for word in PYTHONIC), (args, message)
    after = _invoke(["history", "ann", "--db", db, "--json"]).output.splitlines()
    assert len(after) == len(before.splitlines()) + 1  # only the good line of the case above


@pytest.mark.parametrize(
    "args",
    [
        ["history", "ann", "--limit", "-1"],
        ["discover", "ann", "--min-size", "2"],
        ["demo", "--days", "0"],
        ["trend", "ann", "--by", "fortnight"],
        ["trend", "ann", "--format", "xml"],
    ],
)
def test_options_are_validated(seeded_db, args) -> None:
    db, _ = seeded_db
    result = _invoke([*args, "--db", db] if args[0] != "demo" else args)
    assert result.exit_code == 2 and "Invalid value" in result.output, result.output


def test_skip_bad_lines_goes_on_and_counts_what_it_skipped(seeded_db) -> None:
    db, world = seeded_db
    e, m = world.performances("adl_02", 3)
    lines = _lines(e, m).splitlines()
    stdin = "\n".join([lines[0], "not json", lines[1], '{"user": "ann"}', lines[2]])
    result = _invoke(["observe", "--skip-bad-lines", "--db", db], stdin)
    assert result.exit_code == 0, result.output
    assert len(result.stdout.splitlines()) == 3
    errors = result.stderr.splitlines()
    assert errors[0].startswith("skipped line 2: not JSON")
    assert errors[1].startswith("skipped line 4: missing 'embedding', 'motion'")
    assert errors[-1] == "stored 3 observation(s); skipped 2 bad line(s)"


def test_an_unknown_label_starts_an_activity_only_when_asked(seeded_db) -> None:
    db, world = seeded_db
    e, m = world.novel(4)
    stdin = _lines(e, m, label="arm exercises")
    refused = _invoke(["observe", "--db", db], stdin)
    assert refused.exit_code == 2 and "--new-activity" in refused.stderr
    assert _invoke(["users", "--db", db, "--json"]).output == ""  # nothing stored
    made = _invoke(["observe", "--new-activity", "--db", db, "--json"], stdin)
    assert made.exit_code == 0, made.output
    assert {json.loads(x)["entered"] for x in made.output.splitlines()} == {"arm exercises"}
    own = [
        json.loads(x) for x in _invoke(["adls", "ann", "--db", db, "--json"]).output.splitlines()
    ]
    assert {"adl": "arm exercises", "population": 0, "user": "ann", "own": 4, "space": "own"} in own


def test_adls_lists_the_store_and_a_user(seeded_db) -> None:
    db, world = seeded_db
    e, m = world.performances("adl_01", 5)
    _invoke(["observe", "--db", db], _lines(e, m, label="adl_01"))
    store = _invoke(["adls", "--db", db]).output.splitlines()
    assert store == ["adl\tpopulation", "adl_00\t20", "adl_01\t20", "adl_02\t20"]
    rows = list(csv.DictReader(io.StringIO(_invoke(["adls", "ann", "--db", db, "--csv"]).output)))
    assert [(r["adl"], r["own"], r["space"]) for r in rows] == [
        ("adl_00", "0", "population"),
        ("adl_01", "5", "own"),
        ("adl_02", "0", "population"),
    ]


READ_COMMANDS = [
    ["users"],
    ["adls"],
    ["history", "ann"],
    ["discover", "ann"],
    ["trend", "ann"],
    ["verify"],
    ["rebuild"],
    ["db", "current"],
    ["export-user", "ann", "out.jsonl"],
    ["delete-user", "ann", "--yes"],
    ["observe"],
]


@pytest.mark.parametrize("args", [*READ_COMMANDS, ["db", "upgrade"]], ids=" ".join)
def test_no_command_but_seed_creates_a_store_at_a_path(tmp_path, args) -> None:
    missing = tmp_path / "nonexist.db"
    result = _invoke([*args, "--db", str(missing)], "")
    assert result.exit_code == 2, result.output
    assert result.stderr.startswith(f"error: no store at '{missing}'")
    assert not missing.exists() and not list(tmp_path.iterdir())


@pytest.mark.postgres
def test_nothing_is_created_by_surprise_on_a_server(postgres_url, postgres_admin, tmp_path) -> None:
    schema = postgres_url.rsplit("%3D", 1)[1]

    def tables() -> list[str]:
        with postgres_admin.connect() as connection:
            return sa.inspect(connection).get_table_names(schema=schema)

    world = World(dim=8, n_adls=3, seed=4)
    labels, embeddings, motions = world.seed_set(per_class=20)
    data = tmp_path / "seed.npz"
    np.savez(data, labels=np.array(labels), embeddings=embeddings, motions=motions)
    for args in [*READ_COMMANDS, ["seed", str(data)]]:
        result = _invoke([*args, "--db", postgres_url], "")
        assert result.exit_code == 2, (args, result.output)
        assert "no adlstate store at" in result.stderr and "adlstate db upgrade" in result.stderr
        assert tables() == [], args
    assert _invoke(["db", "upgrade", "--db", postgres_url]).exit_code == 0
    assert "adlstate_meta" in tables()
    assert _invoke(["seed", str(data), "--db", postgres_url]).exit_code == 0
    assert _invoke(["users", "--db", postgres_url]).output == "no users\n"


@pytest.mark.postgres
def test_the_advice_on_an_empty_server_is_no_command_with_a_masked_password(postgres_url) -> None:
    # was: "`adlstate db upgrade --db postgresql+psycopg://postgres:***@...`", a command
    # that fails when copied: the password is not "***"
    given = sa.engine.make_url(postgres_url).set(password="s3cret-pw")
    given = given.render_as_string(hide_password=False)
    result = _invoke(["users", "--db", given])
    # the masked URL only says which store is meant
    assert ":***@" in shown_url(given)
    _one_line_error(result, f"no adlstate store at {shown_url(given)!r}; create its tables by")
    assert "`adlstate db upgrade` with the same --db URL as here, then seed it" in result.stderr
    assert "--db postgresql" not in result.stderr and "s3cret-pw" not in result.output


def test_store_commands(seeded_db, tmp_path) -> None:
    db, world = seeded_db
    e, m = world.performances("adl_00", 6)
    assert _invoke(["observe", "--db", db], _lines(e, m, user="bob", label="adl_00")).exit_code == 0
    runner = CliRunner()
    assert (
        json.loads(runner.invoke(main, ["db", "current", "--db", db, "--json"]).output)["revision"]
        == _migrate.head()
    )
    assert runner.invoke(main, ["db", "upgrade", "--db", db]).exit_code == 0
    assert runner.invoke(main, ["verify", "--db", db]).exit_code == 0
    assert json.loads(runner.invoke(main, ["verify", "--db", db, "--json"]).output) == {
        "ok": True,
        "mismatches": [],
    }
    assert "rebuilt" in runner.invoke(main, ["rebuild", "--db", db]).output
    path = str(tmp_path / "bob.jsonl")
    assert runner.invoke(main, ["export-user", "bob", path, "--db", db]).exit_code == 0
    assert runner.invoke(main, ["import-user", path, "--as", "bob2", "--db", db]).exit_code == 0
    result = runner.invoke(main, ["delete-user", "bob", "--yes", "--db", db, "--json"])
    assert json.loads(result.output) == {"user": "bob", "deleted": 6}
    assert "no candidate" in runner.invoke(main, ["discover", "bob2", "--db", db]).output


def test_demo_runs_end_to_end(tmp_path) -> None:
    result = _invoke(["demo", "--out", str(tmp_path / "demo"), "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    assert set(summary["decisions"]) == {"ada", "ben", "cleo"}
    assert summary["named_activity_size"]
    assert any(c["metric"] == "drift" and c["direction"] == "up" for c in summary["changes"])
    assert summary["plot"] and (tmp_path / "demo" / "cleo-wash-hands.png").stat().st_size > 10_000


@pytest.fixture(scope="module")
def demo_db(tmp_path_factory) -> str:
    folder = tmp_path_factory.mktemp("demo")
    demo = CliRunner().invoke(main, ["demo", "--out", str(folder), "--days", "120", "--json"])
    assert demo.exit_code == 0, demo.output
    return str(folder / "adlstate.db")


def test_trend_in_table_json_lines_and_csv(demo_db, tmp_path) -> None:
    db = demo_db
    table = _invoke(["trend", "cleo", "--adl", "wash hands", "--metric", "drift", "--db", db])
    assert table.exit_code == 0, table.output
    assert "change point: drift went up" in table.output
    for flag in (["--format", "json"], ["--json"]):
        result = _invoke(["trend", "cleo", "--adl", "wash hands", "--adl", "drink water",
                          "--by", "month", *flag, "--db", db])  # fmt: skip
        lines = [json.loads(line) for line in result.output.splitlines()]
        assert [x["adl"] for x in lines] == ["wash hands", "drink water"]
        assert lines[0]["users"] == ["cleo"] and len(lines[0]["windows"]) == 5  # Jan-May
    rows = _invoke(
        ["trend", "all", "--by", "10d", "--metric", "count", "--csv", "--db", db]
    ).output.splitlines()
    assert rows[0] == "users,adl,start,count" and len(rows) > 3
    assert rows[1].startswith("all,,")
    each = _invoke(["trend", "all", "--per-user", "--metric", "count", "--json", "--db", db])
    lines = [json.loads(line) for line in each.output.splitlines()]
    assert [x["users"] for x in lines] == [["ada"], ["ben"], ["cleo"]]
    assert len({len(x["windows"]) for x in lines}) == 1  # common windows
    plot = tmp_path / "panels.png"
    result = _invoke(
        ["trend", "cleo", "--adl", "wash hands", "--adl", "drink water",
         "--metric", "atypical_rate", "--plot", str(plot), "--db", db]
    )  # fmt: skip
    assert result.exit_code == 0 and plot.stat().st_size > 10_000


def test_trend_plot_without_matplotlib_still_prints_the_table(demo_db, tmp_path) -> None:
    plot = tmp_path / "never.png"
    code = "import sys; sys.modules['matplotlib'] = None; from adlstate.cli import main; main()"
    result = subprocess.run(
        [sys.executable, "-c", code, "trend", "cleo", "--adl", "wash hands",
         "--metric", "drift", "--plot", str(plot), "--db", demo_db],
        capture_output=True, text=True,
    )  # fmt: skip
    assert result.returncode == 1, result.stderr
    assert result.stdout.startswith("# cleo: wash hands, by week\nstart\tdrift\n")
    assert "pip install 'adlstate[plot]'" in result.stderr and "Traceback" not in result.stderr
    assert not plot.exists()


def test_a_reader_that_stops_early_gets_no_error(demo_db) -> None:
    command = [sys.executable, "-m", "adlstate.cli", "history", "cleo", "--db", demo_db]
    writer = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert writer.stdout is not None and writer.stderr is not None
    writer.stdout.readline()
    writer.stdout.close()  # like `| head -1`
    assert writer.wait(timeout=60) == 0
    assert writer.stderr.read() == b""


def test_json_lines_hold_no_nan_or_infinity() -> None:
    from adlstate.cli import _json_line

    line = _json_line({"r": float("inf"), "s": [1.0, float("nan")], "t": {"u": (2, -float("inf"))}})
    assert json.loads(line) == {"r": None, "s": [1.0, None], "t": {"u": [2, None]}}
    assert "\n" not in line


def _one_line_error(result, expected: str) -> None:
    """The contract of a failure: exit 2, one line ``error: ...`` on stderr, no Python."""
    assert result.exit_code == 2, (result.exit_code, result.output, result.exception)
    message = result.stderr.strip()
    assert len(message.splitlines()) == 1 and message.startswith("error: "), message
    assert expected in message, message
    assert not any(word in message for word in PYTHONIC), message


def _npy(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array)
    return buffer.getvalue()


def test_a_bad_seed_file_is_one_line_and_makes_no_store(tmp_path) -> None:
    # was: tracebacks for 0-d labels (TypeError) and a header claiming a huge shape
    # (MemoryError); byte-string labels stored as "b'adl_00'"; numpy's advice to load
    # a text file "unsafely using allow_pickle" quoted
    world = World(dim=8, n_adls=3, seed=4)
    labels, embeddings, motions = world.seed_set(per_class=20)
    huge = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        huge, {"descr": "<f8", "fortran_order": False, "shape": (10**12, 8)}
    )
    members = {
        "huge": {"embeddings.npy": huge.getvalue()},
        "short": {"embeddings.npy": _npy(embeddings)[:-8]},
        "raw": {"embeddings.npy": b"not an array"},
        "empty-labels": {"labels.npy": b""},
    }
    cases = {
        "scalar.npz": ({"labels": np.array("adl_00")}, "as strings or integers in one dimension"),
        "bytes.npz": (
            {"labels": np.array([label.encode() for label in labels])},
            "holds bytes (|S6), not strings",
        ),
        "floats.npz": ({"labels": np.linspace(0, 1, 60)}, "got float64 of shape (60,)"),
    }
    for name, (arrays, _) in cases.items():
        np.savez(tmp_path / name, **({"embeddings": embeddings, "motions": motions} | arrays))
    expected = {
        "huge": "claims shape (1000000000000, 8) of float64 (64,000,000,000,000 bytes) but "
        "holds 0 bytes: the file is damaged",
        "short": "claims shape (60, 8) of float64 (3,840 bytes) but holds 3,832 bytes",
        "raw": "the array 'embeddings' of",
        "empty-labels": "the array 'labels' of",
    }
    for name, replaced in members.items():
        parts = {
            "labels.npy": _npy(np.array(labels)),
            "embeddings.npy": _npy(embeddings),
            "motions.npy": _npy(motions),
        } | replaced
        with zipfile.ZipFile(tmp_path / f"{name}.npz", "w") as archive:
            for member, data in parts.items():
                archive.writestr(member, data)
        cases[f"{name}.npz"] = ({}, expected[name])
    (tmp_path / "text.npz").write_text("hello")
    cases["text.npz"] = ({}, "is not a NumPy .npz file; write one with numpy.savez")
    np.save(tmp_path / "one.npy", embeddings)
    cases["one.npy"] = ({}, "holds one array, not an .npz file")
    db = tmp_path / "new.db"
    for name, (_, says) in cases.items():
        result = _invoke(["seed", str(tmp_path / name), "--db", str(db)])
        _one_line_error(result, says)
        assert "allow_pickle" not in result.stderr and "unsafe" not in result.stderr, name
        assert not db.exists(), name


def test_a_seed_that_fails_removes_only_the_store_it_made(seeded_db, tmp_path) -> None:
    # was: an empty, unseeded store left behind, which `adlstate users` then read
    db, world = seeded_db
    labels, embeddings, motions = world.seed_set(per_class=20)
    data = tmp_path / "nan.npz"
    embeddings[0, 0] = np.nan
    np.savez(data, labels=np.array(labels), embeddings=embeddings, motions=motions)
    new = tmp_path / "new.db"
    _one_line_error(_invoke(["seed", str(data), "--db", str(new)]), "must be finite")
    assert not [path for path in tmp_path.iterdir() if path.name.startswith("new.db")]
    # a store that was there stays, seeded as it was
    _one_line_error(_invoke(["seed", str(data), "--reseed", "--db", db]), "must be finite")
    with Tracker(db) as tracker:
        assert tracker.seed_version == 1


def test_a_failed_seed_removes_no_store_another_process_made_or_seeded(seeded_db, tmp_path) -> None:
    # was: the files to remove were listed before the store was opened, so a seed
    # that lost a race for a new path (AlreadySeededError) unlinked the winner's store
    from adlstate import cli

    path = (tmp_path / "race.db").resolve()
    claimed = cli._claim_a_new_store(str(path))
    assert claimed == [path, Path(f"{path}-wal"), Path(f"{path}-shm")]
    assert cli._claim_a_new_store(str(path)) == []  # the second process made none
    db, _ = seeded_db
    assert not cli._unseeded(db)  # seeded meanwhile: kept
    assert cli._unseeded(str(path))  # the claimed file, still empty: removable


def test_a_window_longer_than_a_store_holds_is_refused(seeded_db) -> None:
    # was: OverflowError from timedelta, a traceback
    db, _ = seeded_db
    for window in ("99999999999d", "2932533d", "0d", "\u00b2d"):
        result = _invoke(["trend", "ann", "--by", window, "--db", db])
        assert result.exit_code == 2 and "Invalid value" in result.output, result.output
        assert isinstance(result.exception, SystemExit), result.exception  # no traceback


def test_a_store_changed_outside_adlstate_is_one_line(seeded_db, tmp_path) -> None:
    # was: IndexError (a state of 99) from users and history, TypeError (text in ts)
    # from history, sqlalchemy's OperationalError from verify: tracebacks
    db, world = seeded_db
    e, m = world.performances("adl_00", 2)
    assert _invoke(["observe", "--db", db], _lines(e, m)).exit_code == 0
    cases = [
        (
            "UPDATE observations SET state = 99 WHERE id = 1",
            ["users"],
            "'state' of row 1 is int 99",
        ),
        ("UPDATE observations SET state = 99 WHERE id = 1", ["history", "ann"], "int 99"),
        ("UPDATE observations SET ts = 'x' WHERE id = 2", ["history", "ann"], "is str 'x'"),
        ("DROP TABLE observations", ["verify"], "lacks its tables ['observations']"),
    ]
    for number, (change, args, says) in enumerate(cases):
        copy = tmp_path / f"changed{number}.db"
        copy.write_bytes(Path(db).read_bytes())
        with sqlite3.connect(copy) as connection:
            connection.execute(change)
        connection.close()
        _one_line_error(_invoke([*args, "--db", str(copy)]), says)


def test_a_server_url_is_shown_without_its_password(tmp_path) -> None:
    # was: "cannot reach the store at 'postgresql://ann:s3cret-pw@...'" and the driver's
    # hint on a second line
    url = "postgresql://ann:s3cret-pw@127.0.0.1:1/adl"  # nothing listens on port 1
    result = _invoke(["users", "--db", url])
    _one_line_error(result, "cannot reach the store at 'postgresql://ann:***@127.0.0.1:1/adl'")
    assert "s3cret-pw" not in result.output
