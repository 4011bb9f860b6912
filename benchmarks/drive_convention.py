"""Which element stands for a drive level whose f_hat is a strain amplitude (issue 25 item 1), measured.

At every point of two datasets, the nonlinear element's softening, Q^-1 (tan delta) and m_hat from
  stress_today  the stress-driven table at stress modulus0 f (the stress drive: f taken as a stress, the forward
                model's until issue 25),
  stress_root   the stress-driven table at the stress whose first-harmonic strain is f
                (element_table.strain_steady_state: a Newton root per point, IFT gradient; the strain drive's
                table element),
against the reference: the strain-controlled element (gamma = f sin(w t)), a direct diffrax solve
(solve.steady_state_batch, drive="strain", with concrete inputs: its points sorted by stiffness, the stiff ones on
Kvaerno5 in the strain-driven deviation form). The datasets: the shipped reconstruction (the paper's values), the
nonlinear recovery test's data (tests/helpers.py: other parameters, data seed 12), and the same points with every
alpha x 1000 (alpha / w ~ 1e2-1e4, stiffness up to ~1e7: where a strain-controlled reference needs the deviation
form). Differences in softening are in units of each point's noise sd. Then the three evaluators' wall times, one
batched call each (the two tables jitted) over the recovery set's softening points, warm, measured side by side
(median of repeats).

    python benchmarks/drive_convention.py            # -> results/drive_convention.json
    python benchmarks/drive_convention.py --tiny --out /tmp/w   # 12 points of each set
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

from _common import RESULTS, machine, write

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from stzjax import closed_form as cf
from stzjax import element_table as et
from stzjax.element import stiffness_ratio
from stzjax.solve import steady_state_batch


def _points(ds, alpha_of_p, n=None):
    """(cond per softening point, f, sigma) of a dataset's softening family (first n points)."""
    cond = ds.make_conditions(alpha_of_p(ds.pressures))
    tab = ds.softening
    idx = np.asarray(tab.cond_idx)[:n]
    c = jax.tree_util.tree_map(lambda x: x[idx], cond)
    return c, jnp.asarray(tab.f_hat)[:n], np.asarray(tab.sigma)[:n]


def evaluators(params):
    """The three evaluators as jitted functions of (cond, f) -> (softening, tan_delta, m_hat, result)."""
    def table(fn):
        def run(c, f):
            ss = fn(params, c, f)
            return ss.softening, ss.tan_delta, ss.m_hat, ss.result
        return jax.jit(run)

    def strain(c, f):
        # concrete inputs, not jitted: steady_state_batch then puts each point on the solver and form of its
        # stiffness (a traced batch would run the nonstiff default everywhere, which fails past stiffness ~2e4)
        ss = steady_state_batch(params, c, f, kind="nonlinear", drive="strain")
        return ss.modulus_ratio / cf.modulus_ratio(params, c, 0.0) - 1.0, ss.tan_delta, ss.m_hat, ss.result

    return {"stress_today": table(et.steady_state), "stress_root": table(et.strain_steady_state),
            "strain_controlled": strain}


def compare(params, c, f, sigma) -> dict:
    ev = evaluators(params)
    out = {k: [np.asarray(x) for x in fn(c, f)] for k, fn in ev.items()}
    ref = out["strain_controlled"]
    fa = np.asarray(f)
    rows = {"n_points": int(fa.size), "f_max": float(fa.max()),
            "codes": {k: sorted({int(r) for r in v[3]}) for k, v in out.items()}}
    ok = (ref[3] == 0)
    for k in ("stress_today", "stress_root"):
        v = out[k]
        good = ok & (v[3] == 0)
        d_soft = np.abs(v[0] - ref[0]) / sigma
        d_q = np.abs(v[1] / ref[1] - 1)
        d_m = np.abs(v[2] / ref[2] - 1)
        i, j = int(np.argmax(np.where(good, d_soft, -1))), int(np.argmax(np.where(good, d_q, -1)))
        rows[k] = {"max_softening_diff_in_sd": float(d_soft[i]), "at_f": float(fa[i]),
                   "softening_reference": float(ref[0][i]), "softening_this": float(v[0][i]),
                   "median_softening_diff_in_sd": float(np.median(d_soft[good])),
                   "max_q_inverse_rel_diff": float(d_q[j]), "q_at_f": float(fa[j]),
                   "max_m_hat_rel_diff": float(np.max(d_m[good])), "n_compared": int(good.sum())}
    return rows


def timings(params, c, f, repeats) -> dict:
    ev = evaluators(params)
    out = {}
    for k, fn in ev.items():
        t = time.perf_counter()
        jax.block_until_ready(fn(c, f))
        first = time.perf_counter() - t
        runs = []
        for _ in range(repeats):
            t = time.perf_counter()
            jax.block_until_ready(fn(c, f))
            runs.append(time.perf_counter() - t)
        out[k] = {"first_call_s": first, "median_s": statistics.median(runs), "repeats": repeats}
    ref = out["strain_controlled"]["median_s"]
    for k in ("stress_today", "stress_root"):
        out[k]["speedup_over_strain_controlled"] = ref / out[k]["median_s"]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--tiny", action="store_true")
    a = ap.parse_args(argv)
    from stzjax.cache import enable_compilation_cache

    enable_compilation_cache()
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from helpers import TRUTH_PARAMS, truth_alpha

    from stzjax.data import load_dataset, reconstructed_path
    from stzjax.params import STZParams, reconstructed_alpha
    from stzjax.synthetic import generate_synthetic

    n = 12 if a.tiny else None
    t0 = time.perf_counter()
    doc = {"study": "drive_convention", "mode": "tiny" if a.tiny else "full", "machine": machine()}
    recon = load_dataset(reconstructed_path())
    doc["reconstruction"] = compare(STZParams(), *_points(recon, reconstructed_alpha, n))
    rec = generate_synthetic(TRUTH_PARAMS, alpha_of_p=truth_alpha, seed=12)
    pts = _points(rec, truth_alpha, n)
    doc["recovery_set"] = compare(TRUTH_PARAMS, *pts)
    stiff = (eqx.tree_at(lambda c: c.alpha, pts[0], pts[0].alpha * 1e3),) + tuple(pts[1:])
    doc["recovery_set_alpha_x1000"] = compare(TRUTH_PARAMS, *stiff)
    doc["recovery_set_alpha_x1000"]["max_stiffness"] = float(np.max(np.asarray(
        stiffness_ratio(TRUTH_PARAMS, stiff[0], stiff[1]))))
    doc["timings_recovery_set"] = timings(TRUTH_PARAMS, *pts[:2], repeats=2 if a.tiny else 5)
    doc["total_s"] = time.perf_counter() - t0
    for k in ("reconstruction", "recovery_set", "recovery_set_alpha_x1000"):
        r = doc[k]
        print(f"{k}: {r['n_points']} points, f <= {r['f_max']:.1e}")
        for m in ("stress_today", "stress_root"):
            print(f"  {m:13s} softening off by <= {r[m]['max_softening_diff_in_sd']:.3g} sd (median "
                  f"{r[m]['median_softening_diff_in_sd']:.2g}), Q^-1 by <= {100 * r[m]['max_q_inverse_rel_diff']:.3g} %, "
                  f"m_hat by <= {100 * r[m]['max_m_hat_rel_diff']:.3g} %")
    for k, v in doc["timings_recovery_set"].items():
        print(f"  {k:17s} {1e3 * v['median_s']:.2f} ms a batch of {doc['recovery_set']['n_points']}")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    write(out, "drive_convention.json", doc)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
