"""The solver table: optimistix least squares and minimisers, and jaxopt box-constrained
solvers, each wrapped in a *driver* that exposes one step at a time.

A driver is an `eqx.Module` with `init(objective, y) -> state` and
`step(objective, y, state) -> StepOut`; `fit` jits both and runs the loop in Python, so it can
show progress, write checkpoints and stop cleanly on Ctrl-C. The solver state crossing the jit
boundary is only its arrays; the static part (jaxprs inside lineax operators, Python flags) is
rebuilt inside the trace from `eval_shape` of `init`, exactly as `optimistix`'s own loop keeps
it fixed across steps. One step of a driver is one step of the underlying solver, so a run
split into pieces (or resumed from a checkpoint holding the state arrays) takes the same steps
as one uninterrupted run.

| name | solver | problem |
|---|---|---|
| `"lm"` | `optx.LevenbergMarquardt`, matrix-free `lx.Normal(lx.CG)` | least squares |
| `"gauss_newton"` | `optx.GaussNewton`, matrix-free `lx.Normal(lx.CG)` | least squares |
| `"dogleg"` | `optx.Dogleg`, matrix-free `lx.Normal(lx.CG)` | least squares |
| `"bfgs"` | `optx.BFGS` (dense inverse Hessian: small parameter counts) | minimise |
| `"nonlinear_cg"` | `optx.NonlinearCG` (Polak-Ribiere, backtracking) | minimise |
| `"adam"` | `optx.OptaxMinimiser(optax.adam(learning_rate))` | minimise |
| `"lbfgsb"` | `jaxopt.LBFGSB` with `tf.bounds()` | box-constrained |
| `"projected_gradient"` | `jaxopt.ProjectedGradient`, `projection_box` | box-constrained |

The least-squares solvers never form the Jacobian: `optimistix` linearises the residual
function (`jax.linearize`, forward mode) and a matrix-free Krylov solver handles the (damped)
normal equations with Jacobian-vector and transposed products only, `cg_steps` iterations at
most (a truncated, inexact Newton step). `solver_options["linear_solver"]`: `"cgls"` (default,
`_cgls.CGLS`: safeguarded, see there) or `"normal_cg"` (`lx.Normal(lx.CG(0, 0, max_steps))`,
what `lineax.NormalCG` is; that name is deprecated in lineax 0.1.1 and warns), or any lineax
solver. Every solver sees the objective scaled from a weighted mean
to a weighted *sum* (`Objective.ls_scale`: residuals times it, the minimisers' objective times
its square; the same optimum), so `J^T J` and the Hessian are of order one against the trust
region's initial damping of 1, BFGS's identity start and the line searches' unit first step.
Measured on the CI recovery problem with the mean itself: BFGS and NonlinearCG moved the loss
from 0.0555 to 0.054 in 100 steps.
"""

import contextlib
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import optax
import optimistix as optx

from .. import _checks
from ._cgls import CGLS

SOLVERS = ("lm", "gauss_newton", "dogleg", "bfgs", "nonlinear_cg", "adam", "lbfgsb",
           "projected_gradient")
LEAST_SQUARES_SOLVERS = ("lm", "gauss_newton", "dogleg")
BOUNDED_SOLVERS = ("lbfgsb", "projected_gradient")
BFGS_MAX_PARAMETERS = 20_000

# The trust region of "lm" and "dogleg": grow the radius when the actual reduction is at least
# 3/4 of the predicted one, accept a step from 1/10 (Nocedal & Wright, Alg. 4.1). optimistix's
# defaults (0.99 and 0.01, from Gould et al.) almost never grow it on these fits: measured on
# the CI recovery problem, LM reached 26.5 dB held-out PSNR in 12 steps with them, 46.4 dB
# with these. Override with solver_options.
TRUST_REGION_DEFAULTS = {"high_cutoff": 0.75, "low_cutoff": 0.1}

# status codes a step reports (int32 scalars)
RUNNING, CONVERGED, FAILED = 0, 1, 2


