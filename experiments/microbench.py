"""Where the renderer's time per sample goes on XLA's CPU backend: the measurements behind the
renderer's data layout (docs/perf.md, "Per-sample costs").

Each line is a `lax.scan` over 64 slices of a 210 x 226 image (the intermediate image of a
128^3 volume at the perf_targets view), run in one process, best of 7 after a compiling run,
reported in ns per sample (per pixel and slice):

1. compositing front to back, `acc + (1 - acc_alpha) * seg`, with the accumulator and the
   colour as one channel-last `(H, W, 4)` array, as `(4, H, W)`, or as 4 separate planes;
2. a 1-D TF lookup with linear interpolation (2 gathers per channel) of 4 channels and of the
   extinction alone (what a constant-colour TF needs);
3. sampling a volume slice at a constant sub-voxel offset (shear-warp): one window blended
   through static sub-slices, vs 8 dynamic windows each weighted by a scalar;
4. a trilinear sample at arbitrary points (view-aligned slicing): 8 gathers;
5. the 16 reads of a 2-D box mean (4 channels each, a 65 x 65 x 4 table passed in as an
   argument, as the renderer's is): gathered as 4-channel rows and split, or as one scalar
   gather per channel (64 in all);
6. the transpose of those reads, the scatter-add of a cotangent into the table (what a TF
   gradient pays): one 4-channel row scatter per read, or one scalar scatter per channel.

Run: python experiments/microbench.py
"""

import time

import jax
import jax.numpy as jnp
import numpy as np

S, NU, NV = 64, 210, 226


def best(f, *args, repeats=7):
    jax.block_until_ready(f(*args))
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(f(*args))
        runs.append(time.perf_counter() - t0)
    return min(runs) / (S * NU * NV) * 1e9


def scan(step, init):
    return jax.lax.scan(step, init, jnp.arange(S, dtype=jnp.float32))[0]


def compositing(x):
    def hw4(x):
        def step(acc, k):
            a = x * (0.01 * k)
            return acc + (1 - acc[..., 3:]) * jnp.stack([a, a, a, a], -1), None
        return scan(step, jnp.zeros((NU, NV, 4), x.dtype))

    def c4hw(x):
        def step(acc, k):
            a = x * (0.01 * k)
            return acc + (1 - acc[3])[None] * jnp.stack([a, a, a, a]), None
        return scan(step, jnp.zeros((4, NU, NV), x.dtype))

    def planes(x):
        def step(acc, k):
            a = x * (0.01 * k)
            t = 1 - acc[3]
            return tuple(c + t * a for c in acc), None
        return scan(step, (jnp.zeros_like(x),) * 4)

    return [("compositing, (H, W, 4) array", hw4), ("compositing, (4, H, W) array", c4hw),
            ("compositing, 4 planes", planes)]


def lookups(x, table):
    def lookup(channels):
        cols = [table[:, c] for c in range(channels)]
        r = table.shape[0]

        def f(x):
            def step(acc, k):
                u = jnp.clip(((x + 0.01 * k) % 1.0) * r - 0.5, 0, r - 1)
                i = jnp.clip(jnp.floor(u), 0, r - 2)
                t, ii = u - i, i.astype(jnp.int32)
                return tuple(a + c[ii] * (1 - t) + c[ii + 1] * t
                             for a, c in zip(acc, cols, strict=True)), None
            return scan(step, (jnp.zeros_like(x),) * channels)
        return f

    return [("1-D linear lookup, 4 channels", lookup(4)),
            ("1-D linear lookup, extinction only", lookup(1))]


def sampling(slab):
    zero = jnp.zeros((), jnp.int32)

    def weights(k):
        kl, x, y = 1.0 + 0.5 * k, 26.7 + 0.3 * k, 31.3 + 0.4 * k
        return (jnp.floor(kl).astype(jnp.int32), kl - jnp.floor(kl),
                jnp.floor(x).astype(jnp.int32), x - jnp.floor(x),
                jnp.floor(y).astype(jnp.int32), y - jnp.floor(y))

    def one_window(slab):
        def step(acc, k):
            k0, t, xi, wi, yj, wj = weights(k)
            two = jax.lax.dynamic_slice(slab, (k0, xi, yj), (2, NU + 1, NV + 1))
            w = two[0] * (1 - t) + two[1] * t
            v = (1 - wi) * ((1 - wj) * w[:-1, :-1] + wj * w[:-1, 1:]) \
                + wi * ((1 - wj) * w[1:, :-1] + wj * w[1:, 1:])
            return acc + v, None
        return scan(step, jnp.zeros((NU, NV), slab.dtype))

    def eight_windows(slab):
        def step(acc, k):
            k0, t, xi, wi, yj, wj = weights(k)
            v = 0.0
            for dk, wk in ((0, 1 - t), (1, t)):
                for di, wa in ((0, 1 - wi), (1, wi)):
                    for dj, wb in ((0, 1 - wj), (1, wj)):
                        v = v + (wk * wa * wb) * jax.lax.dynamic_slice(
                            slab, (k0 + dk, xi + di, yj + dj), (1, NU, NV))[0]
            return acc + v, None
        return scan(step, jnp.zeros((NU, NV), slab.dtype))

    del zero
    return [("slice sampling, one window + static sub-slices", one_window),
            ("slice sampling, 8 dynamic windows", eight_windows)]


