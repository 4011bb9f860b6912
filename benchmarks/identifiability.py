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
identifiability verdict (two-sided: "identified" or "weakly identified", the one-sidedness test finding both ends
bounded by the data; or "bounded below only"), whether the HDI covers the truth; per run: the
sampler's diagnostics and wall time.

Then alpha as raw resonance sweeps measure it (issue 28 item 4): sweeps made by
`stzjax.synthetic.generate_dispersive_sweeps` (numpy code apart from the likelihood: the resonator with the
closed-form modulus at every swept frequency, the shipped parameters and laws, Q0^-1 = 5e-3 inside the modulus, 9
levels from 1e-6 to 1e-4 at 0.071, 0.141 and 0.566 MPa, S and P), calibrated as a user with sweeps would,
`stzjax calibrate --sweeps DIR --likelihood sweeps --alpha-law free`:
- at relative amplitude noise 0.3 %, 1 % and 3 % (SWEEP_NOISE; the Q^-1 sigma that the two-step extraction
  propagates from that noise is recorded beside it, against the fixed 3e-4 above);
- with a non-STZ loss that rises with drive, Q0^-1 + c f_hat (c = RISING_SLOPE: 20 % of the baseline at the strongest
  drive), in the sweeps but not in the model (`--rising-loss` off), then modelled (`--rising-loss`).
Per run the same rows, the fit verdict and whether alpha stays two-sided at the focus pressures. Writes
identifiability.json and identifiability.png (alpha(p) from the shipped data both ways; the HDI width of every run).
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
#: Relative amplitude noise of the sweep runs (per point, 1 sd), from a quiet to a noisy resonance.
SWEEP_NOISE = (0.003, 0.01, 0.03)
#: The rising-loss runs: their amplitude noise, and the slope c of the non-STZ loss Q0^-1 + c f_hat (at f_hat = 1e-4
#: it adds 1e-3, 20 % of the baseline 5e-3; the STZ loss itself rises by ~1e-3 there).
RISING_NOISE = 0.01
RISING_SLOPE = 10.0
SWEEP_PRESSURES_PA = (0.071e6, 0.141e6, 0.566e6)
SWEEP_SEED = 2804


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


def sweep_runs():
    """[(key, label, sweeps, the extracted dataset, rising_loss modelled, the extraction's Q^-1 sigma / Q^-1)]."""
    from stzjax.extract import fit_sweeps, sweeps_to_dataset
    from stzjax.synthetic import generate_dispersive_sweeps

    made = []
    cases = [(f"sweeps_noise_{100 * n:g}%", f"sweeps, noise {100 * n:g} %", n, 0.0, False) for n in SWEEP_NOISE]
    cases += [("rising_loss_unmodelled", f"sweeps with a rising loss ({100 * RISING_NOISE:g} %), not modelled",
               RISING_NOISE, RISING_SLOPE, False),
              ("rising_loss_modelled", f"sweeps with a rising loss ({100 * RISING_NOISE:g} %), modelled",
               RISING_NOISE, RISING_SLOPE, True)]
    for i, (key, label, noise, slope, modelled) in enumerate(cases):
        # the two rising-loss runs fit one set of sweeps; every other run has noise of its own
        sw = generate_dispersive_sweeps(pressures_Pa=SWEEP_PRESSURES_PA, noise_rel=noise, qinv_slope=slope,
                                        seed=SWEEP_SEED + min(i, len(SWEEP_NOISE)))
        ds, _ = sweeps_to_dataset(sw, fit_sweeps(sw))
        rel = np.asarray(ds.dissipation.sigma) / np.asarray(ds.dissipation.value)
        made.append((key, label, sw, ds, modelled, rel))
    return made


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
                     "q97": float(np.quantile(la[:, i], 0.97)),
                     "verdict": v, "two_sided": v.startswith(("identified", "weakly identified")),
                     "covers_truth": bool(band[i, 0] <= truth_log10_alpha[i] <= band[i, 1])})
    dg = res.diagnostics
    return {"n_points": int(d.f.shape[0]), "n_dissipation": int(d.n_diss), "alpha": rows,
            "diagnostics": {"divergences": dg.n_divergent, "max_rhat": dg.max_rhat, "min_ess_bulk": dg.min_ess_bulk,
                            "ok": dg.ok}, "fit_ok": bool(res.fit.ok), "wall_s": float(res.timings["total_s"])}


