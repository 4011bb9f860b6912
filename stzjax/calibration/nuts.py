"""NUTS over the calibration model, started from the Laplace approximation at the MAP, in whitened coordinates.

Whitening. NUTS samples z with x = x_map + W z (x: numpyro's flat unconstrained vector, W W^T the Laplace
covariance at the MAP, calibration.fit.Laplace), so the posterior it sees is near a standard normal: on data with
many points the unconstrained posterior sds span ~1e-5 .. 1 and its correlations (chi0, chi1, log10 p0, alpha trade
off through exp(-1/chi) and tanh) are strong. The dense mass matrix is still adapted, with numpyro's regularization
(shrinkage towards 1e-3 I), which is harmless in whitened units. Root cause of the frozen chains seen before (step
size 2.2e-308, tree depth 1, every draw divergent): in the raw unconstrained space that shrinkage had been turned off
(it inflated the tightest variances a hundredfold), and with d >= 25 parameters (a dataset with dissipation: a
baseline per condition) the first slow warm-up window's 25 draws give a sample covariance of rank < d: a singular
mass matrix, after which every trajectory diverges and dual averaging drives the step size to the smallest double.

Starts. Every chain starts at a draw from N(x_map, start_scale^2 Sigma) (z ~ N(0, start_scale^2 I)), redrawn closer
to the MAP where the potential or its gradient is not finite there; the redraws are reported.

Health and retries. After the run each chain's step size, divergent share and share of depth-1 trees are read
(`chain_health`); a chain is frozen when its step size is below FROZEN_STEP_RATIO times the median of the others',
or more than half its draws are divergent or of tree depth 1. Frozen chains are rerun from new starts with a longer
warm-up, at most max_retries times; a chain still frozen then is dropped (never pooled) and the result says so.
Where more than DIVERGENT_SHARE of the pooled draws diverged (typically at a sharp feature of the posterior, such as
the data's lower wall on alpha where alpha >> w and the data bound alpha from below only), every chain is run once
more with target_accept_prob REMEDY_TARGET_ACCEPT (smaller steps): continued from its last draw, with the first
run's pooled draw covariance as a fixed mass matrix and only the step size adapted again (a warm-up of
REMEDY_WARMUP_SHARE of num_warmup, at least REMEDY_MIN_WARMUP), then num_samples new draws. The chains are already
in the typical set and the metric is known, so the full warm-up of a fresh run is not needed; the new draws replace
the first run's (they are not pooled with them; where every chain of the first run froze, a fresh run) unless they
are worse (more chains dropped, or a larger share of divergent draws). Where the remedy may run, the first run draws
PROBE_SHARE of num_samples first and stops there when its divergent draws already exceed DIVERGENT_SHARE of the
whole run's (and no chain is frozen): the remedy would run whatever the rest of the run gave, so the rest is not
drawn; otherwise its chains are continued to num_samples draws (a continuation from their states, as below), and a
first run kept against the remedy's is continued likewise. Where the pooled chains then mix but their bulk or tail
ESS (over the summary's parameters) is below NutsConfig.ess_target, every chain is continued from its last state
with its adapted step size and mass matrix (no new warm-up) for as many more draws as the shortfall suggests, at
most num_samples at a time and max_extensions times; likewise (num_samples more draws) where the ESS passes but the
largest R-hat exceeds RHAT_MAX (chains that agree slowly); the notes say so. Not where the chains sit in separate
modes (more draws would not join them), every chain is frozen, or the whole budget could not reach the target at the
chains' present rate (short chains asked for on purpose).

Chains are vectorized on one device; pmap ("parallel") when there are >= num_chains devices
(not with direct element solves: pmap is known to fail with implicit diffrax solvers). On a CPU, XLA makes one
device unless asked for more: `request_host_devices`, called by the CLI, inference/calibrate.py and the tests
before jax starts, asks for one per chain. Parallel and vectorized chains are the same algorithm on the same keys;
their draws differ by rounding amplified along the trajectories, and their posteriors agree within Monte Carlo error
(tests/test_nuts.py).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree
from numpyro.infer import MCMC, NUTS, init_to_median, init_to_value
from numpyro.infer.util import constrain_fn

from .config import NutsConfig
from .diagnostics import RHAT_MAX
from .fit import energies
from .spec import ModelSpec, sampled_names

EXTRA_FIELDS = ("diverging", "energy", "num_steps", "accept_prob", "potential_energy", "adapt_state.step_size")


@dataclass
class NutsResult:
    """samples: site -> (chains, draws, ...) numpy; extra: NUTS fields -> (chains, draws)."""

    mcmc: MCMC
    samples: dict
    extra: dict
    wall_s: float
    chain_method: str
    #: what the run repaired or retried, in words (the report lists them); empty when nothing was needed
    notes: list = field(default_factory=list)
    #: chain_health of the chains that were pooled, and the indices (of the first run) of chains dropped as frozen
    health: list = field(default_factory=list)
    dropped: list = field(default_factory=list)
    n_retries: int = 0
    #: how many times every chain was continued for more draws because the ESS was below NutsConfig.ess_target
    n_extensions: int = 0

    @property
    def n_divergent(self) -> int:
        return int(np.sum(self.extra["diverging"]))

    @property
    def n_failed_draws(self) -> int:
        """Draws at which some point's solve failed (always 0 for accepted draws, by construction)."""
        return int(np.sum(self.samples.get("n_failed", np.zeros(1)) > 0))


