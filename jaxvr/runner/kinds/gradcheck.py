"""Kind `gradcheck`: the full render-and-loss gradient against central finite differences,
for every method x formula — the user-facing face of the gradient tests.

In float64 (whatever the scene's dtype says: finite differences need it): the scene's TF as a
softplus `Grid` (unconstrained raw parameters, so a finite-difference step never leaves the
valid set), a target rendered once from a perturbed TF (`segment`/`exact`), and the loss
`mean((render(tf) - target)^2)`. For each of `directions` random directions `v` (one normal
draw per raw parameter), `<grad L, v>` against `(L(theta + h v) - L(theta - h v)) / 2h` with
`h = fd_step * max(1, |theta|_inf) / |v|_inf`. Reported: the largest and median relative
error, NaN/Inf in the gradient, and the time of one gradient (compile apart).
"""

from __future__ import annotations

import dataclasses
import statistics

import jax
import jax.numpy as jnp
import numpy as np

import jaxvr

from ..rundir import Table
from ..scenes import make_scene
from ._common import timed, valid_combos


def run(ctx, cfg):
    g = cfg.gradcheck
    with jax.enable_x64(True):
        scene = make_scene(dataclasses.replace(cfg.scene, dtype="float64"))
        table = scene.tf()
        tau = np.asarray(table.tau, np.float64)
        col = np.asarray(table.tau_c, np.float64) / np.maximum(tau, 1e-12)[..., None]
        col = np.clip(col, 0.0, 1.0)
        tf0 = jaxvr.Grid.from_table(jnp.asarray(tau, jnp.float64), jnp.asarray(col, jnp.float64),
                                    domain=list(table.domain), parameterization="softplus",
                                    tau_floor=1e-3)
        rng = np.random.default_rng(g.seed)

        def target():
            pert = np.exp(rng.normal(0.0, 0.3, tau.shape))
            tf_t = jaxvr.Grid.from_table(jnp.asarray(tau * pert, jnp.float64),
                                         jnp.asarray(col, jnp.float64),
                                         domain=list(table.domain), parameterization="bounded")
            img = jaxvr.render(scene.volume, tf_t, scene.camera, method="segment",
                               formula="exact", n_slices=g.n_slices)
            return {"_arrays": {"target": np.asarray(img)}, "_images": {"target": img}}

        ctx.unit("target", target)
        tgt = jnp.asarray(ctx.load_array("target"))
        items = [(f"{m}.{'none' if f == '-' else f}",
                  _case(scene, tf0, tgt, g, m, f)) for (m, f, _) in
                 valid_combos(g.methods, g.formulas)]
        rows = ctx.map_units(items, desc="gradcheck")
    ctx.add_table(Table(
        "gradcheck", f"d loss / d TF against central differences ({scene.label}, "
        f"{cfg.scene.image_size}² px, {g.n_slices} slices, {g.directions} directions, float64)",
        ["method", "formula", "|grad|", "max rel err", "median rel err", "NaN/Inf", "grad (s)",
         "compile (s)", f"pass (< {g.tolerance:g})"],
        [[r["method"], r["formula"], r["grad_norm"], r["max_rel"], r["median_rel"],
          r["non_finite"], r["run_s"], r["compile_s"], r["pass"]] for r in rows],
        fmt={"grad (s)": ".3f", "compile (s)": ".2f"},
        note=f"loss = mean((render - target)^2); TF: softplus Grid, "
             f"{'x'.join(str(n) for n in tf0.shape)} bins; relative error = |AD - FD| / "
             "max(|FD|, 1e-12) along each random direction."), headline=True)
    n_pass = sum(bool(r["pass"]) for r in rows)
    return {"title": f"{cfg.run_name}: gradient check",
            "summary": {"cases": len(rows), "passed": n_pass,
                        "worst max rel err": max(r["max_rel"] for r in rows)}}


def _case(scene, tf0, tgt, g, m, f):
    def unit():
        kw = {} if m == "post" else {"formula": f}
        params, static = jax.tree_util.tree_flatten(tf0)

        def loss(leaves):
            tf = jax.tree_util.tree_unflatten(static, leaves)
            img = jaxvr.render(scene.volume, tf, scene.camera, method=m, n_slices=g.n_slices,
                               **kw)
            return jnp.mean((img - tgt) ** 2)

        grad_fn = jax.jit(jax.grad(loss))
        loss_fn = jax.jit(loss)
        grads, tm = timed(lambda: grad_fn(params), 1)
        rng = np.random.default_rng(g.seed + 1)
        rels = []
        scale = max(1.0, max(float(jnp.max(jnp.abs(p))) for p in params))
        for _ in range(g.directions):
            v = [jnp.asarray(rng.standard_normal(p.shape), p.dtype) for p in params]
            vmax = max(float(jnp.max(jnp.abs(x))) for x in v)
            h = g.fd_step * scale / vmax
            fp = float(loss_fn([p + h * x for p, x in zip(params, v, strict=True)]))
            fm = float(loss_fn([p - h * x for p, x in zip(params, v, strict=True)]))
            fd = (fp - fm) / (2 * h)
            ad = float(sum(jnp.sum(a * x) for a, x in zip(grads, v, strict=True)))
            rels.append(abs(ad - fd) / max(abs(fd), 1e-12) if np.isfinite(ad) else float("inf"))
        bad = int(sum(np.sum(~np.isfinite(np.asarray(x))) for x in grads))
        norm = float(np.sqrt(sum(float(jnp.sum(x * x)) for x in grads)))
        worst = max(rels)
        return {"method": m, "formula": f, "grad_norm": norm, "max_rel": worst,
                "median_rel": statistics.median(rels), "rel_errors": rels, "non_finite": bad,
                "pass": bool(bad == 0 and worst < g.tolerance), **tm}
    return unit
