"""Train the shipped pretrained pose encoders (adlstate_models/weights/citi_pose.pt).

Run: nice python scripts/train_pretrained.py [CITI_DIR]   (about 4 CPU-minutes per model;
the members train side by side in TRAIN_WORKERS worker processes, the cores by default)

Three pose-only POVNet+ models, seeds 0-2, each trained with the library's
"small_data" schedule (``adlstate_models.train``: 120 epochs on every one
of the 300 clean clips of all ten CITI subjects, the last epoch kept).
Everything is seeded: on the same torch build and thread count the
weights come out the same, and they equal those of
``train_ensemble(data, members=3, seed=0)``, since each member depends on
its own seed only. The file is rewritten after each member, so an
interrupted run leaves a smaller, usable ensemble. The data set's terms are in
docs/models.md.
"""

from __future__ import annotations

import hashlib
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import torch

import adlstate_models as am

REPO = Path(__file__).resolve().parents[1]
CITI = Path(sys.argv[1]) if len(sys.argv) > 1 else REPO.parent / "shared" / "data" / "citi"
OUT = REPO / "adlstate_models" / "weights" / "citi_pose.pt"
MEMBERS = 3
# one process per member, each on one thread, up to the machine's cores
WORKERS = int(os.environ.get("TRAIN_WORKERS", os.cpu_count() or 1))


def train_member(seed: int) -> tuple[torch.nn.Module, am.TrainResult]:
    """The member of ``seed``: train_ensemble's, trained in a worker process."""
    torch.set_num_threads(1)
    ensemble, [result] = am.train_ensemble(am.load_citi(CITI), members=1, seed=seed)
    return ensemble.members[0], result


def describe(result: am.TrainResult) -> str:
    if result.restored_epoch is None:
        return f"last of {len(result.history)} epochs"
    return f"best validation F1 {result.best_f1:.3f} at epoch {result.restored_epoch}"


def main() -> None:
    torch.set_num_threads(1)
    data = am.load_citi(CITI)
    manifest = (CITI / "MANIFEST.tsv").read_bytes()
    start = time.perf_counter()
    members, results = [], []
    with ProcessPoolExecutor(WORKERS, mp_context=get_context("spawn")) as pool:
        futures = [pool.submit(train_member, seed) for seed in range(MEMBERS)]
        for seed, future in enumerate(futures):
            save(seed, *future.result(), members, results, data.label_names, manifest, start)


def save(
    seed: int,
    member: torch.nn.Module,
    result: am.TrainResult,
    members: list[torch.nn.Module],
    results: list[am.TrainResult],
    labels: tuple[str, ...],
    manifest: bytes,
    start: float,
) -> None:
    """Add the member of ``seed`` and rewrite the file with the members so far."""
    members.append(member)
    results.append(result)
    print(f"member {seed}: {describe(result)} ({time.perf_counter() - start:.0f} s)", flush=True)
    am.save_pretrained(
        OUT,
        members,
        labels=labels,
        provenance={
            "data": "CITI-DailyActivities 3D, clean clips 1-300, subjects 1-10",
            "data_manifest_sha256": hashlib.sha256(manifest).hexdigest(),
            "recipe": f"adlstate_models.train_ensemble(members={len(members)}, seed=0), "
            "schedule small_data",
            "training": "; ".join(describe(r) for r in results),
            "torch": str(torch.__version__),
        },
    )
    print(f"wrote {OUT} ({OUT.stat().st_size / 1e6:.2f} MB)", flush=True)


if __name__ == "__main__":
    main()
