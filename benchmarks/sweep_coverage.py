"""Raw-sweep sets far from the paper's: do the sweep likelihood's intervals cover the truth (issue 26 item 3)?

Each set is drawn, from a seed, as a material of its own: chi0, chi1_S, chi1_P, log10 p0 from the production prior
(calibration.Priors), log10 alpha_ref ~ Normal(4.5, 1) 1/s at the geometric-mean pressure with an exponent uniform on
[0, 1], a cell (pack height L, grain density rho, S-wave speed and its pressure law, vp / vs), 3-4 pressures over
0.7-1.3 decades starting anywhere from 0.02 to 0.3 MPa, 6-8 drive levels up to a strongest drive from 10^-4.5 to
10^-3.8, 31-45 frequencies a sweep, a baseline loss Q0^-1 from 10^-3 to 10^-1.7 and a relative amplitude noise from
0.3 % to 2 %. The sweeps are made by stzjax.synthetic.generate_dispersive_sweeps: numpy code written apart from the
likelihood, the single-mode resonator with the closed-form STZ modulus evaluated at every swept frequency. A draw is
kept when it is a set the tool is for, by physical criteria (never by closeness to the paper): kappa(0) <= 1 at every
condition (a jammed pack), a softening of the peak frequency at the strongest drive of the lowest pressure of at
least 1 % and at most 50 % in modulus, and sweeps that pass the loader's checks (stzjax.data.sweeps.sweep_problems).

Each set is calibrated as a user would, with `stzjax calibrate --sweeps DIR --alpha-law free` under both routes:
`--likelihood sweeps` and the two-step `--likelihood extracted` (run_calibration, default priors; the chains'
lengths from the command line). Per (set, route) the study records the chains' health, the fit verdict, and per
parameter (chi0, chi1_S, chi1_P, log10 p0, log10 alpha at every pressure, log10 Q0^-1 at every condition: epsM is
not in the sweeps) the truth, the posterior mean, sd, 94 % HDI and z.

Pass (issue 26 item 3), for the sweep likelihood over >= 20 sets: the share of truths inside their 94 % HDIs
consistent with 94 % (two-sided binomial test at the 5 % level), none beyond 4 sd, every verdict passes. The two-step
route's z on the same sets is its bias, stated in sd.

    python benchmarks/sweep_coverage.py --n 20                  # -> results/sweep_coverage.json (resumes)
    python benchmarks/sweep_coverage.py --n 20 --worker 1/2     # every other set, beside a --worker 0/2 process
    python benchmarks/sweep_coverage.py --summarize             # the summary of the runs already made
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import stzjax

stzjax.configure()
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from materials import HDI_PROB, joint, score  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
DEFAULT_SEED = 2612
ROUTES = ("sweeps", "extracted")
RUNS = "sweep_coverage_runs"


def draw_set(rng: np.random.Generator) -> dict:
    """One candidate sweep set (plain numbers, JSON-ready)."""
    from scipy.stats import truncnorm

    from stzjax.calibration import Priors

    pr = Priors()

    def tn(loc, scale, lo, hi):
        return float(truncnorm.rvs((lo - loc) / scale, (hi - loc) / scale, loc=loc, scale=scale, random_state=rng))

    n_p = int(rng.integers(3, 5))
    p_lo = 10 ** rng.uniform(np.log10(0.02e6), np.log10(0.3e6))
    f_max = 10 ** rng.uniform(-4.5, -3.8)
    n_lev = int(rng.integers(6, 9))
    return {
        "chi0": tn(pr.chi0_loc, pr.chi0_scale, pr.chi0_low, pr.chi0_high),
        "chi1_S": tn(pr.chi1_loc, pr.chi1_scale, 0.0, pr.chi1_high),
        "chi1_P": tn(pr.chi1_loc, pr.chi1_scale, 0.0, pr.chi1_high),
        "log10_p0": float(rng.normal(pr.log10_p0_loc, pr.log10_p0_scale)),
        "log10_alpha_ref": float(rng.normal(4.5, 1.0)),
        "alpha_n": float(rng.uniform(0.0, 1.0)),
        "pressures_Pa": [float(p) for p in np.geomspace(p_lo, p_lo * 10 ** rng.uniform(0.7, 1.3), n_p)],
        "levels": [float(f) for f in np.geomspace(f_max / 10 ** rng.uniform(1.5, 2.5), f_max, n_lev)],
        "n_freq": int(rng.integers(31, 46)),
        "qinv0": float(10 ** rng.uniform(-3.0, -1.7)),
        "noise_rel": float(10 ** rng.uniform(-2.5, -1.7)),
        "L_m": float(rng.uniform(12e-3, 35e-3)),
        "rho": float(rng.uniform(1600.0, 3000.0)),
        "vs_lo": float(rng.uniform(80.0, 250.0)),
        "v_exponent": float(rng.choice([1 / 6, 1 / 4])),
        "vp_over_vs": float(rng.uniform(1.5, 1.9)),
    }


def laws(m: dict):
    """(STZParams, alpha(p), v0(wave, p)) of a set."""
    from stzjax.params import STZParams

    press = np.asarray(m["pressures_Pa"])
    p_ref = float(np.exp(np.mean(np.log(press))))

    def alpha_of(p):
        return 10.0 ** (m["log10_alpha_ref"] - m["alpha_n"] * np.log10(p / p_ref))

    def v0_of(wave, p):
        return m["vs_lo"] * (p / press[0]) ** m["v_exponent"] * (m["vp_over_vs"] if wave == "P" else 1.0)

    return STZParams(chi0=m["chi0"], chi1_S=m["chi1_S"], chi1_P=m["chi1_P"], log10_p0=m["log10_p0"]), alpha_of, v0_of


def make_sweeps(m: dict, seed: int):
    from stzjax.synthetic import generate_dispersive_sweeps

    params, alpha_of, v0_of = laws(m)
    return generate_dispersive_sweeps(params, pressures_Pa=m["pressures_Pa"], levels=m["levels"], n_freq=m["n_freq"],
                                      qinv0=m["qinv0"], noise_rel=m["noise_rel"], seed=seed, alpha_of_p=alpha_of,
                                      v0_of=v0_of, L=m["L_m"], rho=m["rho"])


def acceptable(m: dict, seed: int) -> tuple[bool, str]:
    """The physical criteria of the module docstring (kappa and the peaks from the generator's own record)."""
    from stzjax.data.sweeps import sweep_problems

    try:
        sw = make_sweeps(m, seed)
    except ValueError as e:  # no peak or half-power point where the generator searches (softening beyond 75 %)
        return False, f"generator: {e}"
    truths = sw.metadata["generator"]["sweeps"]
    if max(t["kappa"] for t in truths if t["f_hat"] == min(m["levels"])) > 1.0:
        return False, "kappa(0) > 1"
    p_lo = min(t["p_MPa"] for t in truths)
    for wave in ("S", "P"):
        f_r = [t["f_r_Hz"] for t in truths if t["wave"] == wave and t["p_MPa"] == p_lo]
        soft = 1.0 - (f_r[-1] / f_r[0]) ** 2
        if not 0.01 <= soft <= 0.5:
            return False, f"{wave} softening {soft:.3g} at the strongest drive"
    problems = sweep_problems(sw, "generated")
    if problems.items:
        return False, f"sweep checks: {problems.items[0][3]}"
    return True, ""


def iter_sets(seed: int, max_draws: int = 5000):
    """(index, set, noise seed) of the acceptable draws, in order."""
    rng = np.random.default_rng(seed)
    k = 0
    for _ in range(max_draws):
        m = draw_set(rng)
        noise_seed = int(rng.integers(2**31))
        ok, _ = acceptable(m, noise_seed)
        if ok:
            m["index"], m["noise_seed"] = k, noise_seed
            yield m
            k += 1


def truths(m: dict, spec) -> dict:
    t = {k: m[k] for k in ("chi0", "chi1_S", "chi1_P", "log10_p0")}
    press = np.asarray(spec.data.pressures)
    p_ref = float(np.exp(np.mean(np.log(np.asarray(m["pressures_Pa"])))))
    t["log10_alpha"] = list(m["log10_alpha_ref"] - m["alpha_n"] * np.log10(press / p_ref))
    t["log10_Qinv0"] = [float(np.log10(m["qinv0"]))] * len(spec.data.diss_rows)
    return t


def calibrate(m: dict, route: str, args) -> dict:
    from stzjax.calibration import CalibrationConfig, run_calibration
    from stzjax.extract import fit_sweeps, sweeps_to_dataset

    sw = make_sweeps(m, m["noise_seed"])
    ds, _ = sweeps_to_dataset(sw, fit_sweeps(sw))
    cfg = CalibrationConfig(alpha_law="free", likelihood=route, figures=False, seed=args.seed).replace(
        num_chains=args.chains, num_warmup=args.warmup, num_samples=args.samples)
    t0 = time.perf_counter()
    res = run_calibration(ds, cfg, verbose=False, sweeps=sw if route == "sweeps" else None)
    wall = time.perf_counter() - t0
    d, summ = res.diagnostics, res.summary
    t = truths(m, res.spec)
    return {"set": m["index"], "route": route, "wall_s": wall, "n_rows": int(len(sw.f_hz)),
            "n_sweeps": int(sw.n_sweeps), "max_rhat": float(d.max_rhat), "min_ess_bulk": float(summ["ess_bulk"].min()),
            "min_ess_tail": float(summ["ess_tail"].min()), "n_divergent": int(d.n_divergent),
            "diagnostics_ok": bool(d.ok), "nuts_notes": res.nuts.notes,
            "map_at_mode": bool(res.map.best_at_mode), "fit_passes": bool(res.fit.ok), "fit_verdict": res.fit.verdict(),
            "parameters": score(res, t), "joint": joint(res, t), "commit": _commit(),
            "chains": [args.chains, args.warmup, args.samples]}


def summarize(recs: list[dict]) -> dict:
    from scipy.stats import binomtest

    out = {}
    for route in ROUTES:
        rs = {r["set"]: r for r in recs if r["route"] == route}  # the last run of a set counts
        if not rs:
            continue
        pars = [p for r in rs.values() for p in r["parameters"]]
        inside = sum(p["inside"] for p in pars)
        z = np.array([p["z"] for p in pars])
        by_name = {}
        for p in pars:
            by_name.setdefault(p["parameter"].split("[")[0], []).append(p["z"])
        out[route] = {"sets": sorted(rs), "n_sets": len(rs), "n_truths": len(pars), "inside": int(inside),
                      "share_inside": inside / len(pars),
                      "binomial_p": float(binomtest(inside, len(pars), HDI_PROB).pvalue),
                      "max_abs_z": float(np.max(np.abs(z))), "n_beyond_4sd": int(np.sum(np.abs(z) > 4)),
                      "rms_z": float(np.sqrt(np.mean(z**2))),
                      "mean_z_by_parameter": {k: float(np.mean(v)) for k, v in by_name.items()},
                      "max_abs_z_by_parameter": {k: float(np.max(np.abs(v))) for k, v in by_name.items()},
                      "verdict_passes": int(sum(r["fit_passes"] for r in rs.values())),
                      "diagnostics_ok": int(sum(r["diagnostics_ok"] for r in rs.values())),
                      "median_wall_s": float(np.median([r["wall_s"] for r in rs.values()])),
                      "commits": sorted({r["commit"] for r in rs.values()})}
    s = out.get("sweeps")
    if s:
        s["passes"] = bool(s["n_sets"] >= 20 and s["binomial_p"] >= 0.05 and s["n_beyond_4sd"] == 0
                           and s["verdict_passes"] == s["n_sets"])
    return out


def _commit() -> str:
    from _common import commit

    return commit()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=20, help="sets (default 20)")
    ap.add_argument("--routes", default=",".join(ROUTES))
    ap.add_argument("--seed", type=int, default=DEFAULT_SEED)
    ap.add_argument("--chains", type=int, default=4)
    ap.add_argument("--warmup", type=int, default=500)
    ap.add_argument("--samples", type=int, default=500)
    ap.add_argument("--worker", default="0/1", metavar="K/N", help="run the sets with index %% N == K")
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--summarize", action="store_true", help="run nothing: summarize the runs already made")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    k, n_workers = (int(x) for x in args.worker.split("/"))
    runs = out / f"{RUNS}_w{k}.jsonl"
    routes = [r.strip() for r in args.routes.split(",") if r.strip()]
    if not args.summarize:
        recs = [json.loads(line) for f in out.glob(f"{RUNS}_w*.jsonl") for line in f.read_text().splitlines() if line]
        done = {(r["set"], r["route"]) for r in recs}
        sets = iter_sets(args.seed)
        for _ in range(args.n):
            m = next(sets)
            if m["index"] % n_workers != k:
                continue
            for route in routes:
                if (m["index"], route) in done:
                    continue
                rec = calibrate(m, route, args)
                rec["material"] = m
                with runs.open("a") as fh:
                    fh.write(json.dumps(rec) + "\n")
                print(f"set {m['index']} {route}: {rec['wall_s']:.0f} s, verdict {rec['fit_passes']}, inside "
                      f"{sum(p['inside'] for p in rec['parameters'])}/{len(rec['parameters'])}, max |z| "
                      f"{max(abs(p['z']) for p in rec['parameters']):.2f}", flush=True)
    recs = [json.loads(line) for f in sorted(out.glob(f"{RUNS}_w*.jsonl")) for line in f.read_text().splitlines()
            if line]
    summary = summarize(recs)
    commits = sorted({c for r in summary.values() for c in r["commits"]})
    commit = commits[0] if len(commits) == 1 else "mixed:" + ",".join(commits) if commits else "none"
    (out / "sweep_coverage.json").write_text(json.dumps({"mode": "full", "summary": summary, "settings": {
        "seed": args.seed, "chains": args.chains, "warmup": args.warmup, "samples": args.samples,
        "hdi_prob": HDI_PROB}, "machine": {"machine": platform.machine(), "cpu_count": os.cpu_count(),
                                           "commit": commit},
        "summarized_at": _commit()}, indent=1))
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
