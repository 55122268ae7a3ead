"""The motion gate on real Kinect skeletons (CITI-DailyActivities 3D)."""

from __future__ import annotations

import numpy as np

from adlstate import MotionGate, motion_embedding, skeleton

STILL = {3: "sit still", 6: "stand still"}


def test_gate_fitted_on_some_subjects_rejects_stillness_of_others(citi_clips) -> None:
    def motion(clip):
        return motion_embedding(skeleton.from_citi(clip["positions"]))

    train = [c for c in citi_clips if c["subject"] <= 6 and c["action"] not in STILL]
    test = [c for c in citi_clips if c["subject"] >= 7]
    gate = MotionGate.fit(np.array([motion(c) for c in train]))
    accepted = np.array([gate.is_adl(motion(c)) for c in test])
    is_still = np.array([c["action"] in STILL for c in test])
    adl_rate = accepted[~is_still].mean()
    still_rate = 1.0 - accepted[is_still].mean()
    print(
        f"\nCITI gate fitted on {len(train)} ADL clips of subjects 1-6: {gate}\n"
        f"  held-out subjects 7-10: {adl_rate:.1%} of {(~is_still).sum()} ADL clips accepted, "
        f"{still_rate:.1%} of {is_still.sum()} still clips rejected"
    )
    assert adl_rate >= 0.9
    assert still_rate >= 0.75
