"""run_calibration: MAP -> NUTS -> InferenceData (netCDF) -> summary, diagnostics -> report."""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from numpyro.infer import Predictive

from . import diagnostics as dg
from .fit import MAPResult, fit_map
from .model import (AUTO_TOL_FRACTION, GLOBAL_SITES, ModelSpec, auto_mask, build_spec, latent_sites, make_forward,
                    parameter_sites, predict_points, stz_params_from)
from .nuts import NutsResult, run_nuts


@dataclass
class CalibrationResult:
    spec: ModelSpec
    map: MAPResult
    nuts: NutsResult
    idata: object
    summary: object  # pandas DataFrame (arviz summary)
    diagnostics: dg.Diagnostics
    identifiability: list
    curves: dict
    timings: dict = field(default_factory=dict)
    #: nonlinear model with the table element: the table against direct element solves at the posterior
    #: median (element_check); None otherwise.
    element_check: dict | None = None
    out_dir: Path | None = None
    files: dict = field(default_factory=dict)

    @property
    def model(self) -> str:
        """The forward model as reports name it, e.g. 'closed' or 'nonlinear (table element)'."""
        return self.spec.forward.label

    @property
    def alpha_law(self) -> str:
        return self.spec.alpha_law


def sampled_names(spec: ModelSpec) -> list[str]:
    """Posterior variables of the summary: the globals, noise sds, alpha-law and per-pressure alpha."""
    names = list(GLOBAL_SITES)
    if spec.alpha_law == "power":
        names += ["log10_alpha_ref", "alpha_n"]
    names.append("log10_alpha")
    if spec.fit_sigma_soft:
        names.append("sigma_soft")
    if spec.fit_sigma_comp:
        names.append("sigma_comp")
    return names


def prior_draws(spec: ModelSpec, num_samples: int = 4000, seed: int = 0) -> dict:
    """Prior draws of every latent/deterministic parameter (closed form: the forward model does not
    change the prior, and it is never solved here)."""
    closed = spec.closed()
    pred = Predictive(closed.model, num_samples=num_samples, return_sites=parameter_sites(closed))
    d = jax.jit(lambda k: pred(k, y_soft=None, y_comp=None))(jax.random.PRNGKey(seed + 7))
    return {k: np.asarray(v) for k, v in d.items()}


def posterior_predictions(spec: ModelSpec, samples: dict) -> dict:
    """Mean predictions at the observed points for every posterior draw, computed once after sampling
    (one jitted vmap for the closed form, lax.map for the ODE models) instead of as deterministic sites
    inside the sampled model: {'mu_soft': (chains, draws, n_soft), 'mu_comp': (..., n_comp), 'ok': (..., n)}."""
    data = spec.data
    names = [k for k in sampled_names(spec) if k in samples]
    lead = samples["chi0"].shape[:2]
    flat = {k: jnp.asarray(np.asarray(samples[k]).reshape((-1,) + np.shape(samples[k])[2:])) for k in names}

    def one(v):
        return predict_points(spec, v, data.cond_idx, data.f)

    fn = jax.vmap(one) if spec.forward.vectorizable else (lambda d: jax.lax.map(one, d))
    soft, comp, ok = (np.asarray(x) for x in jax.jit(fn)(flat))
    ns = data.n_soft
    return {"mu_soft": soft[:, :ns].reshape(lead + (ns,)), "mu_comp": comp[:, ns:].reshape(lead + (data.n_comp,)),
            "ok": ok.reshape(lead + (-1,))}


def _point_sigma(spec: ModelSpec, samples: dict, family: str):
    file_sigma = spec.data.sigma_soft if family == "soft" else spec.data.sigma_comp
    have = np.isfinite(file_sigma)
    name = f"sigma_{family}"
    if name in samples:
        return np.where(have, file_sigma, samples[name][..., None])
    return np.broadcast_to(file_sigma, samples["chi0"].shape + file_sigma.shape)