#: XLA's flag for the number of CPU devices (read once, when jax starts its backends).
HOST_DEVICE_FLAG = "--xla_force_host_platform_device_count"


def request_host_devices(n: int) -> bool:
    """Ask XLA for n CPU devices (so that n chains can run in parallel), by XLA_FLAGS. Takes effect only before
    jax has started its backends, and never overrides a device count already in XLA_FLAGS; returns whether the
    request was made. The devices share the machine's cores: on one device nothing changes but the count."""
    from jax._src import xla_bridge  # no public way to ask whether the backends have started

    flags = os.environ.get("XLA_FLAGS", "")
    if n < 2 or HOST_DEVICE_FLAG in flags or xla_bridge.backends_are_initialized():
        return False
    os.environ["XLA_FLAGS"] = f"{flags} {HOST_DEVICE_FLAG}={int(n)}".strip()
    return True


def choose_chain_method(num_chains: int, vectorizable: bool) -> str:
    """'parallel' (pmap) when there is a device per chain and the forward model is plain array code;
    'vectorized' otherwise (pmap fails on implicit diffrax solvers: closure conversion)."""
    if num_chains > 1 and jax.device_count() >= num_chains and vectorizable:
        return "parallel"
    return "vectorized"


#: More divergent draws than this share (the SBC's healthy rule) trigger the divergence remedy of run_nuts ...
DIVERGENT_SHARE = 1e-3
#: ... a rerun of every chain with this target acceptance probability, continued from its last draw with the first
#: run's covariance as its mass matrix after a step-size warm-up of this share of num_warmup (at least the minimum).
REMEDY_TARGET_ACCEPT = 0.99
REMEDY_WARMUP_SHARE = 0.25
REMEDY_MIN_WARMUP = 100
#: Where the remedy may run, the first run draws this share of num_samples (at least PROBE_MIN) and stops there when
#: its divergent draws already exceed DIVERGENT_SHARE of the whole run's (the remedy would run whatever the rest
#: gave); otherwise its chains are continued to num_samples draws.
PROBE_SHARE = 0.25
PROBE_MIN = 100

#: A chain is frozen when its step size is below this times the median of the other chains' step sizes ...
FROZEN_STEP_RATIO = 1e-6
#: ... or when more than this share of its draws diverged, or had a tree of depth 1 (a single leapfrog step).
FROZEN_SHARE = 0.5


def chain_health(extra: dict) -> list[dict]:
    """Per chain (extra: NUTS fields -> (chains, draws)): step size, divergent share, depth-1 share, and whether it is
    frozen (FROZEN_STEP_RATIO, FROZEN_SHARE) with the reason."""
    step = np.asarray(extra["adapt_state.step_size"])[:, -1]
    div = np.mean(np.asarray(extra["diverging"]), axis=1)
    depth1 = np.mean(np.asarray(extra["num_steps"]) <= 1, axis=1)
    out = []
    for c in range(step.shape[0]):
        others = np.delete(step, c)
        reasons = []
        if len(others) and step[c] < FROZEN_STEP_RATIO * np.median(others):
            reasons.append(f"step size {step[c]:.3g} < {FROZEN_STEP_RATIO:g} x the others' median "
                           f"{np.median(others):.3g}")
        if div[c] > FROZEN_SHARE:
            reasons.append(f"{div[c]:.0%} of its draws divergent")
        if depth1[c] > FROZEN_SHARE:
            reasons.append(f"{depth1[c]:.0%} of its trees of depth 1")
        if not np.isfinite(step[c]) or step[c] <= 0:
            reasons.append(f"step size {step[c]!r}")
        out.append({"step_size": float(step[c]), "divergent_share": float(div[c]), "depth1_share": float(depth1[c]),
                    "frozen": bool(reasons), "reason": "; ".join(reasons)})
    return out


