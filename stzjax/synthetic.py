"""Synthetic data from the model, apart from the dataset I/O it writes through (stzjax.data imports no physics):
datasets from a forward model (`generate_synthetic`), the shipped reconstruction (`generate_reconstructed`,
MODEL.md section 7: the paper prints no data, so the shipped curves are the paper's model, not measurements),
`regenerate` (rebuild from a dataset's metadata), a drive-staircase compaction series (`add_compaction_series`),
internal-friction curves (`add_dissipation`) and raw resonance sweeps (`generate_sweeps`).

The generated rows go through the same text as a written file (`stzjax.data.text`) and the same
parser (`read.assemble`), so `write_dataset` then `load_dataset` gives back exactly what was
generated.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import math
from collections.abc import Callable, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from . import chi_dynamics as cd
from . import closed_form
from .choices import DEFAULT_DRIVE
from .forward import Forward, make_forward
from .version import __version__
from .params import (
    DEFAULT_GRAIN_DIAMETER,
    DEFAULT_L,
    DEFAULT_RHO,
    RECON_ALPHA_EXPONENT,
    RECON_ALPHA_REF,
    RECON_P_REF,
    RECON_PRESSURES_MPA,
    RECON_VP_OVER_VS,
    RECON_VS_REF,
    WAVES,
    STZParams,
    reconstructed_alpha,
    reconstructed_v0,
    take_rows,
)
from .data.containers import Curves, Dataset
from .data.sweeps import Sweeps, sweeps_from_rows
from .data.write import dataset_tables, series_table
from .data.read import (
    COMPACTION_FILE,
    CONDITION_COLUMNS,
    CONDITIONS_FILE,
    DISSIPATION_FILE,
    FAMILIES,
    METADATA_FILE,
    SERIES_FILE,
    SOFTENING_FILE,
    Table,
    assemble,
    check_metadata,
    parse_conditions,
    same_pressure,
)
from .data.text import fmt_float, m_from_mm, mm_from_m, mpa_text, pa_from_mpa_text

__all__ = [
    "DEFAULT_SEED",
    "RECON_COMP_PRESSURES_MPA",
    "RECON_F_COMP",
    "RECON_F_SOFT",
    "RECON_NOISE_COMP",
    "RECON_NOISE_SOFT",
    "RECON_NOISE_DISS",
    "RECON_QINV0",
    "add_compaction_series",
    "add_dissipation",
    "generate_dispersive_sweeps",
    "generate_reconstructed",
    "generate_sweeps",
    "generate_synthetic",
    "regenerate",
]

#: Seed of the shipped reconstruction (the paper's arXiv month).
DEFAULT_SEED = 20221001


def _log_grid(lo: float, hi: float, num: int) -> np.ndarray:
    """geomspace rounded to 15 significant digits: numpy's vectorized pow differs by an ulp between
    CPUs (and gives 9.999999999999999e-06 for 1e-5); the rounded grid is the same everywhere."""
    return np.array([float(f"{x:.15g}") for x in np.geomspace(lo, hi, num)])


RECON_F_SOFT = _log_grid(1e-6, 1e-4, 13)
RECON_F_COMP = _log_grid(1e-6, 3e-5, 10)
RECON_COMP_PRESSURES_MPA = (0.141,)
RECON_NOISE_SOFT = 0.002
RECON_NOISE_COMP = 2e-6
#: Synthetic dissipation: noise sd of Q^-1 (a ~2-5 % peak-width resolution at Q^-1 ~ 0.01) and the non-STZ
#: baseline Q0^-1 of every condition (Q0 = 200).
RECON_NOISE_DISS = 3e-4
RECON_QINV0 = 5e-3


def _qualname(fn: Callable) -> str:
    return f"{fn.__module__}.{fn.__qualname__}"


def _resolve(name: str) -> Callable:
    module, _, attr = name.rpartition(".")
    return getattr(importlib.import_module(module), attr)


def _params_dict(params: STZParams) -> dict:
    return {f.name: float(getattr(params, f.name)) for f in dataclasses.fields(params)}


def _grid(f, name: str) -> list[float]:
    f = sorted(float(x) for x in np.atleast_1d(np.asarray(f, dtype=float)))
    if not f or not all(0 < x < 1 and math.isfinite(x) for x in f) or len(set(f)) != len(f):
        raise ValueError(f"{name} must be distinct finite f_hat values in (0, 1), got {f!r}")
    return f


def generate_synthetic(
    params: STZParams | None = None,
    pressures_Pa: Sequence[float] = tuple(p * 1e6 for p in RECON_PRESSURES_MPA),
    alpha_of_p: Callable | Sequence[float] = reconstructed_alpha,
    f_soft: Sequence[float] = RECON_F_SOFT,
    f_comp: Sequence[float] = RECON_F_COMP,
    comp_pressures_Pa: Sequence[float] = tuple(p * 1e6 for p in RECON_COMP_PRESSURES_MPA),
    noise_soft: float = RECON_NOISE_SOFT,
    noise_comp: float = RECON_NOISE_COMP,
    seed: int = DEFAULT_SEED,
    waves: Sequence[str] = WAVES,
    L: float = DEFAULT_L,
    rho: float = DEFAULT_RHO,
    v0_of: Callable[[str, float], float] = reconstructed_v0,
    *,
    softening_fn: Callable = closed_form.softening,
    compaction_fn: Callable = closed_form.compaction,
    forward: Forward | None = None,
    grain_diameter: float = DEFAULT_GRAIN_DIAMETER,
    provenance: str | None = None,
    extra_generator: Mapping | None = None,
) -> Dataset:
    """Synthetic dataset from a forward model plus Gaussian noise (defaults: the reconstruction).

    params: STZ parameters (default STZParams(), the paper's).
    pressures_Pa: (n_p,) pressures, Pa; a condition per wave and pressure, driven at the
        fundamental omega = pi v0 / L.
    alpha_of_p: callable p [Pa] -> alpha [1/s], or (n_p,) alpha values in the order of pressures_Pa.
    f_soft: softening f_hat grid, used at every pressure and wave.
    f_comp, comp_pressures_Pa: compaction f_hat grid and the pressures (a subset of pressures_Pa)
        where compaction is measured, for every wave; empty comp_pressures_Pa gives no compaction.
    noise_soft, noise_comp: noise sd (dimensionless, like the values); the sigma column is this
        sd, or empty (NaN) when it is 0.
    seed: value = model + sd * z with z = numpy.random.default_rng(seed).standard_normal, drawn
        for all softening rows, then all compaction rows, in file order.
    waves: subset of ('S', 'P').
    L, rho: pack height (m) and density (kg/m^3); modulus0 = rho v0^2.
    v0_of: callable (wave, p [Pa]) -> v0 [m/s].
    softening_fn, compaction_fn: forward models (params, Condition, f) -> observable.
    forward: a stzjax.forward.Forward (e.g. make_forward("nonlinear", "ode"), direct element solves) whose softening
        and compaction make the data, instead of softening_fn / compaction_fn (give one or the other); 'auto' with
        its rule's tolerances (a fixed mask belongs to other points). Recorded as the generator's "forward".

    The metadata's `generator` records every number needed to rebuild the data (`regenerate`).
    """
    params = STZParams() if params is None else params
    waves = [w for w in WAVES if w in {str(x).upper() for x in waves}]
    if not waves:
        raise ValueError("waves must contain 'S' and/or 'P'")
    # Canonical numbers: the ones the loader would read back from the written text.
    p_sorted = sorted({pa_from_mpa_text(mpa_text(p)) for p in pressures_Pa})
    if len(p_sorted) != len(pressures_Pa):
        raise ValueError(f"pressures_Pa must be distinct, got {list(pressures_Pa)!r}")
    if callable(alpha_of_p):
        alpha = [float(alpha_of_p(p)) for p in p_sorted]
    else:
        given = np.asarray(alpha_of_p, dtype=float)
        if given.shape != (len(pressures_Pa),):
            raise ValueError(f"alpha_of_p has shape {given.shape}; expected ({len(pressures_Pa)},)")
        order = np.argsort(np.asarray(pressures_Pa, dtype=float))
        alpha = [float(a) for a in given[order]]
    if not all(a > 0 and math.isfinite(a) for a in alpha):
        raise ValueError(f"alpha must be positive and finite, got {alpha!r}")
    comp_p = []
    for pc in comp_pressures_Pa:
        match = [p for p in p_sorted if same_pressure(pc, p)]
        if not match:
            raise ValueError(f"compaction pressure {pc!r} Pa is not one of pressures_Pa")
        comp_p.append(match[0])
    comp_p = sorted(set(comp_p))
    f_soft = _grid(f_soft, "f_soft")
    f_comp = _grid(f_comp, "f_comp") if comp_p else []
    L_mm = mm_from_m(L)
    v0 = {w: [float(v0_of(w, p)) for p in p_sorted] for w in waves}

    is_default_model = softening_fn is closed_form.softening and compaction_fn is closed_form.compaction
    if forward is not None:
        if not is_default_model:
            raise ValueError("give forward= or softening_fn= / compaction_fn=, not both")
        if forward.use_nonlinear is not None:
            raise ValueError("forward: an 'auto' Forward with a fixed mask belongs to other points; pass "
                             "make_forward('auto', tol=...) (its rule decides at these points)")
        softening_fn = lambda p, c, f: forward(p, c, f).softening  # noqa: E731
        compaction_fn = lambda p, c, f: forward(p, c, f).compaction  # noqa: E731
    generator = {
        "function": "stzjax.synthetic.generate_synthetic",
        "model": "closed form" if is_default_model and forward is None else (
            forward.label if forward is not None else "custom"),
        **({"forward": {"model": forward.model, "element": forward.element, "tol": forward.tol,
                        "drive": forward.drive}} if forward is not None
           else {"softening_fn": _qualname(softening_fn), "compaction_fn": _qualname(compaction_fn)}),
        "stzjax_version": __version__,
        "jax_version": jax.__version__,
        "numpy_version": np.__version__,
        "seed": int(seed),
        "params": _params_dict(params),
        "waves": waves,
        "pressures_MPa": [float(mpa_text(p)) for p in p_sorted],
        "alpha_per_s": alpha,
        "v0_m_per_s": v0,
        "omega": "fundamental, pi v0 / L (f_drive_Hz empty)",
        "softening": {"f_hat": f_soft, "noise_sd": float(noise_soft)},
        "compaction": {"pressures_MPa": [float(mpa_text(p)) for p in comp_p], "f_hat": f_comp,
                       "noise_sd": float(noise_comp)},
        "noise": "value = model + noise_sd * z, z = numpy.random.default_rng(seed).standard_normal(n); "
                 "softening rows first, then compaction rows, each in file order",
        **dict(extra_generator or {}),
    }
    metadata = {
        "L_mm": L_mm,
        "rho_kg_per_m3": float(rho),
        "grain_diameter_mm": mm_from_m(grain_diameter),
        "provenance": provenance or ("Synthetic: generated by stzjax.synthetic.generate_synthetic from "
                                     f"the {generator['model']} STZ model with Gaussian noise; not measured."),
        "synthetic": True,
        # what f_hat is: the forward's drive, or the closed form's default (softening_fn / compaction_fn)
        "drive_amplitude": forward.drive if forward is not None else DEFAULT_DRIVE,
        "generator": generator,
    }
    files = {"conditions": CONDITIONS_FILE, "softening": SOFTENING_FILE,
             "compaction": COMPACTION_FILE, "metadata": METADATA_FILE}
    cond_rows = [(0, {"wave": w, "p_MPa": mpa_text(p), "v0_m_per_s": fmt_float(v0[w][j]),
                      "f_drive_Hz": ""}) for w in waves for j, p in enumerate(p_sorted)]
    cond_table = Table(CONDITIONS_FILE, list(CONDITION_COLUMNS) + ["f_drive_Hz"], cond_rows)
    # A first pass gives the conditions exactly as they will be read back, for the model to use.
    check_metadata(metadata, METADATA_FILE)
    conditions, pressures = parse_conditions(cond_table, m_from_mm(L_mm))
    skeleton = Dataset(None, metadata, conditions, Curves.empty(), Curves.empty(), pressures,
                       m_from_mm(L_mm), float(rho))
    cond = skeleton.make_conditions(np.asarray(alpha))

    rng = np.random.default_rng(seed)
    tables = {"conditions": cond_table}
    for fam, grid, sd, fn, at in (("softening", f_soft, noise_soft, softening_fn, p_sorted),
                                  ("compaction", f_comp, noise_comp, compaction_fn, comp_p)):
        fname, col = FAMILIES[fam]
        idx = np.array([i for i in range(len(conditions)) if conditions.p[i] in at
                        for _ in grid], dtype=np.int64)
        f = np.array([x for i in range(len(conditions)) if conditions.p[i] in at for x in grid])
        if len(idx) == 0:
            tables[fam] = None
            continue
        model = np.asarray(fn(params, take_rows(cond, idx), jnp.asarray(f)), dtype=float)
        value = model + float(sd) * rng.standard_normal(len(idx))
        sigma = fmt_float(sd if sd > 0 else math.nan)
        rows = [(i + 1, {"wave": str(conditions.wave[ci]), "p_MPa": mpa_text(conditions.p[ci]),
                         "f_hat": fmt_float(f[i]), col: fmt_float(value[i]), "sigma": sigma})
                for i, ci in enumerate(idx)]
        tables[fam] = Table(fname, ["wave", "p_MPa", "f_hat", col, "sigma"], rows)
    return assemble(None, metadata, tables, files)


def _round15(x) -> list[float]:
    return [float(f"{v:.15g}") for v in np.asarray(x, dtype=float)]


def series_times(n_levels: int, hold_s: float, points_per_level: int = 16, first_s: float = 1.0) -> np.ndarray:
    """Sample times (s) of a staircase of n_levels held hold_s each from t = 0: each change of level, then
    points_per_level - 1 log-spaced from first_s after it up to (not including) the next change; and the end."""
    t = []
    for k in range(n_levels):
        t += [k * hold_s] + list(k * hold_s + np.geomspace(first_s, hold_s, points_per_level)[:-1])
    return np.array(_round15(t + [n_levels * hold_s]))


def add_compaction_series(
    dataset: Dataset,
    params: STZParams,
    alpha_per_pressure: Sequence[float],
    law=None,
    *,
    wave: str = "S",
    p_Pa: float | None = None,
    levels: Sequence[float] | None = None,
    hold_s: float | None = None,
    points_per_level: int = 16,
    first_s: float = 1.0,
    noise_sd: float = RECON_NOISE_COMP,
    seed: int = DEFAULT_SEED + 1,
) -> Dataset:
    """`dataset` with a synthetic compaction time series added at one condition (wave, p_Pa): a drive staircase
    (levels, each held hold_s seconds; default Fig. 1(d)'s, stzjax.chi_dynamics.fig1d_staircase) from the pack
    at rest, sampled at `series_times`, dV/V of the closed-form averaged law (stzjax.chi_dynamics.averaged_history,
    diffrax at rtol 1e-10) plus N(0, noise_sd^2) noise (numpy default_rng(seed)); sigma = noise_sd (empty if 0).

    params, alpha_per_pressure ((n_p,), 1/s, in the order of dataset.pressures) and law (a ChiLaw, default
    ChiLaw()) are the truth. p_Pa: default the dataset's median pressure. The settings are recorded in the
    metadata's generator["compaction_time"] (a list: call again for another condition), so `regenerate` rebuilds
    it. Raises ValueError if the condition does not exist or already has a series."""
    law = cd.ChiLaw() if law is None else law
    levels = list(cd.FIG1D_LEVELS if levels is None else levels)
    hold_s = float(cd.FIG1D_HOLD_S if hold_s is None else hold_s)
    ds = dataset
    wave = str(wave).upper()
    p = float(np.median(ds.pressures)) if p_Pa is None else float(p_Pa)
    rows = [i for i in range(len(ds.conditions)) if ds.conditions.wave[i] == wave and same_pressure(ds.conditions.p[i], p)]
    if not rows:
        raise ValueError(f"no condition (wave {wave}, p = {p!r} Pa) in the dataset")
    row = rows[0]
    if np.any(ds.compaction_time.cond_idx == row):
        raise ValueError(f"condition (wave {wave}, p = {p!r} Pa) already has a compaction time series")
    alpha = np.asarray(alpha_per_pressure, dtype=float)
    cond = take_rows(ds.make_conditions(alpha), np.array([row]))
    cond = jax.tree.map(lambda x: x[0], cond)
    t = series_times(len(levels), hold_s, points_per_level, first_s)
    drive = cd.staircase(levels, hold_s)
    hist = cd.averaged_history(params, cond, drive, t, law, rtol=1e-10, atol=1e-14, max_steps=1 << 17)
    cd.check_history(hist, "synthetic compaction time series")
    value = np.asarray(hist.dV_rel, dtype=float) + float(noise_sd) * np.random.default_rng(seed).standard_normal(len(t))
    f = np.asarray(hist.f_hat, dtype=float)
    sigma = fmt_float(noise_sd if noise_sd > 0 else math.nan)
    old = ds.compaction_time
    new_rows = [(i + 1, {"wave": wave, "p_MPa": mpa_text(ds.conditions.p[row]), "t_s": fmt_float(t[i]),
                         "f_hat": fmt_float(f[i]), "dV_rel": fmt_float(value[i]), "sigma": sigma}) for i in range(len(t))]
    old_table = series_table(old)
    table_rows = (old_table.rows if old_table else []) + [(len(old) + r, c) for r, c in new_rows]
    settings = {"wave": wave, "p_MPa": float(mpa_text(ds.conditions.p[row])), "levels": [float(x) for x in levels],
                "hold_s": hold_s, "points_per_level": int(points_per_level), "first_s": float(first_s),
                "noise_sd": float(noise_sd), "seed": int(seed), "alpha_per_s": [float(a) for a in alpha],
                "params": _params_dict(params),
                "law": {"log10_tau_chi": float(law.log10_tau_chi), "f_ref": float(law.f_ref),
                        "recovery_rate": float(law.recovery_rate), "log10_rate_spread": float(law.log10_rate_spread)},
                "model": "closed-form averaged law, stzjax.chi_dynamics.averaged_history (Kvaerno5, rtol 1e-10)"}
    meta = json.loads(json.dumps(ds.metadata))
    if not isinstance(meta.get("generator"), dict):
        meta["generator"] = {}
    meta["generator"].setdefault("compaction_time", []).append(settings)
    meta["synthetic"] = True
    tables = dataset_tables(ds)
    tables["compaction_time"] = Table(SERIES_FILE, ["wave", "p_MPa", "t_s", "f_hat", "dV_rel", "sigma"], table_rows)
    files = {"conditions": CONDITIONS_FILE, "softening": SOFTENING_FILE, "compaction": COMPACTION_FILE,
             "compaction_time": SERIES_FILE, "metadata": METADATA_FILE}
    return assemble(ds.path, meta, tables, files)


def add_dissipation(
    dataset: Dataset,
    params: STZParams,
    alpha_per_pressure: Sequence[float],
    *,
    f_hat: Sequence[float] | None = None,
    pressures_Pa: Sequence[float] | None = None,
    waves: Sequence[str] = WAVES,
    qinv0: float | Sequence[float] = RECON_QINV0,
    noise_sd: float = RECON_NOISE_DISS,
    seed: int = DEFAULT_SEED + 2,
    q_inverse_fn: Callable = closed_form.q_inverse,
) -> Dataset:
    """`dataset` with synthetic internal-friction curves (dissipation.csv) added: Qinv = Q0^-1 + q_inverse_fn(params,
    cond, f) + N(0, noise_sd^2) noise (numpy default_rng(seed), rows in file order); sigma = noise_sd (empty if 0).

    params, alpha_per_pressure ((n_p,), 1/s, in the order of dataset.pressures): the truth. f_hat: the drive grid
    (default the dataset's softening grid of each condition); pressures_Pa (default every pressure) and waves: where
    it is measured. qinv0: the non-STZ baseline Q0^-1, one number for every condition or one per selected condition
    (in the order of dataset.conditions). q_inverse_fn: (params, Condition, f) -> STZ Q^-1 (default the closed form;
    e.g. a lambda over stzjax.forward.observables for the nonlinear element). The settings are recorded in the
    metadata's generator["dissipation"], so `regenerate` rebuilds it. Raises ValueError if the dataset already has
    dissipation, a pressure is not one of its conditions, or a value falls outside (0, 1)."""
    ds = dataset
    if len(ds.dissipation):
        raise ValueError("the dataset already has dissipation curves")
    c = ds.conditions
    want_w = {str(w).upper() for w in waves}
    want_p = list(ds.pressures) if pressures_Pa is None else [float(p) for p in pressures_Pa]
    for p in want_p:
        if not any(same_pressure(p, q) for q in ds.pressures):
            raise ValueError(f"dissipation pressure {p!r} Pa is not one of the dataset's pressures")
    rows = [i for i in range(len(c)) if c.wave[i] in want_w and any(same_pressure(c.p[i], p) for p in want_p)]
    if not rows:
        raise ValueError(f"no condition of waves {sorted(want_w)} at pressures {want_p} Pa in the dataset")
    q0 = np.broadcast_to(np.asarray(qinv0, dtype=float), (len(rows),))
    grids = [_grid(ds.softening.f_hat[ds.softening.cond_idx == r] if f_hat is None else f_hat, "f_hat") for r in rows]
    idx = np.array([r for r, g in zip(rows, grids) for _ in g], dtype=np.int64)
    f = np.array([x for g in grids for x in g])
    base = np.array([b for b, g in zip(q0, grids) for _ in g])
    cond = take_rows(ds.make_conditions(np.asarray(alpha_per_pressure, dtype=float)), idx)
    model = base + np.asarray(q_inverse_fn(params, cond, jnp.asarray(f)), dtype=float)
    value = model + float(noise_sd) * np.random.default_rng(seed).standard_normal(len(idx))
    if not np.all((value > 0) & (value < 1)):
        raise ValueError(f"synthetic Qinv outside (0, 1) (min {value.min():.3g}, max {value.max():.3g}): lower noise_sd "
                         "or raise qinv0")
    sigma = fmt_float(noise_sd if noise_sd > 0 else math.nan)
    fname, col = FAMILIES["dissipation"]
    table = Table(fname, ["wave", "p_MPa", "f_hat", col, "sigma"],
                  [(i + 1, {"wave": str(c.wave[ci]), "p_MPa": mpa_text(c.p[ci]), "f_hat": fmt_float(f[i]),
                            col: fmt_float(value[i]), "sigma": sigma}) for i, ci in enumerate(idx)])
    settings = {"params": _params_dict(params), "alpha_per_s": [float(a) for a in alpha_per_pressure],
                "f_hat": None if f_hat is None else [float(x) for x in grids[0]],
                "pressures_MPa": [float(mpa_text(p)) for p in want_p], "waves": sorted(want_w),
                "qinv0": [float(x) for x in q0], "noise_sd": float(noise_sd), "seed": int(seed),
                "q_inverse_fn": _qualname(q_inverse_fn),
                "noise": "Qinv = qinv0 + q_inverse_fn + noise_sd * z, z = numpy.random.default_rng(seed)"
                         ".standard_normal(n), rows in file order"}
    meta = json.loads(json.dumps(ds.metadata))
    if not isinstance(meta.get("generator"), dict):
        meta["generator"] = {}
    meta["generator"]["dissipation"] = settings
    meta["synthetic"] = True
    tables = dataset_tables(ds)
    tables["dissipation"] = table
    files = {"conditions": CONDITIONS_FILE, "softening": SOFTENING_FILE, "compaction": COMPACTION_FILE,
             "compaction_time": SERIES_FILE, "dissipation": DISSIPATION_FILE, "metadata": METADATA_FILE}
    return assemble(ds.path, meta, tables, files)


def generate_reconstructed(seed: int = DEFAULT_SEED, **overrides) -> Dataset:
    """The shipped dataset: the paper's closed-form model with its published parameters
    (STZParams()) at the reconstruction's laws (stzjax.params.RECON_*), plus Gaussian noise.

    overrides: any keyword of `generate_synthetic` (e.g. params=..., noise_soft=0.0).
    """
    laws = {
        "v_s0": "180 (p / 0.141 MPa)^(1/4) m/s",
        "v_p0": "1.7 v_s0",
        "alpha": "1e5 (p / 0.141 MPa)^(-1/2) 1/s",
        "omega": "2 pi v0 / (2 L): the fundamental, lambda = 2 L",
        "f_hat_softening": "numpy.geomspace(1e-6, 1e-4, 13) to 15 significant digits, at every pressure and wave",
        "f_hat_compaction": "numpy.geomspace(1e-6, 3e-5, 10) to 15 significant digits, at p = 0.141 MPa, S and P",
        "constants": {"p_ref_MPa": RECON_P_REF / 1e6, "vs_ref_m_per_s": RECON_VS_REF,
                      "vp_over_vs": RECON_VP_OVER_VS, "alpha_ref_per_s": RECON_ALPHA_REF,
                      "alpha_exponent": RECON_ALPHA_EXPONENT},
        "note": "the laws describe the defaults; the numeric fields above are authoritative",
    }
    provenance = (
        "RECONSTRUCTED, NOT MEASURED. The paper (Lieou, Laurent, Johnson, Jia, arXiv 2209.02146) "
        "prints no data values, wave speeds or alpha(p) (MODEL.md section 7). These curves are its "
        "closed-form STZ model with its published parameters, evaluated at assumed wave-speed and "
        "alpha(p) laws and the stated magnitudes, plus Gaussian noise; made by "
        "stzjax.synthetic.generate_reconstructed (data/make_reconstructed.py)."
    )
    kw = {"provenance": provenance, "extra_generator": {"function": "stzjax.synthetic.generate_reconstructed",
                                                        "reconstruction_laws": laws}}
    kw.update(overrides)
    return generate_synthetic(seed=seed, **kw)


def regenerate(metadata: Mapping) -> Dataset:
    """Rebuild a synthetic dataset from its metadata (the `generator` settings and provenance).

    The data equal the original's up to the last-bit rounding of the model's transcendental
    functions, which may differ between jax versions and CPUs; the noise is reproduced exactly
    (same numpy Generator stream). The version strings in the result are the current ones.
    """
    g = metadata.get("generator")
    if not isinstance(g, Mapping):
        raise ValueError("metadata has no generator settings: measured data cannot be regenerated")
    pressures = [pa_from_mpa_text(repr(float(p))) for p in g["pressures_MPa"]]
    v0 = g["v0_m_per_s"]

    def v0_of(wave, p):
        return v0[wave][next(j for j, q in enumerate(pressures) if same_pressure(p, q))]

    known = {"function", "model", "softening_fn", "compaction_fn", "forward", "stzjax_version", "jax_version",
             "numpy_version", "seed", "params", "waves", "pressures_MPa", "alpha_per_s",
             "v0_m_per_s", "omega", "softening", "compaction", "noise", "compaction_time", "dissipation"}
    ds = generate_synthetic(
        STZParams(**g["params"]),
        pressures_Pa=pressures,
        alpha_of_p=g["alpha_per_s"],
        f_soft=g["softening"]["f_hat"],
        f_comp=g["compaction"]["f_hat"],
        comp_pressures_Pa=[pa_from_mpa_text(repr(float(p))) for p in g["compaction"]["pressures_MPa"]],
        noise_soft=g["softening"]["noise_sd"],
        noise_comp=g["compaction"]["noise_sd"],
        seed=g["seed"],
        waves=g["waves"],
        L=m_from_mm(metadata["L_mm"]),
        rho=metadata["rho_kg_per_m3"],
        v0_of=v0_of,
        **({"forward": make_forward(g["forward"]["model"], g["forward"]["element"], tol=g["forward"].get("tol"),
                                    drive=metadata.get("drive_amplitude", DEFAULT_DRIVE))}
           if "forward" in g else {"softening_fn": _resolve(g["softening_fn"]),
                                   "compaction_fn": _resolve(g["compaction_fn"])}),
        grain_diameter=m_from_mm(metadata["grain_diameter_mm"]),
        provenance=metadata["provenance"],
        extra_generator={k: v for k, v in g.items() if k not in known or k == "function"},
    )
    for st in g.get("compaction_time", []):
        law = cd.ChiLaw(**st["law"])
        ds = add_compaction_series(ds, STZParams(**st["params"]), st["alpha_per_s"], law, wave=st["wave"],
                                   p_Pa=pa_from_mpa_text(repr(float(st["p_MPa"]))), levels=st["levels"],
                                   hold_s=st["hold_s"], points_per_level=st["points_per_level"],
                                   first_s=st["first_s"], noise_sd=st["noise_sd"], seed=st["seed"])
    st = g.get("dissipation")
    if st:
        ds = add_dissipation(ds, STZParams(**st["params"]), st["alpha_per_s"], f_hat=st["f_hat"],
                             pressures_Pa=[pa_from_mpa_text(repr(float(p))) for p in st["pressures_MPa"]],
                             waves=st["waves"], qinv0=st["qinv0"], noise_sd=st["noise_sd"], seed=st["seed"],
                             q_inverse_fn=_resolve(st["q_inverse_fn"]))
    return ds


def generate_sweeps(
    params: STZParams | None = None,
    pressures_Pa: Sequence[float] = (0.071e6, 0.141e6, 0.566e6),
    waves: Sequence[str] = WAVES,
    levels: Sequence[float] = tuple(np.geomspace(1e-6, 1e-4, 9)),
    n_freq: int = 41,
    qinv0: float = 5e-3,
    noise_rel: float = 0.01,
    seed: int = 20221003,
    alpha_of_p=reconstructed_alpha,
    L: float | None = None,
    rho: float | None = None,
) -> Sweeps:
    """Synthetic resonance sweeps at rising drive (Fig. 1(b)): the single-mode resonator (stzjax.resonator, k = pi/L,
    the fundamental) with the closed-form STZ modulus at chi(f_hat) of each drive level, plus a non-STZ loss
    Q0^-1, and multiplicative Gaussian noise.

    Each sweep: u(w) = F / |k^2 mu' (1 - i (Q_STZ^-1 + qinv0)) - rho w^2| (mu' = Re mu*, Q_STZ^-1 =
    closed_form.q_inverse; the total loss tangent is the STZ's plus the baseline, the convention of the
    calibration's dissipation model), i.e. stzjax.resonator.constant_modulus_amplitude, with F chosen so that the
    peak strain k u_peak is the level's f_hat. The modulus is the STZ's at the condition's reference resonance
    w_ref (rho w_ref^2 = k^2 mu'(w_ref) at the lowest drive) for every level and frequency: the stated model
    defines the softening at one frequency, and this keeps the generator to it (the STZ dispersion across a sweep
    and between levels is left out). n_freq frequencies span 4 half-widths (at least +-2 %) around each level's
    resonance. amplitude_m = u (1 + noise_rel z), z ~ N(0, 1) from numpy default_rng(seed); sigma = noise_rel u.
    drive_level = F in units of the first sweep's F (a source voltage), mapping "strain". The reconstruction's v0 and
    alpha laws; L, rho default the shipped pack's. Not measured: the metadata says so and records these settings.
    """
    from .params import reconstructed_condition

    import equinox as eqx

    params = STZParams() if params is None else params
    L = DEFAULT_L if L is None else float(L)
    rho = DEFAULT_RHO if rho is None else float(rho)
    rng = np.random.default_rng(seed)
    k = np.pi / L
    rows = []
    f_ref = None
    levels = sorted(float(x) for x in levels)
    for wave in [w for w in WAVES if w in {str(x).upper() for x in waves}]:
        for p in sorted(pressures_Pa):
            cond0 = reconstructed_condition(wave, p, alpha=float(alpha_of_p(p)), rho=rho, L=L)

            def modulus(w, f_hat, cond0=cond0):
                c = eqx.tree_at(lambda c: c.omega, cond0, jnp.asarray(w, dtype=float))
                mu = complex(closed_form.complex_modulus(params, c, f_hat))
                return mu.real, float(closed_form.q_inverse(params, c, f_hat)) + qinv0

            w_ref = k * float(cond0.v0)
            for _ in range(20):  # the reference resonance: rho w^2 = k^2 mu'(w) at the lowest drive
                w_ref = k * np.sqrt(modulus(w_ref, levels[0])[0] / rho)
            for f_hat in levels:
                mu_r, q_r = modulus(w_ref, f_hat)
                w_r = k * np.sqrt(mu_r / rho)
                half = max(2.0 * q_r, 0.02)
                w = w_r * np.linspace(1.0 - half, 1.0 + half, n_freq)
                u_peak = f_hat / k
                u = u_peak * q_r / np.abs(1.0 - (w / w_r) ** 2 - 1j * q_r)
                F = rho * w_r**2 * q_r * u_peak  # the force per volume that holds this peak
                f_ref = F if f_ref is None else f_ref
                amp = u * (1.0 + noise_rel * rng.standard_normal(n_freq))
                for wi, ai, ui in zip(w, amp, u):
                    rows.append((wave, p, F, wi / (2 * np.pi), ai, noise_rel * ui))
    settings = {"function": "stzjax.synthetic.generate_sweeps", "params": {f.name: float(getattr(params, f.name))
                                                                     for f in dataclasses.fields(params)},
                "pressures_MPa": [float(mpa_text(p)) for p in sorted(pressures_Pa)], "waves": list(waves),
                "f_hat_levels": [float(x) for x in sorted(levels)], "n_freq": int(n_freq), "qinv0": float(qinv0),
                "noise_rel": float(noise_rel), "seed": int(seed),
                "alpha_per_s": [float(alpha_of_p(p)) for p in sorted(pressures_Pa)],
                "model": "linear resonator, closed-form STZ modulus at chi(f_hat) of each level at the condition's "
                         "reference resonance, plus a baseline loss qinv0; drive_level = F / F(first sweep)"}
    meta = {"L_mm": mm_from_m(L), "rho_kg_per_m3": rho, "grain_diameter_mm": mm_from_m(DEFAULT_GRAIN_DIAMETER),
            "provenance": "Synthetic: resonance sweeps generated by stzjax.synthetic.generate_sweeps from the closed-form "
                          "STZ resonator with a baseline loss and 1 % amplitude noise; not measured.",
            "synthetic": True, "generator": settings, "drive_mapping": {"kind": "strain"},
            # the modulus is held at w_ref across each sweep and between levels, so a peak's width over its frequency
            # is tan delta there and the peaks' frequencies give the storage modulus at w_ref, exactly: what stzjax
            # extract's files then hold (a real resonance's are not)
            "q_inverse_observable": "tan_delta", "softening_observable": "storage"}
    rows.sort(key=lambda r: (WAVES.index(r[0]), r[1], r[2], r[3]))
    keys = list(dict.fromkeys((r[0], r[1], r[2]) for r in rows))
    # through text and back, as the loader would give it
    return sweeps_from_rows(meta, rows, [keys.index((r[0], r[1], r[2])) for r in rows], f_ref, L, rho)


def generate_dispersive_sweeps(
    params: STZParams | None = None,
    pressures_Pa: Sequence[float] = (0.071e6, 0.141e6, 0.566e6),
    waves: Sequence[str] = WAVES,
    levels: Sequence[float] = tuple(np.geomspace(1e-6, 1e-4, 9)),
    n_freq: int = 41,
    qinv0: float = 5e-3,
    noise_rel: float = 0.01,
    seed: int = 20221004,
    alpha_of_p=reconstructed_alpha,
    qinv_slope: float = 0.0,
    v0_of=reconstructed_v0,
    L: float | None = None,
    rho: float | None = None,
) -> Sweeps:
    """Resonance sweeps as a resonance records them, from code that shares nothing with the fit or the likelihood
    (issue 26 item 2): the single-mode resonator u(w) = F / |k^2 mu_tot(w) - rho w^2|, k = pi / L, with the
    closed-form STZ modulus evaluated at every swept frequency w (dispersive), not held at one frequency as
    generate_sweeps holds it, so neither stzjax.extract's line shape nor Q^-1 = tan delta is exact for these curves.

    Written here in numpy from MODEL.md's equations (no stzjax.closed_form, resonator or forward code):
    chi = chi0 + chi1 tanh((p0/p)^(1/6) f_hat / c_f), kappa = c_k modulus0 eps0 Omega exp(-1/chi) / chi,
    Omega = eps0 / (epsZ p), mu*(w) = modulus0 (alpha - i w) / (alpha (1 + kappa) - i w), and a non-STZ loss inside
    the modulus, mu_tot = mu* - i (qinv0 + qinv_slope f_hat) Re mu* (qinv_slope > 0: a non-STZ loss rising with the
    drive, e.g. frictional). chi is set by each level's f_hat, the strain amplitude at the sweep's
    peak: F is chosen so that k u(w_r) = f_hat at the peak w_r (found by a bounded search of |D(w)|). n_freq
    frequencies span 4 half-widths (at least +-2 %) around each peak; amplitude_m = u (1 + noise_rel z), z ~ N(0, 1)
    from numpy default_rng(seed), sigma = noise_rel u. drive_level = F / F(first sweep), mapping "strain".

    The metadata's generator record holds every sweep's truth from the noise-free curve: f_hat, the peak frequency
    f_r_Hz, the half-power width width_Hz (|D|^2 = 2 |D(w_r)|^2 on either side, by brentq) and width / f_r. The
    metadata name no observable: a resonance measures its peak frequency and its width, which is what stzjax extract
    then writes. The nonlinear element's first-harmonic modulus (large x_hat) is not included."""
    from scipy.optimize import brentq, minimize_scalar

    params = STZParams() if params is None else params
    P = {f.name: float(getattr(params, f.name)) for f in dataclasses.fields(params)}
    L = DEFAULT_L if L is None else float(L)
    rho = DEFAULT_RHO if rho is None else float(rho)
    rng = np.random.default_rng(seed)
    k = np.pi / L
    levels = sorted(float(x) for x in levels)
    rows, truths, f_first = [], [], None
    for wave in [w for w in WAVES if w in {str(x).upper() for x in waves}]:
        c_k, c_f = (2.0, 1.0) if wave == "S" else (math.sqrt(3.0), math.sqrt(3.0))
        chi1 = P["chi1_S"] if wave == "S" else P["chi1_P"]
        for p in sorted(pressures_Pa):
            alpha, modulus0 = float(alpha_of_p(p)), rho * float(v0_of(wave, p)) ** 2
            omega_stz = P["eps0"] / (P["epsZ"] * p)
            for f_hat in levels:
                chi = P["chi0"] + chi1 * math.tanh(10.0 ** ((P["log10_p0"] - math.log10(p)) / 6.0) * f_hat / c_f)
                kappa = c_k * modulus0 * P["eps0"] * omega_stz * math.exp(-1.0 / chi) / chi

                loss = qinv0 + qinv_slope * f_hat

                def d2(w, kappa=kappa, alpha=alpha, modulus0=modulus0, loss=loss):
                    mu = modulus0 * (alpha - 1j * w) / (alpha * (1.0 + kappa) - 1j * w)
                    return abs(k**2 * (mu - 1j * loss * mu.real) - rho * w**2) ** 2

                w0 = k * math.sqrt(modulus0 / rho)
                grid = w0 * np.linspace(0.5, 1.05, 2201)
                i = int(np.argmin([d2(w) for w in grid]))
                w_r = float(minimize_scalar(d2, bounds=(grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]),
                                            method="bounded", options={"xatol": 1e-12 * w0}).x)
                target = 2.0 * d2(w_r)
                lo = brentq(lambda w: d2(w) - target, 0.5 * w_r, w_r, xtol=1e-13 * w_r)
                hi = brentq(lambda w: d2(w) - target, w_r, 1.5 * w_r, xtol=1e-13 * w_r)
                q_width = (hi - lo) / w_r
                F = f_hat / k * math.sqrt(d2(w_r))  # the force per volume whose peak strain k u(w_r) is f_hat
                f_first = F if f_first is None else f_first
                half = max(2.0 * q_width, 0.02)
                w = w_r * np.linspace(1.0 - half, 1.0 + half, n_freq)
                u = F / np.sqrt([d2(wi) for wi in w])
                amp = u * (1.0 + noise_rel * rng.standard_normal(n_freq))
                rows += [(wave, p, F, wi / (2 * np.pi), ai, noise_rel * ui) for wi, ai, ui in zip(w, amp, u)]
                truths.append({"wave": wave, "p_MPa": float(mpa_text(p)), "f_hat": f_hat, "f_r_Hz": w_r / (2 * np.pi),
                               "width_Hz": (hi - lo) / (2 * np.pi), "q_inverse_width": q_width, "chi": chi,
                               "kappa": kappa})
    settings = {"function": "stzjax.synthetic.generate_dispersive_sweeps", "params": P,
                "pressures_MPa": [float(mpa_text(p)) for p in sorted(pressures_Pa)], "waves": list(waves),
                "f_hat_levels": levels, "n_freq": int(n_freq), "qinv0": float(qinv0), "qinv_slope": float(qinv_slope),
                "noise_rel": float(noise_rel),
                "seed": int(seed), "alpha_per_s": [float(alpha_of_p(p)) for p in sorted(pressures_Pa)],
                "model": "single-mode resonator with the closed-form STZ modulus at every swept frequency (dispersive), "
                         "chi(f_hat) of each level's peak strain, a baseline loss qinv0 inside the modulus; "
                         "drive_level = F / F(first sweep); numpy, apart from the fitting code",
                "sweeps": truths}
    meta = {"L_mm": mm_from_m(L), "rho_kg_per_m3": rho, "grain_diameter_mm": mm_from_m(DEFAULT_GRAIN_DIAMETER),
            "provenance": "Synthetic: resonance sweeps generated by stzjax.synthetic.generate_dispersive_sweeps from "
                          "the dispersive closed-form STZ resonator with a baseline loss and 1 % amplitude noise; "
                          "not measured.",
            "synthetic": True, "generator": settings, "drive_mapping": {"kind": "strain"}}
    rows.sort(key=lambda r: (WAVES.index(r[0]), r[1], r[2], r[3]))
    keys = list(dict.fromkeys((r[0], r[1], r[2]) for r in rows))
    return sweeps_from_rows(meta, rows, [keys.index((r[0], r[1], r[2])) for r in rows], f_first, L, rho)
