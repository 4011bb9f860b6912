"""Is the calibration of a dissipation material biased? Repeated noise at one truth, the MAP and its Laplace sd.

The materials set (benchmarks/materials.py) finds the truths of its materials with dissipation (1, 7, 11) outside
their 94 % HDIs more often than 6 %, and along one direction (chi0 above the truth, log10 epsM and the baselines
below). A posterior can be off by a fluctuation of the noise or by a bias of the model or likelihood. This study
tells the two apart at one material: its data are remade many times at the same truth (the element table's
predictions there, which equal the direct solves that made the material's data to < 1e-3 noise sd, plus fresh
Gaussian noise of the file's sigma), and each copy gets the MAP as `stzjax calibrate` runs it (fit_map at its
defaults) and the Laplace sd there. Over the copies, z = (MAP - truth) / Laplace sd has mean 0 per parameter where
there is no bias (the MAP of a regular model is unbiased to O(1/n)); a bias shows as a mean of z away from 0 by
more than its standard error, the same sign as the materials' offsets.

    python benchmarks/map_coverage.py                 # material 11, 20 copies -> results/map_coverage.json
    python benchmarks/map_coverage.py --material 1 --copies 10
    python benchmarks/map_coverage.py --noise-scale 0 --copies 1   # the data without noise: where is the mode?
    python benchmarks/map_coverage.py --noise-scale 0 --copies 1 --nuts   # ... and the posterior mean
    python benchmarks/map_coverage.py --noise-scale 0 --copies 1 --baseline-prior flat_in_Q   # which prior moves it
    python benchmarks/map_coverage.py --noise-scale 0 --copies 1 --baseline-prior log_normal  # the earlier prior

--baseline-prior replaces the baselines' prior (for this study only) by one flat in Q0^-1 or flat in log Q0^-1 (a
density 1/Q0^-1), in the same sampled coordinate t, to tell whether the baselines' prior is what moves the MAP. Those
priors cannot be drawn from, so there the MAP starts at the truth (a single start, no global stage); with the
production prior a start at the truth reaches the same mode as the default search (checked on material 11's data).
"log_normal" is the production prior before the half-normal replaced it (log10 Q0^-1 ~ Normal(-2.5, 1)), the one
that moved the MAP (results files of this study made before that change, with "production" in them, used it).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"
BASELINE_PRIORS = ("production", "flat_in_Q", "flat_in_logQ", "log_normal")
#: the earlier production prior of the baselines: log10 Q0^-1 ~ Normal(LOG_NORMAL_LOC, LOG_NORMAL_SCALE)
LOG_NORMAL_LOC, LOG_NORMAL_SCALE = -2.5, 1.0


def replaced_baselines(kind: str):
    """calibration.model.qinv_baselines with the prior on Q0^-1 flat in Q0^-1 or in log Q0^-1, sampled in the same
    coordinate t (Q0^-1 = c softplus(t)); t's own site gets a Normal(0, 1e6) (flat where it matters, and drawable,
    which fit_map's prior draws need). "log_normal": the earlier production prior, in the same coordinate (drawable,
    so the MAP is the default search)."""
    import jax
    import jax.numpy as jnp
    import numpyro
    import numpyro.distributions as dist

    from stzjax.calibration.model import qinv0_scale
    from stzjax.calibration.model import qinv_baselines as production

    def qinv_baselines(priors, data):
        if kind == "log_normal":
            ln10 = float(np.log(10.0))
            return production(priors, data, q0_prior=dist.LogNormal(LOG_NORMAL_LOC * ln10, LOG_NORMAL_SCALE * ln10))
        c = jnp.asarray(qinv0_scale(priors, data))
        with numpyro.plate("diss_condition", len(data.diss_rows)):
            t = numpyro.sample("qinv0_coordinate", dist.Normal(0.0, 1e6))
        q = c * jax.nn.softplus(t)
        log_dq_dt = jnp.log(c) + jax.nn.log_sigmoid(t)  # density in t of a prior flat in Q0^-1
        numpyro.factor("baseline_prior", jnp.sum(log_dq_dt if kind == "flat_in_Q" else log_dq_dt - jnp.log(q)))
        return numpyro.deterministic("log10_Qinv0", jnp.log10(q))

    return qinv_baselines


def truth_start(truth: dict, spec) -> dict:
    """The truth as values of the model's latent sites (power alpha law, every alpha on the law)."""
    from stzjax.calibration.model import qinv0_coordinate, qinv0_scale

    d = spec.data
    start = {k: truth[k] for k in ("chi0", "chi1_S", "chi1_P", "log10_p0", "log10_epsM", "alpha_n")}
    start["alpha_lag_ref"] = d.omega_law_ref / 10.0 ** truth["log10_alpha_ref"]
    start["alpha_scatter_z"] = np.zeros(len(d.pressures))
    if "log10_Qinv0" in truth:
        start["qinv0_coordinate"] = np.asarray(qinv0_coordinate(np.asarray(truth["log10_Qinv0"]),
                                                                qinv0_scale(spec.priors, d)))
    return start


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--material", type=int, default=11)
    ap.add_argument("--copies", type=int, default=20)
    ap.add_argument("--model", default="nonlinear")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--noise-scale", type=float, default=1.0,
                    help="noise of the copies in units of the file's sigma (0: the predictions at the truth themselves)")
    ap.add_argument("--nuts", action="store_true", help="also run_nuts at its defaults per copy: posterior mean z")
    ap.add_argument("--baseline-prior", choices=BASELINE_PRIORS, default="production")
    ap.add_argument("--out", default=str(RESULTS))
    a = ap.parse_args(argv)
    import stzjax

    stzjax.configure()
    import jax
    import jax.numpy as jnp
    from jax.flatten_util import ravel_pytree
    from numpyro.infer.util import constrain_fn

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import materials

    from stzjax.cache import enable_compilation_cache
    from stzjax.calibration import fit_map, run_nuts
    from stzjax.calibration.build import build_spec
    from stzjax.calibration.spec import predict_points
    from stzjax.data import as_dataset
    from stzjax.files import write_atomic

    enable_compilation_cache()
    if a.baseline_prior != "production":
        import stzjax.calibration.model as model

        model.qinv_baselines = replaced_baselines(a.baseline_prior)
    m = materials.draw_materials(a.material + 1, materials.DEFAULT_SEED)[a.material]
    ds = as_dataset(RESULTS / "materials_data" / f"material_{a.material}")
    if m["dissipation"]:  # the baselines make_dataset drew (its seed: the set's + 100 x index)
        m["qinv0"] = materials.baseline_losses(materials.DEFAULT_SEED + 100 * a.material, len(ds.conditions))
    spec = build_spec(ds, model=a.model)
    truth = materials.truths(m, spec)
    d = spec.data
    at_truth = predict_points(spec, {k: jnp.asarray(v) for k, v in truth.items()}, d.cond_idx, d.f)
    families = [("soft", "softening")] + ([("comp", "compaction")] if d.n_comp else []) + (
        [("diss", "q_inverse")] if d.n_diss else [])
    mean = {fam: np.asarray(getattr(at_truth, key))[d.family_slice(fam)] for fam, key in families}
    sigma = {fam: np.asarray(getattr(d, f"sigma_{fam}"), float) for fam, _ in families}
    # how far the material's own data lie from the predictions at the truth (noise sd units): ~N(0, 1) if the
    # predictions are the generator's
    own = {fam: float(np.std((np.asarray(getattr(d, f"y_{fam}")) - mean[fam]) / sigma[fam])) for fam, _ in families}
    names = list(truth)
    rng = np.random.default_rng(a.seed)
    rows = []
    t0 = time.perf_counter()
    for copy in range(a.copies):
        y = {f"y_{fam}": mean[fam] + a.noise_scale * sigma[fam] * rng.standard_normal(mean[fam].shape)
             for fam, _ in families}
        sp = dataclasses.replace(spec, data=dataclasses.replace(d, **y))
        r = (fit_map(sp, seed=copy) if a.baseline_prior in ("production", "log_normal")
             else fit_map(sp, seed=copy, start=truth_start(truth, sp), n_restarts=1, n_global=0))
        cov = np.asarray(r.laplace().covariance)
        x_map, unravel = ravel_pytree({k: jnp.asarray(v) for k, v in r.unconstrained.items()})
        u = np.random.default_rng(copy).multivariate_normal(np.asarray(x_map), cov, size=2000)
        con = jax.vmap(lambda x: constrain_fn(sp.model, (), sp.observed, unravel(x), return_deterministic=True))(
            jnp.asarray(u))
        row = {"copy": copy, "map_log_density": float(r.log_density), "z": {}}
        for k in names:
            sd = np.asarray(con[k]).reshape(2000, -1).std(0)
            est = np.atleast_1d(np.asarray(r.values[k], float)).reshape(-1)
            row["z"][k] = list((est - np.atleast_1d(np.asarray(truth[k], float))) / sd)
        if a.nuts:  # the posterior's mean and sd instead of the MAP and the Laplace sd
            post = run_nuts(sp, init=r, seed=copy)
            row["nuts_notes"], row["posterior_mean_z"] = post.notes, {}
            for k in names:
                x = np.asarray(post.samples[k], float).reshape(-1, int(np.size(truth[k])))
                row["posterior_mean_z"][k] = list((x.mean(0) - np.atleast_1d(np.asarray(truth[k], float))) / x.std(0))
        rows.append(row)
        print(f"copy {copy}: " + " ".join(f"{k}:{np.mean(v):+.2f}" for k, v in row["z"].items()), flush=True)
    summary = {}
    for k in names:
        z = np.array([r["z"][k] for r in rows])  # (copies, size)
        summary[k] = {"mean_z": list(z.mean(0)), "se_mean_z": list(z.std(0, ddof=1) / np.sqrt(len(z))),
                      "sd_z": list(z.std(0, ddof=1))}
        if a.nuts:
            summary[k]["mean_posterior_mean_z"] = list(np.mean([r["posterior_mean_z"][k] for r in rows], axis=0))
    doc = {"study": "map_coverage", "material": a.material, "model": a.model, "copies": a.copies, "seed": a.seed,
           "noise_scale": a.noise_scale, "baseline_prior": a.baseline_prior,
           "own_data_residual_sd": own, "summary": summary, "copies_z": rows, "wall_s": time.perf_counter() - t0,
           "commit": materials._commit(),
           "machine": {"machine": platform.machine(), "platform": platform.platform(), "python": sys.version.split()[0],
                       "cpu_count": os.cpu_count()}}
    tag = (("" if a.noise_scale == 1.0 else f"_noise{a.noise_scale:g}") + ("_nuts" if a.nuts else "")
           + ("" if a.baseline_prior == "production" else f"_{a.baseline_prior}"))
    write_atomic(Path(a.out) / f"map_coverage_{a.material}{tag}.json", lambda t: t.write_text(json.dumps(doc, indent=1)))
    for k in names:
        s = summary[k]
        print(f"{k:>16s}: mean z " + ", ".join(f"{mz:+.2f} +- {se:.2f}" for mz, se in zip(s["mean_z"], s["se_mean_z"]))
              + "; sd z " + ", ".join(f"{v:.2f}" for v in s["sd_z"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
