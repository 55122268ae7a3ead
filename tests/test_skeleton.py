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
    expected = frames[:, source] * ([-1.0, 1.0, 1.0] if convert is skeleton.from_citi else 1.0)
    np.testing.assert_array_equal(out[:, skeleton.joint_index("left_elbow")], expected)
    with pytest.raises(ShapeError, match=str(len(names))):
        convert(np.zeros((5, len(names) + 1, 3)))


@pytest.mark.parametrize("layout", list(skeleton.LAYOUTS))
def test_every_layout_has_the_same_trunk_convention(layout) -> None:
    spec = skeleton.LAYOUTS[layout]
    out = skeleton.convert(
        np.random.default_rng(1).normal(size=(3, len(spec.joints), 3)),
        layout=layout,
        mirrored=False,
    )
    j = skeleton.joint_index
    collar = (out[:, j("left_shoulder")] + out[:, j("right_shoulder")]) / 2
    waist = (out[:, j("left_hip")] + out[:, j("right_hip")]) / 2
    np.testing.assert_allclose(out[:, j("collar")], collar, atol=1e-12)
    np.testing.assert_allclose(out[:, j("waist")], waist, atol=1e-12)
    np.testing.assert_allclose(out[:, j("torso")], (collar + waist) / 2, atol=1e-12)
    np.testing.assert_allclose(out[:, j("neck")], (collar + out[:, j("head")]) / 2, atol=1e-12)


def test_kinect_v1_neck_is_between_collar_and_head() -> None:
    frame = np.zeros((20, 3))
    frame[skeleton.KINECT_V1_JOINTS.index("head")] = [0.0, 0.0, 2.0]
    frame[skeleton.KINECT_V1_JOINTS.index("shoulder_left")] = [-0.2, 0.0, 1.0]
    frame[skeleton.KINECT_V1_JOINTS.index("shoulder_right")] = [0.2, 0.0, 1.0]
    out = skeleton.from_kinect_v1(frame)
    np.testing.assert_allclose(out[skeleton.joint_index("collar")], [0.0, 0.0, 1.0])
    np.testing.assert_allclose(out[skeleton.joint_index("neck")], [0.0, 0.0, 1.5])


def test_unknown_layout_names_the_valid_ones() -> None:
    with pytest.raises(UnknownLabelError, match="coco17, h36m17") as info:
        skeleton.convert(np.zeros((2, 17, 3)), layout="openpose")
    assert info.value.value == "openpose"


def test_only_citi_is_mirrored_by_default_and_mirroring_negates_x() -> None:
    assert [n for n, spec in skeleton.LAYOUTS.items() if spec.mirrored] == ["citi"]
    frames = np.random.default_rng(2).normal(size=(4, 19, 3))
    plain = skeleton.convert(frames, layout="citi", mirrored=False)
    np.testing.assert_allclose(skeleton.from_citi(frames), plain * [-1.0, 1.0, 1.0])


def test_citi_is_turned_to_put_the_hips_across_x_and_z_is_up(citi_clips) -> None:
    out = skeleton.from_citi(citi_clips[0]["positions"])
    np.testing.assert_allclose(out[:, skeleton.joint_index("waist"), 0], 0.0, atol=1e-3)
    head = out[:, skeleton.joint_index("head"), 2]
    ankle = out[:, skeleton.joint_index("left_ankle"), 2]
    assert (head > ankle).all()  # z is up in CITI


def test_unknown_joint_names_the_choices() -> None:
    with pytest.raises(UnknownLabelError, match="left_hand"):
        skeleton.joint_index("tail")


def test_convert_refuses_ragged_joints_by_name() -> None:
    # was: a raw numpy ValueError, before the joints were validated
    ragged = [np.zeros((19, 3)).tolist(), np.zeros((5, 3)).tolist()]
    with pytest.raises(ShapeError, match="'joints' parameter must be a real numeric array"):
        skeleton.convert(ragged, layout="nuitrack")
    with pytest.raises(ShapeError, match="2-d or 3-d array; got shape \\(19,\\)"):
        skeleton.convert(np.zeros(19), layout="nuitrack")