class StepOut(eqx.Module):
    """What one driver step returns (all arrays)."""

    y: Any
    state: Any
    loss: jax.Array  # objective at `loss_y`
    loss_y: Any  # the iterate whose objective `loss` is
    code: jax.Array  # RUNNING, CONVERGED or FAILED
    result: Any  # optimistix RESULTS item (for the message), or None


def _ls_fn(y, objective):
    # the weighted *sum* of squares (see `Objective.ls_scale`): same optimum, J^T J of order 1
    return objective.residuals(y) * jnp.asarray(objective.ls_scale, objective.targets.dtype), None


def _min_fn(y, objective):
    # the weighted *sum* (see `Objective.ls_scale`): the same optimum, a Hessian of order one
    # for BFGS's identity start and unit line-search steps
    return objective.loss_value(y) * _sum_scale(objective), None


def _sum_scale(objective):
    return jnp.asarray(objective.ls_scale**2, objective.targets.dtype)


def _is_sds(x) -> bool:
    return isinstance(x, jax.ShapeDtypeStruct)


def _narrow(state, y):
    """Floating state leaves wider than the parameters' dtype, cast down to it: optimistix
    creates its scalars (trust radius, step sizes) in the default float dtype, float64 under
    `jax_enable_x64`, which breaks float32 fits (lineax then sees a float64 damping term)."""
    leaves = jax.tree_util.tree_leaves(y)
    if not leaves:
        return state
    dt = jnp.result_type(*leaves)

    def cast(x):
        if eqx.is_inexact_array(x) and jnp.finfo(x.dtype).bits > jnp.finfo(dt).bits:
            return x.astype(dt)
        return x

    return jax.tree_util.tree_map(cast, state)


def _same_dtypes(new, old):
    """`new` with the dtypes of `old` (the compiled step keeps one signature)."""
    return jax.tree_util.tree_map(lambda n, o: n.astype(o.dtype), new, old)


# OPTAX_PROMOTION_NOTE: optax (adam's bias correction `decay ** count`) and jaxopt mix Python
# floats with int32 counters, which `jax_numpy_dtype_promotion="strict"` (the test
# configuration) rejects; their steps are traced under standard promotion, and the parameters
# and state are cast back to their own dtypes after each step.


def _allfinite(tree) -> jax.Array:
    leaves = [jnp.all(jnp.isfinite(x)) for x in jax.tree_util.tree_leaves(tree)]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.array(True)


class AbstractDriver(eqx.Module):
    """One solver, stepped one iteration at a time."""

    name: eqx.AbstractVar[str]
    least_squares: eqx.AbstractVar[bool]
    bounded: eqx.AbstractVar[bool]

    def init(self, objective, y):
        """Initial solver state (arrays only) at parameters `y`."""
        raise NotImplementedError

    def step(self, objective, y, state) -> StepOut:
        """One iteration from `y` with solver `state`."""
        raise NotImplementedError


class OptimistixDriver(AbstractDriver):
    """An optimistix least-squares solver or minimiser."""

    solver: Any
    name: str = eqx.field(static=True)
    least_squares: bool = eqx.field(static=True)
    bounded: bool = eqx.field(static=True, default=False)

    def _fn(self):
        return _ls_fn if self.least_squares else _min_fn

    def _init_full(self, objective, y):
        fn = self._fn()
        f_struct, aux_struct = jax.eval_shape(fn, y, objective)
        return self.solver.init(fn, y, objective, {}, f_struct, aux_struct, frozenset())

    def _loose(self):
        return isinstance(self.solver, optx.OptaxMinimiser)

    def init(self, objective, y):
        """Initial solver state (arrays only) at parameters `y`."""
        with contextlib.ExitStack() as stack:
            if self._loose():
                stack.enter_context(jax.numpy_dtype_promotion("standard"))
            return _narrow(eqx.filter(self._init_full(objective, y), eqx.is_array), y)

    def step(self, objective, y, state) -> StepOut:
        """One optimistix `step` + `terminate`, as `optimistix.iterative_solve` does them."""
        fn = self._fn()
        shapes = eqx.filter_eval_shape(self._init_full, objective, y)
        static = eqx.filter(shapes, _is_sds, inverse=True)
        full = eqx.combine(state, static)
        with contextlib.ExitStack() as stack:
            if self._loose():  # optax: see OPTAX_PROMOTION_NOTE
                stack.enter_context(jax.numpy_dtype_promotion("standard"))
            new_y, new_state, _ = self.solver.step(fn, y, objective, {}, full, frozenset())
        new_y = _same_dtypes(new_y, y)
        terminate, result = self.solver.terminate(fn, new_y, objective, {}, new_state,
                                                  frozenset())
        finite = _allfinite(new_y)
        result = optx.RESULTS.where(finite, result, optx.RESULTS.nonfinite)
        f_info = getattr(new_state, "f_info", None)
        if f_info is not None:  # Gauss-Newton family, quasi-Newton, gradient methods
            loss = f_info.as_min() / _sum_scale(objective)
            if self.least_squares:
                loss = 2 * loss
            loss_y = new_y
        elif isinstance(self.solver, optx.OptaxMinimiser):  # f at the step's input
            loss, loss_y = new_state.f / _sum_scale(objective), y
        else:
            loss, loss_y = objective.loss_value(new_y), new_y
        failed = result != optx.RESULTS.successful
        code = jnp.where(failed, FAILED, jnp.where(terminate, CONVERGED, RUNNING))
        new_state = _same_dtypes(eqx.filter(new_state, eqx.is_array), state)
        return StepOut(new_y, new_state, loss, loss_y, code.astype(jnp.int32), result)


