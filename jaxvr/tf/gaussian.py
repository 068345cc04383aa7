"""Gaussian-mixture transfer function with full covariances (Kniss et al. 2003 style)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._base import (
    AbstractTF,
    TFTable,
    as_float_array,
    bin_centres,
    check_concrete_finite,
    check_domain,
    check_parameterization,
    full_like_tree,
    inverse_softplus,
    logit,
    normalize_shape,
    positive,
    unit_interval,
)


class GaussianMixture(AbstractTF):
    """`K` Gaussian primitives in an F-D TF domain, tabulated at the bin centres.

    `tau(x) = sum_k a_k g_k(x)`, `tau c(x) = sum_k a_k c_k g_k(x)` with
    `g_k(x) = exp(-|L_k^{-1} (x - mu_k)|^2 / 2)` and `Sigma_k = L_k L_k^T` (full covariance).
    Parameters: `means` `(K, F)` (domain units), `raw_scale_tril` `(K, F, F)` (lower triangle;
    the diagonal goes through softplus, or is used as is when bounded), `raw_amplitude` `(K,)`,
    `raw_color` `(K, 3)`. `resolution` (static) is the table's bins per axis.
    """

    means: Float[Array, "K F"]
    raw_scale_tril: Float[Array, "K F F"]
    raw_amplitude: Float[Array, " K"]
    raw_color: Float[Array, "K 3"]
    domain: tuple[tuple[float, float], ...] = eqx.field(static=True)
    resolution: tuple[int, ...] = eqx.field(static=True)
    parameterization: str = eqx.field(static=True, default="softplus")

    def __init__(
        self,
        means,
        covariances,
        amplitudes,
        colors,
        *,
        domain,
        resolution,
        parameterization: str = "softplus",
        dtype=None,
    ):
        """Build from physical values: `means` `(K, F)`, `covariances` `(K, F, F)` (symmetric
        positive definite) or `(K, F)` standard deviations, `amplitudes` `(K,)` peak extinction,
        `colors` `(K, 3)` in [0, 1]."""
        check_parameterization(parameterization)
        means = as_float_array(means, "means", dtype)
        dt = means.dtype
        if means.ndim != 2 or not 1 <= means.shape[1] <= 3:
            raise ValueError(f"means must have shape (K, F) with F in 1..3, got {means.shape}")
        k, f = means.shape
        check_concrete_finite(means, "means")
        cov = np.asarray(covariances, dtype=np.float64)
        check_concrete_finite(cov, "covariances")
        if cov.shape == (k, f):
            if np.any(cov <= 0):
                raise ValueError(f"covariances given as standard deviations (K, F) must be > 0, "
                                 f"got {cov.tolist()}")
            cov = np.einsum("ki,ij->kij", cov**2, np.eye(f))
        if cov.shape != (k, f, f):
            raise ValueError(
                f"covariances must have shape {(k, f, f)} or {(k, f)}, got {cov.shape}"
            )
        try:
            chol = np.linalg.cholesky(cov)
        except np.linalg.LinAlgError as err:
            raise ValueError("covariances must be symmetric positive definite") from err
        amp = np.asarray(amplitudes, dtype=np.float64)
        col = np.asarray(colors, dtype=np.float64)
        check_concrete_finite(amp, "amplitudes")
        check_concrete_finite(col, "colors")
        if amp.shape != (k,) or np.any(amp < 0):
            raise ValueError(f"amplitudes must have shape {(k,)} and be >= 0, got {amp.shape}")
        if col.shape != (k, 3) or np.any(col < 0) or np.any(col > 1):
            raise ValueError(f"colors must have shape {(k, 3)} with values in [0, 1]")
        self.domain = check_domain(domain, f)
        self.resolution = normalize_shape(resolution, f)
        self.parameterization = parameterization
        self.means = means
        if parameterization == "softplus":
            diag = inverse_softplus(np.diagonal(chol, axis1=1, axis2=2))
            raw_l = np.tril(chol, -1) + np.einsum("ki,ij->kij", diag, np.eye(f))
            raw_a = inverse_softplus(np.maximum(amp, 1e-6))
            raw_c = logit(np.clip(col, 1e-6, 1 - 1e-6))
        else:
            raw_l, raw_a, raw_c = chol, amp, col
        self.raw_scale_tril = jnp.asarray(raw_l, dt)
        self.raw_amplitude = jnp.asarray(raw_a, dt)
        self.raw_color = jnp.asarray(raw_c, dt)

    @property
    def ndim(self) -> int:
        """Number of TF dimensions F."""
        return self.means.shape[1]

    def scale_tril(self) -> Float[Array, "K F F"]:
        """Cholesky factors `L_k` `(K, F, F)` of the covariances."""
        f = self.ndim
        eye = jnp.eye(f, dtype=self.raw_scale_tril.dtype)
        diag = positive(jnp.diagonal(self.raw_scale_tril, axis1=1, axis2=2), self.parameterization)
        return jnp.tril(self.raw_scale_tril, -1) + diag[:, :, None] * eye[None]

    def evaluate(self, x: Float[Array, "*b F"]) -> tuple[Float[Array, "*b"], Float[Array, "*b 3"]]:
        """`(tau, tau_c)` of the continuous mixture at points `x` `(..., F)`."""
        l = self.scale_tril()
        means = self.means.reshape((1,) * (x.ndim - 1) + self.means.shape)
        diff = x[..., None, :] - means  # (..., K, F)
        lb = jnp.broadcast_to(l, (*diff.shape[:-1], self.ndim, self.ndim))
        z = jax.scipy.linalg.solve_triangular(lb, diff[..., None], lower=True)[..., 0]
        g = jnp.exp(-0.5 * jnp.sum(z * z, axis=-1))  # (..., K)
        a = positive(self.raw_amplitude, self.parameterization)
        c = unit_interval(self.raw_color, self.parameterization)
        w = g * a.reshape((1,) * (g.ndim - 1) + a.shape)
        return jnp.sum(w, axis=-1), w @ c

    def table(self) -> TFTable:
        """The table at bin centres: `tau` `resolution`, `tau_c` `resolution + (3,)`."""
        axes = [jnp.asarray(c, self.means.dtype) for c in bin_centres(self.domain, self.resolution)]
        grid = jnp.stack(jnp.meshgrid(*axes, indexing="ij"), axis=-1)
        tau, tau_c = self.evaluate(grid)
        return TFTable(tau, tau_c, self.domain)

    def bounded(self) -> "GaussianMixture":
        """This mixture with `parameterization="bounded"` (covariances `(K, F, F)`, amplitudes
        `(K,)`, colours `(K, 3)` as given to the constructor), the same table."""
        if self.parameterization == "bounded":
            return self
        l = np.asarray(self.scale_tril(), np.float64)
        cov = l @ np.swapaxes(l, -1, -2)
        amp = np.asarray(jax.nn.softplus(self.raw_amplitude), np.float64)
        col = np.asarray(jax.nn.sigmoid(self.raw_color), np.float64)
        return GaussianMixture(self.means, cov, amp, col, domain=self.domain,
                               resolution=self.resolution, parameterization="bounded")

    def bounds(self) -> tuple["GaussianMixture", "GaussianMixture"]:
        """Box bounds for jaxopt (bounded: amplitude >= 0, colour in [0, 1], Cholesky diagonal
        >= 1e-6 of the domain width; means and off-diagonals free)."""
        lo = full_like_tree(self, lambda x: jnp.full_like(x, -jnp.inf))
        hi = full_like_tree(self, lambda x: jnp.full_like(x, jnp.inf))
        if self.parameterization == "softplus":
            return lo, hi
        f = self.ndim
        width = min(h - l for l, h in self.domain)
        eye = jnp.eye(f, dtype=self.raw_scale_tril.dtype)
        diag_lo = jnp.where(eye > 0, 1e-6 * width, -jnp.inf)
        lo_l = jnp.broadcast_to(diag_lo, self.raw_scale_tril.shape)
        lo = eqx.tree_at(lambda m: (m.raw_scale_tril, m.raw_amplitude, m.raw_color), lo,
                         (lo_l, jnp.zeros_like(self.raw_amplitude), jnp.zeros_like(self.raw_color)))
        hi = eqx.tree_at(lambda m: m.raw_color, hi, jnp.ones_like(self.raw_color))
        return lo, hi
