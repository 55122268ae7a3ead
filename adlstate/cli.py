"""The ``adlstate`` command: a thin layer over the public API.

Every command takes ``--db URL`` (default: ``$ADLSTATE_DB``, else
``adlstate.db`` in the current folder) and ``--json`` for machine-readable
output. Bad input ends in one line on stderr and exit status 2.
"""

from __future__ import annotations

import functools
import json
import os
import sys
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import click
import numpy as np

from adlstate.errors import AdlStateError
from adlstate.store import Store, _migrate
from adlstate.store.integrity import rebuild, verify
from adlstate.tracker import Observation, Tracker

F = TypeVar("F", bound=Callable[..., Any])

DEFAULT_DB = "adlstate.db"


def _fail(message: str) -> None:
    click.echo(f"error: {message}", err=True)
    sys.exit(2)


def _guarded(function: F) -> F:
    """Turn adlstate's and the OS's errors into one line and exit status 2."""

    @functools.wraps(function)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return function(*args, **kwargs)
        except (AdlStateError, OSError, ValueError, KeyError) as exc:
            _fail(str(exc))

    return wrapper  # type: ignore[return-value]


def _emit(as_json: bool, payload: Any, text: str) -> None:
    click.echo(json.dumps(payload, default=str) if as_json else text)


def _observation_dict(observation: Observation) -> dict[str, Any]:
    out = {k: getattr(observation, k) for k in observation.__dataclass_fields__}
    out["timestamp"] = observation.timestamp.isoformat()
    out["state"] = observation.state.value
    return out


db_option = click.option(
    "--db",
    "url",
    default=lambda: os.environ.get("ADLSTATE_DB", DEFAULT_DB),
    show_default="$ADLSTATE_DB or adlstate.db",
    help="The store: a path, sqlite:///path.db or a PostgreSQL URL.",
)
json_option = click.option("--json", "as_json", is_flag=True, help="Print JSON instead of text.")


@click.group()
@click.version_option(package_name="adlstate")
def main() -> None:
    """Seen, unseen, atypical or no ADL: per-user activity tracking from motion."""


@main.command()
@click.option(
    "--out",
    "folder",
    default="adlstate-demo",
    show_default=True,
    help="Folder for the demo's database.",
)
@click.option("--days", default=180, show_default=True, help="Days of simulated life.")
@json_option
@_guarded
def demo(folder: str, days: int, as_json: bool) -> None:
    """Seed a population, simulate a household for months, and show the decisions."""
    from adlstate import _demo

    summary = _demo.run(Path(folder), days=days, quiet=as_json)
    if as_json:
        click.echo(json.dumps(summary, default=str))


@main.command()
@click.argument("data", type=click.Path(exists=True, dir_okay=False))
@click.option("--reseed", is_flag=True, help="Add a new seed version to a seeded store.")
@db_option
@json_option
@_guarded
def seed(data: str, reseed: bool, url: str, as_json: bool) -> None:
    """Seed the store from an .npz file with arrays labels, embeddings, motions."""
    with np.load(data, allow_pickle=False) as arrays:
        missing = {"labels", "embeddings", "motions"} - set(arrays.files)
        if missing:
            _fail(f"{data} lacks the arrays {sorted(missing)}")
        labels = [str(x) for x in arrays["labels"]]
        embeddings, motions = arrays["embeddings"], arrays["motions"]
    with Tracker(url) as tracker:
        version = tracker.seed(labels, embeddings, motions, reseed=reseed)
        gate = tracker.gate
    _emit(
        as_json,
        {"seed_version": version, "m_min": gate.m_min, "m_max": gate.m_max},
        f"seed version {version}: {len(labels)} embeddings, {len(set(labels))} ADLs; {gate}",
    )


