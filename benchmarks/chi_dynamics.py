"""Compactivity dynamics chi(t) (stzjax.chi_dynamics): is the averaging right, and is it fast?

    .venv/bin/python benchmarks/chi_dynamics.py [--quick | --tiny] [--out benchmarks/results]

1. Averaging error against the time-scale ratio. Condition: S wave, p = 0.141 MPa (reconstruction), default
   STZParams. Protocol: from rest (chi0), a staircase f_ref, 2 f_ref, each held 2 tau_chi; tau_chi = T / ratio with T
   the drive period (0.21 ms). Reference: chi_dynamics.resolved_history (the stress-driven element coupled to chi,
   every period integrated, Tsit5 at rtol 1e-9). Averaged: chi_dynamics.averaged_history (Kvaerno5 at rtol 1e-11).
   Error: max over 201 strobe times (whole periods) of |dV/V(resolved chi) - dV/V(averaged chi)| / |dV/V change over
   the run|, dV/V from chi by Eq. 11 with the closed-form m_hat (the averaging acts on chi only). Cases: closed form
   vs the linear element at f_ref = 1e-5; the nonlinear element (averaged with element factors, model
   "nonlinear") vs the resolved nonlinear element at f_ref = 2e-5 (x_hat = 0.45 .. 0.9; not in --tiny). Ratios 1/30
   .. 1/1000 (--quick: 1/30 .. 1/300; --tiny: 1/30 and 1/100, two points for the slope). Fitted: the log-log slope
   (first-order averaging predicts 1) and C = error / ratio at the smallest ratio; extrapolated to the shipped
   rate: C times the largest ratio T / tau(f_k) on the shipped staircase (chi_dynamics.fig1d_staircase with
   ChiLaw()), whose fastest relaxation is ~30 s.
2. Speed: the shipped 10-step staircase over 1e4 s of lab time, 641 save times (64 log-spaced per step),
   averaged_history with model "closed", after compilation: median of repeated calls (target <= 1 s); the
   compile-or-cache-load time and the solver's steps are recorded. Also model "auto" (the fidelity rule: the
   nonlinear element's factors at the upper levels), whose element tables are built in every call. --tiny: the
   closed model only, one call.

3. Shape of the relaxation against the spread of time scales W (ChiLaw.log10_rate_spread, MODEL.md section 8b),
   W = 0 (the single-rate law), 2, 4, 6 decades at the default rate, on the shipped staircase: per step, the
   decades of time from 10 % to 90 % of the step's change within its hold (dV/V of the closed-form law solved
   exactly, chi_dynamics.series_dV_rel, 400 log-spaced times from 1e-4 s), and the share of each step's chi
   change reached at the end of its hold (chi_dynamics.held_levels). Speed: averaged_history, model "closed",
   with W = 4 beside the single-rate call of study 2 (same staircase and save times).

--tiny is a smoke run of every code path (its numbers are not the README's): each model's averaged_history and
element factors take seconds to trace, from the disk cache too, so it keeps the closed form only.

Output: chi_dynamics.json in --out (machine, versions, commit: benchmarks/_common.py).
"""

from __future__ import annotations

import functools
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import jax
import numpy as np
from _common import banner, document, parse_args, timed, write

from stzjax import chi_dynamics as cd
from stzjax.cache import enable_compilation_cache
from stzjax.params import STZParams, reconstructed_condition

PARAMS = STZParams()
COND = reconstructed_condition("S", 0.141e6)
PERIOD = 2 * np.pi / float(COND.omega)
CASES = (("closed", "linear", 1e-5), ("nonlinear", "nonlinear", 2e-5))  # (averaged model, resolved model, f_ref)
N_STROBE = 201