def separate_modes(extra: dict, sd_factor: float = 3.0) -> list[dict]:
    """Groups of chains whose mean log density differ by more than sd_factor times the largest within-chain sd: chains
    that each mix but sit in different modes (retrying them would not help). One group: a single mode. Each group:
    its chains, mean log density, and weight = its share of the chains (a rough estimate: more chains refine it)."""
    lp = -np.asarray(extra["potential_energy"], float)
    means, sds = lp.mean(axis=1), lp.std(axis=1)
    tol = sd_factor * float(np.max(sds)) if np.all(np.isfinite(sds)) else np.inf
    order = np.argsort(-means)
    groups = [[int(order[0])]]
    for c in order[1:]:
        if means[groups[-1][-1]] - means[c] > tol:
            groups.append([])
        groups[-1].append(int(c))
    n = lp.shape[0]
    return [{"chains": g, "mean_log_density": float(np.mean(means[g])), "weight": len(g) / n} for g in groups]


def whitened_potential(spec: ModelSpec, init):
    """(potential z -> (), to_unconstrained z -> flat x, unravel) for NUTS in the Laplace-whitened coordinates of the
    MAPResult init: x = x_map + W z."""
    lap = init.laplace()
    x_map, unravel = ravel_pytree({k: jnp.asarray(v) for k, v in init.unconstrained.items()})
    w = jnp.asarray(lap.whitening)
    both = energies(spec)

    def to_flat(z):
        return x_map + w @ z

    # jitted once: each MCMC object of a run (first run, remedy, continuations, retries) traces its kernel again, and
    # with one jitted potential the model inside it is traced only once (its jaxpr cached by jax.jit)
    @jax.jit
    def potential(z):
        e = both(unravel(to_flat(z)))
        return e[0] - e[1]

    return potential, to_flat, unravel


def _starts(potential, key, num_chains: int, d: int, scale: float, notes: list, floored=None, max_tries: int = 8):
    """z (num_chains, d) ~ N(0, scale^2 I), 0 in the floored (flat) directions of the Laplace approximation (whose
    width there is a floor, not the posterior's), each redrawn with half the scale where the potential or its gradient
    is not finite (after max_tries: z = 0, the MAP)."""
    vg = jax.jit(jax.vmap(jax.value_and_grad(potential)))
    keep = jnp.ones(d) if floored is None else jnp.where(jnp.asarray(floored), 0.0, 1.0)
    z = scale * keep * jax.random.normal(key, (num_chains, d))
    bad = np.ones(num_chains, bool)
    tries = 0
    for tries in range(max_tries):
        v, g = vg(z)
        bad = ~np.asarray(jnp.isfinite(v) & jnp.all(jnp.isfinite(g), axis=1))
        if not bad.any():
            break
        key, k = jax.random.split(key)
        z = jnp.where(jnp.asarray(bad)[:, None], scale * 0.5 ** (tries + 1) * keep * jax.random.normal(k, z.shape), z)
    if bad.any():
        z = jnp.where(jnp.asarray(bad)[:, None], 0.0, z)
        notes.append(f"{int(bad.sum())} chain start(s) had no finite potential or gradient near the MAP: started at "
                     "the MAP itself")
    elif tries:
        notes.append(f"chain starts redrawn closer to the MAP {tries} time(s) (non-finite potential or gradient)")
    return z


def pooled_inverse_mass(z: np.ndarray, dense: bool) -> np.ndarray:
    """The inverse mass matrix (d, d), or its diagonal (d,), estimated from draws z (chains, draws, d) pooled over
    chains, shrunk towards 1e-3 I as numpyro's warm-up does (regularize_mass_matrix): never singular."""
    x = np.asarray(z, float).reshape(-1, z.shape[-1])
    n = x.shape[0]
    cov = np.atleast_2d(np.cov(x, rowvar=False))
    shrunk = (n / (n + 5.0)) * cov + 1e-3 * (5.0 / (n + 5.0)) * np.eye(cov.shape[0])
    return shrunk if dense else np.diag(shrunk).copy()


