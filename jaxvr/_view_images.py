"""A user's reference images read as premultiplied linear RGBA: PNG (8/16-bit grey, RGB, RGBA,
palette with transparency) and EXR, sRGB or linear."""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from jaxvr._files import PathLike, file_errors
from jaxvr.io import read_exr, read_png

IMAGE_EXTENSIONS = (".png", ".exr")  # tried in this order for a name without extension


ENCODINGS = ("srgb", "linear")  # how a PNG's colour values relate to linear light


def srgb_decode(encoded) -> np.ndarray:
    """The inverse sRGB curve (IEC 61966-2-1) on encoded values in [0, 1] (NumPy float64,
    same shape): `c / 12.92` for `c <= 0.04045`, else `((c + 0.055) / 1.055)^2.4`. Inverts
    `jaxvr.io.srgb_encode`."""
    c = np.clip(np.asarray(encoded, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.04045, c / 12.92, np.power((c + 0.055) / 1.055, 2.4))


def check_encoding(encoding) -> str:
    if encoding not in ENCODINGS:
        raise ValueError(f"encoding must be one of {ENCODINGS}, got {encoding!r}")
    return encoding


def _png_header(path: Path) -> tuple[int, int, int, int, int]:
    """`(width, height, bit depth, colour type, interlace)` from a PNG's IHDR."""
    with open(path, "rb") as f:
        head = f.read(33)
    if len(head) < 33 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        raise ValueError(f"{path} is not a readable PNG image (no PNG signature)")
    w, h, depth, ctype, _, _, interlace = struct.unpack(">IIBBBBB", head[16:29])
    return w, h, depth, ctype, interlace


_PNG_CHANNELS = {0: 1, 2: 3, 4: 2, 6: 4}  # colour type -> channels (16-bit: no palette)


def _png_chunks(raw: bytes):
    """`(type, data)` of each chunk of the PNG file contents `raw`, up to `IEND`."""
    pos = 8
    while pos + 8 <= len(raw):
        n, kind = struct.unpack(">I4s", raw[pos:pos + 8])
        if kind == b"IEND":
            return
        yield kind, raw[pos + 8:pos + 8 + n]
        pos += 12 + n


def _png_transparency(path: Path) -> bytes | None:
    """The data of a PNG's `tRNS` chunk (palette alphas or a grey/RGB colour key), or None.
    It precedes the image data, so only the file's head is read."""
    with open(path, "rb") as f:
        head = b""
        while b"IDAT" not in head:
            block = f.read(1 << 16)
            if not block:
                break
            head += block
    for kind, data in _png_chunks(head):
        if kind == b"tRNS":
            return data
        if kind == b"IDAT":
            break
    return None


def _read_png16(path: Path) -> np.ndarray:
    """A 16-bit PNG as `uint16` `(H, W, C)` (Pillow reduces 16-bit colour PNGs to 8 bits).
    Non-interlaced only. A `tRNS` colour key (grey or RGB) becomes an alpha channel: 0 on the
    pixels of that colour, 65535 elsewhere (C = 2 or 4)."""
    w, h, depth, ctype, interlace = _png_header(path)
    if ctype not in _PNG_CHANNELS or depth != 16:
        raise ValueError(f"{path}: unsupported 16-bit PNG colour type {ctype}")
    if interlace:
        raise ValueError(f"{path}: interlaced 16-bit PNGs are not supported; save it without "
                         "interlacing")
    chunks = list(_png_chunks(path.read_bytes()))
    data = zlib.decompress(b"".join(d for kind, d in chunks if kind == b"IDAT"))
    key = next((d for kind, d in chunks if kind == b"tRNS"), None)
    bpp = 2 * _PNG_CHANNELS[ctype]
    stride = w * bpp
    if len(data) < h * (stride + 1):
        raise ValueError(f"{path}: truncated image data")
    out = np.empty((h, stride), np.uint8)
    prev = np.zeros(stride, np.uint8)
    for r in range(h):
        start = r * (stride + 1)
        ftype = data[start]
        line = np.frombuffer(data, np.uint8, stride, start + 1)
        if ftype == 0:
            cur = line
        elif ftype == 1:  # Sub: a running sum along the row, per byte of the pixel
            cur = np.cumsum(line.reshape(w, bpp), axis=0, dtype=np.uint8).ravel()
        elif ftype == 2:  # Up
            cur = line + prev
        elif ftype in (3, 4):  # Average, Paeth: sequential along the row
            x, up, c = line.tolist(), prev.tolist(), [0] * stride
            for i in range(stride):
                a = c[i - bpp] if i >= bpp else 0
                b = up[i]
                if ftype == 3:
                    c[i] = (x[i] + ((a + b) >> 1)) & 255
                else:
                    cc = up[i - bpp] if i >= bpp else 0
                    pa, pb, pc = abs(b - cc), abs(a - cc), abs(a + b - 2 * cc)
                    pred = a if pa <= pb and pa <= pc else (b if pb <= pc else cc)
                    c[i] = (x[i] + pred) & 255
            cur = np.array(c, np.uint8)
        else:
            raise ValueError(f"{path}: bad PNG filter type {ftype} in row {r}")
        out[r] = cur
        prev = out[r]
    img = out.view(">u2").reshape(h, w, bpp // 2).astype(np.uint16)
    if key is not None and ctype in (0, 2):
        colour = np.frombuffer(key, ">u2", bpp // 2).astype(np.uint16)
        alpha = np.where(np.all(img == colour, axis=-1, keepdims=True), 0, 65535)
        img = np.concatenate([img, alpha.astype(np.uint16)], axis=-1)
    return img


def _exr_has_alpha(path: Path) -> bool:
    import OpenEXR

    with OpenEXR.File(os.fspath(path), separate_channels=True) as f:
        return "A" in f.channels()


@file_errors("image")
def read_one(path: Path, encoding: str) -> tuple[np.ndarray, bool]:
    """One image file as premultiplied linear RGBA float32 `(H, W, 4)` and whether it had
    alpha."""
    suffix = path.suffix.lower()
    if suffix == ".exr":
        return np.asarray(read_exr(path), np.float32), _exr_has_alpha(path)
    if suffix != ".png":
        raise ValueError(f"{path}: unsupported image type {suffix!r} (need one of "
                         f"{IMAGE_EXTENSIONS})")
    depth = _png_header(path)[2]
    if depth == 16:
        img = _read_png16(path)
    elif _png_transparency(path) is not None:  # palette alphas or a colour key: as RGBA
        import imageio.v3 as iio

        img = np.asarray(iio.imread(path, extension=".png", mode="RGBA"))
    else:
        img = np.asarray(read_png(path))
    scale = 65535.0 if img.dtype == np.uint16 else 255.0
    v = img.astype(np.float64) / scale
    c = v.shape[-1]
    colour = v[..., :1].repeat(3, axis=-1) if c in (1, 2) else v[..., :3]
    alpha = v[..., -1:] if c in (2, 4) else np.ones_like(v[..., :1])
    if encoding == "srgb":
        colour = srgb_decode(colour)
    rgba = np.concatenate([colour * alpha, alpha], axis=-1)
    return rgba.astype(np.float32), c in (2, 4)


def read_images(paths: Sequence[PathLike], *,
                encoding: str = "srgb") -> tuple[np.ndarray, np.ndarray]:
    """Read N images (PNG or EXR) of one size: premultiplied linear RGBA float32
    `(N, H, W, 4)` and `has_alpha` bool `(N,)` (PNG with an alpha channel or a `tRNS`
    transparency chunk, palette alphas or a colour key; EXR with `A`; images without alpha get
    alpha 1).

    `encoding` (one of `ENCODINGS`) says how a PNG's colour values relate to light: `"srgb"`
    (decoded with `srgb_decode`) or `"linear"` (taken as stored); PNG alpha is straight and is
    multiplied in after decoding. EXR images are linear and premultiplied whatever `encoding`
    says. A missing file raises `FileNotFoundError`; a foreign or corrupt one, a type other
    than `IMAGE_EXTENSIONS`, or images of different sizes raise `ValueError` naming the files.
    """
    encoding = check_encoding(encoding)
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    paths = [Path(p) for p in paths]
    if not paths:
        raise ValueError("paths must name at least one image")
    imgs, alpha = [], []
    for p in paths:
        img, a = read_one(p, encoding)
        if imgs and img.shape != imgs[0].shape:
            raise ValueError(f"images of different sizes: {p} is {img.shape[1]}x{img.shape[0]} "
                             f"(W x H), {paths[0]} {imgs[0].shape[1]}x{imgs[0].shape[0]}")
        imgs.append(img)
        alpha.append(a)
    return np.stack(imgs), np.array(alpha, dtype=bool)


__all__ = ["ENCODINGS", "IMAGE_EXTENSIONS", "PathLike", "check_encoding", "read_images", "read_one",
           "srgb_decode"]