@main.command()
@db_option
@json_option
@_guarded
def observe(url: str, as_json: bool) -> None:
    """Decide observations read as JSON lines on stdin.

    Each line: {"user": ..., "embedding": [...], "motion": [...]}, with
    optional "timestamp" (ISO 8601 or epoch seconds) and "label".
    """
    from datetime import datetime

    with Tracker(url) as tracker:
        for number, line in enumerate(sys.stdin, start=1):
            if not line.strip():
                continue
            try:
                record = json.loads(line)
                when = record.get("timestamp")
                if isinstance(when, str):
                    when = datetime.fromisoformat(when)
                made = tracker.observe(
                    record["user"],
                    record["embedding"],
                    record["motion"],
                    timestamp=when,
                    label=record.get("label"),
                )
            except (json.JSONDecodeError, KeyError, TypeError) as exc:
                _fail(f"line {number}: {type(exc).__name__}: {exc}")
            except AdlStateError as exc:
                _fail(f"line {number}: {exc}")
            _emit(
                as_json,
                _observation_dict(made),
                f"{made.id}\t{made.user}\t{made.state.value}\t{made.label or '-'}",
            )


@main.command()
@click.argument("user")
@click.option("--limit", type=int, default=None, help="Only the last LIMIT observations.")
@db_option
@json_option
@_guarded
def history(user: str, limit: int | None, url: str, as_json: bool) -> None:
    """A user's observations, oldest first."""
    with Tracker(url) as tracker:
        items = list(tracker.history(user))
    if limit is not None:
        items = items[-limit:]
    if as_json:
        click.echo(json.dumps([_observation_dict(o) for o in items]))
        return
    click.echo("id\ttime\tstate\tlabel\tS")
    for o in items:
        s = "-" if o.s is None else f"{o.s:.4g}"
        click.echo(f"{o.id}\t{o.timestamp:%Y-%m-%d %H:%M}\t{o.state.value}\t{o.label or '-'}\t{s}")


@main.command()
@click.argument("user")
@click.option("--min-size", default=3, show_default=True, help="Smallest group reported.")
@click.option(
    "--name",
    "names",
    multiple=True,
    metavar="INDEX=LABEL",
    help="Name candidate INDEX as ADL LABEL (repeatable).",
)
@db_option
@json_option
@_guarded
def discover(user: str, min_size: int, names: tuple[str, ...], url: str, as_json: bool) -> None:
    """Group a user's unseen performances into candidate new ADLs; optionally name them."""
    with Tracker(url) as tracker:
        candidates = tracker.discover(user, min_size=min_size)
        named = {}
        for item in names:
            index, _, label = item.partition("=")
            if not index.isdigit() or not label or int(index) >= len(candidates):
                _fail(f"--name takes INDEX=LABEL with INDEX below {len(candidates)}; got {item!r}")
            tracker.name_activity(user, candidates[int(index)], label)
            named[int(index)] = label
    rows: list[dict[str, Any]] = [
        {
            "index": c.index,
            "size": c.size,
            "representatives": list(c.representatives),
            "nearest_known": c.nearest_known,
            "named": named.get(c.index),
        }
        for c in candidates
    ]
    lines = []
    for candidate in candidates:
        label, spreads = candidate.nearest_known or ("-", float("nan"))
        line = (
            f"candidate {candidate.index}: {candidate.size} performances, nearest known ADL "
            f"{label!r} at {spreads:.2f} spreads; examples {list(candidate.representatives)}"
        )
        if candidate.index in named:
            line += f"; named {named[candidate.index]!r}"
        lines.append(line)
    text = "\n".join(lines) or f"no candidate new ADL among {user}'s unseen performances"
    _emit(as_json, rows, text)


def _window(value: str) -> Any:
    from datetime import timedelta

    if value in ("day", "week", "month"):
        return value
    if value.endswith("d") and value[:-1].isdigit() and int(value[:-1]) > 0:
        return timedelta(days=int(value[:-1]))
    raise click.BadParameter(f"use day, week, month or Nd (N days); got {value!r}")