def to_inference_data(spec: ModelSpec, nuts: NutsResult, prior: dict | None = None, seed: int = 0,
                      predictions: dict | None = None):
    """arviz InferenceData with posterior, sample_stats, observed_data, posterior_predictive,
    log_likelihood (from the recorded mean predictions: the forward model is not re-solved), prior."""
    import arviz as az
    from scipy.stats import norm

    s = nuts.samples
    data = spec.data
    names = sampled_names(spec)
    posterior = {k: s[k] for k in names}
    pred = predictions if predictions is not None else posterior_predictions(spec, s)
    rng = np.random.default_rng(seed)
    pp, ll, obs = {}, {}, {}
    fams = [("soft", data.y_soft)] + ([("comp", data.y_comp)] if data.n_comp else [])
    for fam, y in fams:
        mu = pred[f"mu_{fam}"]
        sd = _point_sigma(spec, s, fam)
        pp[f"y_{fam}"] = mu + sd * rng.standard_normal(mu.shape)
        ll[f"y_{fam}"] = norm.logpdf(y, mu, sd)
        obs[f"y_{fam}"] = y
    ex = nuts.extra
    stats = {
        "diverging": ex["diverging"].astype(bool),
        "energy": ex["energy"],
        "n_steps": ex["num_steps"],
        "tree_depth": np.floor(np.log2(np.maximum(ex["num_steps"], 1))).astype(int) + 1,
        "acceptance_rate": ex["accept_prob"],
        "step_size": ex["adapt_state.step_size"],
        "lp": -ex["potential_energy"],
        "n_solver_failures": s["n_failed"].astype(int),
    }
    coords = {"pressure_MPa": data.pressures / 1e6, "soft_point": np.arange(data.n_soft),
              "comp_point": np.arange(data.n_comp)}
    dims = {"log10_alpha": ["pressure_MPa"], "y_soft": ["soft_point"],
            "y_comp": ["comp_point"]}
    const = {"soft_f_hat": data.f[: data.n_soft], "soft_cond_idx": data.soft_cond_idx,
             "soft_p_Pa": data.cond_p[data.soft_cond_idx],
             "soft_is_p": (data.cond_wave[data.soft_cond_idx] == "P").astype(int),
             "comp_f_hat": data.f[data.n_soft:], "comp_cond_idx": data.comp_cond_idx,
             "comp_p_Pa": data.cond_p[data.comp_cond_idx],
             "comp_is_p": (data.cond_wave[data.comp_cond_idx] == "P").astype(int)}
    cdims = {k: ["soft_point" if k.startswith("soft") else "comp_point"] for k in const}
    kw = {}
    if prior is not None:
        kw["prior"] = {k: v[None] for k, v in prior.items() if k in names}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        idata = az.from_dict(posterior=posterior, sample_stats=stats, posterior_predictive=pp, log_likelihood=ll,
                             observed_data=obs, constant_data=const, coords=coords, dims={**dims, **cdims}, **kw)
    idata.posterior.attrs.update({"forward_model": spec.forward.name, "element": spec.forward.element,
                                  "alpha_law": spec.alpha_law,
                                  "chain_method": nuts.chain_method})
    return idata


def predictive_curves(spec: ModelSpec, samples: dict, map_result: MAPResult | None = None, n_draws: int = 200,
                      n_grid: int = 40, seed: int = 0) -> dict:
    """Posterior curves on a dense f grid for every condition row of each family: median, 94 % band of
    the mean curve and 94 % predictive band (mean + noise). Counts failed solves in this pass."""
    data = spec.data
    flat = {k: v.reshape((-1,) + v.shape[2:]) for k, v in samples.items() if not k.startswith("mu_")}
    n_tot = flat["chi0"].shape[0]
    rng = np.random.default_rng(seed)
    pick = np.sort(rng.choice(n_tot, size=min(n_draws, n_tot), replace=False))
    draws = {k: jnp.asarray(v[pick]) for k, v in flat.items() if k in set(sampled_names(spec))}
    out = {}
    fams = [("soft", data.soft_cond_idx, data.f[: data.n_soft])]
    if data.n_comp:
        fams.append(("comp", data.comp_cond_idx, data.f[data.n_soft:]))
    for fam, cidx, f_obs in fams:
        rows = np.unique(cidx)
        fg = np.geomspace(f_obs.min() / 1.5, f_obs.max() * 1.5, n_grid)
        pc = np.repeat(rows, n_grid)
        pf = np.tile(fg, len(rows))
        fwd = spec.forward
        if fwd.name == "auto":
            ref = map_result.values if map_result is not None else {k: np.median(np.asarray(v), 0) for k, v in draws.items()}
            grid_data = _points_data(data, pc, pf, n_soft=len(pc) if fam == "soft" else 0)
            sd_fam = _point_sigma(spec, {k: np.asarray(v)[None] for k, v in ref.items()}, fam)
            tol = AUTO_TOL_FRACTION * float(np.median(sd_fam))
            fwd = make_forward("auto", auto_mask(grid_data, stz_params_from(ref), 10.0 ** np.asarray(ref["log10_alpha"]),
                                                 tol), spec.forward.solve_kw, spec.forward.element)
        j = 0 if fam == "soft" else 1

        @jax.jit
        def run(d):
            def one(v):
                r = predict_points(spec, v, pc, pf, forward=fwd)
                return r[j], r[2]
            return jax.vmap(one)(d) if fwd.vectorizable else jax.lax.map(one, d)

        vals, ok = (np.asarray(x) for x in run(draws))
        sd = _point_sigma(spec, {k: np.asarray(v) for k, v in draws.items()}, fam)
        sd_draw = np.median(sd, axis=-1, keepdims=True) if sd.ndim > 1 else sd
        noisy = vals + sd_draw * rng.standard_normal(vals.shape)
        vals = np.where(ok, vals, np.nan)
        noisy = np.where(ok, noisy, np.nan)
        shape = (len(pick), len(rows), n_grid)
        vals, noisy = vals.reshape(shape), noisy.reshape(shape)
        q = lambda x, qq: np.nanquantile(x, qq, axis=0)  # noqa: E731
        out[fam] = {"rows": rows, "f": fg, "median": q(vals, 0.5), "lo": q(vals, 0.03), "hi": q(vals, 0.97),
                    "pred_lo": q(noisy, 0.03), "pred_hi": q(noisy, 0.97), "n_failed": int(np.sum(~ok)),
                    "n_evaluated": int(ok.size)}
    return out