def _jaxopt_fun(params, objective):
    return objective.loss_value(params) * _sum_scale(objective)


class JaxoptDriver(AbstractDriver):
    """jaxopt `LBFGSB` or `ProjectedGradient` with box bounds `(lower, upper)` on the raw
    parameters (a `"bounded"` TF's physical values)."""

    lower: Any
    upper: Any
    name: str = eqx.field(static=True)
    options: tuple = eqx.field(static=True)
    least_squares: bool = eqx.field(static=True, default=False)
    bounded: bool = eqx.field(static=True, default=True)

    def _solver(self):
        import jaxopt  # its import warns that it is unmaintained: only when used

        opts = dict(self.options)
        if self.name == "lbfgsb":
            return jaxopt.LBFGSB(fun=_jaxopt_fun, **opts)
        return jaxopt.ProjectedGradient(fun=_jaxopt_fun,
                                        projection=jaxopt.projection.projection_box, **opts)

    def init(self, objective, y):
        """jaxopt `init_state` at `y` (clipped into the bounds first)."""
        y = jax.tree_util.tree_map(jnp.clip, y, self.lower, self.upper)
        with jax.numpy_dtype_promotion("standard"):  # see OPTAX_PROMOTION_NOTE
            return _narrow(self._solver().init_state(y, (self.lower, self.upper), objective), y)

    def step(self, objective, y, state) -> StepOut:
        """One jaxopt `update`; converged when the solver's error is below its `tol`."""
        solver = self._solver()
        with jax.numpy_dtype_promotion("standard"):
            new_y, new_state = solver.update(y, state, (self.lower, self.upper), objective)
        new_y = _same_dtypes(new_y, y)
        new_state = _same_dtypes(new_state, state)
        if self.name == "lbfgsb":
            loss = new_state.value / _sum_scale(objective)
        else:  # ProximalGradient keeps no value: evaluate it
            loss = objective.loss_value(new_y)
        finite = _allfinite(new_y) & jnp.isfinite(loss)
        done = new_state.error <= solver.tol
        code = jnp.where(finite, jnp.where(done, CONVERGED, RUNNING), FAILED)
        return StepOut(new_y, new_state, loss, new_y, code.astype(jnp.int32), None)


