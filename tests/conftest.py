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
def rng() -> np.random.Generator:
    return np.random.default_rng(20261213)


@pytest.fixture(scope="session")
def citi_clips() -> list[dict[str, object]]:
    """The real CITI-DailyActivities 3D clips, or a skip naming the folder."""
    data = CITI_DIR / "citi_data"
    labels = CITI_DIR / "citi_labels"
    if not data.is_dir() or not labels.is_dir():
        pytest.skip(f"CITI data not found at {CITI_DIR} (set ADLSTATE_CITI_DIR)")
    action = np.load(labels / "action_labels.npy").ravel().astype(int)
    subject = np.load(labels / "subject_labels.npy").ravel().astype(int)
    clips = []
    for index in range(1, 301):  # the clean set; 301-482 have corrupted frames
        positions = np.load(data / f"citi_data_{index:04d}.npy", allow_pickle=False)
        clips.append(
            {
                "action": int(action[index - 1]),
                "subject": int(subject[index - 1]),
                "positions": positions.reshape(100, 19, 3),
            }
        )
    return clips