def _sample_with_retries(make_kernel, potential, key, num_chains, num_warmup, num_samples, d, start_scale, floored,
                         max_retries, retry_warmup_factor, chain_method, spec, progress_bar, notes, label,
                         z_first=None, stop_above=None):
    """One NUTS run in whitened coordinates (kernels from make_kernel()), its frozen chains rerun (new starts, longer
    warm-up) or dropped: (mcmc, z (chains, draws, d), extra, state, health, dropped chain indices, number of
    retries). z_first (num_chains, d): the chains' starts (default: draws around the MAP, _starts); retries always
    start from new draws. stop_above: a divergent-draw count; the run then draws PROBE_SHARE of num_samples first
    and stops there (z holds fewer than num_samples draws) where no chain is frozen and more draws than that diverged,
    and otherwise continues its chains to num_samples draws."""
    kernel = make_kernel()

    def sample(key, n_chains, warmup, scale, z0=None, stop_above=None):
        k_start, k_run = jax.random.split(key)
        if z0 is None:
            z0 = _starts(potential, k_start, n_chains, d, scale, notes, floored)
        method = chain_method or choose_chain_method(n_chains, spec.forward.vectorizable)
        probe = max(PROBE_MIN, round(PROBE_SHARE * num_samples))
        n_first = num_samples if stop_above is None else min(num_samples, probe)
        m = MCMC(kernel, num_warmup=warmup, num_samples=n_first, num_chains=n_chains, chain_method=method,
                 progress_bar=progress_bar)
        m.run(k_run, init_params=z0 if n_chains > 1 else z0[0], extra_fields=EXTRA_FIELDS)
        z, ex, st = _draws(m, n_chains)
        if n_first < num_samples:
            if int(np.sum(ex["diverging"])) > stop_above and not any(h["frozen"] for h in chain_health(ex)):
                return m, z, ex, st
            z_more, ex_more, st = _extend(make_kernel, st, z[:, -1], num_samples - n_first,
                                          jax.random.fold_in(k_run, 1), method)
            z = np.concatenate([z, z_more], axis=1)
            ex = {k: np.concatenate([ex[k], ex_more[k]], axis=1) for k in ex}
        return m, z, ex, st

    mcmc, z, extra, state = sample(key, num_chains, num_warmup, start_scale,
                                   None if z_first is None else jnp.asarray(z_first), stop_above)
    health = chain_health(extra)
    origin = list(range(num_chains))
    n_retries = 0
    for attempt in range(1, max_retries + 1):
        frozen = [c for c, h in enumerate(health) if h["frozen"]]
        if not frozen:
            break
        n_retries += 1
        warm = num_warmup * retry_warmup_factor**attempt
        notes.append(f"{label}retry {attempt}: chain(s) {[origin[c] for c in frozen]} frozen ("
                     + "; ".join(health[c]["reason"] for c in frozen) + f"), rerun from new starts with warm-up {warm}")
        _, z2, ex2, st2 = sample(jax.random.fold_in(key, attempt), len(frozen), warm, start_scale * 0.5**attempt)
        for j, c in enumerate(frozen):
            z[c] = z2[j]
            for k in extra:
                extra[k][c] = ex2[k][j]
        idx = np.asarray(frozen)
        # on host: with chain_method "parallel" the two states live on different device sets (4 and len(frozen))
        state = jax.tree_util.tree_map(lambda a, b: _with_rows(a, idx, b), state, st2)
        health = chain_health(extra)
    keep = [c for c, h in enumerate(health) if not h["frozen"]]
    dropped = [origin[c] for c, h in enumerate(health) if h["frozen"]]
    if dropped and keep:
        notes.append(f"{label}chain(s) {dropped} still frozen after {n_retries} retry(ies): dropped, not pooled ("
                     + "; ".join(health[c]["reason"] for c in range(len(health)) if health[c]["frozen"]) + ")")
        z = z[keep]
        extra = {k: v[keep] for k, v in extra.items()}
        health = [health[c] for c in keep]
        state = jax.tree_util.tree_map(lambda a: a[np.asarray(keep)], state)
    elif dropped:
        notes.append(f"{label}every chain is frozen after {n_retries} retry(ies) ("
                     + "; ".join(h["reason"] for h in health) + "): the posterior was not explored")
        dropped = []
    return mcmc, z, extra, state, health, dropped, n_retries


def _with_rows(a, rows, b) -> np.ndarray:
    """A copy of a (chains, ...) on host with the chains `rows` replaced by b (len(rows), ...)."""
    out = np.array(a)
    out[rows] = np.asarray(b)
    return out