def averaging_error(ratio, model, resolved_model, f_ref):
    law = cd.ChiLaw(log10_tau_chi=float(np.log10(PERIOD / ratio)), f_ref=f_ref)
    tau = PERIOD / ratio
    drive = cd.staircase([f_ref, 2 * f_ref], 2 * tau)
    n_periods = round(4 / ratio)
    t = PERIOD * np.round(np.linspace(0, n_periods, N_STROBE))
    t0 = time.perf_counter()
    res = jax.block_until_ready(cd.resolved_history(PARAMS, COND, drive, t, law, kind=resolved_model, rtol=1e-9,
                                                    atol=1e-11))
    t_res = time.perf_counter() - t0
    avg = cd.averaged_history(PARAMS, COND, drive, t, law, model=model, rtol=1e-11, atol=1e-15)
    ok = int(res.result) == 0 and int(avg.result) == 0
    dv = [np.asarray(cd.volume_change(PARAMS, COND, c, cd.m_hat_at(PARAMS, COND, c, res.f_hat)))
          for c in (res.chi, avg.chi)]
    change = abs(dv[1][-1] - dv[1][0])
    err = float(np.max(np.abs(dv[0] - dv[1])) / change)
    chi_err = float(np.max(np.abs(np.asarray(res.chi) - np.asarray(avg.chi))) / abs(float(avg.chi[-1] - avg.chi[0])))
    return {"ratio": ratio, "tau_chi_periods": 1 / ratio, "error": err, "chi_error": chi_err, "compaction_change": float(change),
                "resolved_steps": int(res.n_steps), "resolved_s": t_res, "ok": ok}


def averaging_study(mode):
    ratios = {"full": [1 / 30, 1 / 100, 1 / 300, 1 / 1000], "quick": [1 / 30, 1 / 100, 1 / 300],
              "tiny": [1 / 30, 1 / 100]}[mode]
    cases = CASES[:1] if mode == "tiny" else CASES
    law, drive = cd.ChiLaw(), cd.fig1d_staircase()
    taus = np.asarray(cd.relaxation_time(PARAMS, COND, law, drive.levels))
    shipped = float(PERIOD / taus.min())
    out = []
    for model, resolved_model, f_ref in cases:
        rows = [averaging_error(r, model, resolved_model, f_ref) for r in ratios]
        for r in rows:
            print(f"  {model:9s} f_ref={f_ref:.0e} ratio=1/{r['tau_chi_periods']:.0f}: error {r['error']:.3e} "
                  f"(chi {r['chi_error']:.3e}), resolved {r['resolved_steps']} steps in {r['resolved_s']:.2f} s",
                  flush=True)
        x = np.log([r["ratio"] for r in rows])
        y = np.log([r["error"] for r in rows])
        slope = float(np.polyfit(x, y, 1)[0])
        c = rows[-1]["error"] / rows[-1]["ratio"]
        out.append({"averaged_model": model, "resolved_model": resolved_model, "f_ref": f_ref, "rows": rows, "slope": slope,
                        "local_slopes": (np.diff(y) / np.diff(x)).tolist(), "C": c,
                        "shipped_error_estimate": c * shipped, "below_1e_minus_3": bool(c * shipped < 1e-3)})
        print(f"  {model}: slope {slope:.4f}, C = {c:.3f}, at the shipped ratio {shipped:.2e}: error ~ "
              f"{c * shipped:.2e} of the compaction change", flush=True)
    return {"shipped_ratio": shipped, "shipped_tau_range_s": [float(taus.min()), float(taus.max())],
                "period_s": PERIOD, "cases": out}


def speed_study(mode):
    reps = {"full": 21, "quick": 5, "tiny": 1}[mode]
    drive = cd.fig1d_staircase()
    t = cd.save_times(drive, 1e4, n_per_step=64)
    law = cd.ChiLaw()
    res = {}
    for model in ("closed",) if mode == "tiny" else ("closed", "auto"):
        fn = functools.partial(cd.averaged_history, PARAMS, COND, drive, t, law, model=model)
        hist, first, med = timed(fn, reps)
        assert int(hist.result) == 0, f"model {model}: result {int(hist.result)}"
        res[model] = {"median_s": med, "first_call_s": first, "reps": reps, "solver_steps": int(hist.n_steps),
                          "n_save": int(t.size), "final_dV_rel": float(hist.dV_rel[-1])}
        print(f"  staircase 10 steps / 1e4 s, model {model}: median {1e3 * med:.1f} ms ({reps} calls), first call "
              f"{first:.2f} s, {int(hist.n_steps)} steps", flush=True)
    res["target_s"] = 1.0
    res["closed_meets_target"] = bool(res["closed"]["median_s"] <= 1.0)
    return res


