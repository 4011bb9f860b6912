"""Simulation-based calibration of the closed-form model (Talts et al. 2018).

For each replication: draw parameters from the prior, simulate a dataset with the shipped design
(pressures, f grids, file sigma), run NUTS (one compiled sampler, data as dynamic arguments), and
record the rank of the true value among L thinned posterior draws. Uniform ranks <=> calibrated
inference. Prints per-parameter chi-square uniformity p-values and writes a rank-histogram PNG.

    python benchmarks/sbc.py [--reps 100] [--alpha-law power] [--out results/sbc]

Chains start at the simulated truth (a common SBC shortcut that saves the per-replication MAP);
with adequate warmup the ranks do not depend on the start, and rank non-uniformity would show if
they did.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=100)
    ap.add_argument("--alpha-law", default="power", choices=("free", "power"))
    ap.add_argument("--warmup", type=int, default=300)
    ap.add_argument("--samples", type=int, default=300)
    ap.add_argument("--chains", type=int, default=2)
    ap.add_argument("--L", type=int, default=99, help="thinned posterior draws per rank")
    ap.add_argument("--bins", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="results/sbc")
    ap.add_argument("--verbose", action="store_true")
    ap.add_argument("--prior", default="narrow", choices=("narrow", "default"),
                    help="narrow: priors around the paper's values (SBC checks the inference for the (prior, "
                         "likelihood) pair used; the default priors include regions, e.g. chi0 -> 0.2, where the "
                         "softening saturates and NUTS hits its maximum tree depth)")
    a = ap.parse_args()

    import jax
    import jax.numpy as jnp
    from numpyro.infer import MCMC, NUTS, Predictive
    from scipy.stats import chisquare

    from stzjax.calibration.model import GLOBAL_SITES, build_spec, latent_sites
    from stzjax.data import load_dataset, reconstructed_path

    from stzjax.calibration.model import Priors

    priors = Priors() if a.prior == "default" else Priors(
        chi0_loc=0.065, chi0_scale=0.005, chi1_loc=0.015, chi1_scale=0.004, log10_p0_loc=31.3,
        log10_p0_scale=0.5, log10_epsM_loc=7.3, log10_epsM_scale=0.3, log10_alpha_ref_loc=4.7,
        log10_alpha_ref_scale=0.3, alpha_n_loc=0.5, alpha_n_scale=0.1, alpha_scatter_scale=0.05,
        log10_alpha_low=3.5, log10_alpha_high=6.0)
    spec = build_spec(load_dataset(reconstructed_path()), "closed", alpha_law=a.alpha_law, priors=priors)
    sites = latent_sites(spec)
    prior = Predictive(spec.model, num_samples=a.reps)(jax.random.PRNGKey(a.seed))
    names = list(GLOBAL_SITES) + (["log10_alpha_ref", "alpha_n"] if a.alpha_law == "power" else [])
    n_p = spec.data.n_pressures
    cols = names + [f"log10_alpha[{i}]" for i in range(n_p)]
    from numpyro.infer.util import unconstrain_fn

    mcmc = MCMC(NUTS(spec.model, dense_mass=True, target_accept_prob=0.9), num_warmup=a.warmup,
                num_samples=a.samples, num_chains=a.chains, chain_method="vectorized", progress_bar=False,
                jit_model_args=True)
    ranks = np.full((a.reps, len(cols)), -1)
    n_div = np.zeros(a.reps, int)
    t0 = time.perf_counter()
    for r in range(a.reps):
        truth = {k: prior[k][r] for k in sites}
        y = {"y_soft": prior["y_soft"][r], "y_comp": prior["y_comp"][r]}
        u = unconstrain_fn(spec.model, (), y, truth)
        init = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (a.chains,) + jnp.shape(x)), u)
        mcmc.run(jax.random.PRNGKey(a.seed + 1000 + r), init_params=init, extra_fields=("diverging", "num_steps"), **y)
        s = mcmc.get_samples()
        if a.verbose:
            print(f"rep {r}: {time.perf_counter() - t0:.1f} s, mean leapfrog steps "
                  f"{np.mean(mcmc.get_extra_fields()['num_steps']):.0f}", flush=True)
        n_div[r] = int(np.sum(mcmc.get_extra_fields()["diverging"]))
        n = len(s["chi0"])
        idx = np.linspace(0, n - 1, a.L).astype(int)
        vals = {k: np.asarray(s[k])[idx] for k in names}
        la = np.asarray(s["log10_alpha"])[idx]
        tv = [float(prior[k][r]) for k in names] + list(np.asarray(prior["log10_alpha"][r]))
        post = [vals[k] for k in names] + [la[:, i] for i in range(n_p)]
        ranks[r] = [int(np.sum(p < t)) for p, t in zip(post, tv)]
        if (r + 1) % 10 == 0:
            print(f"{r + 1}/{a.reps} replications, {time.perf_counter() - t0:.0f} s, divergences so far {n_div.sum()}",
                  flush=True)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    np.savez(out / "sbc_ranks.npz", ranks=ranks, columns=np.array(cols), n_div=n_div)
    edges = np.linspace(-0.5, a.L + 0.5, a.bins + 1)
    pvals = {}
    for j, c in enumerate(cols):
        h, _ = np.histogram(ranks[:, j], bins=edges)
        pvals[c] = float(chisquare(h).pvalue)
    print(f"SBC: {a.reps} replications, L={a.L}, {a.bins} bins, total divergences {n_div.sum()} "
          f"({np.sum(n_div > 0)} replications with any), {time.perf_counter() - t0:.0f} s")
    for c in cols:
        print(f"  {c:>16s}: chi-square uniformity p = {pvals[c]:.3f}")
    allp = np.array(list(pvals.values()))
    print(f"  min p = {allp.min():.3f}; Bonferroni-corrected min p = {min(1.0, allp.min() * len(allp)):.3f}")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k = len(cols)
    nc = 4
    fig, axes = plt.subplots(int(np.ceil(k / nc)), nc, figsize=(3.2 * nc, 2.5 * np.ceil(k / nc)), squeeze=False)
    expected = a.reps / a.bins
    from scipy.stats import binom

    lo, hi = binom.ppf([0.005, 0.995], a.reps, 1 / a.bins)
    for ax, (j, c) in zip(axes.ravel(), enumerate(cols)):
        ax.hist(ranks[:, j], bins=edges, color="C0", alpha=0.8)
        ax.axhspan(lo, hi, color="0.85", zorder=-1)
        ax.axhline(expected, color="k", lw=0.8)
        ax.set_title(f"{c} (p={pvals[c]:.2f})", fontsize=8)
        ax.set_xlabel(f"rank of truth among {a.L} draws")
        ax.set_ylabel("replications")
    for ax in axes.ravel()[k:]:
        ax.axis("off")
    fig.suptitle(f"SBC rank histograms (closed form, {a.alpha_law}); band: 99% range under uniformity")
    fig.tight_layout()
    fig.savefig(out / "sbc_ranks.png", dpi=110)
    print(f"wrote {out / 'sbc_ranks.png'}")


if __name__ == "__main__":
    main()
