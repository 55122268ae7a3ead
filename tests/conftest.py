from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

settings.register_profile(
    "ci", max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.register_profile("dev", max_examples=60, deadline=None)
settings.register_profile("thorough", max_examples=2000, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "dev"))

REPO = Path(__file__).resolve().parent.parent
CITI_DIR = Path(os.environ.get("ADLSTATE_CITI_DIR", REPO.parent / "shared" / "data" / "citi"))


@pytest.fixture
def make_tracker(request):
    """Trackers, each closed at teardown: ``make_tracker(url, world=..., per_class=20,
    seed=True, **tracker_options)``. ``seed`` True seeds with the world's seed set (the
    world defaults to 4 ADLs in 16 dimensions), a ``(labels, embeddings, motions)``
    tuple seeds with it (trackers to compare on one seed), False seeds nothing (a new
    store to seed by hand, or a reopened one). Closing a tracker the test closed
    already is harmless."""
    from adlstate import Tracker
    from adlstate.simulate import World

    made = []

    def close_all():
        for tracker in made:
            tracker.close()

    def make(url=":memory:", *, world=None, per_class=20, seed=True, **options):
        tracker = Tracker(url, **options)
        if not made:
            # Finalisers run last in, first out: registered now, after the fixture
            # giving ``url`` (a PostgreSQL schema dropped at its teardown), the
            # trackers close while their database is still there.
            request.node.addfinalizer(close_all)
        made.append(tracker)
        if seed is True:
            seed = (world or World(dim=16, n_adls=4, seed=5)).seed_set(per_class=per_class)
        if seed is not False:
            tracker.seed(*seed)
        return tracker

    return make


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261213)


def _citi_folder() -> Path:
    """CITI_DIR, or a skip naming it where its two folders are missing (a newcomer's
    machine without the data)."""
    if not (CITI_DIR / "citi_data").is_dir() or not (CITI_DIR / "citi_labels").is_dir():
        pytest.skip(f"CITI data not found at {CITI_DIR} (set ADLSTATE_CITI_DIR)")
    return CITI_DIR


def _citi() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All 482 CITI clips as stored (482, 100, 19, 3), their actions and subjects
    (482,); or a skip naming the folder."""
    folder = _citi_folder()
    data, labels = folder / "citi_data", folder / "citi_labels"
    actions = np.load(labels / "action_labels.npy").ravel().astype(int)
    subjects = np.load(labels / "subject_labels.npy").ravel().astype(int)
    positions = np.stack(
        [
            np.load(data / f"citi_data_{index:04d}.npy", allow_pickle=False).reshape(100, 19, 3)
            for index in range(1, actions.shape[0] + 1)
        ]
    )
    return positions, actions, subjects


@pytest.fixture(scope="session")
def citi_dir() -> Path:
    """The CITI folder (its README gives the layout), or a skip naming it."""
    return _citi_folder()


@pytest.fixture(scope="session")
def citi_clips() -> list[dict[str, object]]:
    """The real CITI-DailyActivities 3D clips of the clean set, or a skip naming the folder."""
    positions, actions, subjects = _citi()
    # the clean set; 301-482 have corrupted frames
    return [
        {"action": int(actions[i]), "subject": int(subjects[i]), "positions": positions[i]}
        for i in range(300)
    ]


@pytest.fixture(scope="session")
def citi_all() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All 482 CITI clips converted (482, 100, 19, 3) (clips 301-482 have corrupted
    frames), their actions and subjects (482,); or a skip naming the folder."""
    from adlstate import skeleton

    positions, actions, subjects = _citi()
    return np.stack([skeleton.from_citi(clip) for clip in positions]), actions, subjects


POSTGRES_URL = os.environ.get(
    "ADLSTATE_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test"
)


def _postgres_admin():
    """An engine on the test server, or None with the reason it is unreachable."""
    try:
        import sqlalchemy as sa

        engine = sa.create_engine(POSTGRES_URL, isolation_level="AUTOCOMMIT")
        with engine.connect() as connection:
            connection.exec_driver_sql("SELECT 1")
        return engine, None
    except Exception as exc:  # any failure means: no server for these tests
        return (
            None,
            f"no PostgreSQL at {POSTGRES_URL} ({type(exc).__name__}); "
            "set ADLSTATE_TEST_POSTGRES_URL",
        )


@pytest.fixture(scope="session")
def postgres_admin():
    engine, reason = _postgres_admin()
    if engine is None:
        pytest.skip(reason)
    yield engine
    engine.dispose()


@pytest.fixture
def postgres_url(postgres_admin, request):
    """A fresh, empty PostgreSQL schema for one test, dropped afterwards."""
    import uuid

    schema = f"t_{uuid.uuid4().hex[:12]}"
    with postgres_admin.connect() as connection:
        connection.exec_driver_sql(f'CREATE SCHEMA "{schema}"')
    separator = "&" if "?" in POSTGRES_URL else "?"
    yield f"{POSTGRES_URL}{separator}options=-csearch_path%3D{schema}"
    with postgres_admin.connect() as connection:
        connection.exec_driver_sql(f'DROP SCHEMA "{schema}" CASCADE')


@pytest.fixture(params=["memory", "sqlite", "postgres"])
def store_url(request, tmp_path):
    """Every backend: in-memory SQLite, a SQLite file, PostgreSQL."""
    if request.param == "memory":
        return ":memory:"
    if request.param == "sqlite":
        return str(tmp_path / "adlstate.db")
    return request.getfixturevalue("postgres_url")


@pytest.fixture(params=["sqlite", "postgres"])
def durable_url(request, tmp_path):
    """Backends that outlive the process: a SQLite file and PostgreSQL."""
    if request.param == "sqlite":
        return str(tmp_path / "adlstate.db")
    return request.getfixturevalue("postgres_url")
