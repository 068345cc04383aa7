"""Peer `volpack`: VolPack's shear-warp renderer (Lacroute & Levoy, SIGGRAPH 1994; Debian
`libvolpack1-dev`), through a small C harness (`volpack_harness.c`) that this module builds
with gcc on first use, into `~/.cache/jaxvr/`.

The equivalent of a jaxvr 1-D TF: the scalar is quantised to 12 bits over the TF domain (a
2-byte voxel field: VolPack's classification index must be 2 bytes, DESIGN §7); the
per-sample opacity table is `1 - exp(-tau(s) h)` with `h` the world distance between
VolPack's samples along a ray (one voxel along the principal viewing axis, divided by the
view direction's component on it), and the colour table is `c(s)` on VolPack's 0-255 scale.
No shading; no early ray termination (`VP_MAX_RAY_OPACITY` 1). VolPack classifies voxels
before interpolating (pre-classification), which is part of what its error measures.
VolPack's object space is the volume scaled so that its longest side is 1, centred at 0; the
jaxvr camera becomes a VP_VIEW rotation and a VP_PARALLEL window of the same world size.
Time: VolPack's own render of the classified volume (C, single thread, `clock_gettime`),
median of `repeats`; the classification is reported as the compile time. 1-D TFs only.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import struct
import subprocess
import tempfile
from pathlib import Path

import numpy as np

NAME = "volpack"
HEADER = "/usr/include/volpack.h"
QMAX = 4095
_SRC = Path(__file__).with_name("volpack_harness.c")
_SCALE = 2.0


def unavailable(ndim: int) -> str | None:
    if not os.path.exists(HEADER):
        return f"{HEADER} not found (apt-get install libvolpack1-dev)"
    if shutil.which("gcc") is None:
        return "gcc not found"
    if ndim != 1:
        return "the VolPack harness classifies one scalar field (1-D TFs only)"
    return None


def _binary() -> Path:
    src = _SRC.read_bytes()
    cache = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "jaxvr"
    exe = cache / f"volpack_harness-{hashlib.sha256(src).hexdigest()[:12]}"
    if not exe.exists():
        cache.mkdir(parents=True, exist_ok=True)
        tmp = exe.with_suffix(f".{os.getpid()}.tmp")
        subprocess.run(["gcc", "-O2", "-o", str(tmp), str(_SRC), "-lvolpack", "-lm"],
                       check=True, capture_output=True, text=True)
        os.replace(tmp, exe)
    return exe


def render(volume, table, camera, *, repeats: int = 3, max_ray_opacity: float = 1.0,
           flip_rows: bool = True, depth_sign: float = 1.0, window_scale: float = 1.0,
           transpose: bool = False):
    """VolPack's image `(H, W, 4)` float (premultiplied, linear) and its timings.

    The conventions (`flip_rows`: VolPack's first row is the bottom one; `depth_sign`: its eye
    z points along the view; `transpose`: VP_VIEW row-major) were chosen by rendering all 16
    combinations and keeping the one matching `render_reference` (RMSE 0.097 against >= 0.20
    for every other); `window_scale` multiplies the window (1: matched size)."""
    if camera.projection != "orthographic":
        raise ValueError("the VolPack peer is orthographic only")
    f = np.asarray(volume.fields[0], np.float64)  # (nz, ny, nx)
    (lo, hi), = table.domain
    q = np.clip(np.round((f - lo) / (hi - lo) * QMAX), 0, QMAX).astype("<u2")
    nz, ny, nx = f.shape
    spacing = np.asarray(volume.spacing, np.float64)  # (sx, sy, sz)
    # world -> VolPack object units: the box of voxel centres' longest side spans 2 (found by
    # scanning the window size against render_reference on Marschner-Lobb: best at 1.00 x
    # this for 48^3, 1.03 x for 32^3, where RMSE changes 0.086 -> 0.097; 0.92 x gives 0.15)
    scale = _SCALE / float(np.max(spacing * (np.array([nx, ny, nz]) - 1)))
    right, up, fwd = (np.asarray(getattr(camera, k), np.float64) for k in
                      ("right", "up", "forward"))
    view = np.eye(4)
    view[0, :3], view[1, :3], view[2, :3] = right, up, depth_sign * fwd
    if transpose:
        view = view.T.copy()
    # samples: one per voxel along the principal axis of the view direction (index space)
    d_index = np.abs(fwd / spacing)
    axis = int(np.argmax(d_index))
    h = spacing[axis] / (abs(fwd[axis]) + 1e-30)
    tau = np.asarray(table.tau, np.float64)
    col = np.where(tau[:, None] > 0, np.asarray(table.tau_c, np.float64)
                   / np.where(tau > 0, tau, 1.0)[:, None], 0.0)
    r = tau.shape[0]
    bins = np.minimum((np.arange(QMAX + 1) / (QMAX + 1) * r).astype(int), r - 1)
    opacity = (-np.expm1(-tau[bins] * h)).astype("<f4")
    colour = (255.0 * np.clip(col[bins], 0, 1)).astype("<f4")
    hgt, wid = camera.image_size
    half_w = 0.5 * float(camera.pixel_size) * wid * scale * window_scale
    half_h = 0.5 * float(camera.pixel_size) * hgt * scale * window_scale
    with tempfile.TemporaryDirectory() as tmp:
        inp, out = Path(tmp) / "in.bin", Path(tmp) / "out.bin"
        with open(inp, "wb") as fh:
            fh.write(struct.pack("<6i", nx, ny, nz, wid, hgt, int(repeats)))
            fh.write(view.astype("<f8").tobytes())
            fh.write(np.array([-half_w, half_w, -half_h, half_h, -2.0, 2.0, max_ray_opacity],
                              "<f8").tobytes())
            fh.write(q.tobytes())
            fh.write(opacity.tobytes())
            fh.write(colour.tobytes())
        subprocess.run([str(_binary()), str(inp), str(out)], check=True, capture_output=True,
                       text=True)
        raw = out.read_bytes()
    t_classify, t_first, t_med = struct.unpack("<3d", raw[:24])
    img = np.frombuffer(raw[24:], np.uint8).reshape(hgt, wid, 4).astype(np.float32) / 255.0
    if flip_rows:
        img = img[::-1]
    return np.ascontiguousarray(img), {"first_call_s": t_classify + t_first, "run_s": t_med,
                                       "compile_s": t_classify, "runs_s": []}


def measure(volume, table, camera, n_slices: int, repeats: int):
    """The time_vs_error interface: VolPack samples once per voxel slice whatever `n_slices`
    says, so every slice count gives the same image (its error is that of its own
    resolution)."""
    del n_slices
    return render(volume, table, camera, repeats=repeats)
