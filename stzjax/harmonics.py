"""First-harmonic observables and extremum location from one steady drive period.

The element integrates Qc = int_0^1 (dg/dtau) cos(2 pi tau) dtau and Qs = int_0^1 (dg/dtau) sin(2 pi tau)
dtau over the last period (g = gpl / f). For a periodic g these are exactly the first-harmonic
coefficients of g: 2 int g sin = Qc / pi and 2 int g cos = -Qs / pi.

Stress drive (s = s_hat sin wt): gamma / f = (1 + Qc/pi) sin wt - (Qs/pi) cos wt + ..., so
  modulus0 J' = 1 + Qc/pi, modulus0 J'' = Qs/pi  (J* = 1/mu*, e^{-i w t}: Im J* > 0 for loss),
  modulus_ratio = 1 / (modulus0 J')   (the paper's modulus, = closed_form.modulus_ratio when linear).
Strain drive (gamma = f sin wt): s / (modulus0 f) = (1 - Qc/pi) sin wt + (Qs/pi) cos wt + ..., so
  mu' / modulus0 = 1 - Qc/pi, mu'' / modulus0 = Qs/pi, modulus_ratio = |mu*|^2 / (modulus0 mu').
Dissipation per cycle, both drives: oint s dgamma = modulus0 f^2 Qs (J/m^3).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

PI = math.pi


def moduli_from_projections(qc, qs, drive: str):
    """(modulus_ratio, storage, loss, tan_delta), storage and loss in units of modulus0."""
    if drive == "stress":
        jp = 1.0 + qc / PI
        jpp = qs / PI
        d = jp**2 + jpp**2
        return 1.0 / jp, jp / d, jpp / d, jpp / jp
    storage = 1.0 - qc / PI
    loss = qs / PI
    return (storage**2 + loss**2) / storage, storage, loss, loss / storage


def dissipation_per_cycle(modulus0, f, qs):
    """oint s dgamma over one period, J/m^3 (= pi s_hat^2 J'' for stress drive, pi gamma_hat^2 mu'')."""
    return modulus0 * jnp.asarray(f) ** 2 * qs


def _hermite_stationary(h, y0, y1, d0, d1):
    """Zero of p'(s), s in [0, 1], of the cubic Hermite interpolant on one interval of length h
    (values y0, y1, derivatives d0, d1); a few Newton steps from the secant guess of d."""
    a2 = 6.0 * y0 + 3.0 * h * d0 - 6.0 * y1 + 3.0 * h * d1
    a1 = -6.0 * y0 - 4.0 * h * d0 + 6.0 * y1 - 2.0 * h * d1
    a0 = h * d0
    den = d0 - d1
    s = jnp.clip(jnp.where(den != 0, d0 / jnp.where(den != 0, den, 1.0), 0.5), 0.0, 1.0)
    for _ in range(4):
        dp = a2 * s**2 + a1 * s + a0
        ddp = 2.0 * a2 * s + a1
        step = jnp.where(ddp != 0, dp / jnp.where(ddp != 0, ddp, 1.0), 0.0)
        s = jnp.clip(s - step, 0.0, 1.0)
    return s


def periodic_argmax(t, y, dy, period):
    """Time of the maximum of a smooth periodic signal sampled at uniform times t (one period,
    t[0] included, t[0] + period excluded) with values y and exact derivatives dy.

    The sample argmax brackets the maximum; the cubic Hermite interpolant on the bracketing interval
    locates it to O(h^4). Gradient-stopped: callers evaluate the signal at this time by integrating
    to it, and by the envelope theorem the value's gradient does not depend on the time's."""
    t, y, dy = (jax.lax.stop_gradient(jnp.asarray(v)) for v in (t, y, dy))
    n = y.shape[0]
    h = period / n
    j = jnp.argmax(y)
    # bracket [j, j+1] if still rising at j, else [j-1, j]
    left = jnp.where(dy[j] > 0, j, (j - 1) % n)
    right = (left + 1) % n
    s = _hermite_stationary(h, y[left], y[right], dy[left], dy[right])
    return jnp.mod(t[left] + s * h - t[0], period) + t[0]


def observable(index):
    """obs(t, y, args) -> scalar for `index`: a state component (int) or already a callable."""
    if callable(index):
        return index
    return lambda t, y, args: y[index]


def rate_along_flow(vf, obs, t, y, args):
    """d/dt obs(t, y(t)) on the trajectory of vf (exact: one jvp)."""
    return jax.jvp(lambda tt, yy: obs(tt, yy, args), (t, y), (jnp.ones_like(t), vf(t, y, args)))[1]


def vertex_value(vf, t, y, args, index, max_shift: float):
    """Extremum value of the observable `index` (a state component, or obs(t, y, args)) near time t,
    from the state y(t) on the trajectory: u - u'^2 / (2 u''), with u' its rate along the flow and u''
    the rate of that (jvp of the vector field). Removes the O(dt^2) value error and the O(dt) gradient
    error of evaluating the extremum at a slightly wrong time t (envelope theorem); |shift| is limited
    to max_shift."""
    obs = observable(index)
    f = vf(t, y, args)
    u = obs(t, y, args)
    d1, d2 = jax.jvp(lambda tt, yy: rate_along_flow(vf, obs, tt, yy, args), (t, y), (jnp.ones_like(t), f))
    ok = jnp.abs(d2) > 0
    shift = jnp.clip(-d1 / jnp.where(ok, d2, 1.0), -max_shift, max_shift)
    return u + jnp.where(ok, d1 * shift + 0.5 * d2 * shift**2, 0.0)


__all__ = [
    "dissipation_per_cycle", "moduli_from_projections",
]
