"""The documentation's tables of results, rendered from the results files (so that pages and results cannot drift).

    python benchmarks/render.py [--results benchmarks/results]                 # print the tables
    python benchmarks/render.py --write [PAGE ...]                             # replace the blocks (default: PAGES)
    python benchmarks/render.py --check [PAGE ...]                             # exit 1 if they differ

Each table sits in one of the pages (PAGES: the README and docs/*.md) between `<!-- bench:NAME -->` and
`<!-- /bench:NAME -->`; only those blocks are rewritten. Every number in them is read from one results file (named under each table, with the commit
and machine it was measured on); nothing here measures or derives a timing. `stzjax bench` runs the studies
and then this script. tests/test_bench_render.py checks that the committed pages match the committed
results.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results"


def _load(results: Path, name: str) -> dict:
    path = results / name
    if not path.is_file():
        raise SystemExit(f"error: {path} not found: run `stzjax bench` (or the study that writes it) first")
    return json.loads(path.read_text())


def _ms(seconds) -> str:
    if seconds is None:
        return "-"
    ms = 1e3 * float(seconds)
    return f"{ms:.3g}" if ms < 100 else f"{ms:.0f}"


def _x(ratio) -> str:
    return "-" if ratio is None else (f"{ratio:.2g}x" if ratio < 10 else f"{ratio:.0f}x")


def _g(value) -> str:
    return "-" if value is None else f"{value:g}"


def _us(seconds) -> str:
    return "-" if seconds is None else f"{1e6 * seconds:.0f}"


def _met(flag) -> str:
    return "met" if flag else "**not met**"


def _source(name: str, doc: dict) -> str:
    m = doc.get("machine", {})
    commit = str(m.get("commit", doc.get("commit", "unknown")))
    # runs made at several commits (a resumed study) name each
    commit = (", ".join(c.strip()[:12] for c in commit[len("mixed:"):].split(",")) if commit.startswith("mixed:")
              else commit[:12])
    cores = m.get("cpu_count")
    where = f"{m.get('machine', '?')} CPU" + (f", {cores} cores" if cores else "")
    return f"_Source: `benchmarks/results/{name}` ({doc.get('mode', '?')} run, commit `{commit}`, {where})._"


# ----------------------------------------------------------------------------- blocks
def calibration_block(results: Path) -> str:
    doc = _load(results, "calibration.json")
    lines = ["| run | chains x (warmup + draws) | total, s | MAP, s | NUTS (compile incl.), s | sampling 2N draws, s "
             "| fixed cost per run, s | min ESS bulk / s | min ESS tail / s | end to end: min ESS bulk / total s "
             "| divergences | R-hat max | target ESS/s (sampling) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in doc["runs"]:
        t = r["throughput"]
        target = 500 if r["run"].startswith("closed") else 150
        # end to end: the run's own draws' ESS over the run's whole wall time (MAP, warm-up, compilation, report)
        lines.append(
            f"| {r['run']} | {r['num_chains']} x ({r['num_warmup']} + {r['num_samples']}) | {r['total_s']:.1f} "
            f"| {r['map_s']:.1f} | {r['nuts_s']:.1f} | {t['sampling_s']:.2f} | {t['compile_s']:.1f} "
            f"| {t['ess_bulk_per_s']:.0f} | {t['ess_tail_per_s']:.0f} | {r['min_ess_bulk'] / r['total_s']:.0f} "
            f"| {r['n_divergent']} | {r['max_rhat']:.3f} | >= {target}: {_met(t['ess_bulk_per_s'] >= target)} |")
    for pr in doc.get("probes", []):
        lines.append("")
        lines.append(f"One log-density gradient of the nonlinear model over the {pr['n_points']} shipped points "
                     f"({pr['element']} element, reverse mode, compiled): {_ms(min(pr['grad_s']))} ms "
                     f"(value {_ms(pr['value_s'])} ms; first call with compilation {pr['grad_compile_plus_run_s']:.1f} s).")
    return "\n".join(lines + ["", _source("calibration.json", doc)])


def main_job_block(results: Path) -> str:
    doc = _load(results, "main_job.json")
    runs = ", ".join(f"{r['cache']} {r['wall_s']:.1f} s" for r in doc["runs"])
    return "\n".join([
        f"`{doc['command']}` as a fresh process, new cache folder: cold {doc['cold_s']:.1f} s, warm "
        f"{doc['warm_s']:.1f} s (runs: {runs}; target warm <= {doc['target_warm_s']:g} s: {_met(doc['met'])}; "
        f"cache {doc['cache_mb']:.0f} MB; identical summaries: {doc['same_summary']}).",
        "", _source("main_job.json", doc)])


def work_precision_block(results: Path) -> str:
    doc = _load(results, "integrators.json")
    lines = ["| model | alpha/w | f | fastest (us) | stzjax default (us) | best scipy (us) | best scipy / stzjax default |",
             "|---|---|---|---|---|---|---|"]
    for r in doc["summary"]:
        # a method that met the target nowhere (a small run's few tolerances) is "none met", not a crash
        default = r["default"].split(" [")[0]
        scipy = (r["best_scipy"] or "none met").replace("scipy ", "")
        ratio = "-" if r["scipy_over_default"] is None else f"{r['scipy_over_default']:.2g}"
        lines.append(
            f"| {r['model']} | {r['alpha_over_w']:g} | {r['f']:g} | {r['fastest'].split(' [')[0]} "
            f"{_us(r['fastest_time_s'])} "
            f"| {default} {_us(r['default_time_s'])} | {scipy} "
            f"{_us(r['best_scipy_time_s'])} | {ratio} |")
    return "\n".join(lines + ["", _source("integrators.json", doc)])


def _get(d, *keys):
    for k in keys:
        if not isinstance(d, dict) or d.get(k) is None:
            return None
        d = d[k]
    return d


def speed_block(results: Path) -> str:
    doc = _load(results, "speed.json")
    head = ["| point | stiffness | stzjax default, ms | stzjax tuned, ms (rtol) | best scipy transient, ms (rtol) "
            "| scipy shooting, ms (rtol) | best scipy / stzjax tuned (default) | shooting / stzjax tuned (default) "
            "| gradient / forward | scipy FD gradient / stzjax gradient |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    rows = []
    for pt in doc["points"]:
        sz, st, sh, gr = pt.get("stzjax", {}), pt.get("scipy_transient", {}), pt.get("scipy_shooting", {}), pt.get("gradient")
        best = st.get("best") or {}
        d, t = sz.get("default", {}), sz.get("tuned") or {}
        vt, vs = pt.get("vs_transient") or {}, pt.get("vs_shooting") or {}

        def pair(v):
            return f"{_x(v.get('speedup'))} ({_x(v.get('speedup_of_default'))})" if v else "-"

        fd = None
        if gr and gr.get("scipy_fd_over_jacrev") is not None:
            fd = gr["scipy_fd_over_jacrev"]
        grad = f"{gr['best_ratio']:.2g} ({gr['best_variant']})" if gr and gr.get("best_ratio") else "-"
        failed = "" if d.get("result", 0) == 0 else f" **result {d['result']}**"
        rows.append(
            f"| {pt['name']} | {pt['stiffness_ratio']:.3g} | {_ms(d.get('time_s'))}{failed} "
            f"| {_ms(t.get('time_s'))} ({_g(t.get('rtol'))}) "
            f"| {best.get('method', 'none met')} {_ms(best.get('time_s'))} ({best.get('rtol', '-')}) "
            f"| {_ms(sh.get('time_s_interleaved'))} ({sh.get('rtol', '-')}) | {pair(vt)} | {pair(vs)} | {grad} "
            f"| {_x(fd)} |")
    tg = doc["targets"]
    sh = doc.get("shipped", {})
    tb = doc.get("table", {})
    single = tg["single_le_1ms"]
    lines = head + rows + [
        "",
        f"Targets ({doc.get('target_error', 1e-6):g} relative error, max over modulus ratio, loss and m_hat; "
        "single unbatched calls, medians of interleaved repeats, compilation excluded):",
        f"- one unbatched solve <= 1 ms at every shipped point: {_met(single['met'])} (median {single['median_ms']:.2f} "
        f"ms, max {single['max_ms']:.1f} ms at {single['max_point']}; {single['n_over']} of {single['n_points']} "
        "points over 1 ms)",
        f"- >= 10x faster than the best scipy method (plain transient): {_met(tg['speedup_ge_10x_vs_scipy_transient']['met'])}; "
        f"than scipy running the same shooting: {_met(tg['speedup_ge_10x_vs_scipy_shooting']['met'])} (columns above)",
        f"- gradient <= 3x forward: {_met(tg['gradient_le_3x_forward']['met'])} (column above)",
        f"- vmapped batch of {sh.get('n_points', '?')} shipped points <= 2x the sum of their single solves: "
        f"{_met(tg['batch_le_2x_sum_of_singles']['met'])} ({tg['batch_le_2x_sum_of_singles']['ratio']:.2f}x: "
        f"{_ms(_get(sh, 'batch', 'median_s'))} ms against {_ms(sh.get('sum_of_single_medians_s'))} ms)",
        f"- the table >= 1e5 points/s with gradient: {_met(tg['table_ge_1e5_points_per_s_with_gradient']['met'])} "
        f"({_get(tb, 'points_per_s', 'value_and_grad'):.3g} points/s value and gradient, "
        f"{_get(tb, 'points_per_s', 'forward'):.3g} forward only, {tb.get('n_points')} points per call)",
    ]
    return "\n".join(lines + ["", _source("speed.json", doc)])


def chi_dynamics_block(results: Path) -> str:
    doc = _load(results, "chi_dynamics.json")
    av, sp = doc["averaging"], doc["speed"]
    lines = ["| averaged model | resolved reference | error at tau_chi = 30 / 100 / 300 / 1000 periods | log-log slope "
             "(first-order averaging: 1) | C = error / ratio | extrapolated to the shipped ratio |",
             "|---|---|---|---|---|---|"]
    for c in av["cases"]:
        errs = " / ".join(f"{r['error']:.2g}" for r in c["rows"])
        lines.append(f"| {c['averaged_model']} | {c['resolved_model']} element | {errs} | {c['slope']:.3f} "
                     f"| {c['C']:.2g} | {c['shipped_error_estimate']:.2g} |")
    lines += ["", f"Error: max |dV/V(averaged) - dV/V(resolved)| over the run, relative to the compaction change. "
              f"Shipped ratio (drive period / fastest chi relaxation on the 10-step staircase): {av['shipped_ratio']:.2g}. "
              f"10-step staircase over 1e4 s of lab time ({sp['closed']['n_save']} save times), after compilation: "
              + ", ".join(f"{m} {1e3 * sp[m]['median_s']:.0f} ms (first call {sp[m]['first_call_s']:.1f} s)"
                          for m in ("closed", "auto") if m in sp)
              + f"; target <= {sp['target_s']:g} s: {_met(sp['closed_meets_target'])}."]
    if "shape" in doc:
        sh = doc["shape"]
        lines += ["", "| spread W (decades) | 10-90 % of a step's change within its hold (decades of time, min .. max "
                  "over the steps) | share of the chi change reached at the end of the hold, steps 1 .. 10 |",
                  "|---|---|---|"]
        for r in sh["rows"]:
            dec = [x for x in r["decades_10_90"] if x is not None and x == x]  # NaN / null: a step that did not move
            lines.append(f"| {r['spread_decades']:g} | {min(dec):.2f} .. {max(dec):.2f} | "
                         + " / ".join(f"{x:.2f}" for x in r["fraction_reached"]) + " |")
        s4 = sh["speed_spread4"]
        lines += ["", f"Staircase at the default rate (tau_chi = 1e3 s at f_ref = 1e-5), each step held 1e3 s. With a "
                  f"spread of 4 decades ({s4['n_regions']} regions) the same history takes "
                  f"{1e3 * s4['median_s']:.0f} ms after compilation (first call {s4['first_call_s']:.1f} s), beside "
                  f"{1e3 * sp['closed']['median_s']:.0f} ms for one time scale, measured in the same run."]
    return "\n".join(lines + ["", _source("chi_dynamics.json", doc)])


SBC_FILES = (("sbc_closed.json", "closed form"), ("sbc_nonlinear.json", "nonlinear table"),
             ("sbc_closed_default.json", "closed form"), ("sbc_closed_default_production.json", "closed form"),
             ("sbc_nonlinear_default_production.json", "nonlinear table"))


def sbc_block(results: Path) -> str:
    """Simulation-based calibration (benchmarks/sbc.py, not part of `stzjax bench`: hours): one row per results file
    present; a folder without sbc_closed.json (a quick or tiny bench) renders a note instead."""
    if not (results / SBC_FILES[0][0]).is_file():
        return f"_No SBC results in {results.name}/ (benchmarks/sbc.py writes them)._"
    rows = ["| model | prior | replications | per replication | min ECDF p (13 parameters; x 13, Bonferroni) | "
            "outside the 95 % band | "
            "min chi-square p | divergences (replications with any) | R-hat > 1.01 | sampler failed: replications "
            "(median chi0 there / elsewhere) | healthy: no frozen chain, R-hat <= 1.01, divergences <= 0.1 % | "
            "replications per minute |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    sources = []
    for name, label in SBC_FILES:
        if name != SBC_FILES[0][0] and not (results / name).is_file():
            continue
        d = _load(results, name)
        st = d["settings"]
        reps = f"{d['reps']}" + ("" if d.get("complete", True) else f" of {d['reps_planned']} (partial)")
        out = d["params_outside_band"]
        outside = "none" if not out else (f"all {len(out)}" if len(out) == len(d["columns"]) else ", ".join(out))
        mf, mo = d["median_truth_failed"]["chi0"], d["median_truth_ok"]["chi0"]
        failed = f"{d['reps_failed']} ({'-' if mf is None else f'{mf:.3f}'} / {'-' if mo is None else f'{mo:.3f}'})"
        if "global_draws" in st:  # the route of issue 23: global stage, Adam, Newton; whitened NUTS
            route = (f"MAP (best {st['restarts']} of {st['global_draws']} prior draws, {st['map_steps']} Adam steps, "
                     f"Newton), whitened NUTS {st['chains']} x ({st['warmup']} + {st['samples']})")
        else:
            route = (f"MAP ({st['restarts']} restarts x {st['map_steps']} Adam steps), NUTS {st['chains']} x "
                     f"({st['warmup']} + {st['samples']})")
        healthy = f"{d['reps_healthy']} ({d['share_healthy']:.1%})" if "reps_healthy" in d else "-"
        rows.append(f"| {label} | {'production' if st['prior'] == 'default' else 'narrow'} | {reps} | "
                    f"{route}, L = {st['L']} | {d['min_p_ecdf']:.3f}; "
                    f"{d['min_p_ecdf_bonferroni']:.3f} | {outside} | "
                    f"{min(d['p_chisquare'].values()):.3f} | {d['n_divergent_total']} ({d['reps_with_divergences']}) | "
                    f"{d['reps_rhat_over_1.01']} | {failed} | {healthy} | {d['reps_per_minute']:.1f} |")
        sources.append(_source(name, d))
    notes = []
    for name, label in SBC_FILES:
        check = name.replace(".json", "_production_check.json")
        if (results / check).is_file():
            c = _load(results, check)
            walls = [x["wall_s"] for x in c["replications"]]
            notes.append(f"_{label}, {'production' if 'default' in name else 'narrow'} prior: of the "
                         f"{c['unhealthy_in_short_run']} replications not healthy at the SBC's chain lengths among "
                         f"the first {c['reps_in_file']}, "
                         f"{c['checked']} calibrated again at the production defaults ({c['production']}): "
                         f"{c['healthy_at_production']} healthy ({c['healthy_rule']}); worst R-hat "
                         f"{max(x['max_rhat'] for x in c['replications']):.4f}, smallest ESS bulk / tail "
                         f"{min(x['min_ess_bulk'] for x in c['replications']):.0f} / "
                         f"{min(x['min_ess_tail'] for x in c['replications']):.0f}, divergences "
                         f"{sum(x['divergences'] for x in c['replications'])}, divergence remedy taken in "
                         f"{sum(remedy_taken(x['notes']) for x in c['replications'])}"
                         f", {min(walls):.0f}-{max(walls):.0f} s each. Source: `benchmarks/results/{check}` (commit "
                         f"`{(c['machine'].get('commit') or 'unknown')[:12]}`)._")
    return "\n".join(rows + [""] + sources + ([""] + notes if notes else []))


def materials_block(results: Path) -> str:
    """The set of materials (benchmarks/materials.py): one row per forward model."""
    name = "materials.json"
    if not (results / name).is_file():
        return f"_No materials results in {results.name}/ (benchmarks/materials.py writes them)._"
    d = _load(results, name)
    rows = ["| model | materials | healthy (no dropped chain or retry, R-hat <= 1.01, ESS bulk and tail >= 400) | "
            "max R-hat | min ESS bulk / tail | fit verdict passes | warned: verdict fails or closed-form validity "
            "flags points | truths inside their 94 % HDI | binomial p (against 94 %) | max abs(z) | joint: share of "
            "draws farther than the truth, per material (Fisher p) |",
            "|---|---|---|---|---|---|---|---|---|---|---|"]
    away = d["summary"].get("outside_prior")
    groups = [("", d["summary"])] + ([(" (outside the prior)", away["by_model"])] if away else [])
    for label, by_model in groups:
        for model, s_ in by_model.items():
            if model in ("nonlinear_and_auto", "outside_prior"):
                continue
            rows.append(f"| {model}{label} | {s_['materials']} | {s_['healthy_materials']} | {s_['max_rhat']:.4f} | "
                        f"{s_['min_ess_bulk']:.0f} / {s_['min_ess_tail']:.0f} | {s_['fit_passes']} | "
                        f"{'-' if s_.get('materials_warned') is None else s_['materials_warned']} | "
                        f"{s_['n_inside_hdi94']}/{s_['n_truths']} ({s_['coverage']:.1%}) | {s_['binomial_p']:.3f} | "
                        f"{s_['max_abs_z']:.2f} | {_joint(s_)} |")
    note = []
    if away:
        weights = {m["index"]: m.get("packing_log_weight") for m in d["materials"]}
        note = ["", "_Outside the prior: material(s) " + ", ".join(
            f"{i} (packing log weight {weights[i]:.1f})" for i in away["materials"])
            + ": their truths lie behind the production prior's packing wall (not draws of that prior), so they are "
            "left out of the rows above and shown apart._"]
    return "\n".join(rows + note + ["", _source(name, d)])


def _joint(summary: dict) -> str:
    if "joint_shares" not in summary:
        return "- (not recorded)"
    shares = ", ".join(f"{x:.3f}" for x in summary["joint_shares"])
    return f"{shares} ({summary['joint_fisher_p']:.3f})"


def remedy_taken(notes) -> bool:
    """Whether run_nuts's notes say its divergence remedy ran: "every chain rerun with target_accept_prob" before
    a00f3ad (a fresh rerun), "every chain run again with target_accept_prob" since (the chains continued)."""
    return any(("rerun with target_accept_prob" in n or "run again with target_accept_prob" in n) for n in notes)


def wall_time_block(results: Path) -> str:
    """Wall time of `stzjax calibrate` at its defaults, warm compilation cache (benchmarks/wall_time.py): the timed
    run of each model."""
    name = "wall_time.json"
    if not (results / name).is_file():
        return f"_No wall-time results in {results.name}/ (benchmarks/wall_time.py writes them)._"
    d = _load(results, name)
    rows = ["| model | points | wall time (s) | target (s) | target | MAP (s) | NUTS (s) | max R-hat | min ESS bulk / "
            "tail | divergences | retries / continuations / remedy rerun |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in d["runs"]:
        if r["run"] != "timed":
            continue
        target = d["targets_s"].get(r["model"])
        t = r["timings"]
        rerun = remedy_taken(r.get("nuts_notes", []))
        rows.append(f"| {r['model']} | {r['points']} | {r['wall_s']:.1f} | {_g(target)} | "
                    f"{_met(target is None or r['wall_s'] <= target)} | {t.get('map_s', 0):.1f} | "
                    f"{t.get('nuts_s', 0):.1f} | {r['max_rhat']:.4f} | {r['min_ess_bulk']:.0f} / "
                    f"{r.get('min_ess_tail', float('nan')):.0f} | {r.get('n_divergent', '-')} | {r['n_retries']} / "
                    f"{r.get('n_extensions', 0)} / {'yes' if rerun else 'no'} |")
    return "\n".join(rows + ["", _source(name, d)])


def identifiability_block(results: Path) -> str:
    """alpha(p) from the softening alone and with dissipation (benchmarks/identifiability.py, not part of `stzjax
    bench`); a folder without its results renders a note instead."""
    name = "identifiability.json"
    if not (results / name).is_file():
        return f"_No identifiability results in {results.name}/ (benchmarks/identifiability.py writes them)._"
    d = _load(results, name)
    soft, diss = d["runs"]["softening"], d["runs"]["dissipation"]
    rows = ["| p (MPa) | alpha/w_S (truth) | softening + compaction: verdict | 94 % HDI width (dex) | with dissipation: "
            "verdict | 94 % HDI width (dex) | width ratio | HDI covers the truth (without / with) |",
            "|---|---|---|---|---|---|---|---|"]
    for a, b in zip(soft["alpha"], diss["alpha"]):
        rows.append(f"| {a['p_MPa']:.3f} | {a['alpha_over_w_S']:.2g} | {a['verdict'].split(':')[0]} | "
                    f"{a['hdi_width_dex']:.3f} | {b['verdict'].split(':')[0]} | {b['hdi_width_dex']:.4f} | "
                    f"{b['width_ratio']:.3f} | {'yes' if a['covers_truth'] else 'no'} / "
                    f"{'yes' if b['covers_truth'] else 'no'} |")
    st = d["settings"]
    run = lambda r: (f"{r['n_points']} points, {r['diagnostics']['divergences']} divergences, R-hat max "  # noqa: E731
                     f"{r['diagnostics']['max_rhat']:.3f}, ESS bulk min {r['diagnostics']['min_ess_bulk']:.0f}")
    lines = rows + ["", f"Closed form, free alpha law, NUTS {st['num_chains']} x ({st['num_warmup']} + "
                        f"{st['num_samples']}), seed {st['seed']}. Without dissipation: {run(soft)}; with: "
                        f"{run(diss)}."]
    sweep_runs = {k: r for k, r in d["runs"].items() if r.get("likelihood") == "sweeps"}
    if sweep_runs:
        focus = [round(x, 3) for x in d["focus_MPa"]]
        head = " | ".join(f"{x:g} MPa: verdict, HDI width, median - truth (dex), covers" for x in focus)
        lines += ["", "From raw sweeps (sweep likelihood; the extraction's Q^-1 sd is what the two-step route would "
                  "propagate from the same sweeps, beside the 3e-4 above):", "",
                  f"| run | amplitude noise | extracted Q^-1 sd (median) | {head} | fit verdict | divergences, R-hat max |",
                  "|---|---|---|" + "---|" * len(focus) + "---|---|"]
        for r in sweep_runs.values():
            cells = []
            for x in focus:
                a = next(a for a in r["alpha"] if round(a["p_MPa"], 3) == x)
                cells.append(f"{a['verdict'].split(':')[0]}, {a['hdi_width_dex']:.4f}, {a['median'] - a['truth']:+.4f}, "
                             f"{'yes' if a['covers_truth'] else '**no**'}")
            lines.append(f"| {r['label']} | {100 * r['noise_rel']:g} % | {r['extracted_qinv_sigma_median']:.2g} | "
                         + " | ".join(cells) + f" | {'passes' if r['fit_ok'] else '**fails**'} | "
                         f"{r['diagnostics']['divergences']}, {r['diagnostics']['max_rhat']:.3f} |")
        rise = next((r["qinv_rise"] for r in sweep_runs.values() if "qinv_rise" in r), None)
        if rise is not None:
            lines += ["", f"The modelled rising loss at the strongest drive: truth {rise['truth']:.3g}, posterior "
                          f"median {rise['median']:.3g}, 94 % interval [{rise['q03']:.3g}, {rise['q97']:.3g}]."]
    return "\n".join(lines + ["", _source(name, d)])


def sweep_workflow_block(results: Path) -> str:
    """The sweep-to-parameters workflow on the shipped synthetic sweeps by both routes (benchmarks/sweep_workflow.py,
    not part of `stzjax bench`); a folder without its results renders a note instead."""
    name = "sweep_workflow.json"
    if not (results / name).is_file():
        return f"_No sweep-workflow results in {results.name}/ (benchmarks/sweep_workflow.py writes them)._"
    d = _load(results, name)
    if "routes" not in d:
        return f"_{name} predates the two routes: rerun benchmarks/sweep_workflow.py._"
    ex, sw = d["routes"]["extracted"], d["routes"]["sweeps"]
    rows = ["| parameter | truth | two-step: median [94 % HDI] | z | sweeps: median [94 % HDI] | z | HDI width sweeps / "
            "two-step |", "|---|---|---|---|---|---|---|"]
    mark = lambda r: "" if r["covers"] else " **(misses)**"  # noqa: E731
    for a, b in zip(ex["parameters"], sw["parameters"]):
        width = (b["hdi_high"] - b["hdi_low"]) / (a["hdi_high"] - a["hdi_low"])
        rows.append(f"| {a['parameter']} | {a['truth']:.5g} | {a['median']:.5g} [{a['hdi_low']:.5g}, {a['hdi_high']:.5g}]"
                    f"{mark(a)} | {a['z']:+.2f} | {b['median']:.5g} [{b['hdi_low']:.5g}, {b['hdi_high']:.5g}]{mark(b)} | "
                    f"{b['z']:+.2f} | {width:.2f} |")
    st = d["settings"]

    def line(label, r):
        dg = r["diagnostics"]
        return (f"{label}: {r['n_covered']} of {r['n_parameters']} HDIs cover the truth, {dg['divergences']} divergences, "
                f"R-hat max {dg['max_rhat']:.3f}, ESS bulk min {dg['min_ess_bulk']:.0f}, fit {r['fit_verdict'].split(':')[0]}, "
                f"wall {r['total_s']:.0f} s (extraction {r['extract_s']:.1f} s).")
    return "\n".join(rows + ["", f"{d['sweeps']['n_sweeps']} sweeps ({d['sweeps']['rows']} rows); closed form, free alpha "
                                 f"law, NUTS {st['num_chains']} x ({st['num_warmup']} + {st['num_samples']}), the routes "
                                 "one after the other in one process.", "", line("Two-step (extracted)", ex),
                             line("Sweep likelihood", sw), f"Wall time sweeps / two-step: "
                             f"{d['wall_ratio_sweeps_over_extracted']:.2f}.", "", _source(name, d)])


def false_alarm_block(results: Path) -> str:
    """How often each model's own verdict fails on data drawn from its posterior predictive
    (benchmarks/fit_check_false_alarm.py), one row per model's file; a missing file is a row that says so."""
    from fit_check_false_alarm import clopper_pearson

    rows = ["| model | replications | verdict passes | pass rate [Clopper-Pearson 95 %] | the rule's nominal rate inside | "
            "settings | made at |", "|---|---|---|---|---|---|---|"]
    for model in ("closed", "nonlinear", "auto"):
        name = f"fit_check_false_alarm_{model}.json"
        if not (results / name).is_file():
            rows.append(f"| {model} | not run | | | | | |")
            continue
        d = _load(results, name)
        n, k = d["n_reps"], d["n_pass"]
        lo, hi = d.get("pass_rate_ci95") or clopper_pearson(k, n)
        commit = d.get("machine", {}).get("commit")
        nominal = d.get("nominal_pass_rate")
        inside = "-" if nominal is None else f"{'yes' if lo <= nominal <= hi else '**no**'} ({100 * nominal:.0f} %)"
        settings = d["settings"] if isinstance(d.get("settings"), str) else ("2 x (300 + 300), 8 restarts"
                                                                            if "settings" not in d else "short")
        rows.append(f"| {model} | {n} | {k} | {100 * k / n:.1f} % [{100 * lo:.1f} %, {100 * hi:.1f} %] | {inside} | "
                    f"{settings} | {'`' + commit[:12] + '`' if commit else 'no commit recorded (predates the current code)'} |")
    return "\n".join(rows + ["", "_Source: `benchmarks/results/fit_check_false_alarm_*.json` (one file per model; "
                                  "`make check-results` says which are current)._"])