@main.command()
@click.argument("users", nargs=-1, required=True)
@click.option(
    "--adl", "adls", multiple=True, help="An ADL (repeatable: one panel each); all by default."
)
@click.option("--by", "window", default="week", show_default=True, help="day, week, month or Nd.")
@click.option(
    "--metric", "metrics", multiple=True, help="Metrics to show (repeatable); all by default."
)
@click.option("--start", default=None, help="Start (ISO 8601, UTC by default).")
@click.option("--end", default=None, help="End (ISO 8601).")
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
)
@click.option("--plot", "plot_path", default=None, help="Draw the first metric to this PNG file.")
@db_option
@json_option
@_guarded
def trend(
    users: tuple[str, ...],
    adls: tuple[str, ...],
    window: str,
    metrics: tuple[str, ...],
    start: str | None,
    end: str | None,
    detect: bool,
    output: str,
    plot_path: str | None,
    url: str,
    as_json: bool,
) -> None:
    """Windowed trends of USERS (one, several, or 'all'): rates, S, motion, drift."""
    from datetime import datetime

    from adlstate import trends as trends_module

    by = _window(window)
    shown = list(metrics) or list(trends_module.METRICS)
    unknown = [m for m in shown if m not in trends_module.METRICS]
    if unknown:
        _fail(f"unknown metric {unknown[0]!r}; choose from {', '.join(trends_module.METRICS)}")
    cohort = None if users == ("all",) else list(users)
    with Store(url) as store:
        results = [
            trends_module.trend(
                store,
                cohort,
                adl=adl,
                by=by,
                start=None if start is None else datetime.fromisoformat(start),
                end=None if end is None else datetime.fromisoformat(end),
                detect=shown if detect else (),
            )
            for adl in (adls or (None,))
        ]
    if plot_path:
        trends_module.plot(results, shown[0], plot_path)
    if as_json or output == "json":
        click.echo(
            json.dumps(
                [
                    {
                        "adl": r.adl,
                        "windows": r.to_records(),
                        "changes": [
                            {
                                "when": c.when.isoformat(),
                                "metric": c.metric,
                                "direction": c.direction,
                            }
                            for c in r.changes
                        ],
                    }
                    for r in results
                ]
            )
        )
        return
    for result in results:
        header = ["start", *shown]
        if output == "csv":
            click.echo(",".join(["adl", *header]))
        else:
            click.echo(f"# {', '.join(result.users)}: {result.adl or 'all ADLs'}, by {result.by}")
            click.echo("\t".join(header))
        for record in result.to_records():
            cells = [record["start"][:10]] + [
                "" if record[m] is None else f"{record[m]:.4g}" for m in shown
            ]
            click.echo(
                ",".join([result.adl or "", *cells]) if output == "csv" else "\t".join(cells)
            )
        if output == "table":
            for change in result.changes:
                click.echo(
                    f"change point: {change.metric} went {change.direction} from the "
                    f"window of {change.when:%Y-%m-%d}"
                )
    if plot_path and output == "table":
        click.echo(f"plot written to {plot_path}")


@main.command("verify")
@db_option
@json_option
@_guarded
def verify_command(url: str, as_json: bool) -> None:
    """Recompute every class statistic from the log and report mismatches."""
    with Store(url) as store:
        problems = verify(store)
    _emit(
        as_json,
        [p.__dict__ for p in problems],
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
    with Store(url) as store:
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
    """Apply every migration the store lacks."""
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
    with Store(url) as store:
        revision = store.revision()
    _emit(
        as_json,
        {"revision": revision, "head": _migrate.head()},
        f"{revision} (newest known: {_migrate.head()})",
    )


@main.command("export-user")
@click.argument("user")
@click.argument("path", type=click.Path(dir_okay=False))
@db_option
@json_option
@_guarded
def export_user(user: str, path: str, url: str, as_json: bool) -> None:
    """Write one user's data to a portable file."""
    with Store(url) as store:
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
    """Add a user from an export file."""
    with Store(url) as store:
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
    if not yes and not click.confirm(f"Erase all data of {user!r}?", default=False):
        _fail("not confirmed; nothing was deleted")
    with Store(url) as store:
        count = store.delete_user(user)
    _emit(as_json, {"user": user, "deleted": count}, f"erased {user!r}: {count} observations")


@main.command()
@db_option
@json_option
@_guarded
def users(url: str, as_json: bool) -> None:
    """The users in the store and how their observations were decided."""
    with Tracker(url) as tracker:
        summary = {
            name: dict(Counter(tracker.history(name).states.tolist())) for name in tracker.users
        }
    _emit(
        as_json,
        summary,
        "\n".join(f"{name}\t{counts}" for name, counts in summary.items()) or "no users",
    )


if __name__ == "__main__":  # pragma: no cover
    main()
