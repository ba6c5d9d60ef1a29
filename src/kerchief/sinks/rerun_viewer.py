"""Viewer processes on an address of our choosing (127.0.0.1 unless told otherwise).

Rerun's own Python helpers (``rr.spawn``, ``serve_grpc``, ``serve_web_viewer``,
``ViewerClient.spawn``) listen on 0.0.0.0 with no way to narrow it. The ``rerun`` binary
shipped inside the rerun-sdk wheel takes ``--bind``, so kerchief starts that binary itself:

- a local viewer (``--bind 127.0.0.1 --port P``), the default of ``kerchief live``;
- a headless viewer for screenshots (``--headless``, Vulkan on Mesa's llvmpipe works);
- a web viewer (``--serve-web --bind ADDR URL``) that serves only HTML/Wasm and points the
  browser at the gRPC server the sink hosts in-process (``rr.GrpcServerSink(bind_ip=...)``).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import socket
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from kerchief.errors import ConfigError, KerchiefError

LOCALHOST = "127.0.0.1"
STARTUP_TIMEOUT_S = 20.0
MIN_COLOURFUL = 0.01  # share of coloured pixels of a dashboard that shows data


class ViewerError(KerchiefError):
    """A viewer process could not be started or did not answer."""


def rerun_executable() -> str:
    """The ``rerun`` binary of the installed rerun-sdk wheel (or the one on PATH)."""
    try:
        import rerun_cli  # the wheel ships the viewer binary in this package
    except ImportError:
        rerun_cli = None
    if rerun_cli is not None and rerun_cli.__file__:
        exe = Path(rerun_cli.__file__).with_name("rerun")
        if exe.is_file():
            return str(exe)
    exe = shutil.which("rerun")
    if exe is None:
        raise ViewerError("no 'rerun' viewer binary found (pip install rerun-sdk)")
    return exe


def check_bind(bind: str) -> str:
    try:
        socket.inet_pton(socket.AF_INET6 if ":" in bind else socket.AF_INET, bind)
    except OSError:
        raise ConfigError(
            f"--bind {bind!r} is not an IP address (e.g. 127.0.0.1 or 0.0.0.0)"
        ) from None
    return bind


def connect_host(bind: str) -> str:
    """The address a client on this machine uses to reach a server bound to ``bind``."""
    return LOCALHOST if bind in ("0.0.0.0", "::", "") else bind  # noqa: S104


def free_port(bind: str = LOCALHOST) -> int:
    family = socket.AF_INET6 if ":" in bind else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.bind((bind, 0))
        return int(s.getsockname()[1])


def grpc_url(host: str, port: int) -> str:
    return f"rerun+http://{host}:{port}/proxy"


def listening_addresses(pid: int | None = None) -> list[tuple[str, int]]:
    """TCP sockets in LISTEN state of a process (default: this one), as (ip, port)."""
    import psutil

    proc = psutil.Process(pid)
    return sorted(
        (c.laddr.ip, c.laddr.port)
        for c in proc.net_connections(kind="tcp")
        if c.status == psutil.CONN_LISTEN
    )


def _wait_listening(proc: subprocess.Popen, port: int, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            err = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
            raise ViewerError(f"the rerun viewer exited with code {proc.returncode}: {err[-800:]}")
        if any(p == port for _, p in listening_addresses(proc.pid)):
            return
        time.sleep(0.05)
    raise ViewerError(f"the rerun viewer did not listen on port {port} within {timeout_s:.0f} s")


@dataclass
class ViewerProcess:
    """A rerun binary we started; ``url`` is the gRPC address to log to (if it has one)."""

    proc: subprocess.Popen
    url: str | None
    web_url: str | None = None
    args: list[str] = field(default_factory=list)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def stop(self, timeout_s: float = 5.0) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout_s)
        if self.proc.stderr is not None:
            self.proc.stderr.close()

    def __enter__(self) -> ViewerProcess:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def _start(args: list[str], port: int, env_extra: dict[str, str]) -> subprocess.Popen:
    env = dict(os.environ, RERUN_APP_ONLY="true", **env_extra)
    proc = subprocess.Popen(  # noqa: S603 - our own argument list, no shell
        [rerun_executable(), *args], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    try:
        _wait_listening(proc, port, STARTUP_TIMEOUT_S)
    except BaseException:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        raise
    return proc


def spawn_viewer(
    bind: str = LOCALHOST, port: int | None = None, *, headless: bool = False
) -> ViewerProcess:
    """Start a native viewer (or a headless one) whose gRPC server listens on ``bind``."""
    check_bind(bind)
    env: dict[str, str] = {}
    if headless:
        env["WGPU_BACKEND"] = os.environ.get("WGPU_BACKEND", "vulkan")
    elif not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise ViewerError(
            "no display to open the viewer on; use --save FILE, --serve or --screenshot PNG"
        )
    port = free_port(bind) if port is None else int(port)
    args = ["--bind", bind, "--port", str(port), "--hide-welcome-screen", "--expect-data-soon"]
    if headless:
        args.insert(0, "--headless")
    proc = _start(args, port, env)
    return ViewerProcess(proc, grpc_url(connect_host(bind), port), args=args)


def serve_web_viewer(
    grpc: str, bind: str = LOCALHOST, web_port: int | None = None
) -> ViewerProcess:
    """Serve the web viewer (HTML + Wasm only) on ``bind``, pointed at the gRPC url ``grpc``."""
    check_bind(bind)
    web_port = free_port(bind) if web_port is None else int(web_port)
    args = ["--serve-web", "--bind", bind, "--web-viewer-port", str(web_port), grpc]
    proc = _start(args, web_port, {})
    from urllib.parse import quote

    web = f"http://{connect_host(bind)}:{web_port}/?url={quote(grpc, safe='')}"
    return ViewerProcess(proc, None, web_url=web, args=args)


# -- screenshots -------------------------------------------------------------------------
def take_screenshot(
    url: str, out: str | os.PathLike, settle_s: float = 1.0, timeout_s: float = 30.0
) -> Path:
    """Wait until the viewer at ``url`` has loaded its data, then save a PNG of it. A viewer
    that does not answer (rerun's TimeoutError or ConnectionError) is a ViewerError, one line."""
    try:
        return _take_screenshot(url, out, settle_s, timeout_s)
    except (TimeoutError, ConnectionError) as exc:
        raise ViewerError(
            f"the headless viewer at {url} did not answer in time for the screenshot ({exc}); "
            "on a busy machine use --save OUT.rrd and open it later"
        ) from None


def _take_screenshot(url: str, out: str | os.PathLike, settle_s: float, timeout_s: float) -> Path:
    from rerun.experimental import ViewerClient

    client = ViewerClient.connect(url)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        state = client.get_state()  # wait for the data to arrive
        if not state.loading and any(r.timelines for r in state.recordings):
            break
        time.sleep(0.2)
    # A software rasteriser on a busy machine may need a few frames to draw everything:
    # retake until the picture shows data (colour) or the time is up.
    time.sleep(settle_s)
    png = client.take_screenshot()
    while colourful_fraction(png) < MIN_COLOURFUL and time.monotonic() < deadline:
        time.sleep(settle_s)
        png = client.take_screenshot()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    from kerchief.fileio.atomic import atomic_write_bytes

    atomic_write_bytes(out, png)
    return out


def screenshot_of_recording(rrd: str | os.PathLike, out: str | os.PathLike) -> Path:
    """Open a ``.rrd`` in a headless viewer (127.0.0.1) and save a PNG of the dashboard."""
    from rerun.experimental import ViewerClient

    with headless_viewer() as viewer:
        ViewerClient.connect(viewer.url).open(str(Path(rrd).resolve()))
        return take_screenshot(viewer.url, out)


def colourful_fraction(png: str | os.PathLike | bytes) -> float:
    """Share of pixels with clear colour (HSV saturation and value > 80/255).

    The viewer's own chrome is grey on near-black; data (camera image, mask overlay,
    coloured series and points) is what brings colour, so an empty dashboard scores ~0.
    """
    import cv2

    data = png if isinstance(png, bytes) else Path(png).read_bytes()
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise ViewerError("screenshot is not a readable image")
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    return float(np.mean((hsv[..., 1] > 80) & (hsv[..., 2] > 80)))


@contextlib.contextmanager
def headless_viewer(bind: str = LOCALHOST):
    """A headless viewer for the duration of a block (stopped afterwards)."""
    viewer = spawn_viewer(bind, headless=True)
    try:
        yield viewer
    finally:
        viewer.stop()
