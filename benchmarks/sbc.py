"""Simulation-based calibration (Talts et al. 2018) of the production calibration, closed form or nonlinear table.

Each replication does what a user of `stzjax calibrate` does, on a dataset simulated from the prior:
  1. draw the parameters from the prior and the data from the SAME numpyro model, with the shipped design
     (pressures, f grids, the files' sigma); draws the model rejects (a failed solve: outside the table's
     domain) are redrawn, and draws of the box priors are kept with the probability the prior's packing bound gives
     (calibration.model.packing_bound, spec.narrowed_prior_mask), so the truths follow the prior the posterior uses;
  2. the MAP as `calibration.fit_map` finds it: the global stage over --global-draws prior draws, Adam and Newton
     from the best --restarts (never the truth, never the paper's values), the Laplace approximation there;
  3. NUTS as `calibration.run_nuts` runs it: in the Laplace-whitened coordinates, every chain started at a draw of
     the Laplace approximation, dense metric, target_accept_prob 0.9, max tree depth 10, and the chains' health
     (calibration.nuts.chain_health); the retry of a frozen chain is the one production step a traced replication
     cannot take, so frozen chains are counted instead; the divergence remedy reruns the whole replication at
     REMEDY_TARGET_ACCEPT, where run_nuts continues each chain from its last draw with a step-size-only warm-up
     (the same target, another warm-up: a traced continuation would need a second compiled function);
  4. the rank of the true value among L draws thinned evenly from the pooled post-warmup draws.
Uniform ranks <=> calibrated inference. Per parameter: the ECDF-difference plot with a simultaneous 95 % band
(Saeilynoja, Buerkner and Vehtari 2022, the simulation method), its Monte Carlo p-value (the share of uniform
rank sets whose least likely ECDF point is as extreme) and the chi-square p-value of a rank histogram.
Per replication the divergences, the mean tree size, the worst split R-hat, the MAP's log density and convergence,
the Laplace repairs, the frozen chains and the step sizes are kept. The issue's pass rule (`passes`): >= 98 % of the
replications healthy (no frozen chain, split R-hat <= 1.01, divergences <= 0.1 % of the draws) and every parameter's
ECDF inside its band with a Bonferroni correction over the parameters.

Priors: --prior default (the production priors, calibration.Priors(), narrowed by the packing bound) is what users
run; --prior narrow centres every prior on the paper's values with a few times the shipped posterior's widths
(SBC_NARROW): it checks the paper's neighbourhood only, and is kept for comparison with the earlier runs.
Sampler lengths: --chains, --warmup, --samples (production: 4 x (1000 + 1000)).

One replication (simulation aside) is one traced function of (key, data); it is vmapped over --batch
replications, sharded over the devices when there are several (jax.shard_map: each device runs its own
replications, so NUTS's while loops on one device never wait for another's), and compiled once. Results are
appended to sbc_MODEL[_default]_reps.jsonl after every batch: a killed run started again with the same settings resumes
at the first missing replication (other settings: an error naming the file; --fresh starts over). The summary
(sbc_MODEL[_default].json) and the figure (..._ecdf.png) are rewritten from all replications at the end, each to a
temporary name first.

    python benchmarks/sbc.py --model closed --reps 500 --devices 2      # sbc_closed.json
    python benchmarks/sbc.py --model nonlinear --reps 100 --devices 2   # sbc_nonlinear.json
    python benchmarks/sbc.py --model closed --prior default --reps 200 --chains 4 --warmup 300 --samples 300 \
        --batch 4                # sbc_closed_default.json (one device: --devices 2 hung here, every thread idle)
    python benchmarks/sbc.py --model closed --prior default --reps 200 --chains 4 --warmup 300 --samples 300 \
        --production-check 8     # its unhealthy replications again at 4 x (1000 + 1000): ..._production_check.json
    python benchmarks/sbc.py --model closed --prior default --reps 200 --chains 4 --warmup 1000 --samples 1000 \
        --batch 4                # sbc_closed_default_production.json: every replication at the production lengths
    python benchmarks/sbc.py --tiny --out /tmp/sbc   # seconds: the CI run of this script
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from stzjax.files import write_atomic

RESULTS = Path(__file__).resolve().parent / "results"

SBC_NARROW = dict(chi0_loc=0.065, chi0_scale=0.005, chi1_loc=0.015, chi1_scale=0.004, log10_p0_loc=31.3,
                  log10_p0_scale=0.5, log10_epsM_loc=7.3, log10_epsM_scale=0.3, alpha_n_loc=0.5, alpha_n_scale=0.1,
                  alpha_lag_scale=1.0)
#: the narrow prior's alpha_ref: around 10^4.7 1/s, +-0.3 dex, as a lag w_ref / alpha_ref ~ Normal(z, 0.3 ln10 z)
SBC_NARROW_LOG10_ALPHA_REF, SBC_NARROW_ALPHA_REF_DEX = 4.7, 0.3

#: run_nuts's settings: the target acceptance probability, and the divergence remedy's
TARGET_ACCEPT = 0.9

#: A replication "failed" (its sampler visibly did) with any divergence or a split R-hat above this.
FAILED_RHAT = 1.05

#: The issue's healthy rule for one replication: no frozen chain, split R-hat <= HEALTHY_RHAT, divergences at most
#: run_nuts's DIVERGENT_SHARE of the draws.
HEALTHY_RHAT = 1.01


def is_healthy(rec: dict, n_draws: int) -> bool:
    """The healthy rule for a replication record of n_draws pooled draws."""
    from stzjax.calibration.nuts import DIVERGENT_SHARE

    return (rec.get("n_frozen", 0) == 0 and rec["max_rhat"] <= HEALTHY_RHAT
            and rec["divergences"] <= DIVERGENT_SHARE * n_draws)


#: What decides the replications' numbers: a resumed run must match the file's header on all of these.
SETTINGS = ("model", "prior", "alpha_law", "chains", "warmup", "samples", "L", "restarts", "map_steps", "global_draws",
            "newton_steps", "extra_newton_steps", "map_check", "seed")


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", default="closed", choices=("closed", "nonlinear"))
    ap.add_argument("--reps", type=int, default=None, help="replications (default 500 closed, 100 nonlinear)")
    ap.add_argument("--prior", default="narrow", choices=("default", "narrow"))
    ap.add_argument("--alpha-law", default="power", choices=("free", "power"))
    ap.add_argument("--chains", type=int, default=2)
    ap.add_argument("--warmup", type=int, default=200)
    ap.add_argument("--samples", type=int, default=250)
    ap.add_argument("--L", type=int, default=99, help="thinned posterior draws per rank")
    ap.add_argument("--restarts", type=int, default=16, help="MAP restarts (production: 16)")
    ap.add_argument("--map-steps", type=int, default=300, help="Adam steps of the MAP (production: 300)")
    ap.add_argument("--global-draws", type=int, default=1024, help="prior draws of the MAP's global stage "
                    "(production: 1024)")
    ap.add_argument("--newton-steps", type=int, default=30, help="Newton iterations of every restart (production: 30)")
    ap.add_argument("--extra-newton-steps", type=int, default=200, help="further Newton iterations of the best "
                    "restart (production: 200)")
    ap.add_argument("--map-check", action="store_true", help="also run a 10x longer MAP search per replication "
                    "(10x the prior draws and Adam steps) and record its log density")
    ap.add_argument("--bins", type=int, default=10, help="rank histogram bins of the chi-square test")
    ap.add_argument("--batch", type=int, default=20, help="replications per compiled call (a multiple of the "
                    "device count)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--devices", type=int, default=None, help="CPU only: split the host into this many XLA "
                    "devices (sets XLA_FLAGS before jax starts) and shard the replications over them")
    ap.add_argument("--summarize", action="store_true", help="run nothing: write the summary and the figure from "
                    "the replications already in the out folder (a stopped run's partial result)")
    ap.add_argument("--fresh", action="store_true", help="discard the replications already in the out folder")
    ap.add_argument("--tiny", action="store_true", help="4 replications, short chains: a smoke run (CI)")
    ap.add_argument("--production-check", type=int, default=0, metavar="K",
                    help="run nothing else: take up to K replications already in the out folder that were not healthy "
                         "at this run's chain lengths and calibrate their data again as `stzjax calibrate` does at its "
                         "defaults (fit_map, run_nuts: 4 x (1000 + 1000), retries and the divergence remedy); writes "
                         "..._production_check.json")
    a = ap.parse_args(argv)
    if a.tiny:
        a.reps = a.reps or 4
        a.batch, a.chains, a.warmup, a.samples, a.L = 2, 2, 30, 30, 19
        a.restarts, a.map_steps, a.bins, a.global_draws, a.newton_steps, a.extra_newton_steps = 2, 50, 4, 16, 5, 5
    if a.reps is None:
        a.reps = 500 if a.model == "closed" else 100
    for name in ("reps", "batch", "chains", "samples", "L", "restarts", "map_steps", "bins", "global_draws"):
        if getattr(a, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be >= 1")
    if a.restarts > a.global_draws:
        ap.error("--restarts must not exceed --global-draws")
    if a.L > a.chains * a.samples:
        ap.error(f"--L {a.L} exceeds the {a.chains * a.samples} pooled draws (--chains x --samples)")
    return a


# ============================================================================ rank uniformity
def ecdf_points(ranks: np.ndarray, L: int) -> tuple[np.ndarray, np.ndarray]:
    """ECDF of ranks in {0..L} at z_i = i / (L + 1), i = 1..L: (z (L,), F (L,)) with F_i = share of ranks < i."""
    z = np.arange(1, L + 1) / (L + 1)
    f = (np.asarray(ranks)[:, None] < np.arange(1, L + 1)[None, :]).mean(axis=0)
    return z, f


def _least_likely_point(counts: np.ndarray, n: int, z: np.ndarray) -> np.ndarray:
    """min over the evaluation points of the two-sided binomial tail probability of the ECDF counts (..., L)."""
    from scipy.stats import binom

    lo = binom.cdf(counts, n, z)
    hi = binom.sf(counts - 1, n, z)
    return np.min(np.minimum(1.0, 2.0 * np.minimum(lo, hi)), axis=-1)


def ecdf_band(n: int, L: int, prob: float = 0.95, n_sim: int = 4000, seed: int = 0) -> dict:
    """Simultaneous `prob` band of the ECDF of n uniform ranks in {0..L} (Saeilynoja et al. 2022, section 2.2,
    by simulation): gamma is the (1 - prob) quantile, over n_sim uniform rank sets, of the least likely point's
    tail probability; the band is the binomial (gamma/2, 1 - gamma/2) quantiles at every z_i.
    Returns z (L,), lower, upper (L,) as ECDF values, gamma, and `null_min` (n_sim,) for p-values."""
    from scipy.stats import binom

    rng = np.random.default_rng(seed)
    z = np.arange(1, L + 1) / (L + 1)
    sims = rng.integers(0, L + 1, size=(n_sim, n))
    counts = np.stack([np.sum(sims < i, axis=1) for i in range(1, L + 1)], axis=1)
    null_min = _least_likely_point(counts, n, z)
    gamma = float(np.quantile(null_min, 1.0 - prob))
    return {"z": z, "lower": binom.ppf(gamma / 2, n, z) / n, "upper": binom.ppf(1 - gamma / 2, n, z) / n,
            "gamma": gamma, "null_min": np.sort(null_min)}


def ecdf_pvalue(ranks: np.ndarray, L: int, band: dict) -> float:
    """Monte Carlo p-value of uniformity: the share of simulated uniform rank sets whose least likely ECDF point
    is at least as unlikely as that of `ranks` (< 0.05 <=> the ECDF leaves the 95 % simultaneous band)."""
    n = len(ranks)
    z, f = ecdf_points(ranks, L)
    stat = _least_likely_point(np.rint(f * n), n, z)
    null = band["null_min"]
    return float((np.searchsorted(null, stat, side="right") + 1) / (len(null) + 1))


def chisquare_pvalue(ranks: np.ndarray, L: int, bins: int) -> float:
    from scipy.stats import chisquare

    h, _ = np.histogram(ranks, bins=np.linspace(-0.5, L + 0.5, bins + 1))
    return float(chisquare(h).pvalue)


def split_rhat(x: np.ndarray) -> float:
    """Split R-hat (Gelman et al., BDA3) of draws x (chains, samples)."""
    c, s = x.shape
    h = s // 2
    x = np.concatenate([x[:, :h], x[:, h:2 * h]], axis=0)
    w = x.var(axis=1, ddof=1).mean()
    b = h * x.mean(axis=1).var(ddof=1)
    if not np.isfinite(w) or w <= 0:
        return float("nan") if b > 0 else 1.0
    return float(np.sqrt(((h - 1) / h * w + b / h) / w))


# ============================================================================ results file
def read_replications(path: Path, settings: dict) -> dict:
    """{rep: record} from a JSONL file whose first line is {"settings": ...}; a last line cut short by a kill
    is dropped (and cut from the file, so that appends stay valid). Settings that differ are an error."""
    if not path.exists():
        return {}
    lines = path.read_text().splitlines(keepends=True)
    good, records = [], {}
    for i, line in enumerate(lines):
        try:
            doc = json.loads(line)
        except json.JSONDecodeError:
            if i == len(lines) - 1:
                break
            raise SystemExit(f"error: {path}: line {i + 1} is not JSON; move the file away or pass --fresh")
        good.append(line if line.endswith("\n") else line + "\n")
        if i == 0:
            if doc.get("settings") != settings:
                raise SystemExit(f"error: {path} holds replications made with other settings "
                                 f"({doc.get('settings')}, now {settings}): pass --fresh or another --out")
        else:
            records[int(doc["rep"])] = doc
    if len(good) < len(lines) or (lines and not lines[-1].endswith("\n")):
        write_atomic(path, lambda t: t.write_text("".join(good)))
    return records


# ============================================================================ the replications
def build_problem(a):
    from stzjax.calibration import Priors, build_spec
    from stzjax.data import load_dataset, reconstructed_path

    from stzjax.calibration.points import CalibrationData

    ds = load_dataset(reconstructed_path())
    if a.prior == "default":
        priors = Priors()
    else:
        z = CalibrationData.from_dataset(ds).omega_law_ref / 10.0**SBC_NARROW_LOG10_ALPHA_REF
        priors = Priors(**SBC_NARROW, alpha_lag_ref_loc=z, alpha_lag_ref_scale=SBC_NARROW_ALPHA_REF_DEX * np.log(10) * z)
    return build_spec(ds, a.model, alpha_law=a.alpha_law, priors=priors)


def simulate(spec, reps: int, seed: int) -> tuple[dict, int]:
    """`reps` (truth, data) pairs from the model's prior predictive, redrawing those the model rejects (n_failed
    > 0 or non-finite data); returns numpy arrays with a leading replication axis and the number redrawn."""
    import jax
    from numpyro.infer import Predictive

    from stzjax.calibration.spec import latent_sites, narrowed_prior_mask

    # + the deterministic sites the ranks are taken of (columns: log10_alpha, and the power law's log10_alpha_ref)
    keep = latent_sites(spec) + list(spec.observed) + ["n_failed", "log10_alpha"] + (
        ["log10_alpha_ref"] if spec.alpha_law == "power" else [])
    out, n_rejected, round_ = None, 0, 0
    while out is None or len(out["n_failed"]) < reps:
        draw = jax.jit(lambda k: Predictive(spec.model, num_samples=2 * reps, return_sites=keep)(
            k, **{k2: None for k2 in spec.observed}))(jax.random.fold_in(jax.random.PRNGKey(seed), round_))
        draw = {k: np.asarray(v) for k, v in draw.items()}
        good = draw["n_failed"] == 0
        # the prior's packing bound (calibration.model.packing_bound): rejection, so the truths follow the narrowed prior
        good &= narrowed_prior_mask(spec, {k: draw[k] for k in latent_sites(spec)}, seed + 1000 * round_)
        for k in spec.observed:
            good &= np.all(np.isfinite(draw[k].reshape(len(good), -1)), axis=1)
        n_rejected += int(np.sum(~good))
        draw = {k: v[good] for k, v in draw.items()}
        out = draw if out is None else {k: np.concatenate([out[k], draw[k]]) for k in out}
        round_ += 1
        if round_ > 20:
            raise SystemExit(f"error: fewer than {reps} prior draws the model accepts in {round_} rounds")
    return {k: v[:reps] for k, v in out.items()}, n_rejected


def replication(spec, a, names_fn):
    """The traced function of one replication: (key, observed dict) -> ranks' inputs and diagnostics. It is the
    production route of `stzjax calibrate` (calibration.fit_map, calibration.run_nuts) written as one traced function:
    the global stage over a.global_draws prior draws, Adam and Newton from the best a.restarts, the Laplace
    approximation at the MAP, NUTS in its whitened coordinates from draws of it, and the chains' health
    (calibration.nuts.chain_health's rule). The one part of production it cannot trace is the retry of a frozen chain:
    it counts the frozen chains instead."""
    import jax
    import jax.numpy as jnp
    from jax.flatten_util import ravel_pytree
    from numpyro.infer import Predictive
    from numpyro.infer.hmc import hmc
    from numpyro.infer.util import constrain_fn, unconstrain_fn

    from stzjax.calibration.fit import energies, map_optimizer, whitening_of
    from stzjax.calibration.nuts import FROZEN_SHARE, FROZEN_STEP_RATIO
    from stzjax.calibration.spec import latent_sites

    sites = latent_sites(spec)
    n_iter = a.warmup + a.samples
    prior_draws = Predictive(spec.model, num_samples=a.global_draws, return_sites=sites)

    def map_search(k, model_kw, unravel, n_global, adam_steps):
        both = energies(spec, model_kw)
        flat = lambda x: both(unravel(x))  # noqa: E731
        starts = prior_draws(k, **{k2: None for k2 in model_kw}) if n_global == a.global_draws else \
            Predictive(spec.model, num_samples=n_global, return_sites=sites)(k, **{k2: None for k2 in model_kw})
        u0 = jax.vmap(lambda p: unconstrain_fn(spec.model, (), model_kw, p))(starts)
        x_all = jax.vmap(lambda u: ravel_pytree(u)[0])(u0)
        loss = jax.lax.map(lambda x: jnp.where(jnp.isfinite(flat(x)[0]), flat(x)[0], jnp.inf), x_all, batch_size=128)
        _, top = jax.lax.top_k(-loss, a.restarts)
        # fit_map's Newton budget: newton_steps for every restart, extra_newton_steps more for the best one; traced,
        # every restart gets both (the while loop ends when all have converged)
        bx, bl, dec, mode, hp = jax.vmap(map_optimizer(flat, adam_steps, newton_steps=a.newton_steps
                                                       + a.extra_newton_steps))(x_all[top])
        best = jnp.argmin(bl)
        return bx[best], bl[best], mode[best], hp[best], jnp.sum(bl < bl[best] + 0.1)

    def one_rep(key, y, target):
        k_restart, k_chain, k_long = jax.random.split(key, 3)
        model_kw = y
        u_example = unconstrain_fn(spec.model, (), model_kw, jax.tree_util.tree_map(
            lambda v: v[0], prior_draws(k_restart, **{k2: None for k2 in y})))
        _, unravel = ravel_pytree(u_example)
        x_map, map_loss, at_mode, h_pot, n_at_mode = map_search(k_restart, model_kw, unravel, a.global_draws,
                                                                a.map_steps)
        if a.map_check:  # a 10x longer search: 10x the prior draws, 10x the Adam steps
            _, long_loss, _, _, _ = map_search(k_long, model_kw, unravel, 10 * a.global_draws, 10 * a.map_steps)
        else:
            long_loss = jnp.nan
        w, n_neg, n_flat, _, flat = whitening_of(h_pot)
        both = energies(spec, model_kw)
        pot = lambda z: (lambda e: e[0] - e[1])(both(unravel(x_map + w @ z)))  # noqa: E731
        init_kernel, sample_kernel = hmc(potential_fn=pot, algo="NUTS")

        def chain(k):
            k_start, k_init = jax.random.split(k)
            # run_nuts: a draw from the Laplace approximation, at the MAP in its floored (flat) directions
            z0 = jnp.where(flat, 0.0, jax.random.normal(k_start, x_map.shape))
            z0 = jnp.where(jnp.isfinite(pot(z0)), z0, 0.0)
            st = init_kernel(z0, a.warmup, dense_mass=True, target_accept_prob=target, max_tree_depth=10,
                             rng_key=k_init)

            def step(s, _):
                s = sample_kernel(s)
                return s, (s.z, s.diverging, s.num_steps, s.accept_prob, s.adapt_state.step_size)

            _, (zs, div, ns, acc, eps) = jax.lax.scan(step, st, None, length=n_iter)
            w_ = slice(a.warmup, None)
            return (zs[w_], jnp.sum(div[w_]), jnp.mean(ns[w_]), jnp.mean(acc[w_]), eps[-1],
                    jnp.mean(div[w_]), jnp.mean(ns[w_] <= 1))

        zs, div, ns, acc, eps, div_share, d1_share = jax.vmap(chain)(jax.random.split(k_chain, a.chains))
        med = jnp.median(eps)
        frozen = (eps < FROZEN_STEP_RATIO * med) | (div_share > FROZEN_SHARE) | (d1_share > FROZEN_SHARE)
        post = jax.vmap(jax.vmap(lambda z: constrain_fn(spec.model, (), model_kw, unravel(x_map + w @ z),
                                                        return_deterministic=True)))(zs)
        cols = names_fn(post)  # (chains, samples, n_cols)
        return {"draws": cols, "divergences": jnp.sum(div), "mean_steps": jnp.mean(ns),
                "accept_prob": jnp.mean(acc), "map_log_density": -map_loss, "map_long_log_density": -long_loss,
                "map_at_mode": at_mode, "map_restarts_at_mode": n_at_mode, "laplace_repaired": n_neg + n_flat,
                "n_frozen": jnp.sum(frozen), "step_sizes": eps}

    return one_rep


def columns(spec) -> tuple[list, callable]:
    """Names of the ranked quantities and the function stacking them from constrained draws (..., n_cols)."""
    import jax.numpy as jnp

    from stzjax.calibration import GLOBAL_SITES

    names = list(GLOBAL_SITES) + (["log10_alpha_ref", "alpha_n"] if spec.alpha_law == "power" else [])
    n_p = spec.data.n_pressures
    cols = names + [f"log10_alpha[{i}]" for i in range(n_p)]

    def stack(post):
        return jnp.concatenate([jnp.stack([post[k] for k in names], axis=-1), post["log10_alpha"]], axis=-1)

    return cols, stack


def compiled_batch(one_rep, batch: int, example):
    """jit(vmap(one_rep)) over `batch` replications, sharded over the devices (shard_map) when there are several;
    returns (callable, compile seconds)."""
    import jax
    from jax.sharding import NamedSharding, PartitionSpec

    n_dev = jax.device_count()
    f = jax.vmap(one_rep)
    if n_dev > 1:
        if batch % n_dev:
            raise SystemExit(f"error: --batch {batch} is not a multiple of the {n_dev} devices")
        mesh = jax.make_mesh((n_dev,), ("rep",))
        f = jax.shard_map(f, mesh=mesh, in_specs=PartitionSpec("rep"), out_specs=PartitionSpec("rep"),
                          check_vma=False)
        shard = NamedSharding(mesh, PartitionSpec("rep"))
        example = jax.device_put(example, shard)
    t0 = time.perf_counter()
    compiled = jax.jit(f).lower(*example).compile()
    return compiled, time.perf_counter() - t0, n_dev


def run(a) -> dict:
    import jax
    import jax.numpy as jnp

    import stzjax

    stzjax.configure()  # float64 and equinox's NaN error mode first (stzjax.runtime)
    from stzjax.cache import enable_compilation_cache
    from stzjax.calibration.nuts import DIVERGENT_SHARE, REMEDY_TARGET_ACCEPT

    enable_compilation_cache()
    spec = build_problem(a)
    cols, stack = columns(spec)
    settings = {k: getattr(a, k) for k in SETTINGS}
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    reps_path = out / f"{stem(a)}_reps.jsonl"
    if a.fresh and reps_path.exists():
        reps_path.unlink()
    done = read_replications(reps_path, settings)
    if not reps_path.exists():
        reps_path.write_text(json.dumps({"settings": settings}) + "\n")
    sim, n_rejected = simulate(spec, a.reps, a.seed)
    todo = [] if a.summarize else [r for r in range(a.reps) if r not in done]
    truths = np.asarray(stack(sim))  # (reps, n_cols)
    thin = np.linspace(0, a.chains * a.samples - 1, a.L).astype(int)  # evenly over the pooled (chain-major) draws
    print(f"SBC {a.model} ({a.prior} prior, {a.alpha_law} alpha law): {a.reps} replications, {len(done)} already in "
          f"{reps_path}, {n_rejected} prior draws redrawn (rejected by the model)", flush=True)
    compile_s, n_dev, t_run = 0.0, jax.device_count(), 0.0
    run_commit = _commit()  # the code this process runs (read at its start; recorded in each replication)
    if todo:
        one_rep = replication(spec, a, stack)
        obs = list(spec.observed)

        def batch_args(rs, target):
            keys = jax.vmap(lambda r: jax.random.fold_in(jax.random.PRNGKey(a.seed + 1), r))(jnp.asarray(rs))
            return keys, {k: jnp.asarray(sim[k][rs]) for k in obs}, jnp.full(len(rs), target)

        fn, compile_s, n_dev = compiled_batch(one_rep, a.batch,
                                              batch_args(np.resize(np.asarray(todo), a.batch), TARGET_ACCEPT))
        print(f"compiled one batch of {a.batch} in {compile_s:.1f} s ({n_dev} device(s))", flush=True)

        def run_batch(rs, target, first=None):
            """Records of replications rs (at most a.batch) sampled at `target`; first: their first runs' records."""
            nonlocal t_run
            padded = np.resize(np.asarray(rs), a.batch)  # a fixed batch shape: one compilation
            t0 = time.perf_counter()
            res = jax.device_get(fn(*batch_args(padded, target)))
            dt = time.perf_counter() - t0
            t_run += dt
            recs = []
            for j, r in enumerate(rs):
                draws = np.asarray(res["draws"][j])  # (chains, samples, n_cols)
                pooled = draws.reshape(-1, draws.shape[-1])[thin]
                truth = truths[r]
                rec = {"rep": r, "ranks": [int(np.sum(pooled[:, i] < truth[i])) for i in range(len(cols))],
                       "truth": truth.tolist(), "divergences": int(res["divergences"][j]),
                       "mean_steps": float(res["mean_steps"][j]), "accept_prob": float(res["accept_prob"][j]),
                       "max_rhat": float(np.nanmax([split_rhat(draws[..., i]) for i in range(len(cols))])),
                       "map_log_density": float(res["map_log_density"][j]),
                       "map_long_log_density": float(res["map_long_log_density"][j]),
                       "map_at_mode": bool(res["map_at_mode"][j]),
                       "map_restarts_at_mode": int(res["map_restarts_at_mode"][j]),
                       "laplace_repaired": int(res["laplace_repaired"][j]), "n_frozen": int(res["n_frozen"][j]),
                       "step_sizes": [float(x) for x in res["step_sizes"][j]], "target_accept_prob": target,
                       "batch_s": dt / len(rs) + (first[j]["batch_s"] if first else 0.0),
                       "commit": run_commit, "devices": n_dev}
                if first:
                    rec["first_run"] = {k: first[j][k] for k in ("divergences", "max_rhat", "n_frozen", "batch_s")}
                    # as run_nuts: the rerun is kept unless it froze more chains or diverged more often
                    if (rec["n_frozen"], rec["divergences"]) > (first[j]["n_frozen"], first[j]["divergences"]):
                        rec = {**first[j], "batch_s": rec["batch_s"], "first_run": rec["first_run"],
                               "remedy_rerun_kept": False,
                               "rerun": {k: rec[k] for k in ("divergences", "max_rhat", "n_frozen")}}
                recs.append(rec)
            return recs

        def write(recs):
            with reps_path.open("a") as fh:
                fh.write("".join(json.dumps(rec) + "\n" for rec in recs))
                fh.flush()
                os.fsync(fh.fileno())
            for rec in recs:
                done[rec["rep"]] = rec

        # run_nuts's divergence remedy, batched: a replication with more than DIVERGENT_SHARE of its draws divergent
        # is rerun at REMEDY_TARGET_ACCEPT (the rerun replaces it unless it is worse, as in production; production
        # continues the chains instead of rerunning them, module docstring); queued until a batch is full
        queue = []
        for b0 in range(0, len(todo), a.batch):
            recs = run_batch(todo[b0:b0 + a.batch], TARGET_ACCEPT)
            over = [rec for rec in recs if rec["divergences"] > DIVERGENT_SHARE * a.chains * a.samples]
            write([rec for rec in recs if rec not in over])
            queue += over
            last = b0 + a.batch >= len(todo)
            while queue and (len(queue) >= a.batch or last):
                first, queue = queue[:a.batch], queue[a.batch:]
                write(run_batch([rec["rep"] for rec in first], REMEDY_TARGET_ACCEPT, first))
            print(f"{len(done)}/{a.reps} replications, {t_run:.0f} s sampling; {len(over)} of this batch's "
                  f"{len(recs)} queued for the divergence remedy, {len(queue)} waiting", flush=True)
    if not done:
        raise SystemExit(f"error: no replications in {reps_path} to summarize")
    return summarize(a, spec, cols, done, n_rejected, compile_s, t_run, n_dev, stzjax.__version__)


def summarize(a, spec, cols, done: dict, n_rejected: int, compile_s: float, run_s: float, n_dev: int,
              version: str) -> dict:
    from stzjax.calibration import Priors

    recs = [done[r] for r in sorted(done)][: a.reps]
    n = len(recs)
    ranks = np.array([r["ranks"] for r in recs])
    band = ecdf_band(n, a.L, seed=a.seed)
    p_ecdf = {c: ecdf_pvalue(ranks[:, j], a.L, band) for j, c in enumerate(cols)}
    p_chi2 = {c: chisquare_pvalue(ranks[:, j], a.L, a.bins) for j, c in enumerate(cols)}
    div = np.array([r["divergences"] for r in recs])
    rhat = np.array([r["max_rhat"] for r in recs])
    sampling_s = float(sum(r["batch_s"] for r in recs))
    # A replication whose sampler visibly failed (what the report's diagnostics would flag): where are its truths?
    failed = (div > 0) | (rhat > FAILED_RHAT)
    truths = np.array([r["truth"] for r in recs])
    median_truth = lambda sel: {c: float(np.median(truths[sel, j])) if sel.any() else None  # noqa: E731
                                for j, c in enumerate(cols)}
    frozen = np.array([r.get("n_frozen", 0) for r in recs])
    draws_per_rep = a.chains * a.samples
    healthy = np.array([is_healthy(r, draws_per_rep) for r in recs])
    gap = np.array([r.get("map_long_log_density", np.nan) - r["map_log_density"] for r in recs])
    checked = np.isfinite(gap)
    bonf = min(1.0, len(cols) * min(p_ecdf.values()))
    doc = {
        "study": "sbc",
        # the pass rule: >= 98 % of replications healthy (no frozen chain, R-hat <= 1.01, divergences <= 0.1 %
        # of the draws) and every parameter's ECDF inside its simultaneous 95 % band, Bonferroni over parameters
        "healthy_rule": "no frozen chain, split R-hat <= 1.01, divergences <= 0.1 % of the draws",
        "reps_healthy": int(healthy.sum()), "share_healthy": float(healthy.mean()),
        "reps_with_frozen_chain": int(np.sum(frozen > 0)),
        # run_nuts's divergence remedy (a rerun at a higher target acceptance probability) was taken by these
        "reps_divergence_remedy": int(np.sum(["first_run" in r for r in recs])),
        "reps_map_not_at_mode": int(np.sum([not r.get("map_at_mode", True) for r in recs])),
        "reps_laplace_repaired": int(np.sum([r.get("laplace_repaired", 0) > 0 for r in recs])),
        "map_check_reps": int(checked.sum()),
        "map_long_search_gain_nats": {"max": float(np.max(gap[checked])) if checked.any() else None,
                                      "share_within_0.1": float(np.mean(gap[checked] < 0.1)) if checked.any() else None},
        "passes": bool(healthy.mean() >= 0.98 and bonf >= 0.05), "settings": {k: getattr(a, k) for k in SETTINGS}, "reps": n, "reps_planned": a.reps,
        "complete": n >= a.reps, "batch": a.batch,
        "devices": n_dev, "columns": cols,
        # the code and devices each replication was made with (None: a record from before they were recorded)
        "replication_commits": sorted({str(r.get("commit")) for r in recs}),
        "replication_devices": sorted({str(r.get("devices")) for r in recs}), "priors": (Priors() if a.prior == "default" else Priors(**SBC_NARROW)).__dict__,
        "prior_draws_redrawn": n_rejected, "ecdf_band_prob": 0.95, "ecdf_gamma": band["gamma"],
        "p_ecdf": p_ecdf, "p_chisquare": p_chi2, "min_p_ecdf": float(min(p_ecdf.values())),
        # the family of all parameters: is the smallest p small even for len(cols) tests? (Bonferroni)
        "min_p_ecdf_bonferroni": float(min(1.0, len(cols) * min(p_ecdf.values()))),
        "params_outside_band": [c for c in cols if p_ecdf[c] < 0.05],
        "divergences_per_rep": div.tolist(), "n_divergent_total": int(div.sum()),
        "reps_with_divergences": int(np.sum(div > 0)), "max_rhat_per_rep": rhat.tolist(),
        "reps_rhat_over_1.01": int(np.sum(rhat > 1.01)),
        "failed_rep_rule": f"any divergence or split R-hat > {FAILED_RHAT}", "reps_failed": int(failed.sum()),
        "median_truth_failed": median_truth(failed), "median_truth_ok": median_truth(~failed),
        "mean_leapfrog_steps": float(np.mean([r["mean_steps"] for r in recs])),
        "sampling_s_all_reps": sampling_s, "compile_s_this_run": compile_s, "sampling_s_this_run": run_s,
        "reps_per_minute": 60.0 * n / sampling_s if sampling_s > 0 else None,
        "ranks": ranks.tolist(),
        "mode": "full" if n >= a.reps else "partial",
        "machine": {"machine": platform.machine(), "cpu_count": os.cpu_count(), "platform": platform.platform(),
                    "python": sys.version.split()[0], "commit": _commit()},
        "stzjax": version,
    }
    out = Path(a.out)
    write_atomic(out / f"{stem(a)}.json", lambda t: t.write_text(json.dumps(doc, indent=1)))
    plot(a, cols, ranks, band, p_ecdf, p_chi2, out / f"{stem(a)}_ecdf.png")
    print(f"healthy replications {doc['reps_healthy']}/{n} ({doc['healthy_rule']}); divergence remedy in "
          f"{doc['reps_divergence_remedy']}; frozen chains in {doc['reps_with_frozen_chain']}; MAP not at a mode in {doc['reps_map_not_at_mode']}; Bonferroni min ECDF p "
          f"{bonf:.3f}; passes: {doc['passes']}")
    if checked.any():
        print(f"MAP against a 10x longer search ({int(checked.sum())} replications): largest gain "
              f"{doc['map_long_search_gain_nats']['max']:.3g} nats, within 0.1 nat in "
              f"{doc['map_long_search_gain_nats']['share_within_0.1']:.1%}")
    print(f"SBC {a.model}: {n} replications x {a.chains} chains x ({a.warmup} + {a.samples}), L = {a.L}; divergences "
          f"{doc['n_divergent_total']} in {doc['reps_with_divergences']} replications; R-hat > 1.01 in "
          f"{doc['reps_rhat_over_1.01']}; {doc['reps_per_minute'] or 0:.1f} replications per minute of sampling")
    for c in cols:
        print(f"  {c:>16s}: ECDF p = {p_ecdf[c]:.3f}   chi-square p = {p_chi2[c]:.3f}")
    print(f"wrote {out / f'{stem(a)}.json'}, {out / f'{stem(a)}_ecdf.png'}")
    return doc


#: run_nuts's default lengths (chains, warm-up, samples): a study at these is named ..._production
PRODUCTION_LENGTHS = (4, 1000, 1000)


def stem(a) -> str:
    """sbc_MODEL (narrow prior) or sbc_MODEL_default (production prior), with _production at the production sampler
    lengths (PRODUCTION_LENGTHS): the files of one study."""
    name = f"sbc_{a.model}" + ("_default" if a.prior == "default" else "")
    return name + ("_production" if (a.chains, a.warmup, a.samples) == PRODUCTION_LENGTHS else "")


def _commit() -> str:
    """_common.commit (HEAD, "+dirty" when a source file differs), imported late: _common imports jax, which must
    start after --devices has asked XLA for its devices."""
    from _common import commit

    return commit()


def plot(a, cols, ranks, band, p_ecdf, p_chi2, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k, nc = len(cols), 4
    nr = int(np.ceil(k / nc))
    fig, axes = plt.subplots(nr, nc, figsize=(3.3 * nc, 2.6 * nr), squeeze=False, sharex=True)
    z = band["z"]
    for ax, (j, c) in zip(axes.ravel(), enumerate(cols)):
        _, f = ecdf_points(ranks[:, j], a.L)
        ax.fill_between(z, band["lower"] - z, band["upper"] - z, step="mid", color="0.85",
                        label="simultaneous 95 % band")
        ax.step(z, f - z, where="mid", color="C3" if p_ecdf[c] < 0.05 else "C0", lw=1.2, label="ECDF - uniform")
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_title(f"{c}\nECDF p={p_ecdf[c]:.2f}, chi-square p={p_chi2[c]:.2f}", fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("fractional rank of the truth (1)")
    for ax in axes[:, 0]:
        ax.set_ylabel("ECDF difference (1)")
    for ax in axes.ravel()[k:]:
        ax.axis("off")
    axes[0, 0].legend(fontsize=6, loc="lower left")
    part = "" if len(ranks) >= a.reps else f" (of {a.reps} planned: a partial run)"
    fig.suptitle(f"SBC, {a.model} model, {a.prior} prior: {len(ranks)} replications{part}, ranks among L = {a.L} draws")
    fig.tight_layout()
    write_atomic(path, lambda t: fig.savefig(t, dpi=110, format="png"))
    plt.close(fig)


def production_check(a) -> dict:
    """The replications that were not healthy at the SBC's chain lengths, calibrated again at the production defaults:
    is the failure the short chains' or the pipeline's? Each: the same simulated data, calibration.fit_map (seed =
    replication) and calibration.run_nuts at its defaults; the split R-hat, ESS (arviz), divergences, frozen and
    dropped chains, and the sampler's notes (what it retried or rerun)."""
    import dataclasses

    import arviz as az

    from stzjax.cache import enable_compilation_cache
    from stzjax.calibration import fit_map, run_nuts
    from stzjax.calibration.nuts import DIVERGENT_SHARE
    from stzjax.calibration.posterior import sampled_names

    enable_compilation_cache()
    spec = build_problem(a)
    out = Path(a.out)
    done = read_replications(out / f"{stem(a)}_reps.jsonl", {k: getattr(a, k) for k in SETTINGS})
    n_draws = a.chains * a.samples
    unhealthy = [r for r in sorted(done) if not is_healthy(done[r], n_draws)]
    bad = unhealthy[: a.production_check]
    sim, _ = simulate(spec, a.reps, a.seed)
    sites = [k for k in sampled_names(spec) if k != "log10_alpha"]  # what run_calibration's diagnostics check
    rows = []
    for r in bad:
        data = dataclasses.replace(spec.data, **{k: np.asarray(sim[k][r]) for k in spec.observed})
        one = dataclasses.replace(spec, data=data)
        t0 = time.perf_counter()
        m = fit_map(one, seed=r)
        res = run_nuts(one, init=m, seed=r)
        # unrounded (az.summary rounds to 2 decimals by default: 1.0149 would read 1.01)
        summ = az.summary({k: res.samples[k] for k in sites + ["log10_alpha"]}, kind="diagnostics", round_to="none")
        row = {"rep": r, "short_run": {k: done[r][k] for k in ("max_rhat", "divergences", "n_frozen")},
               "max_rhat": float(summ["r_hat"].max()), "min_ess_bulk": float(summ["ess_bulk"].min()),
               "min_ess_tail": float(summ["ess_tail"].min()), "divergences": res.n_divergent,
               "dropped_chains": len(res.dropped), "n_retries": res.n_retries, "n_extensions": res.n_extensions,
               "notes": res.notes,
               "map_at_mode": bool(m.best_at_mode), "wall_s": time.perf_counter() - t0}
        n_pooled = int(np.prod(np.shape(res.extra["diverging"])))
        row["healthy"] = bool(row["max_rhat"] <= HEALTHY_RHAT and row["divergences"] <= DIVERGENT_SHARE * n_pooled
                              and row["dropped_chains"] == 0 and min(row["min_ess_bulk"], row["min_ess_tail"]) >= 400)
        rows.append(row)
        print(f"replication {r}: R-hat {row['max_rhat']:.4f}, ESS bulk/tail {row['min_ess_bulk']:.0f}/"
              f"{row['min_ess_tail']:.0f}, divergences {row['divergences']}, healthy {row['healthy']} "
              f"({row['wall_s']:.0f} s){'; ' + '; '.join(res.notes) if res.notes else ''}", flush=True)
    doc = {"study": "sbc_production_check", "of": f"{stem(a)}_reps.jsonl", "short_settings": {k: getattr(a, k) for k in SETTINGS},
           "production": "fit_map and run_nuts at their defaults: 4 chains x (1000 + 1000)",
           "healthy_rule": "arviz rank-normalized R-hat <= 1.01 (unrounded), ESS bulk and tail >= 400, divergences "
                           "<= 0.1 % of 4000, no dropped chain",
           "unhealthy_in_short_run": len(unhealthy),
           "reps_in_file": len(done), "checked": len(rows), "healthy_at_production": int(sum(x["healthy"] for x in rows)), "replications": rows,
           "machine": {"machine": platform.machine(), "cpu_count": os.cpu_count(), "commit": _commit()}}
    write_atomic(out / f"{stem(a)}_production_check.json", lambda t: t.write_text(json.dumps(doc, indent=1)))
    print(f"healthy at the production defaults: {doc['healthy_at_production']} of {len(rows)} checked "
          f"({doc['unhealthy_in_short_run']} not healthy at {a.chains} x ({a.warmup} + {a.samples}))")
    return doc


def main(argv=None) -> int:
    a = parse_args(argv)
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
    if a.devices:
        from stzjax.calibration.nuts import request_host_devices

        request_host_devices(a.devices)  # before jax starts its backends
    if a.production_check:
        production_check(a)
        return 0
    run(a)
    return 0


if __name__ == "__main__":
    sys.exit(main())
