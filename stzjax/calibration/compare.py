"""Which model do the data prefer? Calibrate several forward models on the same data and likelihood and
compare them by PSIS-LOO (arviz.compare: elpd_loo, se, dse, weights, Pareto k warnings).

    res = compare_models(dataset, ("closed", "nonlinear", "auto"), CalibrationConfig(), out_dir="results/compare")
    res.preferred, res.margin_dse, res.verdict()

The closed-form calibration runs first; the auto model reuses its MAP for its mask. Each model's own report
(with its fit checks) is written to out_dir/MODEL/.
"""

from __future__ import annotations

import json
import logging
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..data import as_dataset, reconstructed_path
from .checks import pointwise_inference_data
from .config import CalibrationConfig
from .run import CalibrationResult, run_calibration

log = logging.getLogger("stzjax.calibration")

#: The preferred model "wins" when its elpd lead over the runner-up exceeds this many dse ...
CLEAR_MARGIN_DSE = 2.0
#: ... and this many nats: below it the models predict alike, and the dse, itself estimated from the pointwise
#: differences, is too unreliable for the ratio to decide (Sivula, Magnusson and Vehtari 2022, "Uncertainty in
#: Bayesian leave-one-out cross-validation based model comparison"). Two models that agree far inside the noise
#: give a lead of a few tenths of a nat whose ratio to its dse is noise (0.8 dse on one machine, 2.2 on another).
SMALL_ELPD_DIFF = 4.0


@dataclass
class ComparisonResult:
    """table: arviz.compare's DataFrame (index: model labels, best first); results: CalibrationResult per model."""

    table: object
    results: dict
    timings: dict = field(default_factory=dict)
    files: dict = field(default_factory=dict)

    @property
    def preferred(self) -> str:
        return str(self.table.index[0])

    @property
    def runner_up(self) -> str | None:
        return str(self.table.index[1]) if len(self.table) > 1 else None

    @property
    def margin_dse(self) -> float:
        """elpd lead of the preferred model over the runner-up in units of the standard error of the difference."""
        if self.runner_up is None:
            return float("inf")
        row = self.table.loc[self.runner_up]
        return float(row["elpd_diff"] / row["dse"]) if row["dse"] > 0 else float("inf")

    def verdict(self) -> str:
        if self.runner_up is None:
            return f"only one model ({self.preferred}) was calibrated: nothing to compare"
        row = self.table.loc[self.runner_up]
        lead = (f"by {self.margin_dse:.1f} dse (elpd_loo difference {row['elpd_diff']:.1f} +- {row['dse']:.1f})")
        if self.margin_dse > CLEAR_MARGIN_DSE and row["elpd_diff"] > SMALL_ELPD_DIFF:
            return f"the data prefer {self.preferred} over {self.runner_up} {lead}"
        within = (f"within {CLEAR_MARGIN_DSE:g} dse" if self.margin_dse <= CLEAR_MARGIN_DSE
                  else f"under {SMALL_ELPD_DIFF:g} nats, too small a difference for its dse to decide")
        return f"the data do not distinguish {self.preferred} from {self.runner_up}: the lead is {lead}, {within}"

    def to_dict(self) -> dict:
        rows = []
        for name, row in self.table.iterrows():
            fit = self.results[name].fit
            rows.append({"model": name, "rank": int(row["rank"]), "elpd_loo": float(row["elpd_loo"]),
                         "p_loo": float(row["p_loo"]), "elpd_diff": float(row["elpd_diff"]),
                         "weight": float(row["weight"]), "se": float(row["se"]), "dse": float(row["dse"]),
                         "warning": bool(row["warning"]), "fits": bool(fit.ok), "fit_verdict": fit.verdict(),
                         "n_pareto_k_bad": int(fit.loo.get("n_bad_k", -1)) if fit.loo else -1,
                         "sampler_ok": bool(self.results[name].diagnostics.ok),
                         "total_s": float(self.results[name].timings.get("total_s", np.nan))})
        return {"preferred": self.preferred, "runner_up": self.runner_up, "margin_dse": self.margin_dse,
                "clear_margin_dse": CLEAR_MARGIN_DSE, "small_elpd_diff": SMALL_ELPD_DIFF, "verdict": self.verdict(), "models": rows,
                "timings": self.timings}


def compare_table(results: dict):
    """arviz.compare (LOO, stacking weights) of {label: CalibrationResult} over all points of each."""
    import arviz as az

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return az.compare({k: pointwise_inference_data(r.idata) for k, r in results.items()}, ic="loo")


