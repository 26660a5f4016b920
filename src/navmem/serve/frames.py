"""Decode the pictures of a request (`protocol.Image`) into arrays, bounded before anything is decoded.

Why the order matters: a PNG of a few hundred bytes may declare 50,000 x 50,000 pixels (a
decompression bomb). Its size is read from the header first, and a picture whose size is not the
episode camera's is refused then, before a single pixel is inflated; raw arrays are checked
against their declared shape and the camera's before they are reshaped. Every failure is a
`ServeError` naming the field.
"""

from __future__ import annotations

import base64
import binascii
import io
import struct

import numpy as np

from navmem.serve.protocol import Image, ServeError

_MAGIC = {"png": (b"\x89PNG\r\n\x1a\n",), "jpeg": (b"\xff\xd8\xff",)}


def _bytes(image: Image, field: str) -> bytes:
    try:
        return base64.b64decode(image.data, validate=True)
    except (binascii.Error, ValueError):
        raise ServeError(400, f"{field}.data", f"{field}.data: not valid base64") from None


def decode_rgb(image: Image, field: str, size: tuple[int, int]) -> np.ndarray:
    """An (H, W, 3) uint8 frame of exactly `size` = (height, width)."""
    height, width = size
    data = _bytes(image, field)
    if image.encoding == "raw":
        if image.dtype not in (None, "uint8"):
            raise ServeError(422, f"{field}.dtype", f"{field}.dtype: a frame is uint8, got {image.dtype}")
        return _raw(data, image, field, (height, width, 3), np.uint8)
    if image.shape is not None or image.dtype is not None:
        raise ServeError(422, f"{field}.shape", f"{field}: shape and dtype are for raw frames only")
    if not data.startswith(_MAGIC[image.encoding]):
        raise ServeError(400, f"{field}.data", f"{field}.data: not a {image.encoding.upper()} file")
    if image.encoding == "png" and data[12:16] == b"IHDR" and len(data) >= 24:
        # the declared size straight from the header, before PIL (which refuses bombs with its own error)
        declared = struct.unpack(">II", data[16:24])
        if declared != (width, height):
            raise _wrong_size(field, declared, (width, height))
    from PIL import Image as PILImage

    try:
        with PILImage.open(io.BytesIO(data), formats=["PNG" if image.encoding == "png" else "JPEG"]) as pic:
            # the header's size, read before any pixel is decoded
            if pic.size != (width, height):
                raise _wrong_size(field, pic.size, (width, height))
            if pic.mode not in ("RGB", "RGBA", "L", "P"):
                raise ServeError(422, f"{field}.data", f"{field}.data: pixel mode {pic.mode} is not RGB")
            pic.load()
            rgb = np.array(pic.convert("RGB"), dtype=np.uint8)  # a writable copy, as the simulator gives
    except ServeError:
        raise
    except PILImage.DecompressionBombError:
        raise ServeError(422, f"{field}.data", f"{field}.data: the picture declares too many pixels") from None
    except Exception as exc:  # PIL raises many kinds for a truncated or corrupt file
        raise ServeError(400, f"{field}.data", f"{field}.data: truncated or corrupt "
                                              f"{image.encoding.upper()} ({type(exc).__name__})") from None
    return rgb


def _wrong_size(field: str, size: tuple[int, int], camera: tuple[int, int]) -> ServeError:
    return ServeError(422, f"{field}.data", f"{field}.data: the picture is {size[0]}x{size[1]}, the camera "
                                            f"{camera[0]}x{camera[1]}")  # fmt: skip


def decode_depth(image: Image, field: str, size: tuple[int, int]) -> np.ndarray:
    """An (H, W) float32 depth image (metres) of exactly `size`, raw float32 only, every value finite."""
    if image.encoding != "raw" or image.dtype != "float32":
        raise ServeError(422, f"{field}.encoding", f"{field}: depth is sent raw with dtype float32")
    depth = _raw(_bytes(image, field), image, field, size, np.float32)
    if not np.isfinite(depth).all():
        raise ServeError(422, f"{field}.data", f"{field}.data: depth holds NaN or infinite values")
    return depth


def _raw(data: bytes, image: Image, field: str, expected: tuple[int, ...], dtype: type) -> np.ndarray:
    if image.shape is None:
        raise ServeError(422, f"{field}.shape", f"{field}.shape: a raw array needs its shape")
    if tuple(image.shape) != expected:
        raise ServeError(422, f"{field}.shape", f"{field}.shape: {list(image.shape)}, the episode's camera "
                                                f"gives {list(expected)}")  # fmt: skip
    want = int(np.prod(expected)) * np.dtype(dtype).itemsize
    if len(data) != want:
        raise ServeError(400, f"{field}.data", f"{field}.data: {len(data)} bytes, shape {list(expected)} "
                                               f"needs {want}")  # fmt: skip
    return np.frombuffer(data, dtype=dtype).reshape(expected).copy()

