"""The sampled coordinate of the dissipation baselines: log10 Q0^-1 (before) against t = softplus^-1(Q0^-1 / c).

calibration.model samples each condition's baseline Q0^-1 as t, Q0^-1 = c softplus(t) with c the condition's noise
sd (the prior on Q0^-1 is the same either way: the production prior's; the model's docstring says why). This study measures what
the coordinate changes, on one dataset with dissipation, the materials set's material 1 (benchmarks/materials.py:
direct element solves, 8 baselines, 224 points), nonlinear (table) model: for each coordinate, in its own process
(compiled functions are cached by spec), the MAP as `stzjax calibrate` runs it, then the whitened NUTS without the
divergence remedy and without extensions (the geometry alone), 4 chains x (1000 + 1000), seeds 0 and 1 (divergence
counts vary much from seed to seed: two are a hint of that spread, not its measure). Recorded per coordinate and
seed: wall time of the sampling, leapfrog steps per draw, divergent draws, the smallest bulk / tail ESS of the
summary's parameters, per baseline the posterior sd over the Laplace approximation's sd in the sampled coordinate
and the shift of the posterior mean from the MAP in Laplace sds, and the posterior mean and sd of log10 Q0^-1 (the
same posterior either way: they must agree within Monte Carlo error).

    python benchmarks/baseline_coordinate.py      # -> results/baseline_coordinate.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"
DATASET = RESULTS / "materials_data" / "material_1"
COORDINATES = ("log", "softplus")


def log_coordinate_baselines(priors, data):
    """The earlier coordinate, for comparison: log10 Q0^-1 sampled directly (the same prior on Q0^-1)."""
    import numpy as np
    import numpyro
    import numpyro.distributions as dist

    log10 = [dist.transforms.ExpTransform().inv, dist.transforms.AffineTransform(0.0, 1.0 / np.log(10.0))]
    with numpyro.plate("diss_condition", len(data.diss_rows)):
        return numpyro.sample("log10_Qinv0", dist.TransformedDistribution(dist.HalfNormal(priors.qinv0_prior_scale),
                                                                          log10))


def measure(coordinate: str, num_warmup: int, num_samples: int, seeds) -> list[dict]:
    import stzjax

    stzjax.configure()
    from stzjax.calibration.nuts import request_host_devices

    request_host_devices(4)
    import jax.numpy as jnp
    from jax.flatten_util import ravel_pytree

    import stzjax.calibration.model as model
    from stzjax.cache import enable_compilation_cache
    from stzjax.calibration import CalibrationConfig, run_nuts
    from stzjax.calibration.build import build_spec
    from stzjax.calibration.nuts import max_rhat, min_ess
    from stzjax.calibration.run import _map
    from stzjax.calibration.spec import sampled_names
    from stzjax.data import as_dataset

    enable_compilation_cache()
    if coordinate == "log":
        model.qinv_baselines = log_coordinate_baselines
    site = "log10_Qinv0" if coordinate == "log" else "qinv0_coordinate"
    cfg = CalibrationConfig().replace(model="nonlinear")
    spec = build_spec(as_dataset(DATASET), cfg)
    t = time.perf_counter()
    m = _map(spec, cfg)
    map_s = time.perf_counter() - t
    lap = m.laplace()
    x_map, unravel = ravel_pytree({k: jnp.asarray(v) for k, v in m.unconstrained.items()})
    w = np.asarray(lap.whitening)
    lap_sd = unravel(jnp.asarray(np.sqrt(np.sum(w**2, axis=1))))[site]
    names = sampled_names(spec)
    runs = []
    for seed in seeds:
        res = run_nuts(spec, cfg.nuts, init=m, seed=seed, num_warmup=num_warmup, num_samples=num_samples,
                       divergence_remedy=False, max_extensions=0)
        s = res.samples
        x = np.asarray(s[site]).reshape(-1, np.shape(s[site])[-1])  # the sampled coordinate (real support)
        q = np.asarray(s["log10_Qinv0"]).reshape(x.shape)
        bulk, tail = min_ess(s, names)
        runs.append({"coordinate": coordinate, "seed": seed, "sampled_site": site, "map_s": map_s,
                     "nuts_s": res.wall_s, "chain_method": res.chain_method,
                     "steps_per_draw": float(np.mean(res.extra["num_steps"])), "n_divergent": int(res.n_divergent),
                     "draws": int(x.shape[0]), "min_ess_bulk": bulk, "min_ess_tail": tail,
                     "max_rhat": max_rhat(s, names), "sd_over_laplace_sd": list(x.std(0) / np.asarray(lap_sd)),
                     "mean_shift_in_laplace_sd": list((x.mean(0) - np.asarray(m.unconstrained[site]))
                                                      / np.asarray(lap_sd)),
                     "log10_Qinv0_mean": list(q.mean(0)), "log10_Qinv0_sd": list(q.std(0))})
    return runs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--warmup", type=int, default=1000)
    ap.add_argument("--samples", type=int, default=1000)
    ap.add_argument("--seeds", default="0,1")
    ap.add_argument("--one", choices=COORDINATES, help=argparse.SUPPRESS)  # internal: one coordinate, JSON to stdout
    a = ap.parse_args(argv)
    if a.one:
        seeds = [int(x) for x in a.seeds.split(",")]
        print("RESULT " + json.dumps(measure(a.one, a.warmup, a.samples, seeds)), flush=True)
        return 0
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from materials import _commit

    from stzjax.files import write_atomic

    runs = []
    for coordinate in COORDINATES:
        out = subprocess.run([sys.executable, __file__, "--one", coordinate, "--warmup", str(a.warmup), "--samples",
                              str(a.samples), "--seeds", a.seeds], capture_output=True, text=True, check=True).stdout
        for r in json.loads(next(line for line in out.splitlines() if line.startswith("RESULT "))[len("RESULT "):]):
            runs.append(r)
            print(f"{coordinate}, seed {r['seed']}: NUTS {r['nuts_s']:.1f} s, {r['steps_per_draw']:.1f} steps a draw, "
                  f"{r['n_divergent']} divergent, ESS {r['min_ess_bulk']:.0f} / {r['min_ess_tail']:.0f}, sd / Laplace "
                  f"sd {min(r['sd_over_laplace_sd']):.2f} .. {max(r['sd_over_laplace_sd']):.2f}", flush=True)
    # the same posterior: per baseline and seed, the difference of the two coordinates' means in units of their Monte
    # Carlo error (the larger sd over the square root of the smaller bulk ESS)
    differences = []
    for seed in sorted({r["seed"] for r in runs}):
        lo, sp = (next(r for r in runs if r["seed"] == seed and r["coordinate"] == c) for c in COORDINATES)
        mc = (np.maximum(lo["log10_Qinv0_sd"], sp["log10_Qinv0_sd"])
              / np.sqrt(min(lo["min_ess_bulk"], sp["min_ess_bulk"])))
        differences.append(list(np.abs(np.subtract(lo["log10_Qinv0_mean"], sp["log10_Qinv0_mean"])) / mc))
    doc = {"study": "baseline_coordinate", "dataset": str(DATASET.relative_to(RESULTS.parent.parent)),
           "model": "nonlinear", "chains": 4, "num_warmup": a.warmup, "num_samples": a.samples, "runs": runs,
           "posterior_mean_difference_in_mc_error": differences, "commit": _commit(),
           "machine": {"machine": platform.machine(), "platform": platform.platform(), "python": sys.version.split()[0],
                       "cpu_count": os.cpu_count()}}
    write_atomic(Path(a.out) / "baseline_coordinate.json", lambda t: t.write_text(json.dumps(doc, indent=1)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
