"""Other renderers that the time-vs-error benchmark (`jaxvr.runner.kinds.time_vs_error`)
measures jaxvr against, one module each (docs/time-vs-error.md):

- `plain_jax`: a plain JAX post-classified ray marcher (what a JAX user writes in an afternoon);
- `volpack`: VolPack's shear-warp renderer, through a C harness built with gcc on first use
  (Debian `libvolpack1-dev`; 1-D TFs);
- `vtk_mappers`: VTK's fixed-point CPU and GPU ray casters, offscreen (extra `peers`).

`load(name)` imports one by its benchmark name; the optional ones (VTK, VolPack) say why they
cannot run rather than fail.
"""

from __future__ import annotations

import importlib
import importlib.util

# benchmark name -> module of this package (and the object in its `PEERS`, where it has one)
MODULES = {"plain_jax": "plain_jax", "volpack": "volpack", "vtk_fixed_point": "vtk_mappers",
           "vtk_gpu": "vtk_mappers"}
GROUPS = {"vtk": ("vtk_fixed_point", "vtk_gpu")}  # config shorthands


def names(requested) -> list[str]:
    """`requested` with the shorthands (`vtk`) expanded, each name once, in order; a
    `ValueError` naming an unknown one."""
    out = list(dict.fromkeys(n for name in requested for n in GROUPS.get(name, (name,))))
    unknown = [n for n in out if n not in MODULES]
    if unknown:
        raise ValueError(f"unknown peer(s) {unknown}; known: {sorted(MODULES)} (or "
                         f"{sorted(GROUPS)})")
    return out


def load(name: str):
    """The peer `name` (a module of this package, or the object in its `PEERS`), or a string
    saying why it cannot be used here."""
    if name not in MODULES:
        raise ValueError(f"unknown peer {name!r}; known: {sorted(MODULES)}")
    if name.startswith("vtk") and importlib.util.find_spec("vtk") is None:
        return (f"peer {name} skipped: `import vtk` fails here (optional extra: "
                "pip install -e '.[peers]'; offscreen it needs libosmesa6 or EGL)")
    try:
        mod = importlib.import_module(f"{__name__}.{MODULES[name]}")
    except ImportError as err:
        return f"peer {name} skipped: {err}"
    return getattr(mod, "PEERS", {}).get(name, mod)


__all__ = ["GROUPS", "MODULES", "load", "names"]
