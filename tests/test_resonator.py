"""Single-mode resonator with the STZ element as its spring (Fig. 1(b))."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

import stzjax
from stzjax import resonator as R
from stzjax.results import Result

P = stzjax.STZParams()
COND = stzjax.reconstructed_condition("S", 0.141e6)
FS = jnp.array([1e-6, 1e-5, 3e-5])  # rising drive
N_W = 24


def _curves(model):
    ws = R.sweep_omegas(P, COND, N_W, 0.85, 1.05)
    return jax.jit(jax.vmap(lambda f: R.resonance_curve(P, COND, f, ws, model=model)))(FS), ws


def test_linear_resonator_matches_analytic_amplitude():
    res, ws = _curves("linear")
    assert np.all(np.asarray(res.result) == Result.OK)
    an = jax.vmap(lambda f: R.linear_amplitude(P, COND, f, ws))(FS)
    assert np.all(np.abs(np.asarray(res.amplitude) / np.asarray(an) - 1) < 1e-6)
    # the drive mapping: at its resonance the linear resonator's strain amplitude is f
    w_r = jax.vmap(lambda f: R.resonance_omega(P, COND, f))(FS)
    strain = jax.vmap(lambda f, w: R.linear_amplitude(P, COND, f, w))(FS, w_r) * R.wavenumber(COND)
    assert np.all(np.abs(np.asarray(strain) / np.asarray(FS) - 1) < 1e-10)
    # and it is the maximum of the analytic curve
    dense = jnp.linspace(0.9, 1.0, 2001) * R.wavenumber(COND) * COND.v0
    assert np.all(np.asarray(jax.vmap(lambda f: R.linear_amplitude(P, COND, f, dense).max())(FS))
                  <= np.asarray(strain / R.wavenumber(COND)) * (1 + 1e-12))


def test_nonlinear_resonance_sweep_rising_drive():
    res, ws = _curves("nonlinear")
    assert np.all(np.asarray(res.result) == Result.OK)
    amp = np.asarray(res.strain_amplitude)
    assert np.all(np.isfinite(amp)) and np.all(amp > 0)
    # weak drive: the nonlinear element is the linear one
    an = np.asarray(R.linear_amplitude(P, COND, FS[0], ws)) * float(R.wavenumber(COND))
    assert np.max(np.abs(amp[0] / an - 1)) < 1e-3
    # the resonance softens (peak moves down in frequency) as the drive rises
    peaks = np.asarray(ws)[np.argmax(amp, axis=1)]
    assert peaks[0] >= peaks[1] >= peaks[2] and peaks[2] < peaks[0]
    # phase lag pi/2 at the linear resonance, in (0, pi) everywhere
    assert np.all((np.asarray(res.phase) > 0) & (np.asarray(res.phase) < np.pi))


def test_resonator_shooting_agrees_with_transient():
    w = R.resonance_omega(P, COND, 1e-5)
    sh = R.resonator_steady_state(P, COND, jnp.asarray(1e-5), w)
    tr = R.resonator_steady_state(P, COND, jnp.asarray(1e-5), w, method="transient")
    assert int(sh.result) == Result.OK and int(tr.result) == Result.OK
    assert abs(float(sh.amplitude) / float(tr.amplitude) - 1) < 1e-8
    assert int(tr.n_rhs) > 100 * int(sh.n_rhs)  # the lightly damped mode: shooting is the only sane path
