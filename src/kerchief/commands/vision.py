"""``kerchief area`` (measure one mask) and ``kerchief segment`` (masks for a session)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from kerchief.commands import Result, add_json_flag
from kerchief.commands._numbers import int_in
from kerchief.commands._options import (
    add_processing_options,
    add_quiet_flag,
    options_from_args,
    show_progress,
)
from kerchief.errors import ConfigError, DataError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "area",
        help="area of a mask at a depth image (pinhole model): check your camera on a known object",
        description=(
            "Measure the area under a mask with the pinhole model: the paper's median form "
            "N_px (Z/fx)(Z/fy) and the per-pixel form sum Z_i^2/(fx fy). Pixels without "
            "depth (0, NaN) are excluded and reported as valid_depth_fraction. Either a depth "
            "image with its focal lengths (--depth --fx --fy), or a session frame "
            "(--session DIR --frame N): then the mask is drawn on that frame's colour image "
            "and measured exactly as `kerchief process` measures it, on depth registered to "
            "the colour camera."
        ),
    )
    p.add_argument("--mask", required=True, help="mask image (PNG/JPEG/NPY); nonzero = object")
    p.add_argument("--depth", help="depth image aligned with the mask: 16-bit PNG or .npy")
    p.add_argument("--fx", type=float, help="focal length x in pixels (with --depth)")
    p.add_argument("--fy", type=float, help="focal length y in pixels (with --depth)")
    p.add_argument("--session", metavar="DIR", help="session folder instead of --depth")
    p.add_argument("--frame", type=int, metavar="N", help="with --session: frame index")
    p.add_argument(
        "--no-register-depth", action="store_true",
        help="with --session: raw depth on colour pixels (only to see what registration does)",
    )  # fmt: skip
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
    add_processing_options(s, simulate=False)
    s.add_argument(
        "--chunk-frames", type=int_in(1, 100_000), default=100, help="masks per chunk file"
    )
    s.add_argument(
        "--export-masks", metavar="OUT_DIR",
        help="also write one PNG per frame to OUT_DIR: mask_<frame index>.png, 0/255",
    )  # fmt: skip
    s.add_argument(
        "--eval", metavar="GT_DIR",
        help="compare the masks with reference masks in GT_DIR (images whose name holds the "
        "frame index, nonzero = cloth): IoU per frame, mean, min, frames below 0.9",
    )  # fmt: skip
    add_quiet_flag(s)
    add_json_flag(s)
    s.set_defaults(func=run_segment)


def _load_array(path_text: str, what: str) -> np.ndarray:
    """A mask or depth image through the bounded opener; an image's size is read from its
    header and refused beyond 8192 x 8192 px before it is decoded."""
    import io

    from kerchief.fileio.safe_io import MAX_IMAGE_PIXELS, escaped, image_size, read_input

    path = Path(path_text)
    shown = escaped(str(path))
    data = read_input(path, "image file")
    if path.suffix.lower() == ".npy":
        try:
            return np.load(io.BytesIO(data), allow_pickle=False)
        except (ValueError, OSError, EOFError) as exc:
            raise DataError(f"{what} file {shown} is not a readable .npy array ({exc})") from None
    import cv2

    size = image_size(data)
    if size is not None and (size[0] * size[1] > MAX_IMAGE_PIXELS or 0 in size):
        w, h = size
        raise DataError(f"{what} file {shown} declares {w}x{h} px, more than 8192x8192: refused")
    try:
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error:  # a format whose header we do not read, declaring too many pixels
        image = None
    if image is None:
        raise DataError(f"{what} file {shown} is not a readable image (PNG, JPEG, ... or .npy)")
    return image


def _session_area(args: argparse.Namespace, mask: np.ndarray) -> Result:
    from kerchief.stage.frame_area import measure_session_frame
    from kerchief.stage.options import ProcessOptions

    if args.depth is not None or args.fx is not None or args.fy is not None:
        raise ConfigError(
            "--session takes its depth and intrinsics from the session: drop --depth/--fx/--fy"
        )
    if args.frame is None:
        raise ConfigError("--session needs --frame N (the frame index the mask was drawn on)")
    options = ProcessOptions(register_depth=not args.no_register_depth)
    data = measure_session_frame(args.session, args.frame, mask != 0, options)
    text = (
        f"frame {data['frame']}: {data['mask_px']} px, area {data['area_m2_per_pixel'] * 1e4:.2f} "
        f"cm^2 (per-pixel form), {data['area_m2_median'] * 1e4:.2f} cm^2 (median form), valid "
        f"depth {data['valid_depth_fraction'] * 100:.1f} %, depth "
        f"{'registered to colour' if data['registered'] else 'as stored'}"
    )
    return Result(data, text)


def run_area(args: argparse.Namespace) -> Result:
    from kerchief.metrics import pinhole_area

    mask = _load_array(args.mask, "mask")
    if mask.ndim == 3:  # a colour or RGBA mask image: any nonzero channel is the object
        mask = np.any(mask != 0, axis=2)
    if args.session is not None:
        return _session_area(args, mask)
    if args.depth is None or args.fx is None or args.fy is None:
        raise ConfigError("give --depth, --fx and --fy (or --session DIR --frame N)")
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
    from kerchief.processing.segment import segment_session

    if args.chunk_frames < 1:
        raise ConfigError(f"--chunk-frames must be >= 1, got {args.chunk_frames}")
    options = options_from_args(args)
    if args.eval is not None:
        from kerchief.segmentation.evaluate import reference_masks

        reference_masks(args.eval)  # a wrong folder fails before any frame is segmented
    bar = None

    def on_frame(done: int, total: int) -> None:
        nonlocal bar
        if bar is None:
            from tqdm import tqdm

            bar = tqdm(total=total, unit="frame", desc="segment", file=sys.stderr, leave=False)
        bar.update(1)

    try:
        summary = segment_session(
            args.dir,
            options,
            chunk_frames=args.chunk_frames,
            on_frame=on_frame if show_progress(args) else None,
        )
    finally:
        if bar is not None:
            bar.close()
    text = (
        f"{summary['frames']} masks ({summary['empty_masks']} empty) by {args.segmenter} "
        f"in {summary['masks_dir']}"
    )
    if args.export_masks is not None or args.eval is not None:
        text += _export_and_eval(args, summary)
    return Result(summary, text)


def _export_and_eval(args: argparse.Namespace, summary: dict) -> str:
    """--export-masks and --eval on the masks just written; adds to ``summary``."""
    from kerchief.segmentation.evaluate import evaluate_masks, export_mask_pngs
    from kerchief.sinks.mask_store import iter_masks

    text = ""
    if args.export_masks is not None:
        n = export_mask_pngs(iter_masks(summary["masks_dir"]), args.export_masks)
        summary["exported_masks"] = {"dir": str(Path(args.export_masks)), "files": n}
        text += f"; {n} PNG masks in {args.export_masks}"
    if args.eval is not None:
        ev = evaluate_masks(iter_masks(summary["masks_dir"]), args.eval)
        summary["eval"] = ev
        below = ev["frames_below_threshold"]
        text += (
            f"\nIoU against {args.eval}: mean {ev['mean_iou']:.3f}, min {ev['min_iou']:.3f} "
            f"over {ev['frames']} frames; {len(below)} below {ev['threshold']}"
            + (
                f": {', '.join(map(str, below[:20]))}{' ...' if len(below) > 20 else ''}"
                if below
                else ""
            )
        )
    return text