def sweep_coverage_block(results: Path) -> str:
    """The sweep likelihood's coverage over independent raw-sweep sets, and the two-step route's z on the same sets
    (benchmarks/sweep_coverage.py)."""
    name = "sweep_coverage.json"
    if not (results / name).is_file():
        return f"_No sweep-coverage results in {results.name}/ (benchmarks/sweep_coverage.py writes them)._"
    d = _load(results, name)
    rows = ["| route | sets | truths inside 94 % HDI | binomial p | max abs z | rms z | verdict passes | "
            "chains healthy | median wall (s) |", "|---|---|---|---|---|---|---|---|---|"]
    for route, label in (("sweeps", "sweep likelihood"), ("extracted", "two-step (extracted)")):
        r = d["summary"].get(route)
        if r is None:
            rows.append(f"| {label} | not run | | | | | | | |")
            continue
        rows.append(f"| {label} | {r['n_sets']} | {r['inside']}/{r['n_truths']} ({100 * r['share_inside']:.1f} %) | "
                    f"{r['binomial_p']:.2g} | {r['max_abs_z']:.2f} | {r['rms_z']:.2f} | {r['verdict_passes']}/{r['n_sets']} | "
                    f"{r['diagnostics_ok']}/{r['n_sets']} | {r['median_wall_s']:.0f} |")
    st = d["settings"]
    bias = d["summary"].get("extracted", {}).get("mean_z_by_parameter")
    extra = []
    if bias:
        extra = ["", "Two-step route, mean z by parameter: " + ", ".join(f"{k} {v:+.2f}" for k, v in bias.items()) + "."]
    return "\n".join(rows + extra + ["", f"Free alpha law, NUTS {st['chains']} x ({st['warmup']} + {st['samples']}), "
                                          f"set seed {st['seed']}.", "", _source(name, d)])


