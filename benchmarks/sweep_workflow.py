"""The sweep-to-parameters workflow on the shipped synthetic sweeps, by both routes: compare with the truth.

    python benchmarks/sweep_workflow.py [--quick | --tiny] [--out benchmarks/results]

Runs what a user runs, `stzjax calibrate --sweeps SWEEPS --alpha-law free --likelihood L` for L = extracted (the
two-step route: extract every peak, calibrate the points) and then sweeps (every resonance curve), one after the
other in one process on stzjax/data/sweeps_synthetic (generate_dispersive_sweeps: the closed-form STZ modulus at
every swept frequency, paper's parameters, reconstruction's alpha law, Q0^-1 = 5e-3, 1 % amplitude noise) at the
default sampler settings (--quick: NUTS 2 x (300 + 300); --tiny: 1 x (20 + 20), 2 restarts, a smoke run written to
a temporary folder unless --out is given). Each route's wall time includes its extraction (the sweep likelihood
takes its conditions and drives from it). Writes sweep_workflow.json (per route: each parameter's posterior median,
94 % HDI, the generating value, whether the HDI covers it, z; the diagnostics; the fit verdict; the wall times, and
their ratio) and four figures into sweep_workflow/: one sweep with its fits, the extracted dissipation with the
posterior bands, alpha(p) against the truth (the two-step route), and the sweeps fitted by the sweep likelihood.
"""

from __future__ import annotations

import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

from _common import CALIBRATION_SETTINGS, calibration_study_mode, calibration_study_parser, machine  # noqa: E402

#: The sweep shown in the README: S waves at 0.071 MPa, the highest drive (the broadest peak).
SHOWN_SWEEP = 8


def main(argv=None) -> int:
    ap = calibration_study_parser(__doc__)
    a = ap.parse_args(argv)
    mode, out = calibration_study_mode(a)
    import stzjax

    stzjax.configure()  # float64 and equinox's NaN error mode first (stzjax.runtime)
    from stzjax.calibration import run_calibration
    from stzjax.calibration.nuts import request_host_devices
    from stzjax.choices import LIKELIHOODS
    from stzjax.data import load_sweeps, sweeps_path
    from stzjax.extract import extract_dataset

    st = CALIBRATION_SETTINGS[mode]
    request_host_devices(st["num_chains"])
    sw = load_sweeps(sweeps_path())
    g = sw.metadata["generator"]
    pg = g["params"]
    figs = out / "sweep_workflow"
    figs.mkdir(parents=True, exist_ok=True)
    routes = {}
    with tempfile.TemporaryDirectory(prefix="stzjax-sweep-workflow-") as tmp:
        for likelihood in LIKELIHOODS:  # one after the other in one process: the wall times side by side
            t0 = time.perf_counter()
            ds_dir, cal_dir = Path(tmp) / f"dataset_{likelihood}", Path(tmp) / f"calibration_{likelihood}"
            extract_dataset(sw, ds_dir, figures=likelihood == "extracted")
            t_extract = time.perf_counter() - t0
            truth = {"chi0": pg["chi0"], "chi1_S": pg["chi1_S"], "chi1_P": pg["chi1_P"], "log10_p0": pg["log10_p0"],
                     "log10_epsM": float(np.log10(pg["epsM"])), "log10_alpha": np.log10(g["alpha_per_s"])}
            res = run_calibration(ds_dir, model="closed", alpha_law="free", likelihood=likelihood, out_dir=cal_dir,
                                  progress=False, verbose=False, truth=truth, sweeps=sw, **st)
            wall = time.perf_counter() - t0
            if likelihood == "extracted":
                shutil.copy(ds_dir / "figures" / f"sweep_{SHOWN_SWEEP:03d}.png", figs / "1_sweep.png")
                shutil.copy(cal_dir / "dissipation.png", figs / "2_dissipation.png")
                shutil.copy(cal_dir / "alpha_of_p.png", figs / "3_alpha_of_p.png")
            else:
                shutil.copy(cal_dir / "sweeps.png", figs / "4_sweeps_fitted.png")
            routes[likelihood] = _route_record(res, g, t_extract, wall)
            print(f"{likelihood}: {wall:.1f} s; {routes[likelihood]['n_covered']}/{routes[likelihood]['n_parameters']} "
                  f"94 % HDIs cover the truth; fit: {res.fit.verdict()[:60]}")
    doc = {"mode": mode, "machine": machine(), "settings": {**st, "model": "closed", "alpha_law": "free"},
           "sweeps": {"n_sweeps": sw.n_sweeps, "rows": len(sw.f_hz), "generator": g}, "routes": routes,
           "wall_ratio_sweeps_over_extracted": routes["sweeps"]["total_s"] / routes["extracted"]["total_s"]}
    (out / "sweep_workflow.json").write_text(json.dumps(doc, indent=2) + "\n")
    print(f"wrote {out / 'sweep_workflow.json'} and {figs}/; wall time sweeps / extracted "
          f"{doc['wall_ratio_sweeps_over_extracted']:.2f}")
    return 0


def _route_record(res, g: dict, t_extract: float, wall: float) -> dict:
    """One route's numbers: per parameter the truth, median, 94 % HDI (and its width), whether it covers the truth,
    and z = (mean - truth) / sd; the diagnostics, the verdict, the wall times."""
    from stzjax.calibration.diagnostics import hdi

    s = res.nuts.samples
    pg = g["params"]
    truth = {"chi0": pg["chi0"], "chi1_S": pg["chi1_S"], "chi1_P": pg["chi1_P"], "log10_p0": pg["log10_p0"],
             "log10_alpha": np.log10(g["alpha_per_s"]),
             "log10_Qinv0": np.full(len(res.spec.data.diss_rows), np.log10(g["qinv0"]))}
    rows = []
    for name, tv in truth.items():
        x = np.asarray(s[name]).reshape((-1,) + np.shape(s[name])[2:])
        x = x.reshape(x.shape[0], -1)
        band = hdi(x)
        for j, t in enumerate(np.atleast_1d(tv)):
            rows.append({"parameter": name if x.shape[1] == 1 else f"{name}[{j}]", "truth": float(t),
                         "median": float(np.median(x[:, j])), "hdi_low": float(band[j, 0]),
                         "hdi_high": float(band[j, 1]), "covers": bool(band[j, 0] <= t <= band[j, 1]),
                         "z": float((x[:, j].mean() - t) / x[:, j].std())})
    dg = res.diagnostics
    return {"extract_s": t_extract, "total_s": wall, "timings": res.timings, "parameters": rows,
            "n_covered": sum(r["covers"] for r in rows), "n_parameters": len(rows),
            "diagnostics": {"divergences": dg.n_divergent, "max_rhat": dg.max_rhat, "min_ess_bulk": dg.min_ess_bulk},
            "fit_ok": bool(res.fit.ok), "fit_verdict": res.fit.verdict()}


if __name__ == "__main__":
    sys.exit(main())
