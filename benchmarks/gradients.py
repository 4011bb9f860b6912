"""Cost of gradients through the periodic steady state of the driven STZ element (nonlinear, stress-driven S).

    .venv/bin/python benchmarks/gradients.py [--quick | --tiny] [--out benchmarks/results]

The Jacobian of (modulus ratio, m_hat) w.r.t. 6 parameters (chi0, chi1_S, chi1_P, log10 p0, log alpha, epsM)
per point (alpha/w = 0.05, 3, 300 x f = 1e-5, 1e-4; --quick: alpha/w = 3, f = 1e-4; problem: see _common.py):
shooting + reverse mode (implicit-function theorem), shooting + forward mode (diffrax.ForwardMode), transient +
reverse (through the solver), transient + forward (--quick: the two shooting variants only; --tiny: shooting +
reverse only, one repeat), and central finite differences (12 forward solves); cost per gradient (median after a
warm-up; first call separately) and its ratio to one forward solve, and each Jacobian's largest relative
difference to shooting + reverse.

Output in --out: gradients.json.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _common  # noqa: F401  (first: imports stzjax before diffrax, see _common)
import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from _common import P_REF, PARAMS, PARAMS_ARR, REGIMES, condition, document, mode_settings, regime_of, timed, write
from _common import main as cli
from stzjax import solve

THETA_NAMES = ("chi0", "chi1_S", "chi1_P", "log10_p0", "log_alpha", "epsM")
THETA0 = jnp.array([PARAMS.chi0, PARAMS.chi1_S, PARAMS.chi1_P, PARAMS.log10_p0, 0.0, PARAMS.epsM])
FD_STEP = np.array([1e-5, 1e-5, 1e-5, 1e-4, 1e-4, 1e3])


def cases_for(mode):
    """(points (alpha/w, f), repeats, variants)."""
    fs, _, reps, _ = mode_settings(mode)
    if mode == "tiny":  # each variant is its own compile: the cheapest one, the reference of the agreement column
        return [(3.0, 1e-4)], reps, ("shooting, reverse (implicit function)",)
    if mode == "quick":
        return ([(3.0, 1e-4)], max(3, reps - 2),
                ("shooting, reverse (implicit function)", "shooting, forward (ForwardMode)"))
    return ([(r, f) for r in REGIMES for f in fs], max(3, reps - 2),
            ("shooting, reverse (implicit function)", "shooting, forward (ForwardMode)",
             "transient, reverse (through the solver)", "transient, forward (ForwardMode)"))


# ============================================================================ 3. gradients
def observables(theta, c, f, method, regime, adjoint=None):
    params = eqx.tree_at(lambda q: (q.chi0, q.chi1_S, q.chi1_P, q.log10_p0, q.epsM), PARAMS_ARR,
                         (theta[0], theta[1], theta[2], theta[3], theta[5]))
    c = eqx.tree_at(lambda cc: cc.alpha, c, jnp.exp(jnp.log(c.alpha) + theta[4]))
    ss = solve.steady_state(params, c, f, kind="nonlinear", method=method, solver=solve.default_solver(regime),
                            adjoint=adjoint)
    return jnp.stack([ss.modulus_ratio, ss.m_hat, ss.result.astype(float)])


def gradient_study(cases, reps, variants):
    points = []
    cache = {}
    for ratio, f in cases:
        regime = regime_of(ratio, f)
        c = condition(ratio)
        fa = jnp.asarray(f)
        key = regime
        if key not in cache:
            methods = ("shooting", "transient") if any(v.startswith("transient") for v in variants) else ("shooting",)
            fwd = {m: jax.jit(lambda th, c, f, m=m: observables(th, c, f, m, regime)) for m in methods}
            grads = {
                "shooting, reverse (implicit function)":
                    jax.jit(jax.jacrev(lambda th, c, f: observables(th, c, f, "shooting", regime)[:2])),
                "shooting, forward (ForwardMode)":
                    jax.jit(jax.jacfwd(lambda th, c, f: observables(th, c, f, "shooting", regime,
                                                                    dfx.ForwardMode())[:2])),
                "transient, reverse (through the solver)":
                    jax.jit(jax.jacrev(lambda th, c, f: observables(th, c, f, "transient", regime)[:2])),
                "transient, forward (ForwardMode)":
                    jax.jit(jax.jacfwd(lambda th, c, f: observables(th, c, f, "transient", regime,
                                                                    dfx.ForwardMode())[:2])),
            }
            cache[key] = (fwd, {k: v for k, v in grads.items() if k in variants})
        fwd, grads = cache[key]
        base = {}
        for m, fn in fwd.items():
            out, first, t = timed(lambda: fn(THETA0, c, fa), reps)
            assert int(out[2]) == 0, (ratio, f, m, out)
            base[m] = t
            points.append(dict(section="gradient", variant=f"{m}, forward solve only", alpha_over_w=ratio, f=f,
                               time_s=t, first_call_s=first, ratio_to_forward=1.0, regime=regime))
        jac_ref = None
        for name, fn in grads.items():
            jac, first, t = timed(lambda: fn(THETA0, c, fa), reps)
            jac = np.asarray(jac)
            if jac_ref is None:
                jac_ref = jac
            m = "shooting" if name.startswith("shooting") else "transient"
            scale = np.maximum(np.abs(jac_ref), 1e-300)
            points.append(dict(section="gradient", variant=name, alpha_over_w=ratio, f=f, time_s=t,
                               first_call_s=first, ratio_to_forward=t / base[m], regime=regime,
                               finite=bool(np.all(np.isfinite(jac))),
                               max_rel_diff_vs_shooting_reverse=float(np.max(np.abs(jac - jac_ref) / scale))))
        # central differences: 12 forward shooting solves (no compile beyond the forward function)
        def fd():
            cols = []
            for i in range(len(THETA0)):
                e = jnp.zeros(len(THETA0)).at[i].set(FD_STEP[i])
                hi, lo = fwd["shooting"](THETA0 + e, c, fa), fwd["shooting"](THETA0 - e, c, fa)
                cols.append((np.asarray(hi[:2]) - np.asarray(lo[:2])) / (2 * FD_STEP[i]))
            return np.stack(cols, axis=1)
        jac_fd, _, t = timed(fd, max(1, reps // 2))
        scale = np.maximum(np.abs(jac_ref), 1e-300)
        points.append(dict(section="gradient", variant="central differences (12 shooting solves)", alpha_over_w=ratio,
                           f=f, time_s=t, first_call_s=None, ratio_to_forward=t / base["shooting"], regime=regime,
                           finite=True, max_rel_diff_vs_shooting_reverse=float(np.max(np.abs(jac_fd - jac_ref) / scale))))
    return points


# ============================================================================ main
def run(mode, out):
    """The study; writes gradients.json into out and returns the document."""
    t0 = time.perf_counter()
    gpts = gradient_study(*cases_for(mode))
    t_grad = time.perf_counter() - t0
    print(f"\ngradients (Jacobian of [mu/mu0, m_hat] w.r.t. 6 parameters), {t_grad:.1f} s:")
    for p in gpts:
        extra = (f"  max rel diff vs shooting-reverse {p['max_rel_diff_vs_shooting_reverse']:.1e}"
                 if "max_rel_diff_vs_shooting_reverse" in p else "")
        print(f"  a/w {p['alpha_over_w']:>6g} f {p['f']:.0e} {p['variant']:<44} {p['time_s'] * 1e3:9.3f} ms"
              f"  x{p['ratio_to_forward']:6.2f} of forward{extra}")
    doc = document(mode, time.perf_counter() - t0, dict(gradients=t_grad), p_Pa=P_REF, gradients=gpts)
    return write(out, "gradients.json", doc)


def main(argv=None):
    cli(__doc__, argv, "gradients", "one point (alpha/w = 3, f = 1e-4), shooting only, fewer repeats (~1 min)", run,
        tiny_help="one point, shooting + reverse only, one repeat (a smoke run: seconds)")


if __name__ == "__main__":
    main()
