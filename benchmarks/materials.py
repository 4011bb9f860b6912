"""A set of materials far from the paper's: does `stzjax calibrate` at its defaults recover each of them?

Each material is drawn, from a seed, from the production prior (calibration.Priors: chi0, chi1_S, chi1_P, log10 p0,
log10 epsM), with log10 alpha_ref from MATERIAL_LOG10_ALPHA_REF (more materials at alpha >> w than the production
prior gives) and an alpha(p) exponent uniform on [0, 1], and a cell of its own: pack height L, grain
density rho, wave speeds and their pressure law, 4-6 pressures over a range of 1-1.7 decades starting anywhere from
0.02 to 0.3 MPa, its own drive range, noise levels, and (every other material) a dissipation curve with a baseline
loss Q0^-1 per condition. A draw is kept when it is a material the tool is for, by physical criteria stated in
`acceptable` (never by closeness to the paper): kappa(0) <= 1 at every condition (the STZs take at most half the
modulus at rest: a jammed pack), a softening at the strongest drive of the lowest pressure of at least 1 % (the data
say something), a compaction of at most 50 % at the dataset's drives (the format refuses |dV/V| >= 1) and every point inside the element
table's domain (the calibration's forward model must reach it).

The production prior also holds a physical narrowing, calibration.model.packing_bound (|dV/V| <= 0.14 predicted at
every point of the design, a Gaussian wall in ln |dV/V| beyond it whose weight exp(w) <= 1 is a rejection
probability). A material is a draw of that prior only where it passes this rejection: u < exp(w), w the calibration's
own packing log weight at the truth over the material's dataset (every softening, compaction and dissipation point;
the element table's compaction, which equals the direct solves' there), u uniform from the set's seed and the
material's index (`in_prior`). A material whose truth lies behind the wall (w of -50 or so: the prior gives it a
density e^-50 times its neighbours', so the posterior is pushed off it, whatever the data say) is reported apart and
left out of the pass criteria, and the set is extended by further draws until `--n` materials are inside (indices
stay those of the stream of acceptable draws, so runs already made keep their material).

The data are made by DIRECT solves of the nonlinear element (stzjax.forward.element_observables: diffrax, not the
table the calibration uses), plus Gaussian noise. Each material is then calibrated as a user would, `stzjax
calibrate DATA --model M` at the defaults (run_calibration), for M in nonlinear, auto and closed, and the study
records per (material, model): the chains' health (frozen chains, retries, R-hat, ESS bulk and tail, divergences),
the fit verdict, and per parameter the truth, the posterior mean, sd and 94 % HDI.

Pass (issue 23 item 5): for nonlinear and auto, no frozen chain, R-hat <= 1.01, ESS bulk and tail >= 400 in every
material; over all (material, model, parameter) truths the share inside their 94 % HDIs consistent with 94 %
(two-sided binomial test at the 5 % level) and none beyond 4 posterior sd; closed fails its verdict where the element
is needed, with chains that still move. "Warned" counts the runs whose report tells the user not to trust the model:
the verdict fails, or the closed form's validity check flags points (its error bound above noise sd / 3 at the
posterior; the report then says to rerun with --model auto).

    python benchmarks/materials.py                 # 8 materials -> results/materials.json (resumes after a kill)
    python benchmarks/materials.py --rerun 1,3 # materials 1 and 3 again (new runs supersede theirs in the runs file)
    python benchmarks/materials.py --tiny --out /tmp/m   # the cheapest material, closed form only: a smoke run
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"
MODELS = ("nonlinear", "auto", "closed")
HDI_PROB = 0.94
#: a draw is a material the tool is for (see the module docstring)
KAPPA0_MAX = 1.0
MIN_SOFTENING = 0.01
#: the dataset's compaction (the element table's, at make_dataset's drives and pressures) stays within this share of
#: the volume: the dataset format refuses |dV/V| >= 1 (a draw reached 3.7 by direct solves and stopped the run)
MAX_COMPACTION = 0.5


#: alpha_ref of the materials: log10 alpha_ref ~ Normal(4.5, 1) (1/s), not the production prior's lag
#: w_ref / alpha_ref ~ Normal(0, 5): this spread puts ~2 % of the draws at alpha/w > 100, where the data bound alpha
#: from below only (the hardest geometry for the sampler), against ~0.2 % under the production prior.
MATERIAL_LOG10_ALPHA_REF = (4.5, 1.0)

#: The set's seed: which materials are drawn and the noise of their data.
DEFAULT_SEED = 2312

def draw_material(rng: np.random.Generator) -> dict:
    """One candidate material (plain numbers, JSON-ready) from the production prior and a random cell."""
    from scipy.stats import truncnorm

    from stzjax.calibration import Priors

    pr = Priors()

    def tn(loc, scale, lo, hi):
        return float(truncnorm.rvs((lo - loc) / scale, (hi - loc) / scale, loc=loc, scale=scale, random_state=rng))

    n_p = int(rng.integers(4, 7))
    p_lo = 10 ** rng.uniform(np.log10(0.02e6), np.log10(0.3e6))
    press = np.geomspace(p_lo, p_lo * 10 ** rng.uniform(1.0, 1.7), n_p)
    return {
        "chi0": tn(pr.chi0_loc, pr.chi0_scale, pr.chi0_low, pr.chi0_high),
        "chi1_S": tn(pr.chi1_loc, pr.chi1_scale, 0.0, pr.chi1_high),
        "chi1_P": tn(pr.chi1_loc, pr.chi1_scale, 0.0, pr.chi1_high),
        "log10_p0": float(rng.normal(pr.log10_p0_loc, pr.log10_p0_scale)),
        "log10_epsM": float(rng.normal(pr.log10_epsM_loc, pr.log10_epsM_scale)),
        "log10_alpha_ref": float(rng.normal(*MATERIAL_LOG10_ALPHA_REF)),
        "alpha_n": float(rng.uniform(0.0, 1.0)),
        "pressures_Pa": [float(p) for p in press],
        "L_m": float(rng.uniform(12e-3, 35e-3)),
        "rho": float(rng.uniform(1600.0, 3000.0)),
        "vs_lo": float(rng.uniform(80.0, 250.0)),
        "v_exponent": float(rng.choice([1 / 6, 1 / 4])),
        "vp_over_vs": float(rng.uniform(1.5, 1.9)),
        "f_max": float(10 ** rng.uniform(-4.3, -3.8)),
        "noise_soft": float(10 ** rng.uniform(-3.3, -2.6)),
        "dissipation": False,
    }


def conditions_of(m: dict):
    """(params, alpha per pressure, v0 law, p_ref) of a material dict."""
    from stzjax.params import STZParams

    press = np.asarray(m["pressures_Pa"])
    p_ref = float(np.exp(np.mean(np.log(press))))
    params = STZParams(chi0=m["chi0"], chi1_S=m["chi1_S"], chi1_P=m["chi1_P"], log10_p0=m["log10_p0"],
                       epsM=10.0 ** m["log10_epsM"])
    alpha = 10.0 ** (m["log10_alpha_ref"] - m["alpha_n"] * np.log10(press / p_ref))

    def v0_of(wave, p):
        vs = m["vs_lo"] * (p / press[0]) ** m["v_exponent"]
        return vs * (m["vp_over_vs"] if wave == "P" else 1.0)

    return params, alpha, v0_of, p_ref


def acceptable(m: dict) -> tuple[bool, str]:
    """The physical criteria of the module docstring, by the closed form and the element table."""
    import jax.numpy as jnp

    from stzjax import closed_form
    from stzjax.forward import make_forward
    from stzjax.params import make_condition

    params, alpha, v0_of, _ = conditions_of(m)
    f = jnp.geomspace(1e-6, m["f_max"], 12)
    f_comp = jnp.geomspace(1e-6, m["f_max"] / 3, 8)
    comp_p = [m["pressures_Pa"][1], m["pressures_Pa"][-2]]
    table = make_forward("nonlinear")
    for i, p in enumerate(m["pressures_Pa"]):
        for w in ("S", "P"):
            c = make_condition(w, p, alpha=float(alpha[i]), v0=float(v0_of(w, p)), rho=m["rho"], L=m["L_m"])
            k0 = float(closed_form.kappa(params, c, 0.0))
            if not k0 <= KAPPA0_MAX:
                return False, f"kappa(0) = {k0:.3g} > {KAPPA0_MAX} ({w}, {p / 1e6:.3g} MPa)"
            obs = table(params, c, f)
            if not bool(np.all(np.asarray(obs.ok))):
                return False, f"outside the element table's domain ({w}, {p / 1e6:.3g} MPa)"
            if p in comp_p:  # the compaction the dataset will hold (make_dataset's drives and pressures)
                dv = float(np.max(np.abs(np.asarray(table(params, c, f_comp).compaction))))
                if not dv <= MAX_COMPACTION:
                    return False, f"compaction {dv:.2g} (> {MAX_COMPACTION:.0%}; {w}, {p / 1e6:.3g} MPa)"
            if i == 0 and w == "S" and abs(float(obs.softening[-1])) < MIN_SOFTENING:
                return False, f"softening {float(obs.softening[-1]):.2g} at the strongest drive (< {MIN_SOFTENING:.0%})"
    return True, "ok"


def iter_materials(seed: int, max_draws: int = 2000):
    """The acceptable draws of a seeded stream, in order (index 0, 1, ...); dissipation on every other one."""
    rng = np.random.default_rng(seed)
    n, tried = 0, 0
    while True:
        tried += 1
        if tried > max_draws:
            raise SystemExit(f"error: only {n} acceptable materials in {max_draws} draws")
        m = draw_material(rng)
        m["dissipation"] = n % 2 == 1
        ok, why = acceptable(m)
        if ok:
            m["index"], m["draws_tried"] = n, tried
            n += 1
            yield m


def draw_materials(n: int, seed: int, max_draws: int = 2000) -> list[dict]:
    """The first n acceptable draws of the seeded stream (iter_materials)."""
    stream = iter_materials(seed, max_draws)
    return [next(stream) for _ in range(n)]


def packing_log_weight(m: dict, ds) -> float:
    """The calibration prior's packing log weight (calibration.model.packing_bound, <= 0) at the material's truth
    over every point of its dataset ds (softening, compaction and dissipation drives), the compaction from the
    element table (what the calibration's nonlinear model evaluates there)."""
    import jax
    import jax.numpy as jnp

    from stzjax.calibration.model import packing_bound
    from stzjax.calibration.priors import Priors
    from stzjax.forward import make_forward

    params, alpha, _, _ = conditions_of(m)
    conds = ds.make_conditions(jnp.asarray(alpha))
    table = make_forward("nonlinear")
    fams = [fam for fam in (ds.softening, ds.compaction, ds.dissipation) if len(fam)]
    # one compiled evaluation over every family's points (op by op it costs ~5 s per dataset)
    idx = np.concatenate([np.asarray(fam.cond_idx) for fam in fams])
    f_hat = np.concatenate([np.asarray(fam.f_hat) for fam in fams])
    pts = jax.tree_util.tree_map(lambda x: x[idx], conds)
    comp = np.asarray(jax.jit(table)(params, pts, jnp.asarray(f_hat)).compaction)
    return float(packing_bound(Priors(), jnp.asarray(comp)))


def in_prior(m: dict, log_weight: float, seed: int) -> bool:
    """The packing bound's rejection (module docstring): u < exp(log_weight), u uniform from (seed, index)."""
    u = np.random.default_rng([seed, m["index"], 7]).uniform()
    return bool(u < math.exp(log_weight))


def make_dataset(m: dict, seed: int):
    """The material's dataset from direct element solves (softening at every pressure, compaction at two,
    dissipation where m says)."""
    from stzjax.data import DataError
    from stzjax.synthetic import add_dissipation, generate_synthetic
    from stzjax.forward import element_observables

    params, alpha, v0_of, _ = conditions_of(m)
    press = m["pressures_Pa"]
    fam = {k: (lambda k: lambda p, c, f: getattr(element_observables(p, c, f), k))(k)
           for k in ("softening", "compaction", "q_inverse")}
    f_soft = np.geomspace(1e-6, m["f_max"], 12)
    f_comp = np.geomspace(1e-6, m["f_max"] / 3, 8)
    comp_p = [press[1], press[-2]]
    # compaction noise: 3 % of the material's largest |dV/V|, its scale taken from the closed form (cheap), or from
    # the element where the closed form's compaction leaves (-1, 1) (far outside its validity: the dataset refuses it)
    probe_kw = dict(pressures_Pa=press, alpha_of_p=list(alpha), f_soft=f_soft[-1:], f_comp=f_comp,
                    comp_pressures_Pa=comp_p, noise_soft=0.0, noise_comp=0.0, L=m["L_m"], rho=m["rho"], v0_of=v0_of)
    try:
        probe = generate_synthetic(params, **probe_kw)
    except DataError:
        probe = generate_synthetic(params, softening_fn=fam["softening"], compaction_fn=fam["compaction"], **probe_kw)
    m["noise_comp"] = 0.03 * float(np.max(np.abs(probe.compaction.value)))
    ds = generate_synthetic(params, pressures_Pa=press, alpha_of_p=list(alpha), f_soft=f_soft, f_comp=f_comp,
                            comp_pressures_Pa=comp_p, noise_soft=m["noise_soft"], noise_comp=m["noise_comp"],
                            seed=seed, L=m["L_m"], rho=m["rho"], v0_of=v0_of, softening_fn=fam["softening"],
                            compaction_fn=fam["compaction"],
                            provenance="Synthetic material of benchmarks/materials.py: direct nonlinear element solves "
                                       "plus Gaussian noise; not measured.")
    if m["dissipation"]:
        q0 = np.asarray(baseline_losses(seed, len(ds.conditions)))
        ds = add_dissipation(ds, params, list(alpha), qinv0=q0, noise_sd=2e-4, seed=seed + 3,
                             q_inverse_fn=fam["q_inverse"])
        m["qinv0"] = [float(x) for x in q0]
    return ds


def baseline_losses(seed: int, n_conditions: int) -> list[float]:
    """The baseline loss Q0^-1 of every condition of a material with dissipation, log-uniform on 1e-3..1e-2, drawn
    from the seed of its dataset (make_dataset's)."""
    return [float(x) for x in 10 ** np.random.default_rng(seed + 2).uniform(-3.0, -2.0, size=n_conditions)]


def truths(m: dict, spec) -> dict:
    """Parameter name -> true value(s) in the calibration's parameterization (power alpha law at spec's p_ref)."""
    press = np.asarray(m["pressures_Pa"])
    p_ref = spec.data.p_ref
    la_ref = m["log10_alpha_ref"] - m["alpha_n"] * np.log10(p_ref / float(np.exp(np.mean(np.log(press)))))
    t = {k: m[k] for k in ("chi0", "chi1_S", "chi1_P", "log10_p0", "log10_epsM")}
    t["log10_alpha_ref"], t["alpha_n"] = float(la_ref), m["alpha_n"]
    t["log10_alpha"] = list(la_ref - m["alpha_n"] * np.log10(np.asarray(spec.data.pressures) / p_ref))
    if m["dissipation"]:
        rows = spec.data.diss_rows
        t["log10_Qinv0"] = [float(np.log10(m["qinv0"][r])) for r in rows]
    return t


def score(res, truth: dict) -> list[dict]:
    """Per scalar parameter: truth, posterior mean, sd, 94 % HDI, inside, z."""
    import arviz as az

    rows = []
    for name, tv in truth.items():
        draws = np.asarray(res.nuts.samples[name])  # (chains, draws, ...)
        tv = np.atleast_1d(tv)
        flat = draws.reshape(draws.shape[:2] + (-1,))
        for j in range(flat.shape[-1]):
            x = flat[..., j]
            lo, hi = (float(v) for v in az.hdi(x.ravel(), hdi_prob=HDI_PROB))
            mean, sd = float(x.mean()), float(x.std())
            rows.append({"parameter": name if flat.shape[-1] == 1 and np.ndim(truth[name]) == 0 else f"{name}[{j}]",
                         "truth": float(tv[j]), "mean": mean, "sd": sd, "hdi": [lo, hi],
                         "inside": bool(lo <= tv[j] <= hi), "z": (mean - float(tv[j])) / sd if sd > 0 else math.inf})
    return rows


def joint(res, truth: dict) -> dict:
    """The truth's joint position in the posterior: its squared Mahalanobis distance d2 from the posterior mean (the
    draws' covariance, over every scalar of `truth`) and the share of posterior draws farther out than it (d2 of each
    draw by the same metric). A calibrated posterior makes the truth one more draw, so that share is uniform on
    (0, 1) over materials; unlike the per-parameter HDI hits, which move together along the posterior's correlations
    (one 2-sd deviation along a shared direction is a miss for every parameter on it), it counts each material once."""
    cols = [np.asarray(res.nuts.samples[k], float).reshape(-1, int(np.size(v))) for k, v in truth.items()]
    x = np.concatenate(cols, axis=1)
    t = np.concatenate([np.atleast_1d(np.asarray(v, float)) for v in truth.values()])
    mean, sd = x.mean(0), x.std(0)
    zx, zt = (x - mean) / sd, (t - mean) / sd
    corr = np.cov(zx, rowvar=False)
    ev, evec = np.linalg.eigh(corr)
    keep = ev > 1e-10 * ev.max()  # near-collinear parameters (alphas on a tight law): the metric's null space dropped
    proj = lambda z: (z @ evec[:, keep]) / np.sqrt(ev[keep])  # noqa: E731
    d2_draws = np.sum(proj(zx) ** 2, axis=1)
    d2 = float(np.sum(proj(zt) ** 2))
    return {"dof": int(keep.sum()), "mahalanobis2": d2, "share_of_draws_farther": float(np.mean(d2_draws > d2))}


def calibrate(m: dict, model: str, data_dir: Path, seed: int) -> dict:
    from stzjax.calibration import run_calibration

    t0 = time.perf_counter()
    res = run_calibration(data_dir, model=model, figures=False, verbose=False, seed=seed)
    wall = time.perf_counter() - t0
    d = res.diagnostics
    summ = res.summary
    return {
        "material": m["index"], "model": model, "wall_s": wall,
        "max_rhat": float(d.max_rhat), "min_ess_bulk": float(summ["ess_bulk"].min()),
        "min_ess_tail": float(summ["ess_tail"].min()), "n_divergent": int(d.n_divergent),
        "n_chains_pooled": int(res.nuts.extra["diverging"].shape[0]), "chains_dropped": res.nuts.dropped,
        "n_retries": res.nuts.n_retries, "n_extensions": res.nuts.n_extensions, "nuts_notes": res.nuts.notes,
        "step_sizes": [h["step_size"] for h in res.nuts.health],
        "map_log_density": res.map.log_density, "map_at_mode": res.map.best_at_mode,
        "map_restarts_at_mode": res.map.n_converged, "fit_passes": bool(res.fit.ok),
        "fit_verdict": res.fit.verdict(), "parameters": score(res, truths(m, res.spec)),
        "joint": joint(res, truths(m, res.spec)),
        # the points evaluated with the closed form whose error bound exceeds noise sd / 3 at the posterior: the
        # report then advises --model auto (calibration.checks.closed_form_validity)
        "validity_flagged": int(res.fit.validity.get("n_flagged", 0)),
    }


def summarize(recs: list[dict], outside: set | None = None) -> dict:
    """The pass criteria's numbers per model over the materials inside the production prior; the runs of materials
    outside it (`outside`: their indices, truths behind the packing wall) under "outside_prior", apart."""
    outside = outside or set()
    out = _summarize([r for r in recs if r["material"] not in outside])
    away = [r for r in recs if r["material"] in outside]
    if away:
        out["outside_prior"] = {"materials": sorted(outside & {r["material"] for r in away}),
                                "by_model": _summarize(away)}
    return out


def _summarize(recs: list[dict]) -> dict:
    from scipy.stats import binomtest

    out = {}
    for model in MODELS:
        rs = [r for r in recs if r["model"] == model]
        if not rs:
            continue
        pars = [p for r in rs for p in r["parameters"]]
        inside = sum(p["inside"] for p in pars)
        healthy = [not r["chains_dropped"] and r["max_rhat"] <= 1.01 and r["min_ess_bulk"] >= 400
                   and r["min_ess_tail"] >= 400 and r["n_retries"] == 0 for r in rs]
        out[model] = {
            "materials": len(rs), "healthy_materials": int(sum(healthy)),
            "materials_with_retries": int(sum(r["n_retries"] > 0 for r in rs)),
            "materials_with_extensions": int(sum(r.get("n_extensions", 0) > 0 for r in rs)),
            "materials_with_dropped_chains": int(sum(bool(r["chains_dropped"]) for r in rs)),
            "max_rhat": max(r["max_rhat"] for r in rs), "min_ess_bulk": min(r["min_ess_bulk"] for r in rs),
            "min_ess_tail": min(r["min_ess_tail"] for r in rs),
            "fit_passes": int(sum(r["fit_passes"] for r in rs)),
            # what the user is told: the verdict fails, or the closed form's validity check flags points (the report
            # then says to rerun with --model auto); None where a run predates the record
            "materials_warned": (int(sum(not r["fit_passes"] or r["validity_flagged"] > 0 for r in rs))
                                 if all("validity_flagged" in r for r in rs) else None),
            "n_truths": len(pars), "n_inside_hdi94": int(inside), "coverage": inside / len(pars),
            "binomial_p": float(binomtest(inside, len(pars), HDI_PROB).pvalue),
            "max_abs_z": float(max(abs(p["z"]) for p in pars)),
            "wall_s": [r["wall_s"] for r in rs],
        }
        shares = [r["joint"]["share_of_draws_farther"] for r in rs if "joint" in r]
        if shares:
            # one number per material, uniform under calibration: Fisher's combination of the shares as p-values
            from scipy.stats import combine_pvalues

            out[model]["joint_shares"] = shares
            out[model]["joint_fisher_p"] = float(combine_pvalues(np.maximum(shares, 1e-300), method="fisher").pvalue)
    both = [p for r in recs if r["model"] in ("nonlinear", "auto") for p in r["parameters"]]
    if both:
        k = sum(p["inside"] for p in both)
        out["nonlinear_and_auto"] = {"n_truths": len(both), "coverage": k / len(both),
                                     "binomial_p": float(binomtest(k, len(both), HDI_PROB).pvalue),
                                     "max_abs_z": float(max(abs(p["z"]) for p in both))}
    return out


def _commit() -> str:
    """_common.commit, imported after request_host_devices (_common imports jax)."""
    from _common import commit

    return commit()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=8, help="materials (default 8)")
    ap.add_argument("--models", default=",".join(MODELS))
    ap.add_argument("--seed", type=int, default=DEFAULT_SEED)
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--tiny", action="store_true", help="the first material, closed form only (a smoke run; its "
                    "packing weight is recorded, not applied)")
    ap.add_argument("--summarize", action="store_true", help="run nothing: write the summary of the runs already in "
                    "the out folder (a stopped run's partial result, marked mode 'partial')")
    ap.add_argument("--rerun", default="", metavar="I,J,...",
                    help="calibrate these materials again with --models (after a change that concerns only them, "
                         "e.g. the prior of the dissipation baselines); their new runs are appended and supersede "
                         "the earlier ones (the last run of a material and model counts)")
    a = ap.parse_args(argv)
    try:
        rerun = {int(x) for x in a.rerun.split(",") if x.strip()}
    except ValueError:
        ap.error(f"--rerun {a.rerun!r}: material indices separated by commas, e.g. 1,3,7")
    import stzjax

    stzjax.configure()  # float64 and equinox's NaN error mode first (stzjax.runtime)
    from stzjax.cache import enable_compilation_cache
    from stzjax.calibration.nuts import request_host_devices
    from stzjax.data import write_dataset
    from stzjax.files import write_atomic

    request_host_devices(4)
    enable_compilation_cache()
    models = ["closed"] if a.tiny else [x for x in a.models.split(",") if x]
    n = 1 if a.tiny else a.n
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = "materials_tiny" if a.tiny else "materials"
    reps_path = out / f"{stem}_runs.jsonl"
    done = {}
    if reps_path.exists():
        for line in reps_path.read_text().splitlines():
            r = json.loads(line)
            done[(r["material"], r["model"])] = r  # the last run of a (material, model) counts (--rerun)
    for key in [k for k in done if k[0] in rerun and k[1] in models]:
        del done[key]
    t_all = time.perf_counter()
    commit = _commit()  # the code this process runs (read at its start, not when it ends)
    print(f"materials (seed {a.seed}), models {models}; {len(done)} runs already in {reps_path}", flush=True)

    def calibrate_all(m, data_dir):
        for model in models:
            if (m["index"], model) in done:
                continue
            r = calibrate(m, model, data_dir, seed=0)
            r["commit"] = commit
            done[(m["index"], model)] = r
            with reps_path.open("a") as fh:
                fh.write(json.dumps(r) + "\n")
            print(f"material {m['index']} {model}: R-hat {r['max_rhat']:.4f}, ESS {r['min_ess_bulk']:.0f}/"
                  f"{r['min_ess_tail']:.0f}, divergences {r['n_divergent']}, retries {r['n_retries']}, dropped "
                  f"{r['chains_dropped']}, fit {'passes' if r['fit_passes'] else 'FAILS'}, "
                  f"{sum(p['inside'] for p in r['parameters'])}/{len(r['parameters'])} truths in their 94 % HDI, "
                  f"{r['wall_s']:.0f} s", flush=True)

    from stzjax.data import load_dataset

    mats, stream = [], iter_materials(a.seed)
    # n materials inside the production prior (module docstring): draw on past those outside it; --summarize runs
    # nothing and reads the datasets the runs were made on, as far as they were made
    # (--tiny: the first material whatever its packing weight, a smoke run of the pipeline)
    while (len(mats) if a.tiny else sum(m["in_prior"] for m in mats)) < n:
        m = next(stream)
        data_dir = out / f"{stem}_data" / f"material_{m['index']}"
        if a.summarize and not (data_dir / "metadata.json").is_file():
            break
        ds = load_dataset(data_dir) if a.summarize else make_dataset(m, a.seed + 100 * m["index"])
        m["packing_log_weight"] = packing_log_weight(m, ds)
        m["in_prior"] = in_prior(m, m["packing_log_weight"], a.seed)
        mats.append(m)
        if a.summarize:
            continue
        write_dataset(data_dir, ds)
        if m["in_prior"] or a.tiny:
            calibrate_all(m, data_dir)
        else:
            print(f"material {m['index']}: its truth lies behind the prior's packing wall (log weight "
                  f"{m['packing_log_weight']:.1f}): not a draw of the production prior, not calibrated", flush=True)
    recs = [done[(m["index"], model)] for m in mats for model in models if (m["index"], model) in done]
    outside = set() if a.tiny else {m["index"] for m in mats if not m["in_prior"]}
    complete = sum((m["index"], model) in done for m in mats if m["in_prior"] for model in models) == n * len(models)
    if not recs:
        raise SystemExit(f"error: no runs in {reps_path} to summarize")
    run_commits = sorted({str(r.get("commit")) for r in recs})
    commit = run_commits[0] if len(run_commits) == 1 else "mixed: " + ", ".join(run_commits)  # the runs' code
    doc = {"study": "materials", "mode": "tiny" if a.tiny else ("full" if complete else "partial"), "seed": a.seed,
           "models": models, "materials_done": sorted({r["material"] for r in recs}),
           "materials_outside_prior": sorted(outside), "materials": mats, "summary": summarize(recs, outside),
           "runs": recs,
           "machine": {"machine": platform.machine(), "platform": platform.platform(),
                       "python": sys.version.split()[0], "commit": commit},
           "wall_s_this_run": time.perf_counter() - t_all}
    write_atomic(out / f"{stem}.json", lambda t: t.write_text(json.dumps(doc, indent=1)))
    print(json.dumps(doc["summary"], indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
