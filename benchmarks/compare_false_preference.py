"""How often does `stzjax compare` prefer a model where the models agree? Its rule (calibration.compare) counts a lead
only above CLEAR_MARGIN_DSE dse and SMALL_ELPD_DIFF nats; this measures that rule's false preference rate, beside the
rate of a dse-only rule on the same runs.

    python benchmarks/compare_false_preference.py              # 20 noise replications
    python benchmarks/compare_false_preference.py --tiny --out /tmp/w   # one replication, short chains (a smoke run)

Data where the closed form and the nonlinear element agree far inside the noise: the closed form's curves of a
material of benchmarks/materials.py (far from the paper's values) at drives small enough that x_hat < 0.3 at every
point (the material's f_max scaled down until it is), plus its noise. Each replication (its own noise seed) is
calibrated with both models at the defaults of `stzjax calibrate` and compared by PSIS-LOO; it counts as a false
preference when the verdict prefers either model. Replications are appended to compare_false_preference_runs.jsonl
as they finish (a killed run started again resumes; each records its commit).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

RESULTS = Path(__file__).resolve().parent / "results"
X_HAT_MAX = 0.3


def small_drive_material(m: dict) -> dict:
    """m with f_max scaled down (halving) until the closed form's x_hat < X_HAT_MAX at every drive and condition."""
    import jax.numpy as jnp

    import materials

    from stzjax import closed_form as cf
    from stzjax.params import make_condition

    params, alpha, v0_of, _ = materials.conditions_of(m)
    f_max = m["f_max"]
    while True:
        worst = max(float(cf.x_hat(params, make_condition(w, p, alpha=float(alpha[i]), v0=float(v0_of(w, p)),
                                                          rho=m["rho"], L=m["L_m"]), jnp.asarray(f_max)))
                    for i, p in enumerate(m["pressures_Pa"]) for w in ("S", "P"))
        if worst < X_HAT_MAX:
            return dict(m, f_max=f_max, x_hat_max=worst)
        f_max /= 2.0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="results folder (default benchmarks/results; --tiny: a new temporary "
                    "folder)")
    ap.add_argument("--tiny", action="store_true", help="one replication, NUTS 1 x (20 + 20)")
    a = ap.parse_args(argv)
    if a.out is None:
        a.out = tempfile.mkdtemp(prefix="stzjax-compare-tiny-") if a.tiny else str(RESULTS)
    import stzjax

    stzjax.configure()
    from stzjax.cache import enable_compilation_cache
    from stzjax.calibration import run_calibration
    from stzjax.calibration.compare import CLEAR_MARGIN_DSE, SMALL_ELPD_DIFF, ComparisonResult, compare_table
    from stzjax.calibration.nuts import request_host_devices

    request_host_devices(4)
    enable_compilation_cache()
    import materials
    from fit_check_false_alarm import clopper_pearson
    from verdict_power import closed_dataset, study_material

    from _common import commit, machine

    m = study_material(small_drive_material(materials.draw_materials(1, materials.DEFAULT_SEED)[0]))
    kw = dict(num_warmup=20, num_samples=20, num_chains=1, n_restarts=2) if a.tiny else {}
    reps = 1 if a.tiny else a.reps
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = "compare_false_preference_tiny" if a.tiny else "compare_false_preference"
    log = out / f"{stem}_runs.jsonl"
    rows = [json.loads(x) for x in log.read_text().splitlines() if x.strip()] if log.exists() else []
    done = {r["rep"] for r in rows}
    t0 = time.perf_counter()
    for rep in range(reps):
        if rep in done:
            continue
        t = time.perf_counter()
        ds = closed_dataset(m, a.seed + 1 + rep)
        results = {model: run_calibration(ds, model=model, seed=a.seed + rep, figures=False, verbose=False,
                                          n_curve_draws=20, **kw) for model in ("closed", "nonlinear")}
        res = ComparisonResult(compare_table(results), results)
        row_up = res.table.loc[res.runner_up]
        lead, dse = float(row_up["elpd_diff"]), float(row_up["dse"])
        row = {"rep": rep, "preferred": res.preferred, "lead_nats": lead, "dse": dse, "margin_dse": res.margin_dse,
               "prefers": "do not distinguish" not in res.verdict(), "prefers_by_dse_only": res.margin_dse >
               CLEAR_MARGIN_DSE, "verdict": res.verdict(), "fits": {k: bool(r.fit.ok) for k, r in results.items()},
               "seconds": time.perf_counter() - t, "commit": commit()}
        rows.append(row)
        with open(log, "a") as fh:
            fh.write(json.dumps(row) + "\n")
        print(f"rep {rep}: lead {lead:.2f} nats ({res.margin_dse:.2f} dse), "
              f"{'PREFERS ' + res.preferred if row['prefers'] else 'no preference'} ({row['seconds']:.0f} s)", flush=True)
    n = len(rows)
    k, k_dse = sum(r["prefers"] for r in rows), sum(r["prefers_by_dse_only"] for r in rows)
    doc = {"study": "compare_false_preference", "mode": "tiny" if a.tiny else "full",
           "rule": f"a lead counts above {CLEAR_MARGIN_DSE:g} dse and {SMALL_ELPD_DIFF:g} nats",
           "material": m, "x_hat_max": m["x_hat_max"], "settings": kw or "the defaults of stzjax calibrate",
           "n_reps": n, "false_preferences": k, "rate": k / n, "rate_ci95": list(clopper_pearson(k, n)),
           "dse_only_preferences": k_dse, "dse_only_rate": k_dse / n, "dse_only_rate_ci95": list(clopper_pearson(k_dse, n)),
           "commits": sorted({r["commit"] for r in rows}), "wall_s": time.perf_counter() - t0, "machine": machine()}
    (out / f"{stem}.json").write_text(json.dumps(doc, indent=1))
    print(f"false preference: {k}/{n} [{doc['rate_ci95'][0]:.2f}, {doc['rate_ci95'][1]:.2f}]; by dse alone "
          f"{k_dse}/{n}; wrote {out / (stem + '.json')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
