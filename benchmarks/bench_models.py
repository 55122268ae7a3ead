"""POVNet+ size and per-window latency on this CPU (issue 6).

Run: python benchmarks/bench_models.py  [--compile]

Beside the paper's Table 2 (POVNet+ 28.16 MB, 0.623 s per window on an
RTX 3090), measured in the same run: the full model on one window (16
frames of 3x256x256 video, 16x19x3 joints, 38 object centroids), the X3D-M
backbone alone, the pose-only variant, and the full model in
channels_last_3d memory format, and POVNetEncoder.encode (what an
application calls, channels_last_3d by default); --compile also tries
torch.compile.
"""

from __future__ import annotations

import sys
import time

import numpy as np
import torch

import adlstate_models as am

PAPER_MB, PAPER_SECONDS = 28.16, 0.623


def seconds(function, repeats: int = 5) -> float:
    """Median wall time of a call after one warm-up call."""
    with torch.no_grad():
        function()
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            function()
            times.append(time.perf_counter() - start)
    return sorted(times)[len(times) // 2]


def main() -> None:
    torch.set_num_threads(2)
    model = am.create_model("povnet_plus").eval()
    parameters = sum(p.numel() for p in model.parameters())
    size = parameters * 4 / 1e6
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    print(
        f"POVNet+ parameters: {parameters:,}; fp32 size {size:.2f} MB (paper: {PAPER_MB} MB) "
        f"{'OK' if size <= PAPER_MB else 'LARGER'}"
    )
    inputs = {
        "joints": torch.randn(1, 16, 19, 3),
        "video": torch.rand(1, 3, 16, 256, 256),
        "objects": torch.rand(1, 38, 2),
    }
    full = seconds(lambda: model.embed(inputs))
    backbone = seconds(lambda: model.video(inputs["video"]))
    pose_model = am.create_model("povnet_plus_pose").eval()
    pose = seconds(lambda: pose_model.embed({"joints": inputs["joints"]}), repeats=20)
    print(
        f"per window, full model: {full:.3f} s (paper, RTX 3090: {PAPER_SECONDS} s) "
        f"{'OK' if full <= PAPER_SECONDS else 'SLOWER'}"
    )
    print(
        f"X3D-M backbone alone: {backbone:.3f} s; full / backbone = {full / backbone:.2f} "
        f"(target <= 1.5) {'OK' if full / backbone <= 1.5 else 'MISSED'}"
    )
    print(f"pose-only variant: {pose * 1e3:.1f} ms per window")
    # only the video backbone has 5-d (3D convolution) tensors to lay out
    model.video.to(memory_format=torch.channels_last_3d)
    channels_last = {**inputs, "video": inputs["video"].to(memory_format=torch.channels_last_3d)}
    print(
        f"channels_last_3d (video backbone), full model: "
        f"{seconds(lambda: model.embed(channels_last)):.3f} s"
    )
    # What an application calls: POVNetEncoder, channels_last_3d by default.
    encoder = am.POVNetEncoder(am.create_model("povnet_plus"))
    window = {"video": inputs["video"][0].numpy(), "detections": [("cup", 0.4, 0.6)]}
    joints = np.random.default_rng(0).normal(size=(16, 19, 3))
    encoded = seconds(lambda: encoder.encode(joints, **window))
    print(
        f"POVNetEncoder.encode, one window from numpy arrays: {encoded:.3f} s "
        f"(target <= {PAPER_SECONDS} s) {'OK' if encoded <= PAPER_SECONDS else 'SLOWER'}"
    )
    if "--compile" in sys.argv:
        compiled = torch.compile(am.create_model("povnet_plus").eval().embed)
        start = time.perf_counter()
        with torch.no_grad():
            compiled(inputs)
        print(
            f"torch.compile: first call (compiling) {time.perf_counter() - start:.0f} s, "
            f"then {seconds(lambda: compiled(inputs)):.3f} s per window"
        )
    else:
        print("torch.compile: not tried (pass --compile; compiling takes minutes on 2 cores)")


if __name__ == "__main__":
    main()
