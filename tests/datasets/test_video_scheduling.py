"""An AV1 export leaves the exporting thread's scheduling as it found it.

SVT-AV1, started by a root process, switches the calling thread to SCHED_FIFO 99; a test run
left so starved the machine and hung a librealsense playback that waits on a normal thread.
"""

import os

import numpy as np
import pytest

from kerchief.datasets.lerobot_format import COLOR_CODECS
from kerchief.datasets.video import VideoStreamWriter, check_encoder

AV1 = COLOR_CODECS["av1"]  # the export's default colour codec


@pytest.mark.skipif(not hasattr(os, "sched_getscheduler"), reason="no POSIX scheduling calls")
@pytest.mark.skipif(
    os.geteuid() != 0, reason="SVT-AV1 changes the thread's scheduling only as root"
)
def test_an_av1_stream_leaves_the_threads_scheduling_alone(tmp_path):
    check_encoder("libsvtav1")
    before = os.sched_getscheduler(0), os.sched_getparam(0)
    writer = VideoStreamWriter(tmp_path / "c.mp4", AV1, 64, 64, 30)
    for i in range(4):
        writer.write_rgb(np.full((64, 64, 3), 40 * i, np.uint8))
        assert (os.sched_getscheduler(0), os.sched_getparam(0)) == before
    assert writer.close() == pytest.approx(4 / 30)
    assert (os.sched_getscheduler(0), os.sched_getparam(0)) == before
    assert (tmp_path / "c.mp4").stat().st_size > 0
