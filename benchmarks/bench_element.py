"""Benchmark of the nonlinear driven element: periodic steady state (shooting) vs plain long
transient vs scipy Radau, forward and gradient, side by side in one run.

    .venv/bin/python benchmarks/bench_element.py [--batch 64] [--scipy-points 3] [--solvers] [--tiny]

Times are per solve. JAX numbers are a vmapped batch (amortized: one jit call over `--batch`
paper-default S-wave conditions, p in 0.071..2.263 MPa, f in 1e-6..1e-4), best of 3 after compile;
scipy Radau (rtol 1e-10, analytic Jacobian, plain transient like the JAX reference) is timed per
point on the first --scipy-points conditions of the same batch. "Matched accuracy": all paths at
rtol 1e-10; the agreement columns show the observed differences. RHS counts: diffrax n_rhs is nominal
(steps x stages), scipy's is nfev. --tiny (a smoke run, CI): --batch 2 --scipy-points 1, one timing repeat,
through the persistent compilation cache (its numbers are not measurements).
"""

from __future__ import annotations

import argparse
import math
import time

import stzjax

stzjax.configure()  # float64, and equinox's NaN error mode before diffrax is imported (stzjax.runtime)
import diffrax as dfx
import jax
import jax.numpy as jnp
import numpy as np
from scipy.integrate import solve_ivp

from stzjax.solve import steady_state

P = stzjax.STZParams()


def batch_conditions(n):
    ps = np.array(stzjax.params.RECON_PRESSURES_MPA) * 1e6
    p = np.resize(ps, n)
    f = np.logspace(-6, -4, n)
    return stzjax.reconstructed_condition("S", jnp.asarray(p)), jnp.asarray(f)


REPS = 3  # timing repeats after the compile (--tiny: 1)


def best_time(fn, *args, reps=None):
    reps = REPS if reps is None else reps
    out = fn(*args)
    jax.block_until_ready(out)
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        out = fn(*args)
        jax.block_until_ready(out)
        ts.append(time.perf_counter() - t)
    return out, min(ts)