def _draws(m: MCMC, n_chains: int):
    """(z (chains, draws, d), extra fields -> (chains, draws), last state with a leading chain axis) of a run."""
    z = np.array(m.get_samples(group_by_chain=True))
    ex = {k: np.array(v) for k, v in m.get_extra_fields(group_by_chain=True).items()}
    state = m.last_state if n_chains > 1 else jax.tree_util.tree_map(lambda a: a[None], m.last_state)
    return z, ex, state


def _extend(make_kernel, state, z_last, n_draws: int, key, chain_method):
    """Continue chains from their last states (step size and mass matrix as adapted, no new warm-up) for n_draws
    more draws: (z (chains, n_draws, d), extra, last state). A new kernel initialized with zero warm-up steps, because
    a kernel's warm-up length is fixed at its initialization (numpyro adapts while the state's counter is below it),
    and a retried chain's kernel had a longer warm-up than the chains that were not retried."""
    n_chains = z_last.shape[0]
    m = MCMC(make_kernel(), num_warmup=0, num_samples=n_draws, num_chains=n_chains, chain_method=chain_method,
             progress_bar=False)
    m.post_warmup_state = state if n_chains > 1 else jax.tree_util.tree_map(lambda a: a[0], state)
    # init_params only initializes the new kernel (numpyro then continues from post_warmup_state, not from them)
    m.run(key, init_params=jnp.asarray(z_last) if n_chains > 1 else jnp.asarray(z_last[0]), extra_fields=EXTRA_FIELDS)
    return _draws(m, n_chains)


def min_ess(samples: dict, names) -> tuple[float, float]:
    """(smallest bulk ESS, smallest tail ESS) over the sites `names` of samples (site -> (chains, draws, ...)),
    arviz's rank-normalized estimators, the ones the report checks."""
    import arviz as az

    ds = az.convert_to_dataset({k: samples[k] for k in names if k in samples})
    bulk = az.ess(ds, method="bulk").to_array().values
    tail = az.ess(ds, method="tail").to_array().values
    return float(np.nanmin(bulk)), float(np.nanmin(tail))


def max_rhat(samples: dict, names) -> float:
    """Largest rank-normalized split R-hat (arviz, the report's) over the sites `names` of samples."""
    import arviz as az

    ds = az.convert_to_dataset({k: samples[k] for k in names if k in samples})
    return float(np.nanmax(az.rhat(ds).to_array().values))


