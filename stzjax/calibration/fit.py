"""Gradient fit: the maximum a posteriori point, from a global search over the prior to a Newton-converged mode.

The optimizer works in numpyro's unconstrained space (bounded priors become logits, positive
ones logs), but the objective is the log posterior density in the model's own parameterization
(no Jacobian): a genuine MAP. Many prior draws of the log density pick the restarts (a global stage), which Adam
moves into their basins and Newton's method takes to the mode, with a stated convergence criterion (the Newton
decrement, in nats), all vmapped in one compiled run. The best restart is the MAP, reported with the number of
restarts that reached it, and used as the start of NUTS.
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
import numpyro
from numpyro.distributions.transforms import biject_to
from numpyro.infer.util import constrain_fn, log_density, unconstrain_fn

from ..params import RECON_ALPHA_EXPONENT, reconstructed_alpha
from .adapter import stz_params_from
from .config import MapConfig
from .model import qinv0_coordinate, qinv0_scale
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
    #: the Laplace approximation, computed on first use (laplace())
    laplace_cache: "Laplace | None" = None
    #: Newton decrement (nats) at every restart's result; at_mode: below DECREMENT_TOL at a positive-definite Hessian
    decrement: np.ndarray | None = None
    at_mode: np.ndarray | None = None
    n_global: int = 0
    #: Hessian of numpyro's potential energy (with the transforms' Jacobian) at the MAP, flat (d, d): the Laplace metric
    potential_hessian: np.ndarray | None = None

    def inverse_mass_matrix(self):
        """Laplace approximation of the posterior covariance in the unconstrained space, flattened in
        ravel_pytree order of `unconstrained` (sorted site names, numpyro's order): the initial dense
        inverse mass matrix of NUTS, so that warmup starts from a well-scaled metric."""
        return self.laplace().covariance

    def laplace(self) -> "Laplace":
        """The Laplace approximation at the MAP (cached): covariance, whitening factor and what was repaired."""
        if self.laplace_cache is None:
            h = self.potential_hessian
            if h is None:
                h = potential_hessian(self.spec, self.unconstrained)
            self.laplace_cache = laplace_of(h)
        return self.laplace_cache

    def stz_params(self):
        return stz_params_from(self.values)

    @property
    def n_converged(self) -> int:
        """Restarts that reached the best mode (within SAME_MODE_NATS of its log density)."""
        return int(np.sum(self.restart_log_density > self.log_density - SAME_MODE_NATS))

    @property
    def best_at_mode(self) -> bool:
        """The best restart passed the Newton convergence test (decrement below DECREMENT_TOL, Hessian positive
        definite)."""
        if self.at_mode is None:
            return False
        return bool(self.at_mode[int(np.argmax(self.restart_log_density))])

    def other_modes(self) -> np.ndarray:
        """Log densities below the best (nats, ascending gap) of the restarts that ended elsewhere, one per distinct
        end point (ends within SAME_MODE_NATS of each other count once)."""
        gaps = np.sort(self.log_density - self.restart_log_density[np.isfinite(self.restart_log_density)])
        out = []
        for g in gaps[gaps >= SAME_MODE_NATS]:
            if not out or g - out[-1] >= SAME_MODE_NATS:
                out.append(g)
        return np.asarray(out)

    def table(self) -> str:
        gaps = self.other_modes()
        n_fail = int(np.sum(~np.isfinite(self.restart_log_density)))
        others = "" if not len(gaps) else (f"; the others end {gaps[0]:.3g} to {gaps[-1]:.3g} nats lower "
                                           f"({len(gaps)} distinct)")
        if n_fail:
            others += f"; {n_fail} never reached a finite log density"
        dec = "" if self.decrement is None else (
            f"; Newton decrement {float(self.decrement[int(np.argmax(self.restart_log_density))]):.1e} nats "
            f"({'converged' if self.best_at_mode else 'NOT converged'})")
        lines = [f"MAP ({self.spec.forward.label} model, alpha law {self.spec.alpha_law}): log density "
                 f"{self.log_density:.3f}{dec}; {self.n_converged}/{self.n_restarts} restarts reached it "
                 f"(within {SAME_MODE_NATS} nat){others}; restarts from the best {self.n_restarts} of "
                 f"{max(self.n_global, self.n_restarts)} prior draws; {self.wall_s:.1f} s"]
        for k in GLOBAL_SITES:
            lines.append(f"  {k:>12s} = {float(self.values[k]):.6g}")
        for k in ("sigma_soft", "sigma_comp", "log10_alpha_ref", "alpha_n", "log10_tau_chi", "log10_rate_spread", "sigma_series",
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
        d["alpha_lag_ref"] = spec.data.omega_law_ref / float(reconstructed_alpha(spec.data.p_ref))
        d["alpha_n"] = RECON_ALPHA_EXPONENT
        law = (np.log10(spec.data.omega_law_ref / d["alpha_lag_ref"])
               - RECON_ALPHA_EXPONENT * np.log10(spec.data.pressures / spec.data.p_ref))
        d["alpha_scatter_z"] = (la - law) / spec.priors.alpha_scatter
    if spec.fit_sigma_soft:
        d["sigma_soft"] = 0.5 * spec.priors.sigma_soft_scale
    if spec.fit_sigma_comp:
        d["sigma_comp"] = 0.5 * spec.priors.sigma_comp_scale
    if spec.data.has_chi_law:
        d["log10_tau_chi"] = spec.priors.log10_tau_chi_loc
        if spec.rate_spread:  # one decade: a spread neither at the prior's edge nor as wide as it
            d["log10_rate_spread"] = 1.0
    if spec.fit_sigma_series:
        d["sigma_series"] = 0.5 * spec.priors.sigma_series_scale
    data = spec.data
    if data.n_diss:
        # the baseline from the data: half the smallest measured Q^-1 of each condition (a user's first guess)
        cidx, y = data.family_cond_idx("diss"), data.y_diss
        d["log10_Qinv0"] = np.log10(np.array([0.5 * y[cidx == r].min() for r in data.diss_rows]))
        d["qinv0_coordinate"] = np.asarray(qinv0_coordinate(d["log10_Qinv0"], qinv0_scale(spec.priors, data)))
    if spec.fit_sigma_diss:
        d["sigma_diss"] = 0.5 * spec.priors.sigma_diss_scale
    if data.f_hat_scale_sd > 0:
        d["log10_f_hat_scale"] = 0.0
    return d


def energies(spec: ModelSpec, observed: dict | None = None):
    """u (unconstrained site dict) -> (2,) [negative log density in the model's parameterization (the MAP's
    objective), log |Jacobian| of the transforms to the constrained values]; numpyro's potential energy is the
    first minus the second. One trace of the model gives both, so one Hessian gives the MAP's (Newton) and the
    potential's (the Laplace metric of NUTS). observed: the model's data keywords (default spec.observed; the SBC
    passes simulated ones)."""
    kw = spec.observed if observed is None else observed

    def both(u):
        log_det = []

        def to_constrained(site):
            if site["type"] != "sample" or site["name"] not in u:
                return None
            t = biject_to(site["fn"].support)
            value = t(u[site["name"]])
            log_det.append(jnp.sum(t.log_abs_det_jacobian(u[site["name"]], value)))
            return value

        log_joint, _ = log_density(numpyro.handlers.substitute(spec.model, substitute_fn=to_constrained), (), kw, {})
        return jnp.stack([-log_joint, sum(log_det, jnp.zeros(()))])

    return both


def _objective(spec: ModelSpec):
    """u -> the negative log density (the MAP's objective)."""
    both = energies(spec)
    return lambda u: both(u)[0]


#: Newton stage: converged when the Newton decrement (the quadratic model's predicted rise of the log density to
#: the mode, in nats) is below this; well under the 0.1 nat at which two restarts count as the same mode.
DECREMENT_TOL = MapConfig.decrement_tol
#: Adam steps before Newton when MapConfig.num_steps is None.
ADAM_STEPS = 300
#: Two restarts reached the same mode when their log densities differ by less than this (nats).
SAME_MODE_NATS = 0.1


def fit_map(
    spec: ModelSpec,
    config: MapConfig | None = None,
    *,
    seed: int = 0,
    starts: list[dict] | None = None,
    start: dict | None = None,
    **options,
) -> MAPResult:
    """MAP in three stages, each vmapped over restarts in one compiled run:

    1. global: `n_global` prior draws of the log density (cheap: no gradient); the `n_restarts` best are kept
       (user `starts` first, then the best draws);
    2. Adam, `num_steps` (cosine-decayed learning rate): moves each start into its basin;
    3. Newton with a line search (|eigenvalues| of the Hessian floored: a descent direction even where the
       Hessian is indefinite), until the Newton decrement g^T H^-1 g / 2 (the predicted distance to the mode, in
       nats) is below `decrement_tol`, the line search finds no decrease, or `newton_steps` iterations; where the
       best restart has not converged then, Newton goes on from it alone for up to `extra_newton_steps` iterations
       (the vmapped restarts all run as long as the slowest, so the slow tail is left to the one that matters).

    The best restart is the MAP; MAPResult reports how many restarts reached it (within SAME_MODE_NATS), the log
    densities of the others, and whether the best one converged. The paper's values are not a start unless asked
    (include_paper_start): they generated the shipped data, so a study that started there would start at the truth.

    spec: the problem (calibration.build_spec(dataset, cfg)).
    config: a MapConfig (default MapConfig()), passed whole; options: its fields applied on top (e.g.
    n_restarts=4), so `fit_map(spec, n_restarts=4)` and `fit_map(spec, MapConfig(n_restarts=4))` are the same.
    seed: the global stage's prior draws.
    starts / start: constrained site values (e.g. the closed-form MAP's `values`) used as the first restarts;
    n_global=0 with n_restarts=1 and a start polishes that start only (the MAP of direct ODE solves).
    """
    t0 = time.perf_counter()
    c = (config or MapConfig()).replace(**options)  # names and ranges checked there
    n_restarts, n_global, newton_steps, extra_newton_steps = c.n_restarts, c.n_global, c.newton_steps, c.extra_newton_steps
    num_steps = ADAM_STEPS if c.num_steps is None else c.num_steps
    learning_rate, decrement_tol, lbfgs_steps, include_paper_start = (c.learning_rate, c.decrement_tol, c.lbfgs_steps,
                                                                      c.include_paper_start)
    given = list(starts or []) + ([start] if start is not None else []) + (
        [paper_start(spec)] if include_paper_start else [])
    # Prior draws and the (un)constraining transforms do not depend on the forward model: take them from the
    # closed form, so that an ODE model is not compiled three more times (simulation, unconstrain, constrain).
    aux = spec.closed()
    sites = latent_sites(aux)
    n_draw = max(n_global, n_restarts)
    pred = Predictive(aux.model, num_samples=n_draw, return_sites=sites)
    draws = jax.jit(lambda k: pred(k, **{k2: None for k2 in aux.observed}))(jax.random.PRNGKey(seed))
    draws = {k: np.array(v) for k, v in draws.items()}
    for k, v in spec.start_values().items():  # sites every restart starts at (ModelSpec.start_values)
        draws[k][len(given):] = v
    for i, g in enumerate(given[:n_draw]):
        for k, v in g.items():
            if k in draws:
                draws[k][i] = v
    kw = spec.observed
    u0 = jax.jit(jax.vmap(lambda p: unconstrain_fn(aux.model, (), kw, p)))(
        {k: jnp.asarray(v) for k, v in draws.items()})
    _, unravel = ravel_pytree(jax.tree_util.tree_map(lambda x: x[0], u0))
    x_all = jax.vmap(lambda u: ravel_pytree(u)[0])(u0)
    n_given = min(len(given), n_restarts)
    if n_global > 0 and n_restarts > n_given:
        loss = np.array(_global_losses(spec, unravel)(x_all))
        loss[:n_given] = np.inf  # the given starts are kept anyway
        order = np.argsort(loss, kind="stable")
        keep = np.concatenate([np.arange(n_given), order[: n_restarts - n_given]])
    else:
        keep = np.arange(n_restarts)
    x0 = x_all[keep]

    result = _optimize(spec, unravel, num_steps, lbfgs_steps, learning_rate, newton_steps, decrement_tol)(x0)
    xs, losses, decrement, mode, h_potential = (np.asarray(r) for r in jax.device_get(result))
    losses = np.where(np.isfinite(losses), losses, np.inf)
    best = int(np.argmin(losses))
    if newton_steps > 0 and extra_newton_steps > 0 and not mode[best] and np.isfinite(losses[best]):
        more = jax.jit(newton_polish(lambda x: energies(spec)(unravel(x)), extra_newton_steps, decrement_tol))
        r = [np.array(v) for v in jax.device_get(more(jnp.asarray(xs[best]), jnp.asarray(losses[best])))]
        if r[1] <= losses[best]:
            xs, losses, decrement, mode, h_potential = (np.array(a) for a in (xs, losses, decrement, mode, h_potential))
            xs[best], losses[best], decrement[best], mode[best], h_potential[best] = r
    u_best = jax.tree_util.tree_map(np.asarray, unravel(jnp.asarray(xs[best])))
    # Deterministic sites (log10_alpha of the free law) from the closed-form twin; its n_failed is not the
    # ODE model's, so it is dropped there.
    values = jax.jit(lambda u: constrain_fn(aux.model, (), kw, u, return_deterministic=True))(u_best)
    values = {k: np.asarray(v) for k, v in values.items() if aux is spec or k != "n_failed"}
    return MAPResult(spec=spec, values=values, unconstrained=u_best, log_density=float(-losses[best]),
                     restart_log_density=-losses, n_restarts=n_restarts, wall_s=time.perf_counter() - t0,
                     decrement=decrement, at_mode=mode.astype(bool), n_global=n_global,
                     potential_hessian=h_potential[best])


def _global_losses(spec: ModelSpec, unravel, batch_size: int = 128):
    """Negative log density at every row of xs (n, d), +inf where not finite; batched (memory of the table)."""
    loss_u = _objective(spec)

    def one(x):
        v = loss_u(unravel(x))
        return jnp.where(jnp.isfinite(v), v, jnp.inf)

    return jax.jit(lambda xs: jax.lax.map(one, xs, batch_size=batch_size))


#: Laplace covariance: |eigenvalues| of the potential's Hessian floored at this times the largest ...
EIG_FLOOR = 1e-12
#: ... and at this curvature (an sd of 10 in the unconstrained space, wider than every prior there: a direction this
#: flat is one the data and the prior leave open, e.g. a bounded parameter at its bound, or alpha >> w).
CURVATURE_FLOOR = 1e-2


@dataclass(frozen=True)
class Laplace:
    """Gaussian approximation of the posterior in the unconstrained space (flat, ravel_pytree order).

    covariance (d, d): the repaired inverse Hessian; whitening (d, d): W with W W^T = covariance (x = x_map + W z
    makes the approximation a standard normal in z); n_negative, n_floored: eigenvalues of the Hessian that were
    negative (a saddle, not a mode) or below EIG_FLOOR * max (a flat direction) and were repaired (|.|, floored);
    finite: the Hessian was finite (else covariance is the identity); eig_range: (smallest, largest) eigenvalue of the
    covariance."""

    covariance: np.ndarray
    whitening: np.ndarray
    n_negative: int
    n_floored: int
    finite: bool
    #: (d,) the whitened coordinates (columns of whitening) whose eigenvalue was floored
    floored: np.ndarray | None = None

    @property
    def repaired(self) -> bool:
        return bool(self.n_negative or self.n_floored or not self.finite)

    @property
    def eig_range(self) -> tuple[float, float]:
        ev = np.linalg.eigvalsh(self.covariance)
        return float(ev[0]), float(ev[-1])

    def describe(self) -> str:
        lo, hi = self.eig_range
        rep = ("Hessian not finite: identity metric" if not self.finite else
               f"repaired: {self.n_negative} negative and {self.n_floored} flat eigenvalue(s) of the Hessian"
               if self.repaired else "positive definite, not repaired")
        return f"Laplace covariance at the MAP: eigenvalues {lo:.2e} .. {hi:.2e} (unconstrained space); {rep}"


def potential_hessian(spec: ModelSpec, unconstrained: dict) -> np.ndarray:
    """Hessian (d, d) of numpyro's potential energy at `unconstrained`, flat in ravel_pytree order."""
    x0, unravel = ravel_pytree({k: jnp.asarray(v) for k, v in unconstrained.items()})
    both = energies(spec)
    h = jax.jit(jax.hessian(lambda x: both(unravel(x))))(x0)
    return np.asarray(h[0] - h[1])


def laplace_of(h, eig_floor: float = EIG_FLOOR) -> Laplace:
    """The Laplace approximation from the potential's Hessian h (d, d), repaired where it is not positive definite."""
    w, n_neg, n_flat, finite, flat = (np.asarray(v) for v in jax.device_get(whitening_of(jnp.asarray(h, float),
                                                                                           eig_floor)))
    return Laplace(w @ w.T, w, int(n_neg), int(n_flat), bool(finite), flat.astype(bool))


def whitening_of(h, eig_floor: float = EIG_FLOOR):
    """Traceable core of laplace_of: (W (d, d) with W W^T the repaired inverse of h, number of negative eigenvalues,
    number of flat ones (below EIG_FLOOR of the largest or CURVATURE_FLOOR), h finite, (d,) which columns of W were
    floored); the identity where h is not finite."""
    h = 0.5 * (h + h.T)
    finite = jnp.all(jnp.isfinite(h))
    ev, vec = jnp.linalg.eigh(jnp.where(finite, h, jnp.eye(h.shape[0])))
    floor = jnp.maximum(eig_floor * jnp.max(jnp.abs(ev)), CURVATURE_FLOOR)
    a = jnp.maximum(jnp.abs(ev), floor)
    flat = finite & (jnp.abs(ev) < floor)
    n_neg = jnp.where(finite, jnp.sum(ev < 0), 0)
    return vec / jnp.sqrt(a), n_neg, jnp.sum(flat), finite, flat


def _optimize(spec: ModelSpec, unravel, num_steps: int, lbfgs_steps: int, learning_rate: float, newton_steps: int,
              decrement_tol: float):
    """Compiled, vmapped (over restarts) Adam, L-BFGS and Newton on the flat unconstrained vector."""
    both = energies(spec)
    return jax.jit(jax.vmap(map_optimizer(lambda x: both(unravel(x)), num_steps, lbfgs_steps, learning_rate,
                                          newton_steps, decrement_tol)))


def map_optimizer(energy_flat, num_steps: int, lbfgs_steps: int = 0, learning_rate: float = 0.1,
                  newton_steps: int = 0, decrement_tol: float = DECREMENT_TOL):
    """The MAP search of one restart, as a traceable function x0 (d,) -> (best x (d,), best loss (), Newton decrement
    (), at_mode (), Hessian of the potential energy at x (d, d)): Adam with a cosine-decayed learning rate, then
    `lbfgs_steps` of optax L-BFGS, then `newton_steps` of newton_polish. energy_flat: a flat unconstrained vector ->
    (2,) [negative log density, log |Jacobian|] (`energies`; a non-finite loss counts as +inf, so a failed solve is
    never the best point). decrement: the Newton decrement at the result (inf without a Newton stage); at_mode: the
    decrement is below decrement_tol and the Hessian positive definite there. fit_map vmaps it over restarts;
    benchmarks/sbc.py vmaps it over simulated datasets too."""

    def loss(x):
        v = energy_flat(x)[0]
        return jnp.where(jnp.isfinite(v), v, jnp.inf)

    adam = optax.apply_if_finite(
        optax.adam(optax.cosine_decay_schedule(learning_rate, max(num_steps, 1), alpha=1e-2)), 1_000_000)
    lbfgs = optax.lbfgs(linesearch=optax.scale_by_backtracking_linesearch(max_backtracking_steps=20, store_grad=True))
    vg = optax.value_and_grad_from_state(loss)
    polish = newton_polish(energy_flat, newton_steps, decrement_tol)

    def one(x0):
        def adam_step(carry, _):
            x, st, bx, bl = carry
            v, g = jax.value_and_grad(loss)(x)
            better = v < bl
            bx, bl = jnp.where(better, x, bx), jnp.where(better, v, bl)
            g = jnp.where(jnp.isfinite(g), g, 0.0)
            upd, st = adam.update(g, st, x)
            return (optax.apply_updates(x, upd), st, bx, bl), None

        bx, bl = x0, loss(x0)
        if num_steps > 0:
            init = (x0, adam.init(x0), x0, bl)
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
        return polish(bx, bl)

    return one


#: Step lengths the Newton line search tries at once (vmapped): 1, 1/2, ..., 2^-(N-1).
NEWTON_LINE_SEARCH = 16


#: Step of the central differences of the gradient that give the Hessian (unconstrained coordinates, whose posterior
#: sds are >~ 1e-5 on informative data): truncation error ~ (h / sd)^2, rounding ~ 1e-16 |g| / h, both far below
#: what Newton's direction or a Laplace metric needs.
HESSIAN_STEP = 1e-5


def derivatives(energy_flat, x, h: float = HESSIAN_STEP):
    """(gradient (2, d), Hessian (2, d, d)) of energy_flat (d,) -> (2,) at x: the exact reverse-mode gradient, and
    the Hessian by central differences of it (the gradient program vmapped over x +- h e_i). Why not jax.hessian:
    forward-over-reverse through the numpyro model costs ~15 s more compilation per dataset (measured on the shipped
    closed-form calibration), a fixed cost every new dataset pays, where the differences reuse the gradient."""
    d = x.shape[0]
    steps = jnp.concatenate([jnp.eye(d), -jnp.eye(d)]) * h
    jac = jax.jacrev(energy_flat)
    gs = jax.vmap(jac)(jnp.concatenate([x[None, :], x[None, :] + steps]))  # (1 + 2d, 2, d)
    hs = jnp.transpose(gs[1:d + 1] - gs[d + 1:], (1, 2, 0)) / (2.0 * h)  # (2, d, d): hs[k, j, i] = d g_kj / d x_i
    return gs[0], 0.5 * (hs + jnp.transpose(hs, (0, 2, 1)))


def newton_polish(energy_flat, max_iter: int, decrement_tol: float = DECREMENT_TOL):
    """Newton's method on the loss energy_flat(x)[0] with a parallel line search, as a traceable (x0, f0) -> (x, f,
    decrement, at_mode, Hessian of the potential energy_flat[0] - energy_flat[1] at x).

    The direction is -V |Lambda|^-1 V^T g (|eigenvalues| floored at 1e-12 of the largest): a descent direction where
    the Hessian is indefinite, exactly Newton's near a mode, so the posterior's conditioning (Laplace variances
    spanning 1e-9 .. 1e-2 on real data) costs no iterations. Stops when the decrement g^T H^-1 g / 2 is below
    decrement_tol, when no step length lowers the loss, or after max_iter steps; the decrement and the Hessian's
    definiteness are those of the returned point. The Hessian is evaluated at one place in the program (the loop's
    body, whose first pass only evaluates it at x0): each copy of a model's Hessian costs seconds of compilation."""
    ts = 2.0 ** -jnp.arange(NEWTON_LINE_SEARCH, dtype=float)

    def loss(x):
        v = energy_flat(x)[0]
        return jnp.where(jnp.isfinite(v), v, jnp.inf)

    def direction(x):
        gs, hs = derivatives(energy_flat, x)
        g, h = gs[0], 0.5 * (hs[0] + hs[0].T)
        ok = jnp.all(jnp.isfinite(g)) & jnp.all(jnp.isfinite(h))
        ev, vec = jnp.linalg.eigh(jnp.where(ok, h, jnp.eye(x.shape[0])))
        a = jnp.abs(ev)
        a = jnp.maximum(a, 1e-12 * jnp.max(a) + 1e-300)
        gv = vec.T @ jnp.where(ok, g, 0.0)
        dec = jnp.where(ok, 0.5 * jnp.sum(gv**2 / a), jnp.inf)
        hp = hs[0] - hs[1]
        return -(vec @ (gv / a)), dec, ok & (jnp.min(ev) > 0), 0.5 * (hp + hp.T)

    def cond(c):
        x, f, step, dec, pos, hp, it, stalled = c
        return (it == 0) | ((it <= max_iter) & (dec > decrement_tol) & ~stalled)

    def body(c):
        x, f, step, dec, pos, hp, it, stalled = c
        cand = x[None, :] + ts[:, None] * step[None, :]
        fc = jax.vmap(loss)(cand)
        k = jnp.argmin(fc)
        better = (fc[k] < f) & (it > 0)  # the first pass only evaluates the direction at x0
        x, f = jnp.where(better, cand[k], x), jnp.where(better, fc[k], f)
        step, dec, pos, hp = direction(x)
        return x, f, step, dec, pos, hp, it + 1, (it > 0) & ~better

    def run(x0, f0):
        d = x0.shape[0]
        init = (x0, f0, jnp.zeros(d), jnp.inf, jnp.asarray(False), jnp.zeros((d, d)), 0, jnp.asarray(False))
        x, f, _, dec, pos, hp, _, _ = jax.lax.while_loop(cond, body, init)
        return x, f, dec, (dec < decrement_tol) & pos & jnp.isfinite(f), hp

    return run


__all__ = [
    "Laplace", "MAPResult", "energies", "fit_map", "laplace_of", "map_optimizer", "paper_start", "whitening_of",
]
