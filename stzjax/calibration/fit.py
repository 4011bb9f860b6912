"""Gradient fit: the maximum a posteriori point, by optax, from many prior draws at once.

The optimizer works in numpyro's unconstrained space (bounded priors become logits, positive
ones logs), but the objective is the log posterior density in the model's own parameterization
(no Jacobian): a genuine MAP. Restarts are prior draws (plus, by default, the paper's values),
vmapped through one compiled Adam run that is polished by L-BFGS. The best restart is the MAP,
reported on its own and used as the start of NUTS.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.flatten_util import ravel_pytree
from numpyro.infer import Predictive
from numpyro.infer.util import constrain_fn, log_density, unconstrain_fn

from ..params import reconstructed_alpha
from .adapter import stz_params_from
from .priors import GLOBAL_SITES, PAPER_VALUES
from .spec import ModelSpec, latent_sites


@dataclass
class MAPResult:
    """Best restart of the gradient fit.

    values: constrained values of every latent and deterministic site (numpy), e.g. chi0,
        log10_alpha (n_p,); unconstrained: the same point in numpyro's unconstrained space
        (the NUTS start); log_density: log posterior density (up to the evidence) at the MAP;
    restart_log_density: final log density of every restart (-inf where it never became finite).
    """

    spec: ModelSpec
    values: dict
    unconstrained: dict
    log_density: float
    restart_log_density: np.ndarray
    n_restarts: int
    wall_s: float
    inverse_hessian: np.ndarray | None = None

    def inverse_mass_matrix(self):
        """Laplace approximation of the posterior covariance in the unconstrained space, flattened in
        ravel_pytree order of `unconstrained` (sorted site names, numpyro's order): the initial dense
        inverse mass matrix of NUTS, so that warmup starts from a well-scaled metric."""
        if self.inverse_hessian is None:
            self.inverse_hessian = laplace_inverse_hessian(self.spec, self.unconstrained)
        return self.inverse_hessian

    def stz_params(self):
        return stz_params_from(self.values)

    @property
    def n_converged(self) -> int:
        """Restarts that ended within 1 nat of the best."""
        return int(np.sum(self.restart_log_density > self.log_density - 1.0))

    def table(self) -> str:
        lines = [f"MAP ({self.spec.forward.label} model, alpha law {self.spec.alpha_law}): log density "
                 f"{self.log_density:.3f}; {self.n_converged}/{self.n_restarts} restarts within 1 nat; "
                 f"{self.wall_s:.1f} s"]
        for k in GLOBAL_SITES:
            lines.append(f"  {k:>12s} = {float(self.values[k]):.6g}")
        for k in ("sigma_soft", "sigma_comp", "log10_alpha_ref", "alpha_n", "log10_tau_chi", "sigma_series",
                  "sigma_diss", "log10_f_hat_scale"):
            if k in self.values:
                lines.append(f"  {k:>12s} = {float(self.values[k]):.6g}")
        for p, a in zip(self.spec.data.pressures, np.atleast_1d(self.values["log10_alpha"])):
            lines.append(f"  log10_alpha @ {p / 1e6:.3f} MPa = {float(a):.4f}")
        d = self.spec.data
        for r, q in zip(d.diss_rows, np.atleast_1d(self.values.get("log10_Qinv0", []))):
            lines.append(f"  log10_Qinv0 @ {d.cond_wave[r]} {d.cond_p[r] / 1e6:.3f} MPa = {float(q):.4f}")
        return "\n".join(lines)


def paper_start(spec: ModelSpec) -> dict:
    """The paper's values (MODEL.md 4) with the reconstruction's alpha law, as a start point."""
    d = dict(PAPER_VALUES)
    la = np.log10(np.asarray(reconstructed_alpha(spec.data.pressures)))
    d["log10_alpha"] = la
    if spec.alpha_law == "free":
        d["alpha_lag"] = spec.data.omega_ref / 10.0**la
    if spec.alpha_law == "power":
        d["log10_alpha_ref"] = float(np.log10(reconstructed_alpha(spec.data.p_ref)))
        d["alpha_n"] = 0.5
    if spec.fit_sigma_soft:
        d["sigma_soft"] = 0.5 * spec.priors.sigma_soft_scale
    if spec.fit_sigma_comp:
        d["sigma_comp"] = 0.5 * spec.priors.sigma_comp_scale
    if spec.data.n_series:
        d["log10_tau_chi"] = spec.priors.log10_tau_chi_loc
    if spec.fit_sigma_series:
        d["sigma_series"] = 0.5 * spec.priors.sigma_series_scale
    data = spec.data
    if data.n_diss:
        # the baseline from the data: half the smallest measured Q^-1 of each condition (a user's first guess)
        cidx, y = data.family_cond_idx("diss"), data.y_diss
        d["log10_Qinv0"] = np.log10(np.array([0.5 * y[cidx == r].min() for r in data.diss_rows]))
    if spec.fit_sigma_diss:
        d["sigma_diss"] = 0.5 * spec.priors.sigma_diss_scale
    if data.f_hat_scale_sd > 0:
        d["log10_f_hat_scale"] = 0.0
    return d


def _objective(spec: ModelSpec):
    kw = spec.observed

    def neg_log_density_unconstrained(u):
        c = constrain_fn(spec.model, (), kw, u)
        return -log_density(spec.model, (), kw, c)[0]

    return neg_log_density_unconstrained


def fit_map(
    spec: ModelSpec,
    *,
    n_restarts: int = 16,
    num_steps: int = 2000,
    lbfgs_steps: int = 0,
    learning_rate: float = 0.1,
    seed: int = 0,
    include_paper_start: bool = True,
    start: dict | None = None,
) -> MAPResult:
    """MAP by Adam (cosine-decayed learning rate) from `n_restarts` prior draws, vmapped in one compiled
    run; restart 0 is the paper's values. `lbfgs_steps` > 0 adds an optax L-BFGS polish (costs ~6 s of
    compilation; Adam alone reaches the MAP to < 1e-3 nats on the shipped data).

    spec: the problem (calibration.build_spec(dataset, model, ...)).
    start: constrained site values (e.g. the closed-form MAP's `values`) used as restart 0 instead of the
    paper's values: with n_restarts=1 and a few hundred steps, a cheap polish for the ODE models.
    """
    t0 = time.perf_counter()
    if n_restarts < 1:
        raise ValueError(f"n_restarts must be >= 1, got {n_restarts}")
    # Prior draws and the (un)constraining transforms do not depend on the forward model: take them from the
    # closed form, so that an ODE model is not compiled three more times (simulation, unconstrain, constrain).
    aux = spec.closed()
    sites = latent_sites(aux)
    pred = Predictive(aux.model, num_samples=n_restarts, return_sites=sites)
    draws = jax.jit(lambda k: pred(k, **{k2: None for k2 in aux.observed}))(jax.random.PRNGKey(seed))
    draws = {k: np.array(v) for k, v in draws.items()}
    if start is not None or include_paper_start:
        for k, v in (paper_start(spec) if start is None else start).items():
            if k in draws:
                draws[k][0] = v
    kw = spec.observed
    u0 = jax.jit(jax.vmap(lambda p: unconstrain_fn(aux.model, (), kw, p)))({k: jnp.asarray(v) for k, v in draws.items()})
    _, unravel = ravel_pytree(jax.tree_util.tree_map(lambda x: x[0], u0))
    x0 = jax.vmap(lambda u: ravel_pytree(u)[0])(u0)

    result = _optimize(spec, unravel, num_steps, lbfgs_steps, learning_rate)(x0)
    xs, losses = (np.asarray(r) for r in jax.device_get(result))
    losses = np.where(np.isfinite(losses), losses, np.inf)
    best = int(np.argmin(losses))
    u_best = jax.tree_util.tree_map(np.asarray, unravel(jnp.asarray(xs[best])))
    # Deterministic sites (log10_alpha of the free law) from the closed-form twin; its n_failed is not the
    # ODE model's, so it is dropped there.
    values = jax.jit(lambda u: constrain_fn(aux.model, (), kw, u, return_deterministic=True))(u_best)
    values = {k: np.asarray(v) for k, v in values.items() if aux is spec or k != "n_failed"}
    return MAPResult(spec=spec, values=values, unconstrained=u_best, log_density=float(-losses[best]),
                     restart_log_density=-losses, n_restarts=n_restarts, wall_s=time.perf_counter() - t0)


def laplace_inverse_hessian(spec: ModelSpec, unconstrained: dict, eig_floor: float = 1e-8) -> np.ndarray:
    """Inverse Hessian of the potential energy (numpyro's, with the Jacobian of the transforms) at
    `unconstrained`, flat in ravel_pytree order; eigenvalues floored at eig_floor * max (a positive
    definite matrix even at a saddle or a flat direction)."""
    from numpyro.infer.util import potential_energy

    x0, unravel = ravel_pytree({k: jnp.asarray(v) for k, v in unconstrained.items()})
    kw = spec.observed
    h = jax.jit(jax.hessian(lambda x: potential_energy(spec.model, (), kw, unravel(x))))(x0)
    return np.asarray(floored_inverse(h, eig_floor))


def floored_inverse(h, eig_floor: float = 1e-8):
    """Inverse of the symmetrized Hessian h (d, d) with |eigenvalues| floored at eig_floor * max: positive
    definite even at a saddle or a flat direction; the identity where h is not finite. Traceable (SBC vmaps it)."""
    h = 0.5 * (h + h.T)
    finite = jnp.all(jnp.isfinite(h))
    ev, vec = jnp.linalg.eigh(jnp.where(finite, h, jnp.eye(h.shape[0])))
    ev = jnp.abs(ev)
    ev = jnp.maximum(ev, eig_floor * jnp.maximum(jnp.max(ev), 1e-300))
    return jnp.where(finite, (vec / ev) @ vec.T, jnp.eye(h.shape[0]))


def _optimize(spec: ModelSpec, unravel, num_steps: int, lbfgs_steps: int, learning_rate: float):
    """Compiled, vmapped (over restarts) Adam then L-BFGS on the flat unconstrained vector."""
    loss_u = _objective(spec)
    return jax.jit(jax.vmap(map_optimizer(lambda x: loss_u(unravel(x)), num_steps, lbfgs_steps, learning_rate)))


def map_optimizer(loss_flat, num_steps: int, lbfgs_steps: int = 0, learning_rate: float = 0.1):
    """The MAP search of one restart, as a traceable function x0 (d,) -> (best x (d,), best loss ()):
    Adam with a cosine-decayed learning rate, then `lbfgs_steps` of optax L-BFGS. loss_flat: the negative log
    density of a flat unconstrained vector (non-finite values count as +inf, so a failed solve is never the
    best point). fit_map vmaps it over restarts; benchmarks/sbc.py vmaps it over simulated datasets too."""

    def loss(x):
        v = loss_flat(x)
        return jnp.where(jnp.isfinite(v), v, jnp.inf)

    adam = optax.apply_if_finite(
        optax.adam(optax.cosine_decay_schedule(learning_rate, max(num_steps, 1), alpha=1e-2)), 1_000_000)
    lbfgs = optax.lbfgs(linesearch=optax.scale_by_backtracking_linesearch(max_backtracking_steps=20, store_grad=True))
    vg = optax.value_and_grad_from_state(loss)

    def one(x0):
        def adam_step(carry, _):
            x, st, bx, bl = carry
            v, g = jax.value_and_grad(loss)(x)
            better = v < bl
            bx, bl = jnp.where(better, x, bx), jnp.where(better, v, bl)
            g = jnp.where(jnp.isfinite(g), g, 0.0)
            upd, st = adam.update(g, st, x)
            return (optax.apply_updates(x, upd), st, bx, bl), None

        init = (x0, adam.init(x0), x0, loss(x0))
        (x, _, bx, bl), _ = jax.lax.scan(adam_step, init, None, length=num_steps)
        v = loss(x)
        bx, bl = jnp.where(v < bl, x, bx), jnp.minimum(v, bl)

        def lbfgs_step(carry, _):
            x, st, bx, bl = carry
            v, g = vg(x, state=st)
            upd, st2 = lbfgs.update(g, st, x, value=v, grad=g, value_fn=loss)
            x2 = optax.apply_updates(x, upd)
            good = jnp.all(jnp.isfinite(x2))
            x2 = jnp.where(good, x2, x)
            better = v < bl
            return (x2, st2, jnp.where(better, x, bx), jnp.where(better, v, bl)), None

        if lbfgs_steps > 0:
            (x, _, bx, bl), _ = jax.lax.scan(lbfgs_step, (bx, lbfgs.init(bx), bx, bl), None, length=lbfgs_steps)
            v = loss(x)
            bx, bl = jnp.where(v < bl, x, bx), jnp.minimum(v, bl)
        return bx, bl

    return one


__all__ = [
    "MAPResult", "fit_map", "floored_inverse", "laplace_inverse_hessian", "map_optimizer", "paper_start"
]
