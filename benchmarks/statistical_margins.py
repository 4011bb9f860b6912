"""How much room three statistical tests have, each measured over >= 20 seeds of the random quantity it tests
(the recovery tests have their own study, recovery_margin.py):

- packing: tests/test_calibration.py::test_packing_bound_narrows_the_prior_by_its_stated_rule asserts quantiles of
  2000 prior draws (seed 0) against the ranges the prior must span; here prior_draws seeds 0 .. n-1.
- scene: tests/test_scenes.py::test_softening_scene_curves_match_data_within_noise asserts 0.6 < mean z^2 < 1.5 for
  the shipped softening points against the softening scene; here the reconstruction's noise seeds 0 .. n-1 (the
  scene's curves do not depend on the noise, so they are computed once).
- extract: tests/test_extract.py::test_extracted_dataset_calibrates_to_the_generating_parameters asserts the
  closed-form MAP of an extracted dataset within 4 Laplace sd of the generating chi0, chi1 and alpha(p); here the
  sweeps' noise seeds 0 .. n-1 (each: generate, extract, MAP with 8 restarts, 2000 Laplace draws).

    python benchmarks/statistical_margins.py                 # 20 seeds each -> results/statistical_margins.json
    python benchmarks/statistical_margins.py --tiny --out /tmp/w   # 2 seeds each (a smoke run)
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"

#: the test's thresholds: (site, quantile, "<" or ">", bound)
PACKING_BOUNDS = (("chi0", 0.0, "<", 0.035), ("chi0", 0.995, ">", 0.12), ("log10_p0", 0.01, "<", 28.0),
                  ("log10_p0", 0.99, ">", 34.0), ("log10_epsM", 0.01, "<", 5.5), ("log10_epsM", 0.99, ">", 8.5))
SCENE_BAND = (0.6, 1.5)
EXTRACT_Z = 4.0
#: the extraction test's baseline loss (tests/test_extract.py QINV0)
QINV0 = 5e-3


def packing(seeds) -> dict:
    from stzjax.calibration import build_spec
    from stzjax.calibration.posterior import prior_draws
    from stzjax.data import load_dataset, reconstructed_path

    spec = build_spec(load_dataset(reconstructed_path()), "closed")
    rows = []
    for s in seeds:
        d = prior_draws(spec, num_samples=2000, seed=s)
        rows.append({"seed": s, **{f"{k} q{q}": float(np.quantile(d[k], q)) for k, q, _, _ in PACKING_BOUNDS}})
    out = {}
    for k, q, op, bound in PACKING_BOUNDS:
        v = np.array([r[f"{k} q{q}"] for r in rows])
        worst = float(v.max() if op == "<" else v.min())
        out[f"{k} q{q} {op} {bound}"] = {"min": float(v.min()), "max": float(v.max()), "mean": float(v.mean()),
                                         "sd": float(v.std(ddof=1)) if len(v) > 1 else None, "worst": worst,
                                         "passes_all_seeds": bool(np.all(v < bound) if op == "<" else np.all(v > bound)),
                                         "worst_room_in_sd": (float(abs(bound - v.mean()) / v.std(ddof=1))
                                                              if len(v) > 1 and v.std() > 0 else None)}
    return {"runs": rows, "summary": out}


def scene(seeds) -> dict:
    from stzjax.data import load_dataset, reconstructed_path
    from stzjax.scenes import softening
    from stzjax.synthetic import generate_reconstructed

    shipped = load_dataset(reconstructed_path())
    sc = softening.compute(shipped, f_grid=np.unique(shipped.softening.f_hat))
    values = []
    for s in seeds:
        soft = generate_reconstructed(seed=s).softening
        if not (np.array_equal(soft.f_hat, shipped.softening.f_hat) and np.array_equal(soft.cond_idx,
                                                                                         shipped.softening.cond_idx)):
            raise RuntimeError("the regenerated reconstruction's points differ from the shipped ones")
        model = sc.closed[soft.cond_idx, np.searchsorted(sc.f_grid, soft.f_hat)]
        values.append(float(np.mean(((soft.value - model) / soft.sigma) ** 2)))
    v = np.array(values)
    lo, hi = SCENE_BAND
    return {"runs": [{"seed": s, "mean_z2": x} for s, x in zip(seeds, values)], "n_points": int(len(shipped.softening)),
            "summary": {"band": SCENE_BAND, "min": float(v.min()), "max": float(v.max()), "mean": float(v.mean()),
                        "sd": float(v.std(ddof=1)) if len(v) > 1 else None,
                        "passes_all_seeds": bool(np.all((v > lo) & (v < hi))),
                        "room_in_sd": (float(min(v.mean() - lo, hi - v.mean()) / v.std(ddof=1))
                                       if len(v) > 1 else None)}}


def extract(seeds) -> dict:
    from stzjax.calibration.build import build_spec
    from stzjax.calibration.fit import fit_map
    from stzjax.data import load_dataset
    from stzjax.design import laplace_draws
    from stzjax.extract import extract_dataset
    from stzjax.params import STZParams, reconstructed_alpha
    from stzjax.synthetic import generate_sweeps

    truth = STZParams()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for s in seeds:
            out = Path(tmp) / f"extracted{s}"
            extract_dataset(generate_sweeps(qinv0=QINV0, seed=s), out, figures=False)
            ds = load_dataset(out)
            m = fit_map(build_spec(ds, model="closed", alpha_law="free"), n_restarts=8, seed=0)
            sd = {k: np.std(v, axis=0) for k, v in laplace_draws(m, 2000).items()}
            z = {f"log10_alpha[{i}]": float(v) for i, v in enumerate(
                (np.asarray(m.values["log10_alpha"]) - np.log10(reconstructed_alpha(ds.pressures))) / sd["log10_alpha"])}
            z.update({k: float((float(m.values[k]) - getattr(truth, k)) / sd[k]) for k in ("chi0", "chi1_S", "chi1_P")})
            rows.append({"seed": s, "z": z})
            print("extract", s, {k: round(v, 2) for k, v in z.items()}, flush=True)
    names = list(rows[0]["z"])
    absz = np.array([[abs(r["z"][k]) for k in names] for r in rows])
    return {"runs": rows, "summary": {"bound": EXTRACT_Z, "max_abs_z": {k: float(absz[:, i].max())
                                                                         for i, k in enumerate(names)},
                                      "max_abs_z_all": float(absz.max()),
                                      "passes_all_seeds": bool(np.all(absz < EXTRACT_Z))}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--tiny", action="store_true")
    ap.add_argument("--only", choices=("packing", "scene", "extract"), action="append")
    a = ap.parse_args(argv)
    import stzjax

    stzjax.configure()
    from stzjax.cache import enable_compilation_cache

    enable_compilation_cache()
    seeds = list(range(2 if a.tiny else a.seeds))
    doc = {"study": "statistical_margins", "mode": "tiny" if a.tiny else "full", "seeds": seeds}
    for name, fn in (("packing", packing), ("scene", scene), ("extract", extract)):
        if a.only and name not in a.only:
            continue
        t0 = time.perf_counter()
        doc[name] = fn(seeds)
        doc[name]["wall_s"] = round(time.perf_counter() - t0, 1)
        print(name, json.dumps(doc[name]["summary"], indent=1), flush=True)
    doc["commit"] = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                                   cwd=Path(__file__).parent).stdout.strip()
    doc["machine"] = f"{platform.machine()}, {platform.processor() or 'cpu'}"
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "statistical_margins.json").write_text(json.dumps(doc, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