SPREADS = (0.0, 2.0, 4.0, 6.0)


def step_decades(law, drive, hold, n=400):
    """Per step: log10(t90 / t10), the times since the step at which 10 % and 90 % of its change within the hold
    are reached (dV/V), NaN where the change is below 1e-15."""
    levels = np.asarray(drive.levels)
    el = np.concatenate([[0.0], np.geomspace(1e-4, hold * (1 - 1e-9), n)])
    t = np.concatenate([k * hold + el for k in range(levels.size)])
    f = np.repeat(levels, el.size)
    dv, ok = cd.series_dV_rel(PARAMS, COND, law, cd.series_plan(t, f))
    assert bool(np.all(ok))
    dv = np.asarray(dv).reshape(levels.size, el.size)
    out = []
    for row in dv:
        change = row - row[0]
        if abs(change[-1]) < 1e-15:
            out.append(float("nan"))
            continue
        share = change / change[-1]
        t10, t90 = (float(np.interp(q, share[1:], el[1:])) for q in (0.1, 0.9))
        out.append(float(np.log10(t90 / t10)))
    return out


def shape_study(mode, speed):
    drive = cd.fig1d_staircase()
    rows = []
    for w in SPREADS if mode != "tiny" else (0.0, 4.0):
        law = cd.ChiLaw(log10_rate_spread=w)
        held = cd.held_levels(PARAMS, COND, law, np.asarray(cd.FIG1D_LEVELS), cd.FIG1D_HOLD_S)
        dec = step_decades(law, drive, cd.FIG1D_HOLD_S)
        rows.append({"spread_decades": w, "decades_10_90": dec, "fraction_reached": np.asarray(held.fraction).tolist()})
        print(f"  W = {w:g}: 10-90 % in {np.nanmin(dec):.2f} .. {np.nanmax(dec):.2f} decades; share of the chi change "
              f"reached per step: {np.round(np.asarray(held.fraction), 3).tolist()}", flush=True)
    reps = speed["closed"]["reps"]
    t = cd.save_times(drive, 1e4, n_per_step=64)
    fn = functools.partial(cd.averaged_history, PARAMS, COND, drive, t, cd.ChiLaw(log10_rate_spread=4.0), model="closed")
    hist, first, med = timed(fn, reps)
    assert int(hist.result) == 0
    single = speed["closed"]["median_s"]
    print(f"  staircase, spread 4 decades: median {1e3 * med:.1f} ms ({reps} calls; single rate {1e3 * single:.1f} ms), "
          f"first call {first:.2f} s, {int(hist.n_steps)} steps", flush=True)
    return {"rows": rows, "speed_spread4": {"median_s": med, "first_call_s": first, "reps": reps,
                                            "solver_steps": int(hist.n_steps), "n_regions": cd.SPREAD_NODES}}


def run(mode, out):
    enable_compilation_cache()
    t0 = time.perf_counter()
    print("averaging error vs time-scale ratio", flush=True)
    avg = averaging_study(mode)
    t1 = time.perf_counter()
    print("speed", flush=True)
    speed = speed_study(mode)
    t2 = time.perf_counter()
    print("shape against the spread of time scales", flush=True)
    shape = shape_study(mode, speed)
    t3 = time.perf_counter()
    doc = document(mode, t3 - t0, {"averaging": t1 - t0, "speed": t2 - t1, "shape": t3 - t2}, averaging=avg,
                   speed=speed, shape=shape,
                   law={"log10_tau_chi": float(cd.ChiLaw().log10_tau_chi), "f_ref": float(cd.ChiLaw().f_ref)},
                   staircase={"levels": list(cd.FIG1D_LEVELS), "hold_s": cd.FIG1D_HOLD_S})
    write(out, "chi_dynamics.json", doc)


def main(argv=None):
    a = parse_args(__doc__, argv, "three ratios, 5 timing calls",
                   tiny_help="closed form only, two ratios, 1 timing call (a smoke run)")
    banner("chi_dynamics", a.mode)
    run(a.mode, Path(a.out))


if __name__ == "__main__":
    main()
