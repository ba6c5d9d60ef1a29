"""``export_lerobot``: session folders -> a LeRobot v3.0 dataset, one episode per session.

Crash safety: nothing is written into the target folder itself. A new dataset is built in
a hidden sibling folder and renamed into place at the end. An append builds the new state
in a sibling as well, starting from hard links of the existing files (no copying; every
existing file is left untouched, metadata is replaced by new files), and then swaps the
two folders. A crash leaves either the old dataset or the new one under the name, plus at
worst a hidden leftover folder that the next export removes or names. An export holds a
lock on its output for its whole run: a second export to the same folder is refused.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from kerchief.datasets import lerobot_format as fmt
from kerchief.datasets.episode_writer import write_episode
from kerchief.datasets.export_checks import (
    RIG_META_PATH,
    check_same_rig,
    missing_signal_reason,
    read_rig_meta,
    rig_identity,
)
from kerchief.datasets.session_input import SessionInput, open_session
from kerchief.datasets.signals import check_missing_mode, read_signals
from kerchief.datasets.stats import Stats, aggregate, from_json, to_json
from kerchief.errors import ConfigError, DataError
from kerchief.fileio.atomic import (
    atomic_path,
    atomic_write_json,
    dir_leftovers,
    output_lock,
    staging_dir,
    swap_dir,
)

DEFAULT_TASK = "spin the handkerchief until it is unfolded"


def _clean_leftovers(out: Path) -> None:
    """Remove what a killed export left. Runs under the output lock; a staging folder whose
    process still lives (an export of another kerchief without the lock) is never touched."""
    for leftover, kind in dir_leftovers(out):
        if kind == "old" and not out.exists():  # killed between the swap's two renames
            raise ConfigError(
                f"{out}: an interrupted append left the previous dataset in {leftover}; "
                f"rename it back to {out} (mv '{leftover}' '{out}') and run the export again"
            )
        shutil.rmtree(leftover, ignore_errors=True)


def _check_out(out: Path, sessions: Sequence[str | os.PathLike]) -> Path:
    """``out`` must name a folder of its own: not ``.``, not a folder holding the current
    one or a session (the final swap would move those with it)."""
    if out.name in ("", ".", ".."):
        raise ConfigError(
            f"--out {str(out)!r} must name a dataset folder, e.g. --out datasets/spin"
        )
    real = Path(os.path.realpath(out))
    cwd = Path(os.path.realpath(os.getcwd()))
    if real == cwd or real in cwd.parents:
        raise ConfigError(f"--out {out} is the current folder or holds it; name a new folder")
    for s in sessions:
        rs = Path(os.path.realpath(s))
        if real == rs or real in rs.parents:
            raise ConfigError(f"--out {out} holds the session {s}; choose a folder outside it")
    return out


def _link_tree(src: Path, dst: Path) -> None:
    def link_or_copy(a: str, b: str) -> None:
        try:
            os.link(a, b)
        except OSError:  # a file system without hard links: copy instead
            shutil.copy2(a, b)

    shutil.copytree(src, dst, copy_function=link_or_copy)


def _read_existing(out: Path) -> dict[str, Any]:
    info_path = out / fmt.INFO_PATH
    try:
        info = json.loads(info_path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as err:
        raise ConfigError(
            f"{out}: cannot read {fmt.INFO_PATH} ({err}); is it a LeRobot dataset?"
        ) from None
    if info.get("codebase_version") != fmt.CODEBASE_VERSION:
        raise ConfigError(
            f"{out}: dataset format {info.get('codebase_version')!r}; kerchief appends to "
            f"{fmt.CODEBASE_VERSION} only"
        )
    tasks: list[str] = []
    if (out / fmt.TASKS_PATH).exists():
        t = pd.read_parquet(out / fmt.TASKS_PATH)
        tasks = [str(name) for name in t.sort_values("task_index").index]
    stats_path = out / fmt.STATS_PATH
    stats = json.loads(stats_path.read_text(encoding="utf-8")) if stats_path.exists() else {}
    episode_files = sorted((out / "meta" / "episodes").glob("*/*.parquet"))
    return {"info": info, "tasks": tasks, "stats": stats, "episode_files": len(episode_files)}


def _codec_of(features: dict[str, dict]) -> fmt.VideoCodec:
    """The colour encoder settings an existing dataset was written with (from info.json)."""
    info = features.get(fmt.COLOR_KEY, {}).get("info", {})
    codec = info.get("video.codec")
    for c in fmt.COLOR_CODECS.values():
        if c.codec == codec:
            return dataclasses.replace(
                c,
                gop=int(info.get("video.g", c.gop)),
                crf=info.get("video.crf", c.crf),
                preset=info.get("video.preset", c.preset),
            )
    raise ConfigError(f"the dataset's color video codec {codec!r} is not one kerchief writes")


def _depth_of(features: dict[str, dict]) -> str:
    return fmt.depth_mode_of(features)


def _diff(expected: dict[str, dict], got: dict[str, dict]) -> str:
    keys = sorted(set(expected) ^ set(got))
    if keys:
        return f"features {keys} are in one but not the other"
    bad = [k for k in expected if expected[k] != got[k]]
    return "; ".join(f"{k}: {got[k].get('shape')} vs {expected[k].get('shape')}" for k in bad)


def export_lerobot(
    sessions: Sequence[str | os.PathLike],
    out: str | os.PathLike,
    *,
    task: str = DEFAULT_TASK,
    depth: str | None = None,
    codec: str | None = None,
    crf: int | None = None,
    append: bool = False,
    on_frame: Callable[[str, int], None] | None = None,
    missing: str | None = None,
    skip_bad: bool = False,
) -> dict[str, Any]:
    """Export sessions as episodes of a LeRobot v3.0 dataset at ``out``; returns a summary.

    ``depth``: "none" (default), "rgb" (an 8-bit 3-channel video that LeRobot's image
    policies take as a camera), "image" (the depth map as lossless 16-bit PNG in mm) or
    "video" (12-bit log-quantized HEVC, LeRobot's depth video); the last two are 1-channel
    and not accepted by RGB backbones. ``missing``: "drop" (default) leaves frames without
    a valid state, action, unfolding or area out; "fill" holds the last valid value and
    adds ``signal_valid`` (datasets/signals.py). ``codec``: "av1" (default, LeRobot's) or "h264";
    ``crf`` its quality (lower is better and larger; default LeRobot's 30 for AV1).
    With ``append`` the sessions are added to an existing dataset (created if absent);
    its depth mode, missing rule, codec, fps and image size then rule, and a session that differs is
    refused before anything is written. Every episode comes from one rig (the first session's,
    kept in ``meta/kerchief_rig.json``): a session from another is refused, naming the fields.
    ``skip_bad``: a session that is refused is left out and listed in ``skipped`` instead of
    refusing the export (unless none is left).
    """
    if not sessions:
        raise ConfigError("no session folders given")
    if not task.strip():
        raise ConfigError("--task must not be empty")
    if depth is not None and depth not in fmt.DEPTH_MODES:
        raise ConfigError(f"--depth must be one of {', '.join(fmt.DEPTH_MODES)}, got {depth!r}")
    if missing is not None:
        check_missing_mode(missing)
    if codec is not None and codec not in fmt.COLOR_CODECS:
        raise ConfigError(f"--codec must be one of {', '.join(fmt.COLOR_CODECS)}, got {codec!r}")
    out = _check_out(Path(out), sessions)
    with output_lock(out, "dataset"):  # a second export to `out` is refused, not raced
        _clean_leftovers(out)
        return _export(sessions, out, task, depth, codec, crf, append, on_frame, missing, skip_bad)


def _refused(
    skipped: list[dict[str, str]], skip_bad: bool, session, exc: Exception, several: bool
) -> None:
    """Note a refused session under --skip-bad, or refuse the export (naming --skip-bad
    where other sessions could still be exported)."""
    if not skip_bad:
        if several:
            raise type(exc)(f"{exc} (--skip-bad leaves it out and exports the others)") from None
        raise exc
    skipped.append({"session": str(session), "reason": " ".join(str(exc).split())})


def _open_all(sessions, skip_bad: bool, skipped: list) -> list[SessionInput]:
    opened = []
    for path in sessions:
        try:
            opened.append(open_session(path))
        except (ConfigError, DataError) as exc:
            _refused(skipped, skip_bad, path, exc, several=len(sessions) > 1)
    return opened


def _export(sessions, out, task, depth, codec, crf, append, on_frame, missing, skip_bad) -> dict:
    has_dataset = (out / fmt.INFO_PATH).exists()
    if out.exists() and not has_dataset and any(out.iterdir()):
        raise ConfigError(f"{out}: exists and is not a LeRobot dataset; choose another --out")
    if has_dataset and not append:
        raise ConfigError(f"{out}: a dataset is already there; pass --append to add sessions")
    existing = _read_existing(out) if has_dataset else None

    skipped: list[dict[str, str]] = []
    inputs = _open_all(sessions, skip_bad, skipped)
    if not inputs:
        raise ConfigError(f"no session can be exported; the first refused: {skipped[0]['reason']}")
    if existing is not None:
        features = existing["info"]["features"]
        fps = int(existing["info"]["fps"])
        depth_mode, color_codec = _depth_of(features), _codec_of(features)
        if depth is not None and depth != depth_mode:
            raise ConfigError(f"{out}: the dataset stores depth as {depth_mode!r}, not {depth!r}")
        missing_mode = fmt.missing_mode_of(features)
        if missing is not None and missing != missing_mode:
            raise ConfigError(
                f"{out}: the dataset was exported with --missing {missing_mode}, not {missing}"
            )
        if codec is not None and fmt.COLOR_CODECS[codec].codec != color_codec.codec:
            raise ConfigError(f"{out}: the dataset's videos are {color_codec.codec}, not {codec}")
        if crf is not None and crf != color_codec.crf:
            raise ConfigError(f"{out}: the dataset's videos use crf {color_codec.crf}, not {crf}")
    else:
        fps = inputs[0].fps
        depth_mode = depth or "none"
        missing_mode = missing or "drop"
        color_codec = fmt.COLOR_CODECS[codec or "av1"]
        if crf is not None:
            if not 0 <= crf <= 63:
                raise ConfigError(f"--crf must be between 0 and 63, got {crf}")
            color_codec = dataclasses.replace(color_codec, crf=int(crf))
        h, w = inputs[0].size_hw
        features = fmt.build_features(h, w, fps, depth_mode, color_codec, missing_mode)
    rig = (read_rig_meta(out) if existing is not None else None) or rig_identity(inputs[0].path)
    checked = []
    for s in inputs:
        try:
            _check_session(s, features, fps, depth_mode, color_codec, out, missing_mode)
            check_same_rig(s, rig, out)
            checked.append(s)
        except (ConfigError, DataError) as exc:
            _refused(skipped, skip_bad, s.path, exc, several=len(inputs) > 1)
    if not checked:
        raise ConfigError(f"no session can be exported; the first refused: {skipped[0]['reason']}")
    inputs = checked

    staging = staging_dir(out)
    shutil.rmtree(staging, ignore_errors=True)
    try:
        if existing is not None:
            _link_tree(out, staging)
        else:
            staging.mkdir(parents=True)
        summary = _write_all(staging, inputs, features, fps, color_codec, task, existing, on_frame)
        atomic_write_json(staging / RIG_META_PATH, rig)
        swap_dir(staging, out)  # replaces an empty folder the user made for it too
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    summary["out"] = str(out)
    summary["skipped"] = skipped
    return summary


def _check_session(
    s: SessionInput, features, fps, depth_mode, color_codec, out, missing_mode
) -> None:
    if s.fps != fps:
        raise ConfigError(
            f"{s.path}: recorded at {s.fps} fps but the dataset {out} is {fps} fps; "
            "LeRobot datasets have one fps: export it into a separate dataset"
        )
    h, w = s.size_hw
    expected = fmt.build_features(h, w, fps, depth_mode, color_codec, missing_mode)
    if expected != features:
        raise ConfigError(
            f"{s.path}: does not fit the dataset {out} ({_diff(features, expected)}); "
            "export it into a separate dataset"
        )
    # refuses a signal missing altogether, saying why from the session itself
    read_signals(s.metrics, missing_mode, s.path, why=lambda key: missing_signal_reason(s, key))


def _write_all(root, inputs, features, fps, color_codec, task, existing, on_frame) -> dict:
    info = existing["info"] if existing else None
    tasks = list(existing["tasks"]) if existing else []
    if task not in tasks:
        tasks.append(task)
    task_index = tasks.index(task)
    ep0 = int(info["total_episodes"]) if info else 0
    from_index = int(info["total_frames"]) if info else 0
    meta_file = existing["episode_files"] if existing else 0
    meta_chunk, meta_file = fmt.chunk_file(meta_file)
    rows, per_episode, sessions = [], [], []
    for i, s in enumerate(inputs):
        progress = None if on_frame is None else (lambda n, name=s.name: on_frame(name, n))
        res = write_episode(
            root,
            s,
            features,
            ep0 + i,
            from_index,
            task,
            task_index,
            fps,
            color_codec,
            on_frame=progress,
        )
        res.row["meta/episodes/chunk_index"] = meta_chunk
        res.row["meta/episodes/file_index"] = meta_file
        rows.append(res.row)
        per_episode.append(res.stats)
        sessions.append(
            {
                "session": str(s.path),
                "episode_index": ep0 + i,
                "frames": res.length,
                "frames_skipped": res.skipped_frames,
                "frames_dropped": res.dropped_frames,
                "missing_frames": res.missing_counts,
            }
        )
        from_index += res.length

    schema = fmt.episodes_schema(features)
    table = pa.Table.from_pylist(rows, schema=schema)
    ep_path = root / fmt.EPISODES_PATH.format(chunk_index=meta_chunk, file_index=meta_file)
    ep_path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(ep_path) as tmp:
        pq.write_table(table, tmp)
    with atomic_path(root / fmt.TASKS_PATH) as tmp:
        pd.DataFrame(
            {"task_index": range(len(tasks))}, index=pd.Index(tasks, name="task")
        ).to_parquet(tmp)
    old_stats: dict[str, Stats] = {
        k: from_json(v) for k, v in (existing or {}).get("stats", {}).items()
    }
    merged = {}
    for key in features:
        parts = ([old_stats[key]] if key in old_stats else []) + [st[key] for st in per_episode]
        merged[key] = to_json(aggregate(parts))
    atomic_write_json(root / fmt.STATS_PATH, merged)
    total_episodes = ep0 + len(inputs)
    new_info = fmt.build_info(features, fps, total_episodes, from_index, len(tasks))
    atomic_write_json(root / fmt.INFO_PATH, new_info)  # last: it declares the totals
    return {
        "episodes_added": len(inputs),
        "total_episodes": total_episodes,
        "total_frames": from_index,
        "fps": fps,
        "tasks": tasks,
        "sessions": sessions,
        "depth": _depth_of(features),
        "missing": fmt.missing_mode_of(features),
        "codec": color_codec.codec,
    }
