"""Shared test helpers: tolerant comparisons and a finite-difference JVP scaled to the problem."""

import ctypes.util
import importlib.util
import os
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np


def assert_close(actual, expected, *, atol=0.0, rtol=0.0, what=""):
    """`np.testing.assert_allclose` on float64 copies, with a message naming the quantity."""
    a = np.asarray(actual, dtype=np.float64)
    e = np.asarray(expected, dtype=np.float64)
    np.testing.assert_allclose(a, e, atol=atol, rtol=rtol, err_msg=what)


def assert_finite(tree, *, what=""):
    """Every leaf of a pytree is free of NaN and Inf."""
    for leaf in jax.tree_util.tree_leaves(tree):
        arr = np.asarray(leaf)
        if np.issubdtype(arr.dtype, np.inexact):
            bad = ~np.isfinite(arr)
            assert not bad.any(), f"{what}: {int(bad.sum())} non-finite of {arr.size}"


def fd_jvp(f: Callable, x, v, *, rel_step=1e-6):
    """Central finite-difference directional derivative of `f` at `x` along `v`.

    The step is `rel_step * max(1, |x|_inf) / |v|_inf`, so it follows the problem's scale.
    Works on arrays or pytrees of arrays (float64 expected).
    """
    xs = jax.tree_util.tree_leaves(x)
    vs = jax.tree_util.tree_leaves(v)
    xscale = max([1.0] + [float(jnp.max(jnp.abs(a))) for a in xs if a.size])
    vscale = max([1e-300] + [float(jnp.max(jnp.abs(a))) for a in vs if a.size])
    h = rel_step * xscale / vscale
    plus = jax.tree_util.tree_map(lambda a, b: a + h * b, x, v)
    minus = jax.tree_util.tree_map(lambda a, b: a - h * b, x, v)
    fp, fm = f(plus), f(minus)
    return jax.tree_util.tree_map(lambda p, m: (p - m) / (2 * h), fp, fm)


def check_jvp_against_fd(f: Callable, x, v, *, rtol=1e-5, atol=1e-8, rel_step=1e-6):
    """Forward-mode JVP of `f` equals the central finite difference along `v`."""
    _, tangent = jax.jvp(f, (x,), (v,))
    fd = fd_jvp(f, x, v, rel_step=rel_step)
    for t, d in zip(jax.tree_util.tree_leaves(tangent), jax.tree_util.tree_leaves(fd), strict=True):
        assert_close(t, d, atol=atol, rtol=rtol, what="JVP vs finite difference")


def vtk_offscreen_unavailable() -> str | None:
    """Why VTK cannot render offscreen here (no vtk, or no OSMesa/EGL library for the window
    class `VTK_DEFAULT_OPENGL_WINDOW` names), or None."""
    if importlib.util.find_spec("vtk") is None:
        return "`import vtk` fails (optional extra: pip install -e '.[peers]')"
    window = os.environ.get("VTK_DEFAULT_OPENGL_WINDOW", "vtkOSOpenGLRenderWindow")
    lib = {"vtkOSOpenGLRenderWindow": "OSMesa", "vtkEGLRenderWindow": "EGL"}.get(window)
    if lib and ctypes.util.find_library(lib) is None:
        return f"lib{lib} not found for {window} (apt-get install libosmesa6 or Mesa EGL)"
    return None
