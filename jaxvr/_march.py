"""The slice march (paper Fig. 4's slice buffering): front-to-back compositing over chunks of
slices in a `lax.scan`, each sample taken once and carried to the next step, each chunk under
`jax.checkpoint`, chunks skipped when empty or when the image is opaque."""

import jax
import jax.numpy as jnp


def march(sample, colour, acc0, prev0, xs, *, method, skip_empty, early_termination,
           counted=None):
    """Front-to-back compositing over chunks of slices, shared by both slicings; returns the
    accumulated premultiplied RGBA, the shape of `acc0` `(..., 4)`.

    `xs = (z, z_next, z0, z1, active)`, each `(C, K)` (chunks x steps) but `active` `(C,)`:
    step `(c, k)` samples at `z`, composites the slab `[z0, z1]` by `colour(prev, cur, z0, z1)
    -> ((r, g, b), alpha)`, and takes the next step's samples at `z_next`. The next samples are
    carried (a loop carry is materialised once; a sample used directly is an elementwise
    producer that XLA fuses into -- and recomputes in -- each of its consumers: 8x for post).
    The accumulator is carried as 4 separate planes and `colour` returns planes `((r, g, b),
    alpha)`: XLA on CPU composites a channel-last `(..., 4)` array 4x slower (docs/perf.md).
    Each chunk runs under `jax.checkpoint`; with `skip_empty` a chunk whose `active` is False
    only keeps the sample buffers current, and with `early_termination = t` a chunk is skipped
    once every pixel (of `counted`, a bool mask like `acc0[..., 0]`; default all) has opacity
    >= 1 - t. `prev0` is the first slab's front sample (post: a placeholder)."""
    def chunk_body(carry, x):
        return march_chunk(sample, colour, carry, x, method=method, skip_empty=skip_empty,
                            early_termination=early_termination, counted=counted), None

    first = sample(xs[0][0, 0])
    planes = tuple(acc0[..., c] for c in range(4))
    out = jax.lax.scan(jax.checkpoint(chunk_body), (planes, prev0, first), xs)[0][0]
    return jnp.stack(out, axis=-1)


def march_chunk(sample, colour, carry, x, *, method, skip_empty, early_termination,
                 counted=None, keep_samples=True):
    """One chunk of `march`: `carry = (acc, prev, cur)` (acc: 4 planes; prev, cur: the
    samples), `x = (z, z_next, z0, z1, active)` with `(K,)` steps and a scalar `active`. A
    skipped chunk keeps the sample buffers current (`keep_samples`; not needed by a caller that
    samples afresh for the next chunk)."""
    def step(carry, x):
        acc, prev, cur = carry
        z_next, z0, z1 = x
        rgb, alpha = colour(prev, cur, z0, z1)
        t = 1.0 - acc[3]
        acc = tuple(a + t * c for a, c in zip(acc, (*rgb, alpha), strict=True))
        keep = prev if method == "post" else cur  # post needs no previous sample
        return (acc, keep, sample(z_next)), None

    z, z_next, z0, z1, act = x

    def run(c):
        return jax.lax.scan(step, c, (z_next, z0, z1))[0]

    def skip(c):  # keep the sample buffers current for the next chunk
        if not keep_samples:
            return c
        acc, prev, _ = c
        return acc, (prev if method == "post" else sample(z[-1])), sample(z_next[-1])

    if not (skip_empty or early_termination > 0):
        return run(carry)
    go = act
    if early_termination > 0:
        opacity = carry[0][3]
        if counted is not None:
            opacity = jnp.where(counted, opacity, 1.0)
        go = go & (jnp.min(opacity) < 1.0 - early_termination)
    return jax.lax.cond(go, run, skip, carry)


__all__ = ["march", "march_chunk"]
