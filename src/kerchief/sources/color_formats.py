"""Camera colour pixel formats to RGB uint8 (pure NumPy).

``rs.format`` names: ``rgb8``, ``bgr8``, ``rgba8``, ``bgra8`` (alpha dropped), ``y8``
(grey, repeated to three channels), ``yuyv`` (YUY2: Y0 U Y1 V per two pixels) and
``uyvy`` (U Y0 V Y1). YUV is BT.601 with studio swing (Y 16-235, chroma 16-240), the
convention of USB cameras and of librealsense's own decoder, in its integer form:
``R = (298 (Y-16) + 409 (V-128) + 128) >> 8``, ``G = (298 (Y-16) - 100 (U-128) -
208 (V-128) + 128) >> 8``, ``B = (298 (Y-16) + 516 (U-128) + 128) >> 8``, clipped to 0-255.
"""

from __future__ import annotations

import numpy as np

from kerchief.errors import DataError

BYTES_PER_PIXEL = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "y8": 1, "yuyv": 2, "uyvy": 2}
SUPPORTED_COLOR_FORMATS = tuple(BYTES_PER_PIXEL)


def _yuv422_to_rgb(y: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    c = y.astype(np.int32) - 16
    d = np.repeat(u.astype(np.int32) - 128, 2, axis=1)
    e = np.repeat(v.astype(np.int32) - 128, 2, axis=1)
    rgb = np.empty(y.shape + (3,), dtype=np.int32)
    rgb[..., 0] = (298 * c + 409 * e + 128) >> 8
    rgb[..., 1] = (298 * c - 100 * d - 208 * e + 128) >> 8
    rgb[..., 2] = (298 * c + 516 * d + 128) >> 8
    return np.clip(rgb, 0, 255).astype(np.uint8)


def to_rgb(data: np.ndarray, fmt: str, width: int, height: int) -> np.ndarray:
    """An (height, width, 3) RGB uint8 copy of one frame's pixels in format ``fmt``."""
    if fmt not in BYTES_PER_PIXEL:
        raise DataError(
            f"colour format {fmt!r} is not supported; use one of "
            f"{', '.join(SUPPORTED_COLOR_FORMATS)}"
        )
    raw = np.ascontiguousarray(data)
    raw = (raw if raw.dtype == np.uint8 else raw.view(np.uint8)).reshape(-1)  # bytes as given
    bpp = BYTES_PER_PIXEL[fmt]
    if raw.size != width * height * bpp:
        raise DataError(
            f"a {width}x{height} {fmt} frame has {width * height * bpp} bytes, got {raw.size}"
        )
    if fmt in ("yuyv", "uyvy"):
        if width % 2:
            raise DataError(f"{fmt} needs an even width, got {width}")
        quads = raw.reshape(height, width // 2, 4)
        if fmt == "yuyv":
            y = quads[..., [0, 2]].reshape(height, width)
            u, v = quads[..., 1], quads[..., 3]
        else:
            y = quads[..., [1, 3]].reshape(height, width)
            u, v = quads[..., 0], quads[..., 2]
        return _yuv422_to_rgb(y, u, v)
    px = raw.reshape(height, width, bpp)
    if fmt == "y8":
        return np.repeat(px, 3, axis=2)
    if fmt in ("bgr8", "bgra8"):
        return np.ascontiguousarray(px[..., 2::-1])
    return np.ascontiguousarray(px[..., :3])
