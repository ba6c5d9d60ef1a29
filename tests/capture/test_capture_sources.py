import cv2
import numpy as np
import pytest

from kerchief.capture.manifest import IntrinsicsModel
from kerchief.errors import DataError, MissingDependencyError, SessionError
from kerchief.sources import ImageFolderSource
from kerchief.sources.folder import seconds_to_ns

W, H = 32, 24


def _tum_folder(root, n=4, with_lists=True):
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    rgb_lines, depth_lines = ["# color images"], ["# depth maps"]
    frames = []
    for i in range(n):
        t = f"1305031102.{175304 + i * 33333:06d}"
        td = f"1305031102.{175304 + i * 33333 + 5000:06d}"  # depth 5 ms later
        color = np.full((H, W, 3), (10 * i, 100, 200), np.uint8)
        depth = np.full((H, W), 5000 + i, np.uint16)
        cv2.imwrite(str(root / "rgb" / f"{t}.png"), cv2.cvtColor(color, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(root / "depth" / f"{td}.png"), depth)
        rgb_lines.append(f"{t} rgb/{t}.png")
        depth_lines.append(f"{td} depth/{td}.png")
        frames.append((seconds_to_ns(t), color, depth))
    if with_lists:
        (root / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
        (root / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    return frames


@pytest.mark.parametrize("with_lists", [True, False])
def test_tum_folder_pairs_color_and_depth(tmp_path, with_lists):
    truth = _tum_folder(tmp_path, with_lists=with_lists)
    with ImageFolderSource(tmp_path) as src:
        got = list(src)
        cam = src.camera()
    assert len(got) == len(truth)
    for f, (t, c, d) in zip(got, truth, strict=True):
        assert f.t_ns == t
        np.testing.assert_array_equal(f.color, c)
        np.testing.assert_array_equal(f.depth, d)
    assert cam.depth_scale_m == pytest.approx(1 / 5000)
    assert cam.fps == pytest.approx(30.0, rel=1e-3)
    assert cam.color.width == W


def test_seconds_to_ns_is_exact():
    assert seconds_to_ns("1305031102.175304") == 1305031102_175304000
    with pytest.raises(ValueError):
        seconds_to_ns("12:00")


def test_folder_errors(tmp_path):
    with pytest.raises(DataError, match="not found"):
        ImageFolderSource(tmp_path / "missing")
    with pytest.raises(DataError, match="TUM layout"):
        ImageFolderSource(tmp_path).open()


def test_folder_skips_a_corrupt_image(tmp_path):
    _tum_folder(tmp_path)
    victim = sorted((tmp_path / "depth").iterdir())[1]
    victim.write_bytes(b"not a png")
    with ImageFolderSource(tmp_path) as src:
        assert len(list(src)) == 3
        assert src.problems.counts["corrupt_frame"] == 1


def test_a_source_reads_only_when_open(tmp_path):
    _tum_folder(tmp_path)
    src = ImageFolderSource(tmp_path)
    with pytest.raises(SessionError, match="not open"):
        src.read()
    with src:
        assert len(list(src)) == 4
        assert src.read_latest() is None


def test_realsense_recording_plays_back(tmp_path, requires_pyrealsense2):
    from kerchief.sources.realsense import RealSenseSource
    from kerchief.sources.realsense_recording import write_software_recording

    k = IntrinsicsModel(width=W, height=H, fx=40.0, fy=41.0, cx=15.5, cy=11.25)
    frames = [
        (
            np.full((H, W, 3), (i, 2 * i, 3), np.uint8),
            np.full((H, W), 1000 + i, np.uint16),
            5000.0 + 33.25 * i,
        )
        for i in range(12)
    ]
    path = write_software_recording(tmp_path / "rec.db3", frames, k, depth_scale_m=0.00025)
    with RealSenseSource(file=path) as src:
        cam = src.camera()
        got = list(src)
    assert cam.depth_scale_m == pytest.approx(0.00025, rel=1e-5)
    for name in ("fx", "fy", "cx", "cy"):
        assert getattr(cam.color, name) == pytest.approx(getattr(k, name), rel=1e-6)
        assert getattr(cam.depth, name) == pytest.approx(getattr(k, name), rel=1e-6)
    assert len(got) == len(frames)  # non-real-time playback drops nothing
    for f in got:
        i = int(f.depth[0, 0]) - 1000
        assert f.device_t_ns == round((5000.0 + 33.25 * i) * 1e6)
        np.testing.assert_array_equal(f.color[0, 0], (i, 2 * i, 3))  # color paired with its depth
    assert [f.device_t_ns for f in got] == sorted(f.device_t_ns for f in got)


def test_realsense_missing_dependency_message(monkeypatch):
    import builtins

    from kerchief.sources import realsense

    real_import = builtins.__import__

    def no_rs(name, *a, **kw):
        if name == "pyrealsense2":
            raise ImportError("no pyrealsense2")
        return real_import(name, *a, **kw)

    monkeypatch.setattr(builtins, "__import__", no_rs)
    with pytest.raises(MissingDependencyError, match=r"kerchief\[realsense\]"):
        realsense.RealSenseSource()