def run_nuts(
    spec: ModelSpec,
    config: NutsConfig | None = None,
    *,
    init=None,
    seed: int = 0,
    progress_bar: bool = False,
    **options,
) -> NutsResult:
    """NUTS on `spec.model`.

    init: a MAPResult (the default route): NUTS in the Laplace-whitened coordinates, chains started at draws from
    N(MAP, start_scale^2 Sigma), frozen chains rerun (max_retries, warm-up x retry_warmup_factor) or dropped (module
    docstring). A dict of unconstrained values or None: the plain model, every chain at init plus N(0, init_jitter^2)
    (numpyro's init_to_uniform for None), a dense metric from the MAPResult's Laplace covariance when laplace_mass;
    kept for comparison (the frozen chains of that route are what the whitened one fixes).
    divergence_remedy (whitened route): where more than DIVERGENT_SHARE of the draws diverged, every chain is run
    once more with target_accept_prob REMEDY_TARGET_ACCEPT (smaller steps), continued from its last draw with the
    first run's covariance as a fixed mass matrix after a step-size-only warm-up (module docstring); its draws
    replace the first run's unless it dropped more chains or diverged more often (then the first run is kept); the
    notes say which. Then, where the ESS is below ess_target, the chains are continued (at most max_extensions
    times; module docstring).
    config: a NutsConfig (default NutsConfig()), passed whole; options: its fields applied on top (e.g.
    num_samples=300). seed: the chains' starts and draws.
    samples: site -> (chains, draws, ...), numpy."""
    c = (config or NutsConfig()).replace(**options)  # names and ranges checked there
    num_warmup, num_samples, num_chains, chain_method = c.num_warmup, c.num_samples, c.num_chains, c.chain_method
    dense_mass, target_accept_prob, max_tree_depth = c.dense_mass, c.target_accept_prob, c.max_tree_depth
    forward_mode_differentiation, start_scale = c.forward_mode_differentiation, c.start_scale
    max_retries, retry_warmup_factor, divergence_remedy = c.max_retries, c.retry_warmup_factor, c.divergence_remedy
    init_jitter, laplace_mass, regularize_mass_matrix = c.init_jitter, c.laplace_mass, c.regularize_mass_matrix
    method = chain_method or choose_chain_method(num_chains, spec.forward.vectorizable)
    if method == "parallel" and num_chains > jax.device_count():
        raise ValueError(f"chain_method='parallel' needs a device per chain: {num_chains} chains, "
                         f"{jax.device_count()} device(s); on a CPU call request_host_devices({num_chains}) before "
                         f"jax starts (or set XLA_FLAGS={HOST_DEVICE_FLAG}={num_chains}), or use 'vectorized'")
    if not hasattr(init, "laplace"):
        return _run_plain(spec, init, num_warmup, num_samples, num_chains, seed, progress_bar, dense_mass,
                          target_accept_prob, max_tree_depth, forward_mode_differentiation, method, init_jitter,
                          laplace_mass, regularize_mass_matrix)
    t0 = time.perf_counter()
    notes = []
    lap = init.laplace()
    if lap.repaired:
        notes.append(lap.describe())
    potential, to_flat, unravel = whitened_potential(spec, init)
    d = lap.whitening.shape[0]
    key = jax.random.PRNGKey(seed)

    def make_kernel(target, inverse_mass_matrix=None):
        # a given mass matrix is kept (only the step size adapts): the divergence remedy's continued chains
        return NUTS(potential_fn=potential, dense_mass=dense_mass, target_accept_prob=target,
                    max_tree_depth=max_tree_depth, forward_mode_differentiation=forward_mode_differentiation,
                    inverse_mass_matrix=None if inverse_mass_matrix is None else jnp.asarray(inverse_mass_matrix),
                    adapt_mass_matrix=inverse_mass_matrix is None)

    def run(target, key, label, inverse_mass_matrix=None, warmup=num_warmup, z_first=None, stop_above=None):
        return _sample_with_retries(lambda: make_kernel(target, inverse_mass_matrix), potential, key, num_chains,
                                    warmup, num_samples, d, start_scale, lap.floored, max_retries,
                                    retry_warmup_factor, chain_method, spec, progress_bar, notes, label, z_first,
                                    stop_above)

    remedy = divergence_remedy and target_accept_prob < REMEDY_TARGET_ACCEPT
    mcmc, z, extra, state, health, dropped, n_retries = run(
        target_accept_prob, key, "", stop_above=DIVERGENT_SHARE * num_chains * num_samples if remedy else None)
    kernel_now = lambda: make_kernel(target_accept_prob)  # noqa: E731  (the kernel the chains' states belong to)
    share = float(np.mean(extra["diverging"]))
    first_draws = z.shape[1]
    if remedy and share > DIVERGENT_SHARE:
        # Stan's remedy for divergences at a sharp feature (e.g. the data's lower wall on alpha where alpha >> w):
        # smaller steps. The chains are continued from where they are with the metric they found (a fresh run would
        # spend a whole warm-up finding both again); the new draws replace the first run's unless they are worse.
        said = (f"{int(np.sum(extra['diverging']))} divergent draws ({share:.2%} > {DIVERGENT_SHARE:.1%})"
                + (f" in the first {first_draws} draws per chain, more than {DIVERGENT_SHARE:.1%} of the whole "
                   f"run's: the first run stopped there;" if first_draws < num_samples else ":")
                + f" every chain run again with target_accept_prob {REMEDY_TARGET_ACCEPT} (was {target_accept_prob}),")
        label = f"(target_accept_prob {REMEDY_TARGET_ACCEPT}) "
        if all(h["frozen"] for h in health):
            # nothing moved: no draws to take a metric from, so a fresh run (new starts, full warm-up)
            inv_mass = None
            notes.append(f"{said} from new starts with a full warm-up (every chain of the first run was frozen)")
            rerun = run(REMEDY_TARGET_ACCEPT, jax.random.fold_in(key, 1000), label)
        else:
            warmup2 = max(REMEDY_MIN_WARMUP, int(round(REMEDY_WARMUP_SHARE * num_warmup)))
            inv_mass = pooled_inverse_mass(z, dense_mass)
            z_first = np.asarray(z[:, -1])
            if z_first.shape[0] < num_chains:  # chains dropped as frozen: their places start afresh near the MAP
                fresh = _starts(potential, jax.random.fold_in(key, 999), num_chains - z_first.shape[0], d,
                                start_scale, notes, lap.floored)
                z_first = np.concatenate([z_first, np.asarray(fresh)])
            notes.append(f"{said} continued from its last draw with the first run's covariance as its mass matrix: "
                         f"{warmup2} warm-up draws adapting the step size only, then {num_samples} new draws")
            rerun = run(REMEDY_TARGET_ACCEPT, jax.random.fold_in(key, 1000), label, inv_mass, warmup2, z_first)
        mcmc2, z2, extra2, state2, health2, dropped2, r2 = rerun
        n1, n2 = int(np.sum(extra["diverging"])), int(np.sum(extra2["diverging"]))
        # smaller steps do not always help (a wall the chains reach more often with them): keep the better run, by
        # the share of divergent draws (the first run may have stopped early)
        if (len(dropped2), np.mean(extra2["diverging"])) <= (len(dropped), np.mean(extra["diverging"])):
            notes.append(f"after the rerun: {n2} divergent draws ({np.mean(extra2['diverging']):.2%}); the rerun is "
                         "kept")
            mcmc, z, extra, state, health, dropped = mcmc2, z2, extra2, state2, health2, dropped2
            kernel_now = lambda: make_kernel(REMEDY_TARGET_ACCEPT, inv_mass)  # noqa: E731
        else:
            notes.append(f"the rerun did not help ({n2} divergent draws, {len(dropped2)} chain(s) dropped, against "
                         f"{n1} and {len(dropped)}): the first run is kept"
                         + (f", continued to {num_samples} draws per chain" if first_draws < num_samples else ""))
            if first_draws < num_samples:
                z_more, ex_more, state = _extend(kernel_now, state, z[:, -1], num_samples - first_draws,
                                                 jax.random.fold_in(key, 1500), method)
                z = np.concatenate([z, z_more], axis=1)
                extra = {k: np.concatenate([extra[k], ex_more[k]], axis=1) for k in extra}
                health = chain_health(extra)
        n_retries += r2
    modes = separate_modes(extra) if len(health) > 1 else []
    if len(modes) > 1:
        notes.append(f"the chains sit in {len(modes)} separate modes (each chain mixes; not retried): "
                     + "; ".join(f"chains {m['chains']} at mean log density {m['mean_log_density']:.2f}, weight "
                                 f"{m['weight']:.2f}" for m in modes)
                     + " (weights: the share of chains, a rough estimate; more chains refine it)")
    samples = constrained_samples(spec, z, to_flat, unravel, extra["potential_energy"])
    names = sampled_names(spec)
    n_extensions = 0
    # Low ESS in chains that mix (one mode, more than one chain, not all frozen) is a matter of chain length: more
    # draws from where the chains are, with the adapted kernel, rather than a new run.
    while (n_extensions < c.max_extensions and len(modes) <= 1 and len(health) > 1
           and not all(h["frozen"] for h in health)):
        bulk, tail = min_ess(samples, names)
        rhat = max_rhat(samples, names)
        if min(bulk, tail) >= c.ess_target and rhat <= RHAT_MAX:
            break
        n_now, low = z.shape[1], max(min(bulk, tail), 1.0)
        # ESS grows about linearly with the draws: where even the whole budget left cannot reach the target (chains
        # asked short on purpose, or mixing far too slowly), continuing would only cost time
        budget = (c.max_extensions - n_extensions) * num_samples
        if low * (n_now + budget) / n_now < c.ess_target:
            notes.append(f"ESS bulk / tail {bulk:.0f} / {tail:.0f} < {c.ess_target}, and {budget} more draws per "
                         f"chain (max_extensions x num_samples) would reach about {low * (n_now + budget) / n_now:.0f}: "
                         "not continued (longer chains: num_samples)")
            break
        # 10 % more than the ESS shortfall asks for, at least 100 and at most num_samples at a time; an R-hat over
        # RHAT_MAX alone (chains that agree slowly) gets num_samples more
        short = min(bulk, tail) < c.ess_target
        more = int(min(num_samples, max(100, np.ceil(n_now * (1.1 * c.ess_target / low - 1))))) if short else num_samples
        n_extensions += 1
        z_more, ex_more, state = _extend(kernel_now, state, z[:, -1], more,
                                         jax.random.fold_in(key, 2000 + n_extensions), method)
        why = f"ESS bulk / tail {bulk:.0f} / {tail:.0f} < {c.ess_target}" if short else f"R-hat {rhat:.4f} > {RHAT_MAX}"
        notes.append(f"{why}: every chain continued by {more} draws (extension {n_extensions} of at most "
                     f"{c.max_extensions}, no new warm-up)")
        more_samples = constrained_samples(spec, z_more, to_flat, unravel, ex_more["potential_energy"])
        z = np.concatenate([z, z_more], axis=1)
        extra = {k: np.concatenate([extra[k], ex_more[k]], axis=1) for k in extra}
        samples = {k: np.concatenate([samples[k], more_samples[k]], axis=1) for k in samples}
        health = chain_health(extra)
    return NutsResult(mcmc, samples, extra, time.perf_counter() - t0, method, notes, health, dropped, n_retries,
                      n_extensions)