def element_check(spec: ModelSpec, samples: dict) -> dict:
    """Table against direct diffrax solves of the element at every observed point, at the posterior median
    of every parameter: the largest differences, also in units of the noise sd. One batched direct solve."""
    names = [k for k in sampled_names(spec) if k in samples]
    med = {k: np.median(np.asarray(samples[k]).reshape((-1,) + np.shape(samples[k])[2:]), axis=0) for k in names}
    d = spec.data
    fw = spec.forward
    direct = make_forward(fw.name, fw.use_nonlinear, fw.solve_kw, "direct")
    t = time.perf_counter()
    both = jax.jit(lambda v: (predict_points(spec, v, d.cond_idx, d.f),
                              predict_points(spec, v, d.cond_idx, d.f, forward=direct)))
    tab, ode = ([np.asarray(x) for x in r] for r in both({k: jnp.asarray(v) for k, v in med.items()}))
    ok = tab[2] & ode[2]
    out = {"n_points": int(ok.size), "n_direct_failed": int(np.sum(~ode[2]))}
    one_draw = {k: np.asarray(v)[None] for k, v in med.items()}
    families = [("softening", "soft", 0, slice(0, d.n_soft))]
    if d.n_comp:
        families.append(("compaction", "comp", 1, slice(d.n_soft, None)))
    for name, fam, j, sl in families:
        diff = np.abs(tab[j][sl] - ode[j][sl])
        sd = _point_sigma(spec, one_draw, fam).reshape(-1)
        out[f"max_abs_{name}"] = float(np.max(diff[ok[sl]], initial=0.0))
        out[f"max_{name}_in_sd"] = float(np.max((diff / sd)[ok[sl]], initial=0.0))
    out["seconds"] = time.perf_counter() - t
    return out


def _points_data(data, cond_idx, f, n_soft):
    """A CalibrationData view whose points are (cond_idx, f), the first n_soft of them softening (for the
    auto mask on a grid)."""
    import dataclasses

    return dataclasses.replace(data, cond_idx=np.asarray(cond_idx), f=np.asarray(f), n_soft=int(n_soft))


