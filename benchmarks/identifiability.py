"""Does dissipation identify alpha where the softening only bounds it? Softening alone against softening + Q^-1.

    python benchmarks/identifiability.py [--quick | --tiny] [--out benchmarks/results]

Data: the shipped reconstruction (its softening and compaction curves, made with the shipped laws: the paper's
parameters, alpha = 1e5 (p / 0.141 MPa)^-1/2 1/s) and, for the second run, the same data plus synthetic
internal-friction curves (`stzjax.synthetic.add_dissipation`: Q^-1 = Q0^-1 + the closed form's STZ loss, Q0^-1 = 5e-3
at every condition, noise sd 3e-4, at every softening point). Both runs calibrate the closed form with the free
alpha law (one alpha per pressure: the power law would tie the bounded pressures to the others) at the shipped
default sampler settings (NUTS 4 x (1000 + 1000), 16 MAP restarts); --quick: 2 x (300 + 300); --tiny (a smoke run
of every code path, its numbers not the README's): 1 x (20 + 20), 2 restarts, written to a new temporary folder
unless --out is given.

Per pressure and run: alpha / w, the posterior median and 94 % HDI of log10 alpha and its width (dex), the report's
identifiability verdict (two-sided, or "bounded below only"), whether the HDI covers the truth; per run: the
sampler's diagnostics and wall time. Writes identifiability.json and identifiability.png (alpha(p) both ways).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

from _common import CALIBRATION_SETTINGS, calibration_study_mode, calibration_study_parser, machine  # noqa: E402

#: The pressures the README calls "bounded below only" from the softening alone (alpha/w ~ 5 and 3.4).
FOCUS_MPA = (0.071, 0.141)


def datasets():
    """(softening + compaction, the same + dissipation), the truth's log10 alpha per pressure, and Q0^-1."""
    import stzjax

    stzjax.configure()  # float64 and equinox's NaN error mode first (stzjax.runtime)
    from stzjax.data import load_dataset, reconstructed_path
    from stzjax.synthetic import RECON_QINV0, add_dissipation
    from stzjax.params import STZParams, reconstructed_alpha

    base = load_dataset(reconstructed_path())
    alpha = np.asarray(reconstructed_alpha(base.pressures))
    return base, add_dissipation(base, STZParams(), alpha), np.log10(alpha), RECON_QINV0


def summarize(res, truth_log10_alpha) -> dict:
    from stzjax.calibration.diagnostics import hdi

    d = res.spec.data
    la = np.asarray(res.nuts.samples["log10_alpha"]).reshape(-1, d.n_pressures)
    band = hdi(la)
    verdict = {r["parameter"]: r["verdict"] for r in res.identifiability}
    w_s = d.omega_per_pressure("S")
    rows = []
    for i, p in enumerate(d.pressures):
        v = verdict.get(f"log10_alpha[{i}]", "")
        rows.append({"p_MPa": float(p / 1e6), "alpha_over_w_S": float(10 ** truth_log10_alpha[i] / w_s[i]),
                     "truth": float(truth_log10_alpha[i]), "median": float(np.median(la[:, i])),
                     "hdi_low": float(band[i, 0]), "hdi_high": float(band[i, 1]),
                     "hdi_width_dex": float(band[i, 1] - band[i, 0]), "q03": float(np.quantile(la[:, i], 0.03)),
                     "verdict": v, "two_sided": not v.startswith("bounded") and v.startswith("identified"),
                     "covers_truth": bool(band[i, 0] <= truth_log10_alpha[i] <= band[i, 1])})
    dg = res.diagnostics
    return {"n_points": int(d.f.shape[0]), "n_dissipation": int(d.n_diss), "alpha": rows,
            "diagnostics": {"divergences": dg.n_divergent, "max_rhat": dg.max_rhat, "min_ess_bulk": dg.min_ess_bulk,
                            "ok": dg.ok}, "fit_ok": bool(res.fit.ok), "wall_s": float(res.timings["total_s"])}