#: the pages that hold the rendered blocks (each block in exactly one), relative to the repository root
PAGES = ("README.md", "docs/cli.md", "docs/calibration.md", "docs/models.md", "docs/performance.md")

BLOCKS = {"speed": speed_block, "calibration": calibration_block, "main-job": main_job_block,
          "work-precision": work_precision_block, "chi-dynamics": chi_dynamics_block, "sbc": sbc_block, "materials": materials_block,
          "identifiability": identifiability_block, "sweep-workflow": sweep_workflow_block,
          "sweep-coverage": sweep_coverage_block, "false-alarm": false_alarm_block,
          "wall-time": wall_time_block}


def render(results: Path) -> dict[str, str]:
    return {name: fn(results) for name, fn in BLOCKS.items()}


def replace_blocks(text: str, blocks: dict[str, str], file: str) -> str:
    for name, body in blocks.items():
        pattern = _pattern(name)
        if not pattern.search(text):
            raise SystemExit(f"error: {file} has no block <!-- bench:{name} --> ... <!-- /bench:{name} -->")
        text = pattern.sub(lambda m: m.group(1) + body + "\n" + m.group(3), text)
    return text


def _pattern(name: str):
    return re.compile(rf"(<!-- bench:{re.escape(name)} -->\n)(.*?)(<!-- /bench:{re.escape(name)} -->)", re.S)


