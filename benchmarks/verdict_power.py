"""Power of the verdict ("Does the model fit the data?"): how large a misfit must be before the closed form's verdict
catches it. The false-alarm rate (benchmarks/fit_check_false_alarm.py) is the other half of the same rule.

    python benchmarks/verdict_power.py                   # both families, 20 noise replications per size
    python benchmarks/verdict_power.py --family distortion --reps 10
    python benchmarks/verdict_power.py --tiny --out /tmp/w   # one size of each family, short chains (a smoke run)

Misfits of known size, made by code the closed form does not share, on a material of benchmarks/materials.py (the
first acceptable draw of its seeded stream: far from the paper's values, its own cell, pressures and noise), each
calibrated with the closed form at the defaults of `stzjax calibrate` (MAP, NUTS 4 x (1000 + 1000)):

- distortion: the closed form's own curves plus noise, plus on every softening curve k noise sd times a ramp in
  log f from -1 at the curve's lowest drive to +1 at its highest (a wrong shape, not noise); size k in sd.
- element: the curves made by direct nonlinear element solves (stzjax.forward.element_observables, the
  strain-controlled element) up to a drive f_max that grows; size the largest |element - closed form| over the
  points at the truth, in noise sd.

Per size and family: the detection rate (the verdict fails) over the replications (noise seeds) with its
Clopper-Pearson 95 % interval, and the smallest size whose rate reaches 90 %. Replications are appended to
verdict_power_runs.jsonl as they finish, every size's replication r before any size's r + 1 (a killed run started
again resumes; each records its commit; a run with a smaller --reps summarizes the replications already made).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

RESULTS = Path(__file__).resolve().parent / "results"
#: distortion sizes (noise sd) and the element family's drive ranges (multiples of the material's own f_max)
SIZES_SD = (0.0, 0.5, 1.0, 1.5, 2.0, 3.0)
F_MAX_FACTORS = (0.05, 0.1, 0.2, 0.35, 0.6, 1.0)
DETECT = 0.9


def closed_dataset(m: dict, seed: int):
    """The material's curves by the closed form plus its noise (the drives and pressures of materials.make_dataset)."""
    import materials

    from stzjax.synthetic import generate_synthetic

    params, alpha, v0_of, _ = materials.conditions_of(m)
    press = m["pressures_Pa"]
    return generate_synthetic(params, pressures_Pa=press, alpha_of_p=list(alpha),
                              f_soft=np.geomspace(1e-6, m["f_max"], 12), f_comp=np.geomspace(1e-6, m["f_max"] / 3, 8),
                              comp_pressures_Pa=[press[1], press[-2]], noise_soft=m["noise_soft"],
                              noise_comp=m["noise_comp"], seed=seed, L=m["L_m"], rho=m["rho"], v0_of=v0_of,
                              provenance="benchmarks/verdict_power.py: the closed form plus noise, then distorted")


def study_material(m: dict) -> dict:
    """m with its compaction noise: 3 % of its largest |dV/V| by the closed form (materials.make_dataset's rule)."""
    dv = np.asarray(closed_dataset(dict(m, noise_soft=0.0, noise_comp=0.0), 0).compaction.value)
    return dict(m, noise_comp=0.03 * float(np.max(np.abs(dv))))


def distorted(ds, k_sd: float):
    """ds with every softening curve moved by k_sd noise sd times a ramp in log f (-1 at its lowest drive, +1 at its
    highest)."""
    s = ds.softening
    lf = np.log(np.asarray(s.f_hat))
    ramp = np.zeros_like(lf)
    for c in np.unique(s.cond_idx):
        at = s.cond_idx == c
        lo, hi = lf[at].min(), lf[at].max()
        ramp[at] = 2.0 * (lf[at] - lo) / (hi - lo) - 1.0
    value = np.asarray(s.value) + k_sd * np.asarray(s.sigma) * ramp
    return dataclasses.replace(ds, softening=dataclasses.replace(s, value=value), path=None)


def misfit_sd(m: dict, ds) -> float:
    """The largest |element - closed form| over the softening and compaction points at the truth, in noise sd: the
    size of the misfit that element-made data present to the closed form."""
    import jax

    import materials

    from stzjax.calibration import build_spec
    from stzjax.calibration.spec import predict_points
    from stzjax.forward import element_observables

    spec = build_spec(ds, "closed")
    d = spec.data
    truth = {k: np.asarray(v, float) for k, v in materials.truths(m, spec).items()}
    closed = predict_points(spec, truth, d.cond_idx, d.f)
    params, alpha, _, _ = materials.conditions_of(m)
    cond = d.conditions(np.asarray(alpha))
    worst = 0.0
    for fam, attr in (("soft", "softening"), ("comp", "compaction")):
        sl = d.family_slice(fam)
        cidx, f = d.cond_idx[sl], d.f[sl]
        model, sd = np.asarray(closed.of(fam))[sl], np.asarray(d.family_sigma(fam))
        for c in np.unique(cidx):  # one batched element solve per condition
            at = cidx == c
            el = np.asarray(getattr(element_observables(params, jax.tree.map(lambda x: x[int(c)], cond), f[at]),
                                    attr))
            worst = max(worst, float(np.max(np.abs(el - model[at]) / sd[at])))
    return worst