def trilinear(volume, points, direction):
    from jaxvr.volume import trilinear

    def f(volume):
        def step(acc, k):
            p = points + (0.02 * k) * direction
            return acc + trilinear(volume, p, (0.0, 0.0, 0.0), (1.0, 1.0, 1.0))[..., 0], None
        return scan(step, jnp.zeros((NU, NV), volume.dtype))
    return [("trilinear sample at arbitrary points (8 gathers)", f)]


def table_reads(x, table):
    r = table.shape[0] - 1

    def indices(k):
        u = ((x + 0.01 * k) % 1.0) * (r - 4)
        i = jnp.floor(u).astype(jnp.int32)
        return i, (i + 2) % (r - 3)

    def reads(split):
        def f(x, table):
            def step(acc, k):
                i, j = indices(k)
                for di in range(4):
                    for dj in range(4):
                        acc = tuple(a + v for a, v in zip(acc, split(table, i + di, j + dj),
                                                          strict=True))
                return acc, None
            return scan(step, (jnp.zeros_like(x),) * 4)
        return f

    def rows(t, i, j):
        row = t[i, j]
        return [row[..., c] for c in range(4)]

    def scalars(t, i, j):
        return [t[..., c][i, j] for c in range(4)]

    def scatters(row):
        def f(x, table):
            def step(acc, k):
                i, j = indices(k)
                g = [x * (c + 1.0) for c in range(4)]
                for di in range(4):
                    for dj in range(4):
                        if row:
                            acc = acc.at[i + di, j + dj].add(jnp.stack(g, -1))
                        else:
                            acc = tuple(a.at[i + di, j + dj].add(v)
                                        for a, v in zip(acc, g, strict=True))
                return acc, None
            init = jnp.zeros_like(table) if row else (jnp.zeros_like(table[..., 0]),) * 4
            return scan(step, init)
        return f

    return [("2-D box, 16 reads of 4-channel rows", reads(rows)),
            ("2-D box, 64 scalar reads (one gather per channel)", reads(scalars)),
            ("2-D box transpose, 16 row scatter-adds", scatters(True)),
            ("2-D box transpose, 64 scalar scatter-adds", scatters(False))]


def main():
    rng = np.random.default_rng(0)
    x = jnp.asarray(rng.uniform(size=(NU, NV)), jnp.float32)
    table = jnp.asarray(rng.uniform(size=(64, 4)), jnp.float32)
    slab = jnp.asarray(rng.uniform(size=(40, NU + 40, NV + 40)), jnp.float32)
    volume = jnp.asarray(rng.uniform(size=(1, 128, 128, 128)), jnp.float32)
    u, w = np.meshgrid(np.linspace(5, 120, NU), np.linspace(5, 120, NV), indexing="ij")
    points = jnp.asarray(np.stack([u, w, np.full_like(u, 20.0)], -1), jnp.float32)
    direction = jnp.asarray(np.broadcast_to([0.3, 0.2, 1.0], points.shape) * 40, jnp.float32)
    print(f"ns per sample ({S} slices of {NU} x {NV}; {jax.devices()[0].platform}, "
          f"JAX {jax.__version__})")
    rows = [(n, f, (x,)) for n, f in compositing(x)]
    rows += [(n, f, (x,)) for n, f in lookups(x, table)]
    rows += [(n, f, (slab,)) for n, f in sampling(slab)]
    rows += [(n, f, (volume,)) for n, f in trilinear(volume, points, direction)]
    table2 = jnp.asarray(rng.uniform(size=(65, 65, 4)), jnp.float32)
    rows += [(n, f, (x, table2)) for n, f in table_reads(x, table2)]
    for name, f, args in rows:
        print(f"| {name} | {best(jax.jit(f), *args):.2f} |", flush=True)


if __name__ == "__main__":
    main()
