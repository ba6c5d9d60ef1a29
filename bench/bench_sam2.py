"""SAM-2 streaming throughput: frames/s of the tiny model at image size 1024.

The checkpoint holds random weights (seeded), built and saved by sam2's own builder, so
no download is needed; speed does not depend on the weights' values. Frames (640x480
renders of the star, kerchief.segmentation.synthetic) are rendered before timing and fed
one at a time through Sam2Segmenter.segment_logits, the streaming path kerchief uses;
the first ``--warmup`` frames (prompt, and torch.compile on CUDA) are not timed.

Target (issue 13): >= 60 frames/s on an H100 with the CUDA path (bf16 autocast, sam2's
vos_optimized torch.compile'd predictor, frames resized on the GPU).

Usage: python bench/bench_sam2.py [--device cuda|cpu] [--frames N] [--warmup N]
       [--image-size 1024] [--no-compile] [--no-bf16]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path


def random_checkpoint(folder: Path, config: str) -> Path:
    import torch
    from sam2.build_sam import build_sam2_video_predictor

    torch.manual_seed(0)
    model = build_sam2_video_predictor(config, None, device="cpu")
    path = folder / "random_sam2.1_hiera_t.pt"
    torch.save({"model": model.state_dict()}, path)
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", choices=("cuda", "cpu"), default=None,
                    help="default: cuda when torch sees a GPU, else cpu")  # fmt: skip
    ap.add_argument("--frames", type=int, default=None,
                    help="timed frames (default 300 on cuda, 3 on cpu)")  # fmt: skip
    ap.add_argument("--warmup", type=int, default=None,
                    help="untimed first frames (default 30 on cuda, 1 on cpu)")  # fmt: skip
    ap.add_argument("--image-size", type=int, default=1024)
    ap.add_argument("--no-compile", action="store_true", help="plain predictor on CUDA")
    ap.add_argument("--no-bf16", action="store_true", help="float32 on CUDA")
    args = ap.parse_args()

    import torch

    from kerchief.segmentation.sam2_segmenter import (
        DEFAULT_CONFIG,
        RepromptPolicy,
        Sam2Config,
        Sam2Segmenter,
    )
    from kerchief.segmentation.synthetic import StarScene

    device = args.device or ("cuda" if torch.cuda.is_available() else "cpu")
    cuda = device == "cuda"
    frames_n = args.frames or (300 if cuda else 3)
    warmup = args.warmup if args.warmup is not None else (30 if cuda else 1)
    scene = StarScene()
    pool = [scene.render(i)[0] for i in range(30)]

    def stream():
        for i in range(warmup + frames_n):
            yield pool[i % len(pool)]

    with tempfile.TemporaryDirectory() as tmp:
        ckpt = random_checkpoint(Path(tmp), DEFAULT_CONFIG)
        t0 = time.perf_counter()
        seg = Sam2Segmenter(
            Sam2Config(
                ckpt,
                device=device,
                image_size=args.image_size,
                reprompt=RepromptPolicy(enabled=False),
                vos_optimized=False if args.no_compile or not cuda else None,
                bf16=False if args.no_bf16 or not cuda else None,
            )
        )
        print(f"built {seg.describe()['config_name']} on {device} in {time.perf_counter() - t0:.1f} s "
              f"(vos_optimized={seg.describe()['vos_optimized']}, bf16={seg.bf16}, "
              f"resize={seg.resize})")  # fmt: skip
        started = time.perf_counter() if warmup == 0 else None
        for i, _ in enumerate(seg.segment_logits(stream())):
            if i + 1 == warmup:
                if cuda:
                    torch.cuda.synchronize()
                started = time.perf_counter()
        if cuda:
            torch.cuda.synchronize()
        elapsed = time.perf_counter() - started
    name = torch.cuda.get_device_name(0) if cuda else "CPU"
    print(f"SAM-2.1 tiny, image size {args.image_size}, streaming, {frames_n} frames after "
          f"{warmup} warm-up: {frames_n / elapsed:.2f} frames/s on {name}")  # fmt: skip


if __name__ == "__main__":
    main()