def plot(doc: dict, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 4.8))
    truth = doc["runs"]["softening"]["alpha"]
    p = np.array([r["p_MPa"] for r in truth])
    ax.plot(p, 10 ** np.array([r["truth"] for r in truth]), "k-", lw=1, label="truth (shipped law)")
    for (key, label), dx, col in ((("softening", "softening + compaction"), 0.96, "C3"),
                                  (("dissipation", "softening + compaction + dissipation"), 1.04, "C0")):
        rows = doc["runs"][key]["alpha"]
        med = 10 ** np.array([r["median"] for r in rows])
        lo, hi = 10 ** np.array([r["hdi_low"] for r in rows]), 10 ** np.array([r["hdi_high"] for r in rows])
        two = np.array([r["two_sided"] for r in rows])
        if np.any(two):
            ax.errorbar(p[two] * dx, med[two], yerr=[med[two] - lo[two], hi[two] - med[two]], fmt="o", color=col,
                        capsize=3, label=f"{label}: median, 94 % HDI")
        if np.any(~two):
            q03 = 10 ** np.array([r["q03"] for r in rows])[~two]
            ax.errorbar(p[~two] * dx, q03, yerr=[np.zeros((~two).sum()), q03 * 2], lolims=True, fmt="^", color=col,
                        capsize=3, label=f"{label}: bounded below only (97 % lower bound)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("confining pressure p (MPa)")
    ax.set_ylabel(r"STZ rate $\alpha$ (1/s)")
    ax.set_title(f"alpha(p) from the softening alone and with Q$^{{-1}}$ (closed form, free law; {doc['mode']} run)",
                 fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    ap = calibration_study_parser(__doc__)
    ap.add_argument("--seed", type=int, default=0, help="NUTS seed")
    a = ap.parse_args(argv)
    mode, out = calibration_study_mode(a)
    from stzjax.calibration import run_calibration
    from stzjax.calibration.nuts import request_host_devices

    st = CALIBRATION_SETTINGS[mode]
    request_host_devices(st["num_chains"])
    base, with_diss, truth, qinv0 = datasets()
    t0 = time.perf_counter()
    runs = {}
    for key, ds in (("softening", base), ("dissipation", with_diss)):
        res = run_calibration(ds, model="closed", alpha_law="free", seed=a.seed, figures=False, progress=False,
                              verbose=False, **st)
        runs[key] = summarize(res, truth)
        focus = [r for r in runs[key]["alpha"] if round(r["p_MPa"], 3) in FOCUS_MPA]
        print(f"{key}: " + "; ".join(f"{r['p_MPa']:.3f} MPa {r['verdict'].split(':')[0]} (94 % HDI width "
                                     f"{r['hdi_width_dex']:.3f} dex)" for r in focus)
              + f"; divergences {runs[key]['diagnostics']['divergences']}, {runs[key]['wall_s']:.0f} s", flush=True)
    doc = {"mode": mode, "machine": machine(), "settings": {**st, "model": "closed", "alpha_law": "free",
                                                          "seed": a.seed},
           "data": {"softening": "the shipped reconstruction (stzjax/data/reconstructed)",
                    "dissipation": f"add_dissipation(closed form, Q0^-1 = {qinv0}, noise sd 3e-4, seed default)"},
           "focus_MPa": list(FOCUS_MPA), "runs": runs, "total_s": time.perf_counter() - t0}
    for r_soft, r_diss in zip(runs["softening"]["alpha"], runs["dissipation"]["alpha"]):
        r_diss["width_ratio"] = r_diss["hdi_width_dex"] / r_soft["hdi_width_dex"]
    doc["focus_two_sided_with_dissipation"] = all(
        r["two_sided"] for r in runs["dissipation"]["alpha"] if round(r["p_MPa"], 3) in FOCUS_MPA)
    doc["focus_bounded_below_from_softening"] = all(
        not r["two_sided"] for r in runs["softening"]["alpha"] if round(r["p_MPa"], 3) in FOCUS_MPA)
    out.mkdir(parents=True, exist_ok=True)
    (out / "identifiability.json").write_text(json.dumps(doc, indent=2) + "\n")
    plot(doc, out / "identifiability.png")
    print(f"wrote {out / 'identifiability.json'} and identifiability.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
