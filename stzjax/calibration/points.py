"""A Dataset flattened into the static arrays the calibration needs (softening points first, then compaction;
the compaction time series apart, as per-condition plans of stzjax.chi_dynamics)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..chi_dynamics import SeriesPlan, series_plan, stack_plans


@dataclass(frozen=True, eq=False)
class CalibrationData:
    """A Dataset flattened into the arrays the model needs (numpy; static under jit).

    Observed points are concatenated softening first, then compaction, so that one batched
    forward call serves both families.
    """

    dataset: object
    pressures: np.ndarray  # (n_p,) Pa
    cond_wave: np.ndarray  # (k,) str
    cond_p: np.ndarray  # (k,) Pa
    cond_omega: np.ndarray  # (k,) rad/s
    cond_pidx: np.ndarray  # (k,) int
    cond_idx: np.ndarray  # (n,) condition row of every observed point
    f: np.ndarray  # (n,)
    n_soft: int
    y_soft: np.ndarray
    y_comp: np.ndarray
    sigma_soft: np.ndarray  # NaN where the file gives none
    sigma_comp: np.ndarray
    # compaction time series (empty without compaction_time.csv): m conditions with a series, n_series rows
    series_rows: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, int))  # (m,) condition rows
    series_plan: SeriesPlan | None = None  # stacked (m, ...) plans of stzjax.chi_dynamics
    series_take: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, int))  # (n_series,) into (m*n_obs)
    series_cond_idx: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, int))  # (n_series,)
    series_t: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))  # (n_series,) s
    series_f: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))  # (n_series,) drive in force
    y_series: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))  # (n_series,) dV_rel
    sigma_series: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))  # NaN where none

    @property
    def n_pressures(self) -> int:
        return len(self.pressures)

    @property
    def n_comp(self) -> int:
        return len(self.y_comp)

    @property
    def n_series(self) -> int:
        return len(self.y_series)

    @property
    def soft_cond_idx(self) -> np.ndarray:
        return self.cond_idx[: self.n_soft]

    @property
    def comp_cond_idx(self) -> np.ndarray:
        return self.cond_idx[self.n_soft:]

    @property
    def p_ref(self) -> float:
        return float(np.exp(np.mean(np.log(self.pressures))))

    @property
    def omega_ref(self) -> np.ndarray:
        """(n_p,) geometric mean of the drive angular frequencies (rad/s) of the conditions at each pressure."""
        return np.array([np.exp(np.mean(np.log(self.cond_omega[self.cond_pidx == i])))
                         for i in range(self.n_pressures)])

    def omega_per_pressure(self, wave: str) -> np.ndarray:
        """(n_p,) drive angular frequency w (rad/s) of the given wave at every pressure (NaN where absent)."""
        out = np.full(self.n_pressures, np.nan)
        for i in range(self.n_pressures):
            sel = (self.cond_pidx == i) & (self.cond_wave == wave)
            if np.any(sel):
                out[i] = self.cond_omega[sel][0]
        return out

    def with_points(self, cond_idx, f, n_soft: int) -> "CalibrationData":
        """A view whose points are (cond_idx, f), the first n_soft of them softening (e.g. a dense f grid)."""
        return dataclasses.replace(self, cond_idx=np.asarray(cond_idx), f=np.asarray(f), n_soft=int(n_soft))

    def with_series(self, rows, times, levels) -> "CalibrationData":
        """A view whose time series are (times[j] (s), levels[j]) at condition rows[j] (e.g. a dense time grid for
        the predictive curves); observed values and sigmas are NaN."""
        arrays = series_arrays(rows, times, levels)
        nan = np.full(len(arrays["series_t"]), np.nan)
        return dataclasses.replace(self, **arrays, y_series=nan, sigma_series=nan)

    def conditions(self, alpha_per_pressure):
        """Batched Condition (k,) for traced alpha (1/s) per pressure."""
        return self.dataset.make_conditions(alpha_per_pressure)

    @classmethod
    def from_dataset(cls, ds) -> "CalibrationData":
        soft, comp = ds.softening, ds.compaction
        if len(soft) == 0:
            raise ValueError("the dataset has no softening curves: nothing to calibrate alpha and chi against")
        ct = ds.conditions
        n_comp = 0 if comp is None else len(comp)
        comp_idx = np.asarray(comp.cond_idx, int) if n_comp else np.zeros(0, int)
        comp_f = np.asarray(comp.f_hat, float) if n_comp else np.zeros(0)
        comp_y = np.asarray(comp.value, float) if n_comp else np.zeros(0)
        comp_s = np.asarray(comp.sigma, float) if n_comp else np.zeros(0)
        series = _series_fields(ds)
        return cls(
            dataset=ds,
            pressures=np.asarray(ds.pressures, float),
            cond_wave=np.asarray(ct.wave).astype(str),
            cond_p=np.asarray(ct.p, float),
            cond_omega=np.asarray(ct.omega, float),
            cond_pidx=np.asarray(ct.pressure_idx, int),
            cond_idx=np.concatenate([np.asarray(soft.cond_idx, int), comp_idx]),
            f=np.concatenate([np.asarray(soft.f_hat, float), comp_f]),
            n_soft=len(soft),
            y_soft=np.asarray(soft.value, float),
            y_comp=comp_y,
            sigma_soft=np.asarray(soft.sigma, float),
            sigma_comp=comp_s,
            **series,
        )


def series_arrays(rows, times, levels) -> dict:
    """The static series fields of CalibrationData for series (times[j] (s) sorted, levels[j]) at condition
    rows[j]: the stacked plans and where each row sits in the (m, n_obs) stack."""
    t = [np.asarray(x, float) for x in times]
    f = [np.asarray(x, float) for x in levels]
    n_max = max(len(x) for x in t)
    return {"series_rows": np.asarray(rows, int), "series_plan": stack_plans([series_plan(a, b) for a, b in zip(t, f)]),
            "series_take": np.concatenate([j * n_max + np.arange(len(x)) for j, x in enumerate(t)]),
            "series_cond_idx": np.concatenate([np.full(len(x), r) for r, x in zip(rows, t)]),
            "series_t": np.concatenate(t), "series_f": np.concatenate(f)}


def _series_fields(ds) -> dict:
    """The series fields of CalibrationData from ds.compaction_time (none: the empty defaults)."""
    ts = getattr(ds, "compaction_time", None)
    if ts is None or len(ts) == 0:
        return {}
    rows = np.unique(np.asarray(ts.cond_idx, int))
    per = [ts.of_condition(r) for r in rows]
    # rows are sorted by (condition, time): the stack's order is the file's
    return {**series_arrays(rows, [t for t, *_ in per], [f for _, f, *_ in per]),
            "y_series": np.asarray(ts.value, float), "sigma_series": np.asarray(ts.sigma, float)}


__all__ = ["CalibrationData", "series_arrays"]
