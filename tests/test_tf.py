"""Transfer-function parameterisations: valid tables, round trips, and jit/grad/vmap."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxvr import GaussianMixture, Grid, PiecewiseLinear, Surfaceness, TFTable

from .helpers import assert_close


def assert_valid_table(t: TFTable):
    tau, tc = np.asarray(t.tau), np.asarray(t.tau_c)
    assert np.all(np.isfinite(tau)) and np.all(np.isfinite(tc))
    assert np.all(tau >= 0)
    assert np.all(tc >= 0)
    assert np.all(tc <= tau[..., None] * (1 + 1e-12) + 1e-300)  # colour <= 1


@pytest.mark.parametrize("shape", [(7,), (5, 4), (3, 4, 2)])
def test_grid_unconstrained_parameters_give_valid_tables(shape):
    key = jax.random.key(1)
    g = Grid.constant(shape, domain=[(0, 1)] * len(shape), dtype=jnp.float64)
    k1, k2 = jax.random.split(key)
    g = eqx.tree_at(lambda m: (m.raw_tau, m.raw_color), g,
                    (10 * jax.random.normal(k1, g.raw_tau.shape, jnp.float64),
                     10 * jax.random.normal(k2, g.raw_color.shape, jnp.float64)))
    assert_valid_table(g.table())


@pytest.mark.parametrize("parameterization", ["softplus", "bounded"])
def test_grid_from_table_round_trip(parameterization):
    rng = np.random.default_rng(0)
    tau = rng.uniform(0.01, 5, (6, 5))
    col = rng.uniform(0.01, 0.99, (6, 5, 3))
    g = Grid.from_table(jnp.asarray(tau), jnp.asarray(col), domain=[(0, 1), (-1, 1)],
                        parameterization=parameterization)
    t = g.table()
    assert t.domain == ((0.0, 1.0), (-1.0, 1.0))
    assert_close(t.tau, tau, rtol=1e-12)
    assert_close(t.tau_c, tau[..., None] * col, rtol=1e-12)


def test_grid_softplus_floors_zero_tau():
    g = Grid.from_table(jnp.zeros(4), jnp.full((4, 3), 0.5), domain=[(0, 1)])
    assert_close(g.table().tau, np.full(4, 1e-6), rtol=1e-10)
    gb = Grid.from_table(jnp.zeros(4), jnp.full((4, 3), 0.5), domain=[(0, 1)],
                         parameterization="bounded")
    assert np.all(np.asarray(gb.table().tau) == 0)


def test_grid_dtype_follows_input():
    g32 = Grid.from_table(np.ones(3, np.float32), np.full((3, 3), 0.5, np.float32),
                          domain=[(0, 1)])
    assert g32.table().tau.dtype == jnp.float32
    g64 = Grid.from_table(jnp.ones(3), jnp.full((3, 3), 0.5), domain=[(0, 1)])
    assert g64.table().tau.dtype == jnp.float64


def test_grid_bounds_for_jaxopt():
    g = Grid.constant((4, 3), domain=[(0, 1), (0, 1)], parameterization="bounded")
    lo, hi = g.bounds()
    assert jax.tree_util.tree_structure(lo) == jax.tree_util.tree_structure(g)
    assert np.all(np.asarray(lo.raw_tau) == 0) and np.all(np.isinf(np.asarray(hi.raw_tau)))
    assert np.all(np.asarray(lo.raw_color) == 0) and np.all(np.asarray(hi.raw_color) == 1)
    gs = Grid.constant((4,), domain=[(0, 1)])
    lo, hi = gs.bounds()
    assert np.all(np.isneginf(np.asarray(lo.raw_tau)))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"tau": -np.ones(3), "color": np.zeros((3, 3))}, "tau must be >= 0"),
        ({"tau": np.ones(3), "color": np.full((3, 3), 1.5)}, r"color must lie in \[0, 1\]"),
        ({"tau": np.ones(3), "color": np.zeros((4, 3))}, r"color must have shape \(3, 3\)"),
        ({"tau": np.ones((2, 2, 2, 2)), "color": np.zeros((2, 2, 2, 2, 3))}, "1, 2 or 3 axes"),
        ({"tau": np.array([1.0, np.nan, 1.0]), "color": np.zeros((3, 3))}, "tau contains NaN"),
    ],
)
def test_grid_from_table_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Grid.from_table(kwargs["tau"], kwargs["color"], domain=[(0, 1)] * kwargs["tau"].ndim)


def test_bad_domain_raises():
    with pytest.raises(ValueError, match=r"domain\[0\] = \(1.0, 0.0\)"):
        Grid.constant((4,), domain=[(1, 0)])
    with pytest.raises(ValueError, match="domain has 1 pairs but the table has 2"):
        Grid.constant((4, 4), domain=[(0, 1)])


@pytest.mark.parametrize("f", [1, 2, 3])
def test_gaussian_mixture_table_matches_numpy(f):
    rng = np.random.default_rng(f)
    k = 3
    means = rng.uniform(0, 1, (k, f))
    a = rng.normal(size=(k, f, f))
    cov = np.einsum("kij,klj->kil", a, a) * 0.02 + 0.01 * np.eye(f)
    amp = rng.uniform(1, 5, k)
    col = rng.uniform(0.1, 0.9, (k, 3))
    res = (6, 5, 4)[:f]
    gm = GaussianMixture(jnp.asarray(means), cov, amp, col, domain=[(0, 1)] * f, resolution=res)
    t = gm.table()
    axes = [(np.arange(r) + 0.5) / r for r in res]
    x = np.stack(np.meshgrid(*axes, indexing="ij"), -1)
    tau = np.zeros(res)
    tc = np.zeros((*res, 3))
    for i in range(k):
        diff = x - means[i]
        q = np.einsum("...i,ij,...j->...", diff, np.linalg.inv(cov[i]), diff)
        gk = amp[i] * np.exp(-0.5 * q)
        tau += gk
        tc += gk[..., None] * col[i]
    assert_close(t.tau, tau, rtol=1e-10)
    assert_close(t.tau_c, tc, rtol=1e-10)
    assert_valid_table(t)


def test_gaussian_mixture_bounded_and_bounds():
    gm = GaussianMixture(jnp.asarray([[0.5, 0.5]]), np.array([[0.1, 0.2]]), [2.0],
                         [[0.2, 0.3, 0.4]], domain=[(0, 1), (0, 1)], resolution=(8, 8),
                         parameterization="bounded")
    lo, hi = gm.bounds()
    assert float(lo.raw_amplitude[0]) == 0.0 and float(hi.raw_color.max()) == 1.0
    assert_close(gm.scale_tril()[0], np.diag([0.1, 0.2]), atol=1e-12)


def test_gaussian_mixture_bad_covariance():
    with pytest.raises(ValueError, match="positive definite"):
        GaussianMixture(jnp.asarray([[0.5, 0.5]]), np.array([[[1.0, 2.0], [2.0, 1.0]]]), [1.0],
                        [[0.5, 0.5, 0.5]], domain=[(0, 1), (0, 1)], resolution=4)


@pytest.mark.parametrize("parameterization", ["softplus", "bounded"])
def test_piecewise_linear_matches_interp(parameterization):
    pos = np.array([0.1, 0.4, 0.45, 0.9])
    tau = np.array([0.0, 3.0, 1.0, 2.0])
    col = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [0.5, 0.5, 0.5]], float) * 0.98 + 0.01
    pl = PiecewiseLinear(jnp.asarray(pos), tau, col, domain=[(0, 1)], resolution=50,
                         parameterization=parameterization)
    x = (np.arange(50) + 0.5) / 50
    t = pl.table()
    tau_ref = np.interp(x, pos, np.maximum(tau, 1e-6 if parameterization == "softplus" else 0))
    assert_close(pl.positions(), pos, rtol=1e-9)
    assert_close(t.tau, tau_ref, rtol=1e-7, atol=1e-9)
    c_ref = np.stack([np.interp(x, pos, col[:, i]) for i in range(3)], -1)
    assert_close(t.tau_c, tau_ref[:, None] * c_ref, rtol=1e-6, atol=1e-9)


def test_piecewise_linear_positions_are_trainable():
    pl = PiecewiseLinear(jnp.asarray([0.2, 0.5, 0.8]), [0.0, 4.0, 0.0], [[0.5] * 3] * 3,
                         domain=[(0, 1)], resolution=64)
    grad = jax.grad(lambda m: jnp.sum(m.table().tau[:20]))(pl)
    assert np.all(np.isfinite(np.asarray(grad.raw_positions)))
    assert float(jnp.abs(grad.raw_positions).sum()) > 0


def test_piecewise_linear_bad_positions():
    with pytest.raises(ValueError, match="strictly increasing"):
        PiecewiseLinear(jnp.asarray([0.5, 0.2]), [1, 1], [[0.5] * 3] * 2, domain=[(0, 1)])


def test_surfaceness_lookup_and_validation():
    s = Surfaceness(jnp.asarray([0.0, 0.25, 1.0]), domain=[(0, 3)])
    assert_close(s.chi(jnp.asarray([[0.5], [1.5], [2.9], [7.0], [-1.0]]))[:, 0],
                 [0.0, 0.25, 1.0, 1.0, 0.0], atol=0)
    with pytest.raises(ValueError, match=r"chi must lie in \[0, 1\]"):
        Surfaceness(jnp.asarray([0.0, 2.0]), domain=[(0, 1)])
    with pytest.raises(ValueError, match="g0 must be finite and > 0"):
        Surfaceness(jnp.asarray([0.0, 1.0]), domain=[(0, 1)], g0=0.0)


def test_tfs_go_through_jit_grad_vmap():
    g = Grid.constant((5, 4), domain=[(0, 1), (0, 1)], dtype=jnp.float64)
    total = jax.jit(lambda m: jnp.sum(m.table().tau_c))
    grad = jax.grad(total)(g)
    assert grad.raw_tau.shape == (5, 4) and float(jnp.abs(grad.raw_color).sum()) > 0
    stacked = eqx.tree_at(lambda m: m.raw_tau, g, jnp.stack([g.raw_tau, g.raw_tau + 1.0]))
    out = jax.vmap(lambda r: eqx.tree_at(lambda m: m.raw_tau, g, r).table().tau)(stacked.raw_tau)
    assert out.shape == (2, 5, 4)