def compare_models(dataset=None, models=("closed", "nonlinear", "auto"), config: CalibrationConfig | None = None,
                   out_dir=None, verbose: bool = True) -> ComparisonResult:
    """Calibrate each of `models` (stzjax.choices names) with config (its model field replaced) on the same data
    and compare them by LOO. Writes out_dir/compare.csv, compare.json, compare.md, compare.png and each model's
    report in out_dir/MODEL/ when out_dir is given."""
    cfg = config or CalibrationConfig()
    models = list(dict.fromkeys(models))
    if len(models) < 2:
        raise ValueError(f"compare needs at least two models, got {models}")
    for m in models:
        cfg.replace(model=m)  # names checked before any work
    t_all = time.perf_counter()
    ds = as_dataset(dataset if dataset is not None else (cfg.dataset or reconstructed_path()))
    out = None if out_dir is None else Path(out_dir)
    order = sorted(models, key=lambda m: m != "closed")  # the closed form first: auto reuses its MAP
    results: dict[str, CalibrationResult] = {}
    timings = {}
    closed_ref = None
    for m in order:
        log.info("== compare: calibrating the %s model", m)
        t = time.perf_counter()
        r = run_calibration(ds, cfg.replace(model=m, out_dir=None if out is None else str(out / m)),
                            closed_reference=closed_ref if m == "auto" else None, verbose=verbose)
        timings[f"{m}_s"] = time.perf_counter() - t
        if m == "closed":
            closed_ref = dict(r.map.values)
        results[m] = r
    t = time.perf_counter()
    table = compare_table(results)
    timings["compare_s"] = time.perf_counter() - t
    timings["total_s"] = time.perf_counter() - t_all
    res = ComparisonResult(table, results, timings)
    log.info("%s", table.to_string())
    log.info("%s", res.verdict())
    if out is not None:
        write_comparison(res, out)
    return res


def write_comparison(res: ComparisonResult, out: Path) -> dict:
    """compare.csv (arviz.compare's table), compare.json, compare.md (the verdict), compare.png; written together
    through a staging folder (stzjax.files.staged_folder), so an interrupted run leaves the previous set."""
    from ..files import moved, staged_folder

    final = Path(out)
    with staged_folder(final) as out:
        files = _write_comparison_files(res, out)
    res.files.update(moved(files, out, final))
    return res.files


def _write_comparison_files(res: ComparisonResult, out: Path) -> dict:
    res.table.to_csv(out / "compare.csv")
    (out / "compare.json").write_text(json.dumps(res.to_dict(), indent=1))
    doc = res.to_dict()
    lines = ["# Model comparison (PSIS-LOO)", "", f"**Verdict: {res.verdict()}.**", "",
             f"A lead counts when it exceeds {CLEAR_MARGIN_DSE:g} standard errors of the difference (dse). The "
             "comparison says which model predicts held-out points better; each model's own report says whether it "
             "fits at all (a preferred model can still misfit).", "",
             "| model | rank | elpd_loo | se | elpd_diff | dse | weight | Pareto k > 0.7 | fits the data? | sampler ok | time (s) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in doc["models"]:
        lines.append(f"| {r['model']} | {r['rank']} | {r['elpd_loo']:.1f} | {r['se']:.1f} | {r['elpd_diff']:.1f} | "
                     f"{r['dse']:.1f} | {r['weight']:.3f} | {r['n_pareto_k_bad']} | {'yes' if r['fits'] else 'NO'} | "
                     f"{'yes' if r['sampler_ok'] else 'NO'} | {r['total_s']:.0f} |")
    lines += ["", "Reports: " + ", ".join(f"[{m}]({m}/report.md)" for m in res.results), ""]
    (out / "compare.md").write_text("\n".join(lines))
    return {"csv": out / "compare.csv", "json": out / "compare.json", "markdown": out / "compare.md",
            "png": plot_comparison(res, out / "compare.png")}


def plot_comparison(res: ComparisonResult, path: Path) -> Path:
    import arviz as az
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ax = az.plot_compare(res.table, insample_dev=False, figsize=(8, 1.2 + 0.8 * len(res.table)))
    fig = ax.figure
    ax.set_xlabel("elpd_loo (log predictive density, nats; higher is better)")
    ax.set_title(f"Model comparison: {res.verdict()}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


__all__ = [
    "ComparisonResult", "compare_models", "compare_table", "plot_comparison", "write_comparison",
]
