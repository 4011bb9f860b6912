"""Wall time of a full calibration (MAP + NUTS 4 x (1000 warmup + 1000 draws) + report) on the shipped data,
and the sampler's throughput (ESS per second of sampling, compile excluded and stated apart).

    python benchmarks/bench_calibration.py [--quick | --tiny] [--nonlinear] [--out DIR | --json FILE]
                                            [--alpha-law power|free] [--nl-element table|ode]
                                            [--nl-warmup N --nl-samples N] [--nl-forward-mode] [--skip-closed]
    python benchmarks/bench_calibration.py --nl-probe reverse|forward [--nl-element table|ode]
                                            [--json benchmarks/results/calibration_nonlinear_probe_reverse.json]

The closed form runs twice, with parallel chains (a CPU device per chain, pmap: what the CLI does) and with
vectorized chains (vmap on one device), side by side. Prints the total and its breakdown (setup, MAP incl. compilation, NUTS incl. compilation, postprocess,
report), the convergence diagnostics and the throughput; writes them to DIR/calibration.json (default
benchmarks/results; --json FILE instead). Throughput (sampling_throughput): the chains continued from their
last state for N and for 2N draws, the time per draw from the difference (the fixed cost of a numpyro run,
tracing and compilation, cancels) and the ESS of the 2N continuation; targets >= 500 ESS
bulk/s (closed form) and >= 150 (nonlinear table model), minimum over the parameters. --quick: 2 chains x
(200 + 200) draws, nonlinear included (for `stzjax bench --quick`; its numbers are not the README's). --tiny: a smoke
run (parallel chains only, 2 chains x (20 + 20), 2 MAP restarts, no figures, one continuation pair; for `stzjax
bench --tiny` and CI), written to a new temporary folder unless --out or --json is given.
The nonlinear element is read from its table by default (stzjax.element_table); --nl-element ode solves it
with diffrax at every evaluation (the probe shows why that is not a run).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def sampling_throughput(r, pairs: int = 2) -> dict:
    """ESS per second of NUTS sampling, compile excluded: the calibration's chains are continued from their last
    state twice, for N (the run's draws per chain) and for 2N draws. Each continuation is its own numpyro run
    and pays the same fixed cost (tracing the sampler, loading it from the compilation cache), so the time per
    draw is (t_2N - t_N) / N, and compile_s = t_N - N x that. ESS (bulk and tail, arviz, minimum over the
    summary's variables) is that of the 2N-draw continuation; ess_*_per_s = ESS / (2N x time per draw).
    The pair is run twice and the second pair is timed: each continuation length is its own program, and the
    first pair compiles them (with parallel chains a 2N continuation of the closed form samples in well under a
    second, less than the spread of two first-time compiles). pairs=1 (--tiny): the first pair is the timed one."""
    import jax
    import numpy as np

    from stzjax.calibration.nuts import EXTRA_FIELDS, constrained_samples, min_ess, whitened_potential
    from stzjax.calibration.spec import sampled_names

    mcmc, spec = r.nuts.mcmc, r.spec
    n = int(mcmc.num_samples)
    times = []
    for k in (n, 2 * n) * pairs:
        mcmc.num_samples = k
        mcmc.post_warmup_state = mcmc.last_state
        t = time.perf_counter()
        # NUTS runs on the whitened potential (calibration.nuts): no model arguments
        mcmc.run(mcmc.post_warmup_state.rng_key, extra_fields=EXTRA_FIELDS)
        jax.block_until_ready(mcmc.get_samples())
        times.append(time.perf_counter() - t)
    first_pair, times = times[:2], times[-2:]
    mcmc.num_samples = n
    per_draw = max(times[1] - times[0], 1e-9) / n
    sampling_s = 2 * n * per_draw
    _, to_flat, unravel = whitened_potential(spec, r.map)
    samples = constrained_samples(spec, np.asarray(mcmc.get_samples(group_by_chain=True)), to_flat, unravel,
                                  np.asarray(mcmc.get_extra_fields(group_by_chain=True)["potential_energy"]))
    min_bulk, min_tail = min_ess(samples, sampled_names(spec))
    n_div = int(np.sum(np.asarray(mcmc.get_extra_fields()["diverging"])))
    draws = 2 * n * int(mcmc.num_chains)
    return {"continuation_s": {"N": times[0], "2N": times[1]},
            "first_continuation_s": {"N": first_pair[0], "2N": first_pair[1]}, "draws_per_chain": [n, 2 * n],
            "sampling_s": sampling_s, "compile_s": max(times[0] - n * per_draw, 0.0), "draws": draws,
            "min_ess_bulk": min_bulk, "min_ess_tail": min_tail, "n_divergent": n_div,
            "ess_bulk_per_s": min_bulk / sampling_s, "ess_tail_per_s": min_tail / sampling_s,
            "draws_per_s": draws / sampling_s}


def _row(name, r, wall, pairs=2):
    d = r.diagnostics
    return {"run": name, "total_s": wall, **{k: float(v) for k, v in r.timings.items()},
            "n_divergent": d.n_divergent, "max_rhat": d.max_rhat, "min_ess_bulk": d.min_ess_bulk,
            "min_ess_tail": d.min_ess_tail, "ok": d.ok,
            "mean_leapfrog_steps": float(r.nuts.extra["num_steps"].mean()),
            "num_warmup": int(r.nuts.mcmc.num_warmup), "num_samples": int(r.nuts.mcmc.num_samples),
            "num_chains": int(r.nuts.mcmc.num_chains), "map_log_density": float(r.map.log_density),
            "element_check": r.element_check, "chain_method": r.nuts.chain_method,
            "throughput": sampling_throughput(r, pairs)}


def nonlinear_probe(alpha_law: str, mode: str, element: str = "ode", n_grad: int = 2) -> dict:
    """Cost of one log-density value and one gradient of model='nonlinear' on the shipped data at the paper's
    values (one chain), reverse mode (default adjoint) or forward mode (diffrax.ForwardMode + jax.jacfwd, what
    NUTS(forward_mode_differentiation=True) uses). Compile and run times separately."""
    import diffrax
    import jax
    import jax.numpy as jnp
    import numpy as np
    from jax.flatten_util import ravel_pytree
    from numpyro.infer.util import potential_energy, unconstrain_fn

    from stzjax.calibration.fit import paper_start
    from stzjax.calibration import build_spec
    from stzjax.orbit import SolverConfig
    from stzjax.data import load_dataset, reconstructed_path

    solver = SolverConfig(adjoint=diffrax.ForwardMode()) if mode == "forward" and element == "ode" else None
    spec = build_spec(load_dataset(reconstructed_path()), "nonlinear", alpha_law=alpha_law, solver=solver,
                      element=element)
    kw = spec.observed
    u = unconstrain_fn(spec.model, (), kw, {k: jnp.asarray(v) for k, v in paper_start(spec).items()})
    x0, unravel = ravel_pytree(u)
    pe = lambda x: potential_energy(spec.model, (), kw, unravel(x))  # noqa: E731
    val = jax.jit(pe)
    grad = jax.jit(jax.jacfwd(pe) if mode == "forward" else jax.grad(pe))

    def timed(fn, x):
        t = time.perf_counter()
        y = jax.block_until_ready(fn(x))
        return y, time.perf_counter() - t

    v, t_vc = timed(val, x0)
    _, t_v = timed(val, x0 + 1e-4)
    g, t_gc = timed(grad, x0)
    t_g = [timed(grad, x0 + 1e-4 * (i + 1))[1] for i in range(n_grad)]
    return {"mode": mode, "element": element, "n_points": int(spec.data.n_soft + spec.data.n_comp), "dim": int(x0.size),
            "potential_energy": float(v), "grad_finite": bool(np.all(np.isfinite(np.asarray(g)))),
            "value_compile_plus_run_s": t_vc, "value_s": t_v, "grad_compile_plus_run_s": t_gc, "grad_s": t_g}


def _throughput_text(t: dict) -> str:
    return (f"sampling {t['draws']} draws in {t['sampling_s']:.2f} s: {t['ess_bulk_per_s']:.0f} ESS bulk/s "
            f"(tail {t['ess_tail_per_s']:.0f}/s), fixed cost per numpyro run (trace, compile or cache load) "
            f"{t['compile_s']:.1f} s")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--nonlinear", action="store_true", help="also time model='nonlinear'")
    ap.add_argument("--skip-closed", action="store_true")
    ap.add_argument("--alpha-law", default="power", choices=("free", "power"))
    ap.add_argument("--nl-warmup", type=int, default=1000)
    ap.add_argument("--nl-samples", type=int, default=1000)
    ap.add_argument("--nl-chains", type=int, default=4)
    ap.add_argument("--nl-element", default="table", choices=("table", "ode"),
                    help="how the nonlinear element is evaluated (default: its table)")
    ap.add_argument("--nl-forward-mode", action="store_true",
                    help="NUTS(forward_mode_differentiation=True) with steady_state(adjoint=diffrax.ForwardMode())")
    ap.add_argument("--nl-probe", default=None, choices=("reverse", "forward"),
                    help="instead of a run: time one nonlinear log-density value and gradient and extrapolate")
    ap.add_argument("--nl-leapfrog", type=float, default=13.5, help="leapfrog steps per draw for the extrapolation")
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--quick", action="store_true", help="2 chains x (200 + 200), closed and nonlinear")
    g.add_argument("--tiny", action="store_true", help="2 chains x (20 + 20), 2 restarts, no figures: a smoke run")
    ap.add_argument("--out", default=None, help="results folder (calibration.json; default benchmarks/results, "
                    "--tiny: a new temporary folder)")
    ap.add_argument("--json", default=None, help="results file (overrides --out)")
    ap.add_argument("--calibration-out", default=None, help="where the calibrations write (default: a temp dir)")
    a = ap.parse_args()
    if a.quick:
        a.nonlinear, a.nl_warmup, a.nl_samples, a.nl_chains = True, 200, 200, 2
    if a.tiny:
        a.nonlinear, a.nl_warmup, a.nl_samples, a.nl_chains = True, 20, 20, 2
    if a.out is None:  # a tiny run's numbers never land among the committed results
        a.out = tempfile.mkdtemp(prefix="stzjax-bench-tiny-") if a.tiny and a.json is None else \
            str(Path(__file__).resolve().parent / "results")
    if a.json is None and not a.nl_probe:
        a.json = str(Path(a.out) / "calibration.json")
    closed_kw = {"num_warmup": 200, "num_samples": 200, "num_chains": 2} if a.quick else {}
    # tiny: the sampler and the MAP as short as they go, figures off (matplotlib would be most of the run)
    tiny_kw = {"n_restarts": 2, "n_curve_draws": 20, "figures": False} if a.tiny else {}
    if a.tiny:
        closed_kw = {"num_warmup": 20, "num_samples": 20, "num_chains": 2, **tiny_kw}
    pairs = 1 if a.tiny else 2
    import stzjax

    stzjax.configure()  # float64 and equinox's NaN error mode first (stzjax.runtime)
    from stzjax.calibration.nuts import request_host_devices

    request_host_devices(max(4, a.nl_chains))  # as the CLI does: a CPU device per chain, before jax starts
    from stzjax.calibration import run_calibration

    if a.tiny:  # a smoke run's time is its compiles: through the persistent cache, as under `stzjax bench`
        from stzjax.cache import enable_compilation_cache

        enable_compilation_cache()

    if a.nl_probe:
        r = nonlinear_probe(a.alpha_law, a.nl_probe, a.nl_element)
        g = min(r["grad_s"])
        n_grad = a.nl_chains * (a.nl_warmup + a.nl_samples) * a.nl_leapfrog
        r["extrapolation"] = {
            "assumes": f"{a.nl_chains} chains x ({a.nl_warmup}+{a.nl_samples}) draws x {a.nl_leapfrog} leapfrog steps "
                       "(the closed form's mean) x the 1-chain gradient time (vectorized chains cost at least that; "
                       "on 2 CPU cores, up to num_chains times more); MAP and report not included",
            "n_gradients": n_grad, "nuts_s_lower": n_grad / a.nl_chains * g, "nuts_s_upper": n_grad * g}
        print(json.dumps(r, indent=1))
        if a.json:
            Path(a.json).parent.mkdir(parents=True, exist_ok=True)
            Path(a.json).write_text(json.dumps(r, indent=2))
        return
    out = a.calibration_out or tempfile.mkdtemp(prefix="bench_calib_")
    rows = []
    # the closed form with each chain method, side by side: what the CLI does (parallel) and one device (vectorized;
    # not in --tiny: its vmapped chains are another ~30 s of tracing for the same code path here)
    methods = ("parallel",) if a.tiny else ("parallel", "vectorized")
    for method in () if a.skip_closed else methods:
        t = time.perf_counter()
        r = run_calibration(None, model="closed", out_dir=f"{out}/closed_{method}", alpha_law=a.alpha_law,
                            verbose=False, chain_method=method, **closed_kw)
        wall = time.perf_counter() - t
        rows.append(_row(f"closed {a.alpha_law}, {method} chains", r, wall, pairs))
        print(f"closed {a.alpha_law} ({method} chains): total {wall:.1f} s (" + ", ".join(f"{k} {v:.1f}" for k, v in r.timings.items())
              + f"); mean leapfrog steps {rows[-1]['mean_leapfrog_steps']:.1f}; {r.diagnostics.text()}; "
              + _throughput_text(rows[-1]["throughput"]), flush=True)
    if a.nonlinear:
        nl_kw = {}
        if a.nl_forward_mode:
            import diffrax

            nl_kw = {"forward_mode_differentiation": True}
            if a.nl_element == "ode":
                from stzjax.orbit import SolverConfig

                nl_kw["solver"] = SolverConfig(adjoint=diffrax.ForwardMode())
        t = time.perf_counter()
        r = run_calibration(None, model="nonlinear", out_dir=f"{out}/nonlinear", alpha_law=a.alpha_law,
                            num_warmup=a.nl_warmup, num_samples=a.nl_samples, num_chains=a.nl_chains,
                            **{"n_restarts": 8, **tiny_kw}, verbose=False, element=a.nl_element, **nl_kw)
        wall = time.perf_counter() - t
        rows.append(_row(f"nonlinear ({a.nl_element}) {a.alpha_law}, {r.nuts.chain_method} chains", r, wall, pairs))
        print(f"nonlinear ({a.nl_element} element) {a.alpha_law} ({a.nl_chains} x {a.nl_warmup}+{a.nl_samples}): total {wall:.1f} s ("
              + ", ".join(f"{k} {v:.1f}" for k, v in r.timings.items()) + f"); {r.diagnostics.text()}; "
              + _throughput_text(rows[-1]["throughput"]), flush=True)
    probes = []
    if a.nonlinear and not (a.quick or a.tiny):
        # one log-density gradient of the nonlinear model: the table against direct element solves
        for element in ("table", "ode"):
            probes.append(nonlinear_probe(a.alpha_law, "reverse", element))
            print(f"probe ({element} element): one gradient {min(probes[-1]['grad_s']):.4g} s", flush=True)
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    from _common import machine

    doc = {"mode": "tiny" if a.tiny else "quick" if a.quick else "full", "machine": machine(), "runs": rows,
           "probes": probes}
    Path(a.json).write_text(json.dumps(doc, indent=2))
    print(f"written: {a.json}")


if __name__ == "__main__":
    main()
