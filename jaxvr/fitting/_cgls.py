"""CGLS: conjugate gradients on the normal equations `A^T A x = A^T b`, matrix-free, as a
lineax linear solver, safeguarded for the truncated (inexact-Newton) use in least squares.

Each iteration costs one product with `A` (a Jacobian-vector product, for a Gauss-Newton
Jacobian) and one with `A^T` (a vector-Jacobian product); `A^T A` is never formed. It is the
same Krylov method as `lineax.Normal(lineax.CG(...))`, in the algebraically equivalent form of
Hestenes and Stiefel that never forms `A^T A p` (Björck, *Numerical Methods for Least Squares
Problems*, §7.4). Two differences matter for fitting:

- it stops *without* NaN when the curvature `|A p|**2` vanishes (a direction the residuals do
  not see: a TF bin no ray samples). `lineax.CG` turns such a step into NaN when
  `p^T A^T A p < 100 * size * eps * |r|**2`, a test that is not invariant to the scale of the
  residuals, and in float32 with ~1e3 parameters fires on ordinary fitting problems;
- a solve that stops at `max_steps` is reported as successful: the truncated solution is a
  valid inexact Newton step (its residual decreases monotonically), not a failure.

Started from `x = 0`, the iterates stay in the range of `A^T`, so for a rank-deficient `A` it
converges to the minimum-norm least-squares solution.
"""

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx


def _dot(a, b):
    leaves = [jnp.sum(x * y) for x, y in zip(jax.tree_util.tree_leaves(a),
                                             jax.tree_util.tree_leaves(b), strict=True)]
    return sum(leaves[1:], leaves[0])


def _axpy(alpha, x, y):
    return jax.tree_util.tree_map(lambda xi, yi: yi + alpha.astype(xi.dtype) * xi, x, y)


class CGLS(lx.AbstractLinearSolver):
    """Least-squares solution of `A x = b` by CGLS, `A` `(m, n)` (any pytree structures, e.g.
    residuals `(M,)` by TF parameters): `max_steps` iterations at most, stopping early when
    `|A^T r| <= rtol |A^T b|` or when the curvature `|A p|**2` vanishes. `A` may be
    rectangular and rank deficient. Keyword-only: `max_steps`, `rtol`."""

    max_steps: int = eqx.field(static=True, kw_only=True)
    rtol: float = eqx.field(static=True, default=0.0, kw_only=True)

    def init(self, operator, options: dict[str, Any]):
        """Linearise the operator once and keep its transpose: `(A, A^T)`."""
        del options
        op = lx.linearise(operator)
        return op, op.transpose()

    def compute(self, state, vector, options: dict[str, Any]):
        """`(x (in-structure), RESULTS.successful, {"num_steps": k})` for `A x ~ b`."""
        del options
        op, op_t = state
        s0 = op_t.mv(vector)
        gamma0 = _dot(s0, s0)
        dt = gamma0.dtype
        tiny = jnp.finfo(dt).tiny
        x0 = jax.tree_util.tree_map(jnp.zeros_like, s0)
        stop = jnp.asarray(self.rtol, dt) ** 2 * gamma0

        def cond(carry):
            _, _, _, gamma, k, alive = carry
            return alive & (k < self.max_steps) & (gamma > stop) & (gamma > tiny)

        def body(carry):
            x, r, p, gamma, k, _ = carry
            q = op.mv(p)
            qq = _dot(q, q)
            ok = jnp.isfinite(qq) & (qq > tiny * gamma)
            alpha = jnp.where(ok, gamma / jnp.where(ok, qq, jnp.ones_like(qq)),
                              jnp.zeros_like(qq))
            x = _axpy(alpha, p, x)
            r = _axpy(-alpha, q, r)
            s = op_t.mv(r)
            gamma_new = _dot(s, s)
            beta = gamma_new / jnp.where(gamma > 0, gamma, jnp.ones_like(gamma))
            p = jax.tree_util.tree_map(lambda si, pi: si + beta.astype(si.dtype) * pi, s, p)
            alive = ok & jnp.isfinite(gamma_new)
            return x, r, p, jnp.where(alive, gamma_new, gamma), k + 1, alive

        carry = (x0, vector, s0, gamma0, jnp.array(0), jnp.array(True))
        x, _, _, _, k, _ = jax.lax.while_loop(cond, body, carry)
        return x, lx.RESULTS.successful, {"num_steps": k, "max_steps": self.max_steps}

    def transpose(self, state, options: dict[str, Any]):
        """State for `A^T`: `(A^T, A)`."""
        op, op_t = state
        return (op_t, op), options

    def conj(self, state, options: dict[str, Any]):
        """State for the conjugate operator (real problems: the conjugated pair)."""
        op, op_t = state
        return (lx.conj(op), lx.conj(op_t)), options

    def assume_full_rank(self) -> bool:
        """False: rank-deficient operators are handled (minimum-norm solution)."""
        return False