def constrained_samples(spec: ModelSpec, z: np.ndarray, to_flat, unravel, potential: np.ndarray) -> dict:
    """Site -> (chains, draws, ...) constrained values (and deterministic sites) of whitened draws z (chains, draws, d).
    The deterministics come from the closed-form twin (the transforms do not depend on the forward model); n_failed
    is 1 where the potential is not finite (never at an accepted draw: a failed solve is a rejected proposal)."""
    aux = spec.closed()
    kw = spec.observed
    c, n = z.shape[:2]
    flat = z.reshape(c * n, -1)
    values = jax.jit(jax.vmap(lambda zz: constrain_fn(aux.model, (), kw, unravel(to_flat(zz)),
                                                      return_deterministic=True)))(jnp.asarray(flat))
    out = {k: np.asarray(v).reshape((c, n) + np.shape(v)[1:]) for k, v in values.items() if k != "n_failed"}
    out["n_failed"] = (~np.isfinite(np.asarray(potential))).astype(np.int64)
    return out


def _run_plain(spec, init, num_warmup, num_samples, num_chains, seed, progress_bar, dense_mass, target_accept_prob,
               max_tree_depth, forward_mode_differentiation, method, init_jitter, laplace_mass, regularize_mass_matrix):
    """NUTS on the model's own unconstrained coordinates (the route before whitening; see run_nuts)."""
    imm = None
    if laplace_mass and dense_mass and hasattr(init, "inverse_mass_matrix"):
        imm = jnp.asarray(init.inverse_mass_matrix())
    values = getattr(init, "values", None)
    sites = set(getattr(init, "unconstrained", {}) or {})
    strategy = init_to_value(values={k: v for k, v in values.items() if k in sites}) if values else init_to_median
    kernel = NUTS(spec.model, dense_mass=dense_mass, target_accept_prob=target_accept_prob,
                  max_tree_depth=max_tree_depth, forward_mode_differentiation=forward_mode_differentiation,
                  inverse_mass_matrix=imm, regularize_mass_matrix=regularize_mass_matrix, init_strategy=strategy)
    mcmc = MCMC(kernel, num_warmup=num_warmup, num_samples=num_samples, num_chains=num_chains,
                chain_method=method, progress_bar=progress_bar)
    key = jax.random.PRNGKey(seed)
    k_run, k_jit = jax.random.split(key)
    init_params = None
    if init is not None:
        u = getattr(init, "unconstrained", init)
        leaves, tree = jax.tree_util.tree_flatten(u)
        keys = jax.random.split(k_jit, len(leaves))
        jittered = [jnp.asarray(x)[None] + init_jitter * jax.random.normal(k, (num_chains,) + np.shape(x))
                    for x, k in zip(leaves, keys)]
        init_params = jax.tree_util.tree_unflatten(tree, jittered)
        if num_chains == 1:
            init_params = jax.tree_util.tree_map(lambda x: x[0], init_params)
    t0 = time.perf_counter()
    mcmc.run(k_run, init_params=init_params, extra_fields=EXTRA_FIELDS, **spec.observed)
    samples = {k: np.asarray(v) for k, v in mcmc.get_samples(group_by_chain=True).items()}
    extra = {k: np.asarray(v) for k, v in mcmc.get_extra_fields(group_by_chain=True).items()}
    return NutsResult(mcmc, samples, extra, time.perf_counter() - t0, method, health=chain_health(extra))


__all__ = [
    "DIVERGENT_SHARE", "EXTRA_FIELDS", "FROZEN_SHARE", "FROZEN_STEP_RATIO", "NutsResult", "REMEDY_TARGET_ACCEPT",
    "chain_health", "constrained_samples", "max_rhat", "min_ess", "request_host_devices", "run_nuts",
    "whitened_potential",
]
