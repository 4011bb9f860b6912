"""Simulation-based calibration of the closed-form model (Talts et al. 2018).

For each replication: draw parameters from the prior, simulate a dataset with the shipped design
(pressures, f grids, file sigma) from the SAME numpyro model, run NUTS on it, and record the rank of the true value among L
thinned posterior draws. Uniform ranks <=> calibrated inference. Writes per-parameter chi-square
uniformity p-values, a rank-histogram PNG and a JSON under benchmarks/results/ (sbc.json, sbc_ranks.png).

    python benchmarks/sbc.py [--reps 100] [--alpha-law power] [--prior narrow|default] [--batch 10] [--out benchmarks/results]

Prior: "narrow" (default) is Priors(SBC_NARROW): centred on the paper's values with sds of a few times the
posterior widths on the shipped data. It is used for BOTH the simulation and the inference, so SBC checks
the sampler and the model code for that (prior, likelihood) pair. The default priors (chi0 up to 0.2) put
much of their mass where the modulus is already reduced a hundredfold at zero drive (kappa(0) ~ 100) and the
softening saturates; SBC there tests a regime no dataset of this experiment is in and costs far more per
replication. --prior default runs it anyway.

The sampler is numpyro's functional NUTS (numpyro.infer.hmc.hmc with potential_fn): one replication (Laplace
metric, warmup, sampling of all chains, vmapped) is one traced function of (key, truth, data), vmapped over
--batch replications and jitted ONCE; MCMC.run would recompile for every new start point (~20 s per replication).
Each chain starts at a draw from the Laplace approximation at the simulated truth (N(truth, H^-1) in unconstrained
space), with that Laplace covariance as the initial dense metric (a common SBC shortcut that saves the
per-replication MAP); with adequate warmup the ranks do not depend on the start, and rank non-uniformity would
show if they did. Ranks are of L draws thinned evenly from the pooled chains x samples post-warmup draws.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

SBC_NARROW = dict(chi0_loc=0.065, chi0_scale=0.005, chi1_loc=0.015, chi1_scale=0.004, log10_p0_loc=31.3,
                  log10_p0_scale=0.5, log10_epsM_loc=7.3, log10_epsM_scale=0.3, log10_alpha_ref_loc=4.7,
                  log10_alpha_ref_scale=0.3, alpha_n_loc=0.5, alpha_n_scale=0.1, alpha_lag_scale=1.0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=100)
    ap.add_argument("--alpha-law", default="power", choices=("free", "power"))
    ap.add_argument("--warmup", type=int, default=200)
    ap.add_argument("--samples", type=int, default=200)
    ap.add_argument("--chains", type=int, default=4)
    ap.add_argument("--L", type=int, default=99, help="thinned posterior draws per rank")
    ap.add_argument("--bins", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="benchmarks/results")
    ap.add_argument("--batch", type=int, default=10, help="replications per compiled, vmapped call")
    ap.add_argument("--prior", default="narrow", choices=("narrow", "default"))
    a = ap.parse_args()

    import jax
    import jax.numpy as jnp
    from jax.flatten_util import ravel_pytree
    from numpyro.infer import Predictive
    from numpyro.infer.hmc import hmc
    from numpyro.infer.util import constrain_fn, potential_energy, unconstrain_fn
    from scipy.stats import binom, chisquare

    import stzjax  # noqa: F401
    from stzjax.calibration import GLOBAL_SITES, Priors, build_spec
    from stzjax.calibration.spec import latent_sites
    from stzjax.data import load_dataset, reconstructed_path

    priors = Priors() if a.prior == "default" else Priors(**SBC_NARROW)
    spec = build_spec(load_dataset(reconstructed_path()), "closed", alpha_law=a.alpha_law, priors=priors)
    sites = latent_sites(spec)
    pred = Predictive(spec.model, num_samples=a.reps)
    prior = jax.jit(lambda k: pred(k, y_soft=None, y_comp=None))(jax.random.PRNGKey(a.seed))
    prior = {k: np.asarray(v) for k, v in prior.items()}
    names = list(GLOBAL_SITES) + (["log10_alpha_ref", "alpha_n"] if a.alpha_law == "power" else [])
    n_p = spec.data.n_pressures
    cols = names + [f"log10_alpha[{i}]" for i in range(n_p)]

    n_iter = a.warmup + a.samples
    thin_idx = np.linspace(0, a.chains * a.samples - 1, a.L).astype(int)  # over the pooled (chain-major) draws

    def one_rep(key, truth, y_soft, y_comp):
        """Everything of one replication, traced once: Laplace metric at the truth, NUTS warmup + sampling of
        all chains (vmapped), constrained draws. Data, truth and key are arguments, so no recompilation."""
        y = {"y_soft": y_soft, "y_comp": y_comp}
        pe = lambda u: potential_energy(spec.model, (), y, u)  # noqa: E731
        u = unconstrain_fn(spec.model, (), y, truth)
        x0, unravel = ravel_pytree(u)
        h = jax.hessian(lambda x: pe(unravel(x)))(x0)
        h = 0.5 * (h + h.T)
        ev, vec = jnp.linalg.eigh(h)
        ev = jnp.maximum(jnp.abs(ev), 1e-8 * jnp.max(jnp.abs(ev)))
        imm = (vec / ev) @ vec.T
        ok = jnp.all(jnp.isfinite(imm))
        imm = jnp.where(ok, imm, jnp.eye(x0.shape[0]))
        chol = jnp.where(ok, (vec / jnp.sqrt(ev)), 0.0)
        init_kernel, sample_kernel = hmc(potential_fn=pe, algo="NUTS")

        def chain(k):
            k_start, k_init = jax.random.split(k)
            # Start: a draw from the Laplace approximation at the truth (not the truth itself).
            x_start = x0 + chol @ jax.random.normal(k_start, x0.shape)
            st = init_kernel(unravel(x_start), a.warmup, inverse_mass_matrix=imm, dense_mass=True,
                             target_accept_prob=0.9, regularize_mass_matrix=False, max_tree_depth=10, rng_key=k_init)

            def step(s, _):
                s = sample_kernel(s)
                return s, (s.z, s.diverging, s.num_steps)

            _, (zs, div, ns) = jax.lax.scan(step, st, None, length=n_iter)
            zs = jax.tree_util.tree_map(lambda z: z[a.warmup:], zs)
            return zs, jnp.sum(div[a.warmup:]), jnp.mean(ns[a.warmup:])

        zs, div, ns = jax.vmap(chain)(jax.random.split(key, a.chains))
        zs = jax.tree_util.tree_map(lambda z: z.reshape((-1,) + z.shape[2:])[thin_idx], zs)  # (L, ...)
        post = jax.vmap(lambda z: constrain_fn(spec.model, (), y, z, return_deterministic=True))(zs)
        return post, jnp.sum(div), jnp.mean(ns)

    batched = jax.jit(jax.vmap(one_rep))
    ranks = np.full((a.reps, len(cols)), -1)
    n_div = np.zeros(a.reps, int)
    steps = np.zeros(a.reps)
    t0 = time.perf_counter()
    keys = jax.random.split(jax.random.PRNGKey(a.seed + 1000), a.reps)
    for b0 in range(0, a.reps, a.batch):
        rs = np.arange(b0, min(b0 + a.batch, a.reps))
        pad = np.concatenate([rs, np.full(a.batch - len(rs), rs[-1])])  # fixed batch shape: one compilation
        truth = {k: jnp.asarray(prior[k][pad]) for k in sites}
        post, div, ns = batched(keys[pad], truth, jnp.asarray(prior["y_soft"][pad]), jnp.asarray(prior["y_comp"][pad]))
        post = {k: np.asarray(v) for k, v in post.items()}
        div, ns = np.asarray(div), np.asarray(ns)
        for j, r in enumerate(rs):
            n_div[r], steps[r] = int(div[j]), float(ns[j])
            tv = [float(prior[k][r]) for k in names] + list(np.asarray(prior["log10_alpha"][r]))
            pv = [post[k][j] for k in names] + [post["log10_alpha"][j][:, i] for i in range(n_p)]
            ranks[r] = [int(np.sum(p < t)) for p, t in zip(pv, tv)]
        print(f"{rs[-1] + 1}/{a.reps} replications, {time.perf_counter() - t0:.0f} s, divergences so far "
              f"{n_div.sum()}, mean leapfrog steps {steps[rs].mean():.1f}", flush=True)
    wall = time.perf_counter() - t0
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    edges = np.linspace(-0.5, a.L + 0.5, a.bins + 1)
    pvals = {}
    for j, c in enumerate(cols):
        h, _ = np.histogram(ranks[:, j], bins=edges)
        pvals[c] = float(chisquare(h).pvalue)
    allp = np.array(list(pvals.values()))
    print(f"SBC ({a.prior} prior, {a.alpha_law}): {a.reps} replications x {a.chains} chains x ({a.warmup}+{a.samples}), "
          f"L={a.L}, {a.bins} bins, total divergences {n_div.sum()} ({np.sum(n_div > 0)} replications with any), "
          f"{wall:.0f} s")
    for c in cols:
        print(f"  {c:>16s}: chi-square uniformity p = {pvals[c]:.3f}")
    print(f"  min p = {allp.min():.3f}; Bonferroni-corrected min p = {min(1.0, allp.min() * len(allp)):.3f}")
    stem = "sbc"
    res = {"prior": a.prior, "priors": priors.__dict__, "alpha_law": a.alpha_law, "reps": a.reps, "chains": a.chains,
           "warmup": a.warmup, "samples": a.samples, "L": a.L, "bins": a.bins, "wall_s": wall,
           "p_values": pvals, "min_p": float(allp.min()), "bonferroni_min_p": float(min(1.0, allp.min() * len(allp))),
           "batch": a.batch, "n_divergent_total": int(n_div.sum()), "reps_with_divergences": int(np.sum(n_div > 0)),
           "mean_leapfrog_steps": float(steps.mean()), "columns": cols, "ranks": ranks.tolist()}
    (out / f"{stem}.json").write_text(json.dumps(res, indent=1))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k = len(cols)
    nc = 4
    fig, axes = plt.subplots(int(np.ceil(k / nc)), nc, figsize=(3.2 * nc, 2.5 * np.ceil(k / nc)), squeeze=False)
    lo, hi = binom.ppf([0.005, 0.995], a.reps, 1 / a.bins)
    for ax, (j, c) in zip(axes.ravel(), enumerate(cols)):
        ax.hist(ranks[:, j], bins=edges, color="C0", alpha=0.8)
        ax.axhspan(lo, hi, color="0.85", zorder=-1)
        ax.axhline(a.reps / a.bins, color="k", lw=0.8)
        ax.set_title(f"{c} (p={pvals[c]:.2f})", fontsize=8)
        ax.set_xlabel(f"rank of truth among {a.L} draws")
        ax.set_ylabel("replications")
    for ax in axes.ravel()[k:]:
        ax.axis("off")
    fig.suptitle(f"SBC rank histograms (closed form, {a.alpha_law}, {a.prior} prior); band: 99% range if uniform")
    fig.tight_layout()
    fig.savefig(out / "sbc_ranks.png", dpi=110)
    print(f"wrote {out / (stem + '.json')}, {out / 'sbc_ranks.png'}")


if __name__ == "__main__":
    main()
