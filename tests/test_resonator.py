"""Single-mode resonator with the STZ element as its spring (Fig. 1(b))."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import stzjax
from stzjax import resonator as R
from stzjax.results import Result

P = stzjax.STZParams()
COND = stzjax.reconstructed_condition("S", 0.141e6)
FS = jnp.array([1e-6, 1e-5, 3e-5])  # rising drive
N_W = 24


def _curves(model):
    ws = R.sweep_omegas(P, COND, N_W, 0.85, 1.05)
    return jax.jit(jax.vmap(lambda f: R.resonance_curve(P, COND, f, ws, kind=model)))(FS), ws


@pytest.mark.long  # compiles the resonator's sweep (~30 s cold); the closed-form resonance is make test's
def test_linear_resonator_matches_analytic_amplitude():
    res, ws = _curves("linear")
    assert np.all(np.asarray(res.result) == Result.OK)
    an = jax.vmap(lambda f: R.linear_amplitude(P, COND, f, ws))(FS)
    # achieved 9.0e-13; tol 5e-12 (6x; was 1e-6)
    assert np.all(np.abs(np.asarray(res.amplitude) / np.asarray(an) - 1) < 5e-12)
    # the drive mapping: at its resonance the linear resonator's strain amplitude is f
    w_r = jax.vmap(lambda f: R.resonance_omega(P, COND, f))(FS)
    strain = jax.vmap(lambda f, w: R.linear_amplitude(P, COND, f, w))(FS, w_r) * R.wavenumber(COND)
    # achieved 2.2e-16 (closed form); tol 1e-13 (floor; was 1e-10)
    assert np.all(np.abs(np.asarray(strain) / np.asarray(FS) - 1) < 1e-13)
    # and it is the maximum of the analytic curve (an inequality; 1e-12 allows rounding where the grid hits the peak;
    # achieved: the grid's maxima are 4.8e-7 .. 2.8e-5 below it)
    dense = jnp.linspace(0.9, 1.0, 2001) * R.wavenumber(COND) * COND.v0
    assert np.all(np.asarray(jax.vmap(lambda f: R.linear_amplitude(P, COND, f, dense).max())(FS))
                  <= np.asarray(strain / R.wavenumber(COND)) * (1 + 1e-12))


@pytest.mark.long  # nonlinear resonator sweeps at rising drive: make examples (CI runs both)
def test_nonlinear_resonance_sweep_rising_drive():
    res, ws = _curves("nonlinear")
    assert np.all(np.asarray(res.result) == Result.OK)
    amp = np.asarray(res.strain_amplitude)
    assert np.all(np.isfinite(amp)) and np.all(amp > 0)
    # weak drive: the nonlinear element is the linear one
    an = np.asarray(R.linear_amplitude(P, COND, FS[0], ws)) * float(R.wavenumber(COND))
    # the O(x_hat^2) nonlinearity (x_hat^2 ~ 6e-4 at f = 1e-6), not an error: achieved 5.2e-5; bound 2e-4 (3.8x; was
    # 1e-3)
    assert np.max(np.abs(amp[0] / an - 1)) < 2e-4
    # the resonance softens (peak moves down in frequency) as the drive rises
    peaks = np.asarray(ws)[np.argmax(amp, axis=1)]
    assert peaks[0] >= peaks[1] >= peaks[2] and peaks[2] < peaks[0]
    # phase lag pi/2 at the linear resonance, in (0, pi) everywhere
    assert np.all((np.asarray(res.phase) > 0) & (np.asarray(res.phase) < np.pi))


@pytest.mark.long  # compiles the resonator's long transient (~15 s cold): `make examples` (CI)
def test_resonator_shooting_agrees_with_transient():
    w = R.resonance_omega(P, COND, 1e-5)
    sh = R.resonator_steady_state(P, COND, jnp.asarray(1e-5), w)
    tr = R.resonator_steady_state(P, COND, jnp.asarray(1e-5), w, method="transient")
    assert int(sh.result) == Result.OK and int(tr.result) == Result.OK
    # achieved 4.5e-12 (the long transient's accumulated error); tol 5e-11 (11x; was 1e-8)
    assert abs(float(sh.amplitude) / float(tr.amplitude) - 1) < 5e-11
    # the lightly damped mode: shooting is the only sane path (achieved 600x the right-hand-side evaluations)
    assert int(tr.n_rhs) > 100 * int(sh.n_rhs)
