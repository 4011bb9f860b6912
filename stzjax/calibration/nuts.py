"""NUTS over the calibration model, started at the MAP.

Dense mass matrix: the posterior of (chi0, chi1, log10 p0, alpha) is strongly correlated (they
trade off through exp(-1/chi) and tanh), and with ~10-20 parameters a dense metric is cheap.
Started from the MAP, the metric starts as the MAP's Laplace covariance (inverse Hessian in the
unconstrained space) rather than the identity: the posterior sds there span 1e-3 .. 1, and with an
identity metric the first warmup window needs trees of hundreds of leapfrog steps. The adapted
covariance is NOT shrunk towards 1e-3 * identity (numpyro's default regularization): the tightest
posterior directions (chi0 / epsM / chi1 combinations) have variances ~1e-7 in the unconstrained
space, and that shrinkage inflated them a hundredfold, which forced step sizes ~0.1 and ~40 leapfrog
steps per draw (~3x slower).
Chains are vectorized on one device; pmap ("parallel") when there are >= num_chains devices
(not with direct element solves: pmap is known to fail with implicit diffrax solvers). On a CPU, XLA makes one
device unless asked for more: `request_host_devices`, called by the CLI, inference/calibrate.py and the tests
before jax starts, asks for one per chain. A chain per device is traced once, without vmap's batching of the
whole NUTS step, which was most of a NUTS run's wall time on the shipped closed-form calibration (NUTS with
compilation 3.1 s parallel against 11.5 s vectorized, side by side, warm compilation cache, this 2-core CPU:
benchmarks/results/calibration.json). Parallel and vectorized chains are the same algorithm on the same keys; their draws
differ by rounding amplified along the trajectories, and their posteriors agree within Monte Carlo error
(tests/test_nuts.py).
numpyro builds its potential function from the kernel's init_strategy even when init_params are
given, and its default (init_to_uniform: unconstrained values in (-2, 2), i.e. log10 alpha < 2) lies
outside the element table's domain: the strategy is the MAP's values (init_to_value), else the
prior median.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from numpyro.infer import MCMC, NUTS, init_to_median, init_to_value

from .spec import ModelSpec

EXTRA_FIELDS = ("diverging", "energy", "num_steps", "accept_prob", "potential_energy", "adapt_state.step_size")


@dataclass
class NutsResult:
    """samples: site -> (chains, draws, ...) numpy; extra: NUTS fields -> (chains, draws)."""

    mcmc: MCMC
    samples: dict
    extra: dict
    wall_s: float
    chain_method: str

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


def run_nuts(
    spec: ModelSpec,
    *,
    init=None,
    num_warmup: int = 1000,
    num_samples: int = 1000,
    num_chains: int = 4,
    seed: int = 0,
    progress_bar: bool = False,
    dense_mass: bool = True,
    target_accept_prob: float = 0.9,
    max_tree_depth: int = 10,
    forward_mode_differentiation: bool = False,
    chain_method: str | None = None,
    init_jitter: float = 1e-3,
    laplace_mass: bool = True,
    regularize_mass_matrix: bool = False,
) -> NutsResult:
    """NUTS on `spec.model`. init: a MAPResult (or a dict of unconstrained values); every chain
    starts there plus N(0, init_jitter^2) in unconstrained space. None: numpyro's init_to_uniform."""
    if num_chains < 1 or num_samples < 1:
        raise ValueError("num_chains and num_samples must be >= 1")
    method = chain_method or choose_chain_method(num_chains, spec.forward.vectorizable)
    if method == "parallel" and num_chains > jax.device_count():
        raise ValueError(f"chain_method='parallel' needs a device per chain: {num_chains} chains, "
                         f"{jax.device_count()} device(s); on a CPU call request_host_devices({num_chains}) before "
                         f"jax starts (or set XLA_FLAGS={HOST_DEVICE_FLAG}={num_chains}), or use 'vectorized'")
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
    return NutsResult(mcmc, samples, extra, time.perf_counter() - t0, method)


__all__ = [
    "EXTRA_FIELDS", "HOST_DEVICE_FLAG", "NutsResult", "choose_chain_method", "request_host_devices", "run_nuts"
]