def run_calibration(
    dataset_path=None,
    model: str = "closed",
    out_dir=None,
    num_warmup: int = 1000,
    num_samples: int = 1000,
    num_chains: int = 4,
    seed: int = 0,
    alpha_law: str = "power",
    progress_bar: bool = False,
    *,
    priors=None,
    n_restarts: int = 16,
    use_nonlinear=None,
    target_accept_prob: float = 0.9,
    forward_mode_differentiation: bool = False,
    n_curve_draws: int = 200,
    figures: bool = True,
    truth: dict | None = None,
    verbose: bool = True,
    solve_kw: dict | None = None,
    map_steps: int | None = None,
    map_from_closed: bool | None = None,
    element: str = "table",
) -> CalibrationResult:
    """Calibrate the STZ model against a dataset (a folder path or a loaded Dataset; default: the shipped
    data/reconstructed).

    Writes to out_dir (if given): posterior.nc (arviz InferenceData), summary.csv, report.md and PNG
    figures. `truth` (synthetic data): parameter values to mark in the figures and report.
    element: how the nonlinear element is evaluated ("table": its Chebyshev table, the default; "direct":
    diffrax solves at every evaluation, hours for NUTS on the shipped data). map_from_closed (default: True
    for direct element solves): start the MAP from the closed-form MAP and polish it with map_steps (200)
    Adam steps instead of restarting from prior draws.
    """
    timings = {}
    t_all = time.perf_counter()
    if dataset_path is None:
        from ..data import reconstructed_path

        dataset_path = reconstructed_path()
    t = time.perf_counter()
    spec = build_spec(dataset_path, model, alpha_law=alpha_law, priors=priors, use_nonlinear=use_nonlinear,
                      solve_kw=solve_kw, element=element)
    timings["setup_s"] = time.perf_counter() - t
    if map_from_closed is None:
        map_from_closed = not spec.forward.vectorizable
    if map_from_closed and spec.forward.name != "closed":
        t = time.perf_counter()
        closed = spec.closed()
        ref = spec.auto_reference  # 'auto': build_spec already fitted the closed-form MAP
        if ref is None:
            ref = fit_map(closed, n_restarts=n_restarts, seed=seed).values
        start = {k: v for k, v in ref.items() if k in set(latent_sites(closed))}
        m = fit_map(spec, n_restarts=1, num_steps=200 if map_steps is None else map_steps, seed=seed,
                    start=start, learning_rate=0.01)
        m.wall_s = time.perf_counter() - t
    else:
        m = fit_map(spec, n_restarts=n_restarts, seed=seed, **({} if map_steps is None else {"num_steps": map_steps}))
    timings["map_s"] = m.wall_s
    if verbose:
        print(m.table())
    t = time.perf_counter()
    m.inverse_mass_matrix()  # Laplace metric for NUTS (cached on the MAPResult)
    timings["laplace_s"] = time.perf_counter() - t
    nuts = run_nuts(spec, init=m, num_warmup=num_warmup, num_samples=num_samples, num_chains=num_chains, seed=seed,
                    progress_bar=progress_bar, target_accept_prob=target_accept_prob,
                    forward_mode_differentiation=forward_mode_differentiation)
    timings["nuts_s"] = nuts.wall_s
    t = time.perf_counter()
    prior = prior_draws(spec, seed=seed)
    preds = posterior_predictions(spec, nuts.samples)
    idata = to_inference_data(spec, nuts, prior, seed=seed, predictions=preds)
    names = sampled_names(spec)
    summ = dg.summary_table(idata, names)
    diag = dg.check(summ, nuts.n_divergent, nuts.n_failed_draws)
    post_flat = {k: v.reshape((-1,) + v.shape[2:]) for k, v in nuts.samples.items()}
    w_s = _omega_per_pressure(spec, "S")
    a_over_w = 10.0 ** np.median(post_flat["log10_alpha"], 0) / w_s
    ident = dg.identifiability(post_flat, prior, names, alpha_over_w=a_over_w)
    curves = predictive_curves(spec, nuts.samples, m, n_draws=n_curve_draws, seed=seed)
    timings["postprocess_s"] = time.perf_counter() - t
    check = None
    if spec.forward.name != "closed" and spec.forward.element == "table":
        check = element_check(spec, nuts.samples)
        timings["element_check_s"] = check["seconds"]
    res = CalibrationResult(spec, m, nuts, idata, summ, diag, ident, curves, timings, check)
    if verbose:
        import pandas as pd

        with pd.option_context("display.width", 160, "display.max_columns", 20):
            print(summ[["mean", "sd", "hdi_3%", "hdi_97%", "r_hat", "ess_bulk", "ess_tail"]])
        print(diag.text())
        if check is not None:
            print(f"element table vs direct solves at the posterior median: max |d softening| "
                  f"{check['max_abs_softening']:.2e} ({check['max_softening_in_sd']:.3f} noise sd)")
    if out_dir is not None:
        t = time.perf_counter()
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        res.out_dir = out
        nc = out / "posterior.nc"
        idata.to_netcdf(str(nc))
        res.files["netcdf"] = nc
        summ.to_csv(out / "summary.csv")
        res.files["summary"] = out / "summary.csv"
        from .. import report

        res.files.update(report.write_report(res, out, figures=figures, truth=truth))
        timings["report_s"] = time.perf_counter() - t
    timings["total_s"] = time.perf_counter() - t_all
    if verbose:
        print("timings: " + ", ".join(f"{k} {v:.1f}" for k, v in timings.items()))
    return res


def _omega_per_pressure(spec: ModelSpec, wave: str) -> np.ndarray:
    """Drive angular frequency w of the given wave at every pressure (NaN where absent)."""
    d = spec.data
    out = np.full(d.n_pressures, np.nan)
    for i in range(d.n_pressures):
        sel = (d.cond_pidx == i) & (d.cond_wave == wave)
        if np.any(sel):
            out[i] = d.cond_omega[sel][0]
    return out