def make_driver(solver, *, tf, rtol: float, atol: float, options: dict) -> AbstractDriver:
    """The driver for `solver` (a name from `SOLVERS`, an optimistix least-squares solver or
    minimiser, or an optax `GradientTransformation`). `tf` is the (already bounded, for jaxopt)
    TF; `options` are solver options (see `fit`)."""
    opts = dict(options or {})

    def pop(key, default):
        return opts.pop(key, default)

    if isinstance(solver, optax.GradientTransformation):
        solver = optx.OptaxMinimiser(solver, rtol=rtol, atol=atol)
    if isinstance(solver, optx.AbstractLeastSquaresSolver):
        return OptimistixDriver(solver, name=type(solver).__name__, least_squares=True)
    if isinstance(solver, optx.AbstractMinimiser):
        return OptimistixDriver(solver, name=type(solver).__name__, least_squares=False)
    if not isinstance(solver, str) or solver not in SOLVERS:
        raise ValueError(f"solver must be one of {SOLVERS}, an optimistix least-squares solver "
                         f"or minimiser, or an optax GradientTransformation; got {solver!r}")
    if solver in LEAST_SQUARES_SOLVERS:
        cg_steps = int(pop("cg_steps", 20))
        kind = pop("linear_solver", "cgls")
        if kind == "cgls":
            cg = CGLS(max_steps=cg_steps)
        elif kind == "normal_cg":
            cg = lx.Normal(lx.CG(rtol=0.0, atol=0.0, max_steps=cg_steps))
        elif isinstance(kind, lx.AbstractLinearSolver):
            cg = kind
        else:
            raise ValueError(f"solver_options['linear_solver'] must be 'cgls', 'normal_cg' or a "
                             f"lineax solver, got {kind!r}")
        cls = {"lm": optx.LevenbergMarquardt, "gauss_newton": optx.GaussNewton,
               "dogleg": optx.Dogleg}[solver]
        s = cls(rtol=rtol, atol=atol, linear_solver=cg)
        keys = ("high_cutoff", "low_cutoff", "high_constant", "low_constant")
        if solver == "gauss_newton":
            if any(k in opts for k in keys):
                raise ValueError("solver_options: trust-region settings do not apply to "
                                 "gauss_newton (a full step each iteration)")
        else:
            tr = dict(TRUST_REGION_DEFAULTS)
            tr.update({k: float(opts.pop(k)) for k in keys if k in opts})
            s = eqx.tree_at(lambda m: m.search, s, optx.ClassicalTrustRegion(**tr))
        _no_more(opts, solver)
        return OptimistixDriver(s, name=solver, least_squares=True)
    if solver == "bfgs":
        n = sum(x.size for x in jax.tree_util.tree_leaves(eqx.filter(tf, eqx.is_inexact_array)))
        if n > BFGS_MAX_PARAMETERS:
            raise ValueError(f"solver='bfgs' keeps a dense {n} x {n} inverse Hessian; for {n} "
                             f"parameters use 'lbfgsb', 'lm' or 'adam'")
        _no_more(opts, solver)
        return OptimistixDriver(optx.BFGS(rtol=rtol, atol=atol), name=solver,
                                least_squares=False)
    if solver == "nonlinear_cg":
        _no_more(opts, solver)
        return OptimistixDriver(optx.NonlinearCG(rtol=rtol, atol=atol), name=solver,
                                least_squares=False)
    if solver == "adam":
        lr = _checks.real(pop("learning_rate", 0.05), "solver_options['learning_rate']", lo=0,
                          lo_open=True)
        _no_more(opts, solver)
        return OptimistixDriver(optx.OptaxMinimiser(optax.adam(lr), rtol=rtol, atol=atol),
                                name=solver, least_squares=False)
    # jaxopt
    lower, upper = tf.bounds()
    lower = eqx.filter(lower, eqx.is_inexact_array)
    upper = eqx.filter(upper, eqx.is_inexact_array)
    tol = _checks.real(pop("tol", max(atol, 1e-12)), "solver_options['tol']", lo=0,
                       lo_open=True)
    if solver == "lbfgsb":
        keys = ("history_size", "maxls", "max_stepsize", "min_stepsize")
    else:
        keys = ("stepsize", "maxls", "acceleration", "decrease_factor")
    extra = {k: opts.pop(k) for k in keys if k in opts}
    _no_more(opts, solver)
    options = tuple(sorted({"tol": tol, "maxiter": 1 << 30, **extra}.items()))
    return JaxoptDriver(lower, upper, name=solver, options=options)


def _no_more(opts: dict, solver: str) -> None:
    if opts:
        raise ValueError(f"solver_options: {sorted(opts)} do not apply to solver={solver!r}")
