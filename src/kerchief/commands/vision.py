"""``kerchief area`` (measure one mask) and ``kerchief segment`` (masks for a session)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from kerchief.commands import Result, add_json_flag
from kerchief.errors import ConfigError, DataError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "area",
        help="area of a mask at a depth image (pinhole model): check your camera on a known object",
        description=(
            "Measure the area under a mask with the pinhole model: the paper's median form "
            "N_px (Z/fx)(Z/fy) and the per-pixel form sum Z_i^2/(fx fy). Pixels without "
            "depth (0, NaN) are excluded and reported as valid_depth_fraction."
        ),
    )
    p.add_argument("--mask", required=True, help="mask image (PNG/JPEG/NPY); nonzero = object")
    p.add_argument(
        "--depth", required=True, help="depth image aligned with the mask: 16-bit PNG or .npy"
    )
    p.add_argument("--fx", required=True, type=float, help="focal length x in pixels")
    p.add_argument("--fy", required=True, type=float, help="focal length y in pixels")
    p.add_argument(
        "--depth-scale",
        type=float,
        default=None,
        help="metres per depth unit (default 0.001 for integer depth; float .npy depth is metres)",
    )
    add_json_flag(p)
    p.set_defaults(func=run_area)

    s = sub.add_parser(
        "segment",
        help="segment the cloth in every frame of a session; masks go to derived/masks/",
        description=(
            "Segment the cloth in every frame of a session folder and write the masks, "
            "bit-packed and compressed in chunks, to DIR/derived/masks/ (atomically)."
        ),
    )
    s.add_argument("dir", metavar="DIR", help="session folder")
    s.add_argument("--segmenter", choices=("classical", "sam2"), default="classical")
    s.add_argument("--sam2-checkpoint", default=None, help="SAM-2 checkpoint (.pt) file")
    s.add_argument(
        "--sam2-config",
        default="configs/sam2.1/sam2.1_hiera_t.yaml",
        help="SAM-2 config name inside the sam2 package",
    )
    s.add_argument(
        "--sam2-image-size", type=int, default=None, help="SAM-2 input size (e.g. 256 on CPU)"
    )
    s.add_argument("--device", default="auto", help="SAM-2 device: auto, cpu, cuda[:N]")
    s.add_argument("--prompt-box", default=None, help="first-frame box x0,y0,x1,y1 in pixels")
    s.add_argument("--chunk-frames", type=int, default=100, help="masks per chunk file")
    s.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    add_json_flag(s)
    s.set_defaults(func=run_segment)


def _load_array(path_text: str, what: str) -> np.ndarray:
    path = Path(path_text)
    if not path.is_file():
        raise ConfigError(f"{what} file {path} does not exist")
    if path.suffix.lower() == ".npy":
        try:
            return np.load(path, allow_pickle=False)
        except (ValueError, OSError) as exc:
            raise DataError(f"{what} file {path} is not a readable .npy array ({exc})") from exc
    import cv2

    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise DataError(f"{what} file {path} is not a readable image (PNG, JPEG, ... or .npy)")
    return image


def run_area(args: argparse.Namespace) -> Result:
    from kerchief.metrics import pinhole_area

    mask = _load_array(args.mask, "mask")
    if mask.ndim == 3:  # a colour or RGBA mask image: any nonzero channel is the object
        mask = np.any(mask != 0, axis=2)
    depth = _load_array(args.depth, "depth")
    if depth.ndim == 3:
        raise DataError(f"depth {args.depth} has {depth.shape[2]} channels; it must be one channel")
    if args.depth_scale is not None and not (
        np.isfinite(args.depth_scale) and args.depth_scale > 0
    ):
        raise ConfigError(
            f"--depth-scale must be a positive number of metres, got {args.depth_scale}"
        )
    if np.issubdtype(depth.dtype, np.floating):
        if args.depth_scale is not None:
            depth = depth * args.depth_scale
        scale = 1.0
    else:
        scale = 0.001 if args.depth_scale is None else args.depth_scale
    r = pinhole_area(mask != 0, depth, args.fx, args.fy, depth_scale=scale)
    data = r.as_dict()
    if r.flags and "empty_mask" in r.flags:
        text = f"mask {args.mask} is empty: no area"
    elif r.valid_px == 0:
        text = f"{r.mask_px} mask pixels, none with valid depth: no area"
    else:
        text = (
            f"{r.mask_px} px, median depth {r.median_depth_m:.4f} m, "
            f"area {r.area_m2_median * 1e4:.2f} cm^2 (median form), "
            f"{r.area_m2_per_pixel * 1e4:.2f} cm^2 (per-pixel form), "
            f"valid depth {r.valid_depth_fraction * 100:.1f} %"
        )
        if r.flags:
            text += f" [{', '.join(r.flags)}]"
    return Result(data, text)


def run_segment(args: argparse.Namespace) -> Result:
    from kerchief.capture.problems import Problems
    from kerchief.capture.session_reader import SessionReader
    from kerchief.pipelines.mask_store import segment_to_folder
    from kerchief.pipelines.stages import ProcessOptions, make_segmenter
    from kerchief.segmentation import parse_box

    reader = SessionReader(args.dir)
    prompt = parse_box(args.prompt_box) if args.prompt_box else None
    if args.chunk_frames < 1:
        raise ConfigError(f"--chunk-frames must be >= 1, got {args.chunk_frames}")
    total = sum(1 for _ in reader.index_rows(problems=Problems()))  # counting pass
    if args.segmenter != "sam2" and args.sam2_checkpoint:
        raise ConfigError("--sam2-checkpoint is only used with --segmenter sam2")
    options = ProcessOptions(
        segmenter=args.segmenter,
        sam2_checkpoint=args.sam2_checkpoint,
        sam2_config=args.sam2_config,
        sam2_image_size=args.sam2_image_size,
        prompt_box=args.prompt_box,
    )
    depth_scale_m = reader.manifest.camera.depth_scale_m
    segmenter = make_segmenter(options, total or None, depth_scale_m, device=args.device)
    bar = None
    if not args.no_progress:
        from tqdm import tqdm

        bar = tqdm(total=total, unit="frame", desc="segment", file=sys.stderr, leave=False)
    try:
        summary = segment_to_folder(
            reader.frames(),
            segmenter,
            reader.derived_dir / "masks",
            prompt=prompt,
            chunk_frames=args.chunk_frames,
            on_frame=(lambda _n: bar.update(1)) if bar is not None else None,
        )
    finally:
        if bar is not None:
            bar.close()
    summary["problems"] = dict(reader.problems.counts)
    text = (
        f"{summary['frames']} masks ({summary['empty_masks']} empty) by {args.segmenter} "
        f"in {summary['masks_dir']}"
    )
    return Result(summary, text)
