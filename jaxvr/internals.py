"""The renderer's machinery, module by module, for experiments, benchmarks and tests that measure
or tune it (`jaxvr.internals.tiling.BATCH_PIXELS`, `skipping.active_chunks`, ...). These are the
package's own modules (patching an attribute here patches the renderer); no stability promise
beyond that of the code they expose. The public API is the flat `jaxvr` namespace.

- `slicing`: ray geometry and slice depths (`resolve_depths`, `ray_box`, `chunked_slabs`);
- `skipping`: bricks and empty-space skipping (`brick_edge`, `nonempty_bricks`, `active_chunks`);
- `classify`: one slab's colour and opacity from its samples (`classify`, `Phong`);
- `march`: the front-to-back slice march (`march`, `march_chunk`);
- `tiling`: bands, tiles and the tile scheduler (`auto_tile`, `BAND_PIXELS`, `BATCH_PIXELS`);
- `renderer`: `render` and its trace counter (`TRACES`).
"""

from . import _classify as classify
from . import _march as march
from . import _render as renderer
from . import _skipping as skipping
from . import _slicing as slicing
from . import _tiling as tiling

__all__ = ["classify", "march", "renderer", "skipping", "slicing", "tiling"]
