"""run_calibration: MAP -> NUTS -> InferenceData (netCDF) -> summary, diagnostics -> report."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..data import as_dataset, reconstructed_path
from ..jit import release_compiled_code
from . import diagnostics as dg
from .checks import FitCheck, fit_checks, sweep_fit_checks
from .build import auto_reference, build_spec
from .config import CalibrationConfig
from .fit import MAPResult, fit_map
from .nuts import NutsResult, run_nuts
from .posterior import (element_check, posterior_predictions, predictive_curves, prior_draws, sampled_names,
                        to_inference_data)
from .spec import ModelSpec, latent_sites

log = logging.getLogger("stzjax.calibration")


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
    config: CalibrationConfig | None = None
    #: Does the model fit the data? (calibration.checks: residuals, posterior predictive p-values, LOO, validity)
    fit: FitCheck | None = None

    @property
    def model(self) -> str:
        """The forward model as reports name it, e.g. 'closed' or 'nonlinear (table element)'."""
        return self.spec.forward.label

    @property
    def alpha_law(self) -> str:
        return self.spec.alpha_law


def _map(spec: ModelSpec, cfg: CalibrationConfig, reference: dict | None = None) -> MAPResult:
    """The MAP: restarts from prior draws, or (direct ODE solves) the closed-form MAP polished. reference: a
    closed-form MAP of these data already fitted (auto's), reused as the polish's start."""
    mc = cfg.map
    from_closed = (not spec.forward.vectorizable) if mc.from_closed is None else mc.from_closed
    if from_closed and spec.forward.model != "closed":
        t = time.perf_counter()
        closed = spec.closed()
        ref = reference if reference is not None else fit_map(closed, mc, seed=cfg.seed).values
        start = {k: v for k, v in ref.items() if k in set(latent_sites(closed))}
        # a polish from a nearby start: a few Newton iterations suffice, and each differentiates direct solves twice
        polish = mc.replace(n_restarts=1, num_steps=200 if mc.num_steps is None else mc.num_steps, learning_rate=0.01,
                            newton_steps=10, extra_newton_steps=0)
        m = fit_map(spec, polish, seed=cfg.seed, start=start)
        m.wall_s = time.perf_counter() - t
        return m
    return fit_map(spec, mc, seed=cfg.seed)


def run_calibration(dataset=None, config: CalibrationConfig | None = None, *, out_dir=None, truth: dict | None = None,
                    use_nonlinear=None, closed_reference: dict | None = None, verbose: bool = True, sweeps=None,
                    **options) -> CalibrationResult:
    """Calibrate the STZ model against a dataset (a folder path or a loaded Dataset; default: config.dataset,
    else the shipped reconstruction).

    config: a CalibrationConfig (default CalibrationConfig()); options: its fields applied on top (e.g.
    model="nonlinear", num_samples=500). Writes to out_dir (default config.out_dir; None writes nothing):
    posterior.nc (arviz InferenceData), summary.csv, report.md and PNG figures. `truth` (synthetic data):
    parameter values to mark in the figures and report. use_nonlinear: a ready 'auto' mask; closed_reference:
    the values of a closed-form MAP of these data (auto computes its mask there instead of fitting one).
    verbose: log the MAP, the summary and the timings (logging, logger "stzjax.calibration", INFO). sweeps: the raw
    resonance sweeps `dataset` was extracted from (stzjax.data.Sweeps), fitted when config.likelihood is "sweeps".
    """
    cfg = (config or CalibrationConfig()).replace(**options)
    release_compiled_code()  # the closures of earlier calibrations in this process (stzjax.jit)
    out_dir = cfg.out_dir if out_dir is None else out_dir
    say = log.info if verbose else log.debug
    timings = {}
    t_all = time.perf_counter()
    if dataset is None:
        dataset = cfg.dataset if cfg.dataset is not None else reconstructed_path()
    dataset = as_dataset(dataset)
    t = time.perf_counter()
    reference = None
    if cfg.likelihood == "sweeps" and cfg.model != "closed":
        raise ValueError(f"likelihood 'sweeps' takes model 'closed' only (the resonator's modulus at every swept "
                         f"frequency is the closed form's), not {cfg.model!r}; use likelihood 'extracted' for it")
    if cfg.model == "auto" and use_nonlinear is None:
        reference = closed_reference if closed_reference is not None else auto_reference(dataset, cfg)
    spec = build_spec(dataset, cfg, reference=reference, use_nonlinear=use_nonlinear, sweeps=sweeps)
    timings["setup_s"] = time.perf_counter() - t
    m = _map(spec, cfg, reference)
    timings["map_s"] = m.wall_s
    say("%s", m.table())
    t = time.perf_counter()
    say("%s", m.laplace().describe())  # the Laplace approximation NUTS is whitened by (cached on the MAPResult)
    timings["laplace_s"] = time.perf_counter() - t
    nuts = run_nuts(spec, cfg.nuts, init=m, seed=cfg.seed, progress_bar=progress_enabled(cfg.progress))
    timings["nuts_s"] = nuts.wall_s
    for note in nuts.notes:
        log.warning("NUTS: %s", note)
    t = time.perf_counter()
    prior = prior_draws(spec, seed=cfg.seed)
    preds = posterior_predictions(spec, nuts.samples)
    idata = to_inference_data(spec, nuts, prior, seed=cfg.seed, predictions=preds)
    names = sampled_names(spec)
    summ = dg.summary_table(idata, names)
    diag = dg.check(summ, nuts.n_divergent, nuts.n_failed_draws)
    post_flat = {k: v.reshape((-1,) + v.shape[2:]) for k, v in nuts.samples.items()}
    a_over_w = 10.0 ** np.median(post_flat["log10_alpha"], 0) / spec.data.omega_per_pressure("S")
    ident = dg.identifiability(post_flat, prior, names, alpha_over_w=a_over_w)
    curves = predictive_curves(spec, nuts.samples, m, n_draws=cfg.n_curve_draws, seed=cfg.seed)
    timings["postprocess_s"] = time.perf_counter() - t
    t = time.perf_counter()
    fit = fit_checks(spec, idata, nuts.samples, preds) if spec.sweeps is None else sweep_fit_checks(spec, nuts.samples)
    timings["fit_checks_s"] = time.perf_counter() - t
    check = None
    if spec.forward.model != "closed" and spec.forward.element == "table":
        check = element_check(spec, nuts.samples)
        timings["element_check_s"] = check["seconds"]
    res = CalibrationResult(spec, m, nuts, idata, summ, diag, ident, curves, timings, check, config=cfg, fit=fit)
    import pandas as pd

    with pd.option_context("display.width", 160, "display.max_columns", 20):
        say("%s", summ[["mean", "sd", "hdi_3%", "hdi_97%", "r_hat", "ess_bulk", "ess_tail"]])
    say("%s", diag.text())
    say("Does the model fit the data? %s", fit.verdict())
    if check is not None:
        say("element table vs direct solves at the posterior median: max |d softening| %.2e (%.3f noise sd)",
            check["max_abs_softening"], check["max_softening_in_sd"])
    if out_dir is not None:
        t = time.perf_counter()
        write_outputs(res, Path(out_dir), truth=truth)
        timings["report_s"] = time.perf_counter() - t
    timings["total_s"] = time.perf_counter() - t_all
    say("timings: %s", ", ".join(f"{k} {v:.1f}" for k, v in timings.items()))
    return res


def write_outputs(res: CalibrationResult, out: Path, truth: dict | None = None) -> dict:
    """posterior.nc, summary.csv, checks.json (the fit checks) and the report (figures, report.md) into out. All of
    them are written into a staging folder first and moved in together (stzjax.files.staged_folder): an
    interrupted run leaves out/ with its previous, complete files, never a truncated posterior.nc."""
    import json

    from ..files import moved, staged_folder
    from .report import write_report

    out = Path(out)
    files = {}
    with staged_folder(out) as stage:
        res.idata.to_netcdf(str(stage / "posterior.nc"))
        files["netcdf"] = stage / "posterior.nc"
        res.summary.to_csv(stage / "summary.csv")
        files["summary"] = stage / "summary.csv"
        if res.fit is not None:
            (stage / "checks.json").write_text(json.dumps(res.fit.to_dict(), indent=1))
            files["checks"] = stage / "checks.json"
        figures = True if res.config is None else res.config.figures
        files.update(write_report(res, stage, figures=figures, truth=truth))
    res.out_dir = out
    res.files.update(moved(files, stage, out))
    return res.files


def progress_enabled(progress: bool | None) -> bool:
    """progress bars: as asked, else on when stderr is a terminal and CI is unset (quiet in CI and pipes)."""
    import os
    import sys

    if progress is not None:
        return bool(progress)
    return sys.stderr.isatty() and not os.environ.get("CI")


__all__ = [
    "CalibrationResult", "run_calibration", "write_outputs",
]