def element_dataset(m: dict, factor: float, seed: int):
    import materials

    return materials.make_dataset(dict(m, f_max=m["f_max"] * factor, dissipation=False), seed)


def clopper_pearson(k: int, n: int) -> list[float]:
    from fit_check_false_alarm import clopper_pearson as cp

    return list(cp(k, n))


def summarize(rows: list[dict]) -> dict:
    out = {}
    for family in ("distortion", "element"):
        sizes = sorted({r["size"] for r in rows if r["family"] == family})
        table = []
        for s in sizes:
            rs = [r for r in rows if r["family"] == family and r["size"] == s]
            k = sum(not r["passes"] for r in rs)
            table.append({"size": s, "misfit_sd": float(np.median([r["misfit_sd"] for r in rs])), "n": len(rs),
                          "detected": k, "rate": k / len(rs), "rate_ci95": clopper_pearson(k, len(rs))})
        caught = [t["misfit_sd"] for t in table if t["rate"] >= DETECT]
        out[family] = {"sizes": table, "smallest_caught_90_sd": min(caught) if caught else None}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--family", choices=("distortion", "element", "both"), default="both")
    ap.add_argument("--reps", type=int, default=20, help="noise replications per size (default 20)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="results folder (default benchmarks/results; --tiny: a new temporary "
                    "folder)")
    ap.add_argument("--tiny", action="store_true", help="one size of each family, one replication, NUTS 1 x (20 + 20)")
    a = ap.parse_args(argv)
    if a.out is None:
        a.out = tempfile.mkdtemp(prefix="stzjax-verdict-power-tiny-") if a.tiny else str(RESULTS)
    import stzjax

    stzjax.configure()
    from stzjax.cache import enable_compilation_cache
    from stzjax.calibration import run_calibration
    from stzjax.calibration.checks import VERDICT_RULE
    from stzjax.calibration.nuts import request_host_devices

    request_host_devices(4)
    enable_compilation_cache()
    import materials

    from _common import commit, machine

    m = study_material(materials.draw_materials(1, materials.DEFAULT_SEED)[0])
    kw = dict(num_warmup=20, num_samples=20, num_chains=1, n_restarts=2) if a.tiny else {}
    families = ("distortion", "element") if a.family == "both" else (a.family,)
    plan = [(fam, s) for fam in families for s in ((SIZES_SD[-1],) if fam == "distortion" else (F_MAX_FACTORS[-1],))
            ] if a.tiny else [(fam, s) for fam in families for s in (SIZES_SD if fam == "distortion" else F_MAX_FACTORS)]
    reps = 1 if a.tiny else a.reps
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = "verdict_power_tiny" if a.tiny else "verdict_power"
    log = out / f"{stem}_runs.jsonl"
    rows = [json.loads(x) for x in log.read_text().splitlines() if x.strip()] if log.exists() else []
    done = {(r["family"], r["size"], r["rep"]) for r in rows}
    t0 = time.perf_counter()
    # replication-major: a run stopped early has the same number of replications at every size
    for rep in range(reps):
        for fam, size in plan:
            if (fam, size, rep) in done:
                continue
            seed = a.seed + 1000 * rep + (0 if fam == "distortion" else 500)
            t = time.perf_counter()
            ds = distorted(closed_dataset(m, seed), size) if fam == "distortion" else element_dataset(m, size, seed)
            size_sd = size if fam == "distortion" else misfit_sd(m, ds)
            res = run_calibration(ds, model="closed", seed=seed, figures=False, verbose=False, n_curve_draws=20, **kw)
            row = {"family": fam, "size": size, "rep": rep, "misfit_sd": size_sd, "passes": bool(res.fit.ok),
                   "failures": res.fit.failures, "sampler_ok": bool(res.diagnostics.ok),
                   "seconds": time.perf_counter() - t, "commit": commit()}
            rows.append(row)
            with open(log, "a") as fh:
                fh.write(json.dumps(row) + "\n")
            print(f"{fam} size {size:g} rep {rep}: misfit {size_sd:.2f} sd, verdict "
                  f"{'passes' if row['passes'] else 'FAILS'} ({row['seconds']:.0f} s)", flush=True)
    summary = summarize(rows)
    doc = {"study": "verdict_power", "mode": "tiny" if a.tiny else "full", "rule": VERDICT_RULE,
           "material": {k: v for k, v in m.items() if not isinstance(v, np.ndarray)}, "reps_planned": reps,
           "reps": min((t["n"] for f in summary.values() for t in f["sizes"]), default=0),
           "settings": kw or "the defaults of stzjax calibrate", "summary": summary,
           "commits": sorted({r["commit"] for r in rows}), "wall_s": time.perf_counter() - t0, "machine": machine()}
    (out / f"{stem}.json").write_text(json.dumps(doc, indent=1))
    for fam, s in doc["summary"].items():
        for t in s["sizes"]:
            print(f"{fam}: misfit {t['misfit_sd']:.2f} sd: caught {t['detected']}/{t['n']} "
                  f"[{t['rate_ci95'][0]:.2f}, {t['rate_ci95'][1]:.2f}]")
        print(f"{fam}: smallest misfit caught in >= {DETECT:.0%}: {s['smallest_caught_90_sd']} sd")
    print(f"wrote {out / (stem + '.json')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
