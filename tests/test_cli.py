"""The command line: every command documented, errors one line, JSON everywhere."""

from __future__ import annotations

import json

import click
import numpy as np
import pytest
from click.testing import CliRunner

from adlstate.cli import main
from adlstate.simulate import World
from adlstate.store import _migrate


def all_commands(group: click.Group, prefix: str = ""):
    for name, command in group.commands.items():
        yield f"{prefix}{name}", command
        if isinstance(command, click.Group):
            yield from all_commands(command, f"{prefix}{name} ")


@pytest.mark.parametrize("name", [name for name, _ in all_commands(main)])
def test_every_command_has_help(name) -> None:
    command = dict(all_commands(main))[name]
    assert command.help and command.help.strip(), f"`adlstate {name}` has no help text"
    result = CliRunner().invoke(main, [*name.split(), "--help"])
    assert result.exit_code == 0 and "Usage" in result.output


@pytest.fixture
def seeded_db(tmp_path):
    world = World(dim=8, n_adls=3, seed=4)
    labels, embeddings, motions = world.seed_set(per_class=20)
    data = tmp_path / "seed.npz"
    np.savez(data, labels=np.array(labels), embeddings=embeddings, motions=motions)
    db = str(tmp_path / "cli.db")
    result = CliRunner().invoke(main, ["seed", str(data), "--db", db, "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.output)["seed_version"] == 1
    return db, world


def test_observe_history_and_users(seeded_db) -> None:
    db, world = seeded_db
    e, m = world.performances("adl_01", 3)
    lines = "\n".join(
        json.dumps(
            {
                "user": "ann",
                "embedding": e[i].tolist(),
                "motion": m[i].tolist(),
                "timestamp": f"2026-03-0{i + 1}T10:00:00+00:00",
            }
        )
        for i in range(3)
    )
    result = CliRunner().invoke(main, ["observe", "--db", db, "--json"], input=lines)
    assert result.exit_code == 0, result.output
    made = [json.loads(line) for line in result.output.splitlines()]
    assert [o["label"] for o in made] == ["adl_01"] * 3
    result = CliRunner().invoke(main, ["history", "ann", "--db", db, "--json"])
    assert [o["id"] for o in json.loads(result.output)] == [o["id"] for o in made]
    text = CliRunner().invoke(main, ["history", "ann", "--db", db])
    assert "adl_01" in text.output
    assert "ann" in CliRunner().invoke(main, ["users", "--db", db]).output


def test_bad_input_is_one_line_and_no_traceback(seeded_db, tmp_path) -> None:
    db, _ = seeded_db
    cases = [
        (["observe", "--db", db], '{"user": "ann", "embedding": [1, 2], "motion": []}'),
        (["observe", "--db", db], "not json"),
        (["history", "nobody", "--db", db], None),
        (["verify", "--db", str(tmp_path / "foreign.txt")], None),
        (["delete-user", "nobody", "--yes", "--db", db], None),
    ]
    (tmp_path / "foreign.txt").write_text("hello")
    for args, stdin in cases:
        result = CliRunner().invoke(main, args, input=stdin)
        assert result.exit_code == 2, (args, result.output)
        assert "Traceback" not in result.output
        assert len(result.output.strip().splitlines()) == 1 and result.output.startswith("error:")


def test_store_commands(seeded_db, tmp_path) -> None:
    db, world = seeded_db
    e, m = world.performances("adl_00", 6)
    lines = "\n".join(
        json.dumps(
            {"user": "bob", "embedding": e[i].tolist(), "motion": m[i].tolist(), "label": "adl_00"}
        )
        for i in range(6)
    )
    assert CliRunner().invoke(main, ["observe", "--db", db], input=lines).exit_code == 0
    runner = CliRunner()
    assert (
        json.loads(runner.invoke(main, ["db", "current", "--db", db, "--json"]).output)["revision"]
        == _migrate.head()
    )
    assert runner.invoke(main, ["db", "upgrade", "--db", db]).exit_code == 0
    assert runner.invoke(main, ["verify", "--db", db]).exit_code == 0
    assert "rebuilt" in runner.invoke(main, ["rebuild", "--db", db]).output
    path = str(tmp_path / "bob.jsonl")
    assert runner.invoke(main, ["export-user", "bob", path, "--db", db]).exit_code == 0
    assert runner.invoke(main, ["import-user", path, "--as", "bob2", "--db", db]).exit_code == 0
    result = runner.invoke(main, ["delete-user", "bob", "--yes", "--db", db, "--json"])
    assert json.loads(result.output) == {"user": "bob", "deleted": 6}
    assert "no candidate" in runner.invoke(main, ["discover", "bob2", "--db", db]).output


def test_demo_runs_end_to_end(tmp_path) -> None:
    result = CliRunner().invoke(main, ["demo", "--out", str(tmp_path / "demo"), "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    assert set(summary["decisions"]) == {"ada", "ben", "cleo"}
    assert summary["named_activity_size"]
    assert any(c["metric"] == "drift" and c["direction"] == "up" for c in summary["changes"])
    assert summary["plot"] and (tmp_path / "demo" / "cleo-wash-hands.png").stat().st_size > 10_000


def test_trend_command_table_json_csv_and_plot(tmp_path) -> None:
    folder = tmp_path / "demo"
    demo = CliRunner().invoke(main, ["demo", "--out", str(folder), "--days", "120", "--json"])
    assert demo.exit_code == 0, demo.output
    db = str(folder / "adlstate.db")
    runner = CliRunner()
    table = runner.invoke(
        main, ["trend", "cleo", "--adl", "wash hands", "--metric", "drift", "--db", db]
    )
    assert table.exit_code == 0, table.output
    assert "change point: drift went up" in table.output
    data = json.loads(
        runner.invoke(
            main,
            [
                "trend",
                "cleo",
                "--adl",
                "wash hands",
                "--by",
                "month",
                "--format",
                "json",
                "--db",
                db,
            ],
        ).output
    )
    assert data[0]["adl"] == "wash hands" and data[0]["windows"]
    csv = runner.invoke(
        main, ["trend", "all", "--by", "10d", "--metric", "count", "--format", "csv", "--db", db]
    ).output.splitlines()
    assert csv[0] == "adl,start,count" and len(csv) > 3
    plot = tmp_path / "panels.png"
    result = runner.invoke(
        main,
        [
            "trend",
            "cleo",
            "--adl",
            "wash hands",
            "--adl",
            "drink water",
            "--metric",
            "atypical_rate",
            "--plot",
            str(plot),
            "--db",
            db,
        ],
    )
    assert result.exit_code == 0 and plot.stat().st_size > 10_000
    bad = runner.invoke(main, ["trend", "cleo", "--metric", "mood", "--db", db])
    assert bad.exit_code == 2 and bad.output.startswith("error:")
