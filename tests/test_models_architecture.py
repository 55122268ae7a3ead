"""Every registered model: shapes, finiteness, the registry, the fusion's parts."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch", exc_type=ImportError)

import adlstate_models as am  # noqa: E402
from adlstate import ParameterError, UnknownLabelError  # noqa: E402
from adlstate_models.fusion import position_matrices  # noqa: E402


def sample_inputs(config, batch=2):
    inputs = {"joints": torch.randn(batch, config.frames, config.joints, 3)}
    if config.video:
        inputs["video"] = torch.rand(batch, 3, config.frames, config.video_size, config.video_size)
    if config.use_objects:
        objects = torch.rand(batch, config.objects, 2)
        objects[:, 10:] = float("nan")  # most objects absent
        inputs["objects"] = objects
    if config.include_motion:
        inputs["motion"] = torch.rand(batch, config.joints)
    return inputs


@pytest.mark.parametrize("name", am.list_models())
def test_every_model_gives_finite_embeddings_and_logits(name) -> None:
    overrides = {"video_size": 64} if name == "povnet_plus" else {}
    model = am.create_model(name, **overrides).eval()
    config = model.config
    inputs = sample_inputs(config)
    with torch.no_grad():
        features = model.forward_features(inputs)
        logits = model.forward_head(features)
        embedded = model.embed(inputs)
    assert features.shape == (2, config.embedding_dim)
    assert logits.shape == (2, config.classes)
    assert embedded.shape == (2, config.output_dim)
    assert torch.isfinite(features).all() and torch.isfinite(logits).all()
    torch.testing.assert_close(model(inputs), logits)


def test_backbone_outputs_have_the_paper_shapes() -> None:
    model = am.create_model("povnet_plus", video_size=256).eval()
    with torch.no_grad():
        video = model.video(torch.rand(1, 3, 16, 256, 256))
        pose = model.pose(torch.randn(1, 16, 19, 3))
    assert video.shape == (1, 16, 19, 6, 6)  # 16 timesteps x 19 channels x 6x6
    assert pose.shape == (1, 16, 19, 6, 6)
    parameters = sum(p.numel() for p in model.parameters())
    assert parameters * 4 / 1e6 < 28.16  # no larger than the paper's 28.16 MB


def test_fusion_stacks_17_steps_of_38_channels() -> None:
    model = am.create_model("povnet_plus_tiny").eval()
    seen = {}

    def record(module, args, output):
        seen["shape"] = args[0].shape

    model.fusion.spatial.register_forward_hook(record)
    with torch.no_grad():
        model(sample_inputs(model.config, batch=3))
    assert seen["shape"] == (3 * 17, 38, 6, 6)  # (B x 17 steps) x 38 x 6 x 6


def test_position_matrices_place_points_on_the_grid() -> None:
    maps = position_matrices(
        torch.tensor([[0.0, 0.0], [1.0, 1.0], [0.5, 0.5], [float("nan"), 0.2]]), 6
    )
    assert maps.shape == (4, 6, 6)
    assert maps[0, 0, 0] == 1 and maps[1, 5, 5] == 1
    torch.testing.assert_close(maps.sum(dim=(1, 2)), torch.tensor([1.0, 1.0, 1.0, 0.0]))
    assert maps[2, 2:4, 2:4].sum() == pytest.approx(1.0)


def test_registry_names_the_valid_choices() -> None:
    with pytest.raises(UnknownLabelError, match="povnet_plus_pose"):
        am.create_model("resnet50")
    with pytest.raises(ParameterError, match=r"'gcn_hidden' \(15\) must be a multiple"):
        am.create_model("povnet_plus_tiny", gcn_hidden=15, attention_heads=2)


def test_pose_only_variant_has_no_video_part() -> None:
    model = am.create_model("povnet_plus_pose")
    assert model.video is None and not model.config.use_objects
    assert not any("video" in name for name, _ in model.named_parameters())
    np.testing.assert_equal(model.config.output_dim, 128)