def plot(doc: dict, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, aw) = plt.subplots(1, 2, figsize=(12.5, 4.8))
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
        below = np.array([r["verdict"].startswith("bounded below") for r in rows])
        above = np.array([r["verdict"].startswith("bounded above") for r in rows])
        if np.any(below):
            q03 = 10 ** np.array([r["q03"] for r in rows])[below]
            ax.errorbar(p[below] * dx, q03, yerr=[np.zeros(below.sum()), q03 * 2], lolims=True, fmt="^", color=col,
                        capsize=3, label=f"{label}: bounded below only (97 % lower bound)")
        if np.any(above):
            q97 = 10 ** np.array([r["q97"] for r in rows])[above]
            ax.errorbar(p[above] * dx, q97, yerr=[q97 * 0.67, np.zeros(above.sum())], uplims=True, fmt="v",
                        color=col, capsize=3, label=f"{label}: bounded above only (97 % upper bound)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("confining pressure p (MPa)")
    ax.set_ylabel(r"STZ rate $\alpha$ (1/s)")
    ax.set_title(f"alpha(p) from the softening alone and with Q$^{{-1}}$ (closed form, free law; {doc['mode']} run)",
                 fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    for k, (key, r) in enumerate(doc["runs"].items()):
        rows = r["alpha"]
        pk = np.array([x["p_MPa"] for x in rows])
        two = np.array([x["two_sided"] for x in rows])
        width = np.array([x["hdi_width_dex"] for x in rows])
        line, = aw.plot(pk, width, "-", color=f"C{k}", lw=1, label=r.get("label", key))
        aw.plot(pk[two], width[two], "o", color=line.get_color())
        aw.plot(pk[~two], width[~two], "^", mfc="none", color=line.get_color())
    aw.set_xscale("log")
    aw.set_yscale("log")
    aw.set_xlabel("confining pressure p (MPa)")
    aw.set_ylabel(r"94 % HDI width of log$_{10}$ $\alpha$ (dex)")
    aw.set_title("width of alpha's interval, every run (o two-sided, ^ one-sided)", fontsize=10)
    aw.grid(alpha=0.3, which="both")
    aw.legend(fontsize=7)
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
    from stzjax.params import reconstructed_alpha

    def report(key):
        focus = [r for r in runs[key]["alpha"] if round(r["p_MPa"], 3) in FOCUS_MPA]
        print(f"{key}: " + "; ".join(f"{r['p_MPa']:.3f} MPa {r['verdict'].split(':')[0]} (94 % HDI width "
                                     f"{r['hdi_width_dex']:.3f} dex)" for r in focus)
              + f"; fit {'passes' if runs[key]['fit_ok'] else 'fails'}; divergences "
                f"{runs[key]['diagnostics']['divergences']}, {runs[key]['wall_s']:.0f} s", flush=True)

    for key, label, ds in (("softening", "softening + compaction", base),
                           ("dissipation", "+ Q^-1, noise sd 3e-4", with_diss)):
        res = run_calibration(ds, model="closed", alpha_law="free", seed=a.seed, figures=False, progress=False,
                              verbose=False, **st)
        runs[key] = {"label": label, **summarize(res, truth)}
        report(key)
    for key, label, sw, ds, modelled, rel in sweep_runs():
        res = run_calibration(ds, model="closed", alpha_law="free", likelihood="sweeps", rising_loss=modelled,
                              seed=a.seed, figures=False, progress=False, verbose=False, sweeps=sw, **st)
        gen = sw.metadata["generator"]
        runs[key] = {"label": label, "likelihood": "sweeps", "rising_loss_modelled": modelled,
                     "noise_rel": gen["noise_rel"], "qinv_slope": gen["qinv_slope"], "n_rows": int(len(sw.f_hz)),
                     "extracted_qinv_rel_sigma": {"median": float(np.median(rel)), "min": float(rel.min()),
                                                  "max": float(rel.max())},
                     "extracted_qinv_sigma_median": float(np.median(np.asarray(ds.dissipation.sigma))),
                     **summarize(res, np.log10(np.asarray(reconstructed_alpha(res.spec.data.pressures))))}
        if modelled:
            q = np.asarray(res.nuts.samples["qinv_rise"]).ravel()
            # the model's rise is the loss added at the strongest fitted peak strain f_max: c f_max in truth
            runs[key]["qinv_rise"] = {"truth": RISING_SLOPE * res.spec.sweeps.f_max, "median": float(np.median(q)),
                                      "q03": float(np.quantile(q, 0.03)), "q97": float(np.quantile(q, 0.97))}
        report(key)
    doc = {"mode": mode, "machine": machine(), "settings": {**st, "model": "closed", "alpha_law": "free",
                                                          "seed": a.seed},
           "data": {"softening": "the shipped reconstruction (stzjax/data/reconstructed)",
                    "dissipation": f"add_dissipation(closed form, Q0^-1 = {qinv0}, noise sd 3e-4, seed default)",
                    "sweeps": f"generate_dispersive_sweeps(pressures {[p / 1e6 for p in SWEEP_PRESSURES_PA]} MPa, "
                              f"the shipped parameters and laws, Q0^-1 5e-3, 9 levels 1e-6..1e-4, seeds from "
                              f"{SWEEP_SEED}); noise {list(SWEEP_NOISE)}, rising loss c = {RISING_SLOPE} at noise "
                              f"{RISING_NOISE}"},
           "focus_MPa": list(FOCUS_MPA), "runs": runs, "total_s": time.perf_counter() - t0}
    for r_soft, r_diss in zip(runs["softening"]["alpha"], runs["dissipation"]["alpha"]):
        r_diss["width_ratio"] = r_diss["hdi_width_dex"] / r_soft["hdi_width_dex"]
    doc["focus_two_sided_with_dissipation"] = all(
        r["two_sided"] for r in runs["dissipation"]["alpha"] if round(r["p_MPa"], 3) in FOCUS_MPA)
    doc["focus_bounded_below_from_softening"] = all(
        not r["two_sided"] for r in runs["softening"]["alpha"] if round(r["p_MPa"], 3) in FOCUS_MPA)
    doc["focus_two_sided"] = {k: all(r["two_sided"] for r in v["alpha"] if round(r["p_MPa"], 3) in FOCUS_MPA)
                              for k, v in runs.items()}
    out.mkdir(parents=True, exist_ok=True)
    (out / "identifiability.json").write_text(json.dumps(doc, indent=2) + "\n")
    plot(doc, out / "identifiability.png")
    print(f"wrote {out / 'identifiability.json'} and identifiability.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