def radau(p, f, alpha, omega, mod0, wave="S"):
    """Independent numpy reference (stress-driven nonlinear element), plain transient + one period."""
    eps0, epsZ, chi0 = 1.5, 0.5, 0.065
    chi1, c_f, c_k = (0.02, 1.0, 2.0) if wave == "S" else (0.013, math.sqrt(3), math.sqrt(3))
    chi = chi0 + chi1 * math.tanh((2.2e31 / p) ** (1 / 6) * f / c_f)
    Om, s0, s_hat = eps0 / (epsZ * p), 0.5 * p, mod0 * f
    kg = c_k * alpha * eps0 * math.exp(-1.0 / chi) / f

    def full(t, y):
        s = s_hat * np.sin(omega * t)
        x = Om * s / chi
        h = np.sinh(x) - y[0] * np.cosh(x)
        return [alpha * h * (1 - y[0] * s / s0), kg * h * np.cos(omega * t)]

    def jac(t, y):
        s = s_hat * np.sin(omega * t)
        x = Om * s / chi
        dm = alpha * (-np.cosh(x) * (1 - y[0] * s / s0) - (np.sinh(x) - y[0] * np.cosh(x)) * s / s0)
        return np.array([[dm, 0.0], [-kg * np.cosh(x) * np.cos(omega * t), 0.0]])

    T = 2 * math.pi / omega
    n = max(4, math.ceil(30.0 / (2 * math.pi * alpha / omega)))
    t0 = time.perf_counter()
    a = solve_ivp(full, (0, n * T), [0.0, 0.0], method="Radau", rtol=1e-10, atol=1e-14, jac=jac)
    b = solve_ivp(full, (n * T, (n + 1) * T), [a.y[0, -1], 0.0], method="Radau", rtol=1e-10, atol=1e-14, jac=jac)
    dt = time.perf_counter() - t0
    return 1.0 / (1.0 + b.y[1, -1] / math.pi), dt, a.nfev + b.nfev


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--scipy-points", type=int, default=3)
    ap.add_argument("--solvers", action="store_true", help="also compare Tsit5 / Dopri8 / Kvaerno5")
    ap.add_argument("--tiny", action="store_true", help="--batch 2 --scipy-points 1, one repeat: a smoke run (CI)")
    a = ap.parse_args()
    if a.tiny:
        global REPS
        a.batch, a.scipy_points, REPS = 2, 1, 1
        from stzjax.cache import enable_compilation_cache

        enable_compilation_cache()  # a smoke run's time is its compiles
    cond, f = batch_conditions(a.batch)
    B = a.batch
    print(f"device: {jax.devices()[0]}, batch {B} (S wave, p 0.071-2.263 MPa, f 1e-6-1e-4, paper alpha(p))")

    rows = {}
    for method in ("shooting", "transient"):
        fwd = jax.jit(jax.vmap(lambda c, ff, m=method: steady_state(P, c, ff, method=m)))
        grad = jax.jit(jax.vmap(jax.grad(lambda pp, c, ff, m=method: steady_state(pp, c, ff, method=m).modulus_ratio),
                                in_axes=(None, 0, 0)))
        ss, t_f = best_time(fwd, cond, f)
        g, t_g = best_time(grad, P, cond, f)
        assert int(np.max(ss.result)) == 0, stzjax.solve.check_result(ss)
        assert all(np.all(np.isfinite(x)) for x in jax.tree.leaves(g))
        rows[method] = dict(ss=ss, fwd=t_f / B, grad=t_g / B, rhs=float(np.mean(ss.n_rhs)))
    sh, tr = rows["shooting"], rows["transient"]
    agree = float(np.max(np.abs(sh["ss"].modulus_ratio / tr["ss"].modulus_ratio - 1)))
    agree_m = float(np.max(np.abs(sh["ss"].m_hat / tr["ss"].m_hat - 1)))

    n_sp = min(a.scipy_points, B)
    sp = [radau(float(cond.p[i]), float(f[i]), float(cond.alpha[i]), float(cond.omega[i]), float(cond.modulus0[i]))
          for i in range(n_sp)]
    t_sp = float(np.mean([s[1] for s in sp]))
    nfev_sp = float(np.mean([s[2] for s in sp]))
    err_sp = max(abs(sp[i][0] / float(sh["ss"].modulus_ratio[i]) - 1) for i in range(n_sp))
    # gradient with scipy: central differences over the 4 calibrated parameters = 8 solves
    t_sp_grad = 8 * t_sp

    print(f"\n{'path':<22}{'forward ms/solve':>18}{'grad ms/solve':>16}{'grad/fwd':>10}{'mean RHS evals':>16}")
    for name, r in (("steady state (shoot)", sh), ("transient", tr)):
        print(f"{name:<22}{r['fwd'] * 1e3:>18.3f}{r['grad'] * 1e3:>16.3f}{r['grad'] / r['fwd']:>10.2f}{r['rhs']:>16.0f}")
    print(f"{'scipy Radau':<22}{t_sp * 1e3:>18.1f}{t_sp_grad * 1e3:>16.1f}{8.0:>10.2f}{nfev_sp:>16.0f}"
          f"   (grad = 8 central-difference solves; {n_sp} points)")
    print("\nratios")
    print(f"  transient / steady state, forward time : {tr['fwd'] / sh['fwd']:8.2f}x")
    print(f"  transient / steady state, RHS evals    : {tr['rhs'] / sh['rhs']:8.2f}x  (target >= 5x)")
    print(f"  scipy Radau / steady state, forward    : {t_sp / sh['fwd']:8.0f}x  (target >= 1000x)")
    print(f"  scipy Radau / steady state, gradient   : {t_sp_grad / sh['grad']:8.0f}x")
    print(f"  steady-state gradient / forward        : {sh['grad'] / sh['fwd']:8.2f}x  (target <= 3x)")
    print(f"  steady-state forward                   : {sh['fwd'] * 1e3:8.3f} ms/solve, batch-amortized (target <= 1 ms)")
    print("agreement")
    print(f"  steady state vs transient: modulus ratio {agree:.1e}, m_hat {agree_m:.1e}")
    print(f"  steady state vs scipy Radau: modulus ratio {err_sp:.1e}")

    # single-call latency (no batch)
    one = jax.jit(lambda c, ff: steady_state(P, c, ff))
    c0 = jax.tree.map(lambda x: x[1], cond)
    _, t1 = best_time(one, c0, f[1])
    print(f"  single (unbatched) steady-state call: {t1 * 1e3:.3f} ms")

    if a.solvers:
        print("\nsolvers (steady state, same batch, rtol 1e-10):")
        for solver in (dfx.Tsit5(), dfx.Dopri8(), dfx.Kvaerno5()):
            fn = jax.jit(jax.vmap(lambda c, ff, s=solver: steady_state(P, c, ff, solver=s)))
            ss, t = best_time(fn, cond, f, reps=1)
            print(f"  {type(solver).__name__:<10} {t / B * 1e3:9.3f} ms/solve  mean steps {float(np.mean(ss.n_steps)):7.0f}"
                  f"  max|ratio - Dopri8 path| {float(np.max(np.abs(ss.modulus_ratio / sh['ss'].modulus_ratio - 1))):.1e}"
                  f"  result max {int(np.max(ss.result))}")


if __name__ == "__main__":
    main()
