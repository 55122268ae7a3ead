from __future__ import annotations

import numpy as np
import pytest

from adlstate import ShapeError, UnknownLabelError, skeleton


def test_layout_is_a_tree_over_19_joints() -> None:
    assert skeleton.N_JOINTS == len(skeleton.JOINT_NAMES) == 19
    assert len(skeleton.BONES) == 18
    seen = {skeleton.joint_index("waist")}
    for _ in range(19):
        for a, b in skeleton.BONES:
            if a in seen or b in seen:
                seen |= {a, b}
    assert seen == set(range(19))


def test_adjacency_is_symmetric_and_normalised() -> None:
    matrix = skeleton.adjacency()
    np.testing.assert_allclose(matrix, matrix.T)
    raw = skeleton.adjacency(normalized=False)
    assert raw.sum() == 2 * 18 + 19
    assert np.all(np.linalg.eigvalsh(matrix) <= 1.0 + 1e-12)


@pytest.mark.parametrize(
    ("convert", "names"),
    [
        (skeleton.from_kinect_v2, skeleton.KINECT_V2_JOINTS),
        (skeleton.from_kinect_v1, skeleton.KINECT_V1_JOINTS),
        (skeleton.from_citi, skeleton.CITI_JOINTS),
        (skeleton.from_mediapipe, skeleton.MEDIAPIPE_JOINTS),
    ],
)
def test_converters_take_named_joints(convert, names) -> None:
    frames = np.random.default_rng(0).normal(size=(5, len(names), 3))
    out = convert(frames)
    assert out.shape == (5, 19, 3)
    assert convert(frames[0]).shape == (19, 3)
    # Limbs map one to one: the left elbow is the source's left elbow.
    source = next(i for i, n in enumerate(names) if "elbow" in n and "left" in n)
    np.testing.assert_array_equal(out[:, skeleton.joint_index("left_elbow")], frames[:, source])
    with pytest.raises(ShapeError, match=str(len(names))):
        convert(np.zeros((5, len(names) + 1, 3)))


def test_kinect_v1_neck_is_between_shoulder_centre_and_head() -> None:
    frame = np.zeros((20, 3))
    frame[skeleton.KINECT_V1_JOINTS.index("head")] = [0.0, 0.0, 2.0]
    frame[skeleton.KINECT_V1_JOINTS.index("shoulder_center")] = [0.0, 0.0, 1.0]
    out = skeleton.from_kinect_v1(frame)
    np.testing.assert_allclose(out[skeleton.joint_index("neck")], [0.0, 0.0, 1.5])


def test_citi_waist_is_the_origin(citi_clips) -> None:
    out = skeleton.from_citi(citi_clips[0]["positions"])
    np.testing.assert_array_equal(out[:, skeleton.joint_index("waist")], 0.0)
    head = out[:, skeleton.joint_index("head"), 2]
    ankle = out[:, skeleton.joint_index("left_ankle"), 2]
    assert (head > ankle).all()  # z is up in CITI


def test_unknown_joint_names_the_choices() -> None:
    with pytest.raises(UnknownLabelError, match="left_hand"):
        skeleton.joint_index("tail")