def replace_in_pages(texts: dict[str, str], blocks: dict[str, str]) -> dict[str, str]:
    """The pages' texts (file -> text) with every block replaced; each block must sit in exactly one page."""
    out = dict(texts)
    for name, body in blocks.items():
        where = [f for f, t in out.items() if _pattern(name).search(t)]
        if len(where) != 1:
            raise SystemExit(f"error: the block <!-- bench:{name} --> ... <!-- /bench:{name} --> is in "
                             f"{len(where)} of the pages {sorted(out)} ({where}); it must be in exactly one")
        out[where[0]] = replace_blocks(out[where[0]], {name: body}, where[0])
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--results", default=str(RESULTS), help="folder of the results files")
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--write", nargs="*", metavar="PAGE", help="rewrite the blocks of these pages (default: PAGES)")
    g.add_argument("--check", nargs="*", metavar="PAGE", help="exit 1 when the blocks of these pages (default: "
                   "PAGES) differ from the results")
    a = ap.parse_args(argv)
    targets = a.write if a.write is not None else a.check
    if targets is None:  # printing a (possibly partial) results folder: skip what it lacks
        for name, fn in BLOCKS.items():
            try:
                print(f"<!-- bench:{name} -->\n{fn(Path(a.results))}\n<!-- /bench:{name} -->\n")
            except SystemExit as e:
                print(f"({name}: {e})\n")
        return 0
    files = [Path(t) for t in targets] or [ROOT / p for p in PAGES]
    blocks = render(Path(a.results))
    texts = {str(f): f.read_text() for f in files}
    new = replace_in_pages(texts, blocks)
    changed = [f for f in texts if new[f] != texts[f]]
    if a.check is not None:
        if changed:
            print(f"{', '.join(changed)}: the rendered tables differ from {a.results}; run python "
                  f"benchmarks/render.py --write", file=sys.stderr)
            return 1
        print(f"{len(files)} pages: the rendered tables match {a.results}")
        return 0
    for f in changed:
        Path(f).write_text(new[f])
    print(f"rewrote {len(blocks)} blocks in {len(files)} pages ({len(changed)} changed)")
    return 0


if __name__ == "__main__":
    code = main()
    if code:
        raise SystemExit(code)
