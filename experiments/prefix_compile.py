"""Compile time and float32 error of the integral tables' prefix sums: `jaxvr.prefix_sum`
(recursive doubling) against `lax.associative_scan` (what it replaced), for the `2^F` prefix
tables of a 2-D TF of `R x R` bins, one script run, alternating.

    python experiments/prefix_compile.py            # R = 16, 32, 64; 3 rounds

Error: the largest difference of the full summed-area table from float64 `np.cumsum`, relative
to the table's total.
"""

import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxvr import prefix_sum


def associative(x, axis):
    s = jax.lax.associative_scan(jnp.add, x, axis=axis)
    pad = [(0, 0)] * x.ndim
    pad[axis] = (1, 0)
    return jnp.pad(s, pad)


def tables(ps):
    def f(tau, tau_c):
        v = jnp.concatenate([tau[..., None], tau_c], -1)
        out = []
        for mask in range(4):
            o = v
            for axis in range(2):
                if mask >> axis & 1:
                    o = ps(o, axis)
            out.append(o)
        return out
    return f


def main(rounds: int = 3):
    rng = np.random.default_rng(0)
    print("| R | prefix sums | compile (s, median) | rel. error |\n|---|---|---|---|")
    for r in (16, 32, 64):
        tau = rng.uniform(0, 3, (r, r)).astype(np.float32)
        tc = rng.uniform(0, 1, (r, r, 3)).astype(np.float32)
        v64 = np.concatenate([tau[..., None], tc], -1).astype(np.float64)
        ref = np.cumsum(np.cumsum(v64, 0), 1)
        times = {"lax.associative_scan": [], "jaxvr.prefix_sum": []}
        err = {}
        for _ in range(rounds):
            for name, ps in (("lax.associative_scan", associative),
                             ("jaxvr.prefix_sum", prefix_sum)):
                f = jax.jit(tables(ps))
                t = time.perf_counter()
                c = f.lower(jnp.asarray(tau), jnp.asarray(tc)).compile()
                times[name].append(time.perf_counter() - t)
                full = np.asarray(c(jnp.asarray(tau), jnp.asarray(tc))[3])[1:, 1:]
                err[name] = float(np.max(np.abs(full - ref)) / ref[-1, -1].max())
        for name in times:
            print(f"| {r} | {name} | {statistics.median(times[name]):.2f} | {err[name]:.1e} |")


if __name__ == "__main__":
    main()
