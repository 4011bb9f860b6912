"""Compactivity dynamics chi(t) (stzjax.chi_dynamics, MODEL.md section 8): the law's stationary value is the paper's
chi(f), the cycle-averaged solution converges to the fully resolved one at the rate first-order averaging promises,
drive steps are never stepped over, drive off holds chi, a failed solve is a result code, the scene renders.

Kept small (the default suite's time budget): one reconstruction condition, two-level drives, the resolved
reference at rtol 1e-8 over at most 1200 drive periods."""

import jax.numpy as jnp
import numpy as np
import pytest

from stzjax import chi_dynamics as cd
from stzjax import closed_form as cf
from stzjax.params import STZParams, reconstructed_condition
from stzjax.results import Result, SolveError

PARAMS = STZParams()
COND = reconstructed_condition("S", 0.141e6)
PERIOD = 2 * np.pi / float(COND.omega)  # s, ~0.21 ms
F_REF = 1e-5


def _fast_law(ratio, **kw):
    """A law whose tau_chi is PERIOD / ratio (ratio = drive period / chi time scale)."""
    return cd.ChiLaw(log10_tau_chi=float(np.log10(PERIOD / ratio)), f_ref=F_REF, **kw)


def test_stationary_value_is_closed_form_chi():
    """dchi/dt vanishes exactly at chi(f) of Eq. 10 and pushes chi toward it from both sides; a long steady drive
    ends at chi(f), and the observables there are the paper's closed form."""
    law = cd.ChiLaw()
    for cond in (COND, reconstructed_condition("P", 0.566e6)):
        for f in (1e-6, 1e-5, 3e-5):
            chi_ss = cf.chi(PARAMS, cond, f)
            power = cd.plastic_power(PARAMS, cond, chi_ss, f)
            assert float(cd.chi_rate(PARAMS, cond, law, chi_ss, f, power)) == 0.0  # 1 - x/x is exactly 0
            for d, sign in ((-1e-3, 1.0), (1e-3, -1.0)):
                chi = chi_ss + d
                rate = cd.chi_rate(PARAMS, cond, law, chi, f, cd.plastic_power(PARAMS, cond, chi, f))
                assert sign * float(rate) > 0
    f = 2e-5
    tau = float(cd.relaxation_time(PARAMS, COND, law, f))
    hist = cd.averaged_history(PARAMS, COND, cd.staircase([f], 1.0), np.array([0.0, 60.0 * tau]), law)
    cd.check_history(hist)
    # chi relaxes from chi0 over e^-60 of the way: what is left is the solver's tolerance (achieved 2.3e-13 rel.; tol 1e-11, 40x: the relaxed
    # state after e^-60 is the adaptive solver's rtol-level residual, which other CPUs may round differently)
    assert float(hist.chi[-1]) == pytest.approx(float(cf.chi(PARAMS, COND, f)), rel=1e-11)
    # achieved 6.4e-12 (dV/V is a difference of O(1e-6) numbers and follows chi's residual); tol 1e-9
    assert float(hist.dV_rel[-1]) == pytest.approx(float(cf.compaction(PARAMS, COND, f)), rel=1e-9)
    # achieved (they follow chi's residual, 2.3e-13 relative): modulus ratio 2.1e-13, softening 3.4e-12 (a small
    # difference, ~0.06), m_hat 2.3e-13; tols 1e-12 (5x), 2e-11 (6x; was 1e-9), 1e-12 (4x; was 1e-11)
    assert float(hist.modulus_ratio[-1]) == pytest.approx(float(cf.modulus_ratio(PARAMS, COND, f)), rel=1e-12)
    assert float(hist.softening[-1]) == pytest.approx(float(cf.softening(PARAMS, COND, f)), rel=2e-11)
    assert float(hist.m_hat[-1]) == pytest.approx(float(cf.m_hat_linear(PARAMS, COND, f)), rel=1e-12)
    # the start is the pack at rest (chi0), already driven (m_hat at f): the jump of dV/V at a step is m_hat's alone
    chi0 = cf.chi(PARAMS, COND, 0.0)
    assert float(hist.chi[0]) == float(chi0)
    jump = cd.volume_change(PARAMS, COND, chi0, cd.m_hat_at(PARAMS, COND, chi0, f))
    # achieved 6.8e-16 (closed form at the start, no solve); tol 1e-13 (floor; was 1e-12)
    assert float(hist.dV_rel[0]) == pytest.approx(float(jump), rel=1e-13) and float(jump) < 0


@pytest.mark.long  # linear element solves at 16 nodes: make examples (CI runs both)
def test_plastic_power_is_the_elements_energy_loss():
    """The closed-form P(chi, f) = <s dgpl/dt> equals w / (2 pi) times the linear element's loop area at every
    drive level and chi node (element_factors with the linear element: every factor 1)."""
    drive = cd.staircase([0.0, 2e-6, 1e-5, 3e-5], 10.0)
    fac = cd.element_factors(PARAMS, COND, drive, "linear", n_nodes=4)
    assert int(fac.result) == Result.OK
    for k in range(4):
        for chi in np.linspace(float(fac.chi_lo), float(fac.chi_hi), 3):
            # measured max |factor - 1| = 4e-12 (the element's rtol 1e-10); an error in P's formula is O(1)
            np.testing.assert_allclose(np.asarray(cd.factors_at(fac, k, chi)), 1.0, rtol=0, atol=1e-9)


def _averaging_error(ratio):
    """max over strobe times of |dV/V(resolved) - dV/V(averaged)| / |compaction change|, staircase f_ref, 2 f_ref
    each held 2 tau_chi, from rest."""
    law = _fast_law(ratio)
    tau = PERIOD / ratio
    drive = cd.staircase([F_REF, 2 * F_REF], 2 * tau)
    n_periods = round(4 / ratio)
    t = PERIOD * np.round(np.linspace(0, n_periods, 101))  # strobe: whole drive periods
    res = cd.resolved_history(PARAMS, COND, drive, t, law, rtol=1e-8, atol=1e-10)
    avg = cd.averaged_history(PARAMS, COND, drive, t, law)
    assert int(res.result) == Result.OK and int(avg.result) == Result.OK
    dv = [cd.volume_change(PARAMS, COND, c, cd.m_hat_at(PARAMS, COND, c, res.f_hat)) for c in (res.chi, avg.chi)]
    change = abs(float(dv[1][-1] - dv[1][0]))
    return float(jnp.max(jnp.abs(dv[0] - dv[1]))) / change


@pytest.mark.long  # resolved reference runs at three time-scale ratios: make examples (CI runs both)
def test_averaging_error_falls_with_time_scale_ratio_and_is_negligible_at_the_shipped_rate():
    """First-order averaging: error = C ratio. Three ratios, tau_chi = 30, 100, 300 drive periods."""
    ratios = np.array([1 / 30, 1 / 100, 1 / 300])
    errs = np.array([_averaging_error(r) for r in ratios])
    assert np.all(np.diff(errs) < 0)
    slope = np.polyfit(np.log(ratios), np.log(errs), 1)[0]
    # expected 1 (first-order averaging); measured 0.997 (1/30 -> 1/100: 0.995, 1/100 -> 1/300: 0.999). A missing
    # factor (e.g. P off by 1 %) would leave an error floor and a slope well below 1; tolerance 0.05.
    assert slope == pytest.approx(1.0, abs=0.05)
    c = errs[-1] / ratios[-1]  # measured 0.19
    # The shipped rate on the shipped staircase: the fastest chi relaxation (top level, ~30 s) against one drive
    # period (0.2 ms) is a ratio of ~7e-6, so the error there is C * 7e-6 ~ 1.3e-6 of the compaction change
    # (extrapolated along the measured slope 1): below 1e-3 by a factor ~800.
    law, drive = cd.ChiLaw(), cd.fig1d_staircase()
    shipped = PERIOD / float(jnp.min(cd.relaxation_time(PARAMS, COND, law, drive.levels)))
    assert shipped < 1e-4
    assert c * shipped < 1e-3
    # and already resolved directly at 300 periods the error is below 1e-3 (measured 6.4e-4)
    assert errs[-1] < 1e-3


def test_drive_off_holds_chi_and_recovery_is_optional():
    f, t_off = 2e-5, 0.2
    law = _fast_law(1e-3)  # tau_chi = 0.2 s
    t = np.array([0.0, 0.1, t_off, 0.3, 1.0, 10.0, 100.0])
    hist = cd.averaged_history(PARAMS, COND, cd.drive_off(f, t_off), t, law)
    cd.check_history(hist)
    chi0 = float(cf.chi(PARAMS, COND, 0.0))
    after = np.asarray(hist.chi[2:])
    assert after[0] > chi0 + 1e-3  # the drive moved chi (measured +4.6e-3) ...
    # ... and with P = 0 it stays there: the right-hand side is exactly 0, what moves is the interpolation's rounding
    # (measured 1 ulp, 1.9e-16 relative; the drive's own rate would move it by 1e-2 per tau_chi)
    np.testing.assert_allclose(after, after[0], rtol=1e-15, atol=0)
    assert np.all(np.asarray(hist.f_hat[2:]) == 0.0) and np.all(np.asarray(hist.m_hat[2:]) == 0.0)
    # the pack stays compacted and soft after the drive (no recovery term in the paper's law): magnitudes, not
    # errors; achieved dV/V <= -5.8e-5 and softening <= -0.059, far beyond the thresholds
    assert np.all(np.asarray(hist.dV_rel[2:]) < -1e-6) and np.all(np.asarray(hist.softening[2:]) < -1e-3)
    # optional recovery: chi - chi0 decays as exp(-r (t - t_off)) once the drive is off
    r = 0.05
    rec = cd.averaged_history(PARAMS, COND, cd.drive_off(f, t_off), t, cd.ChiLaw(law.log10_tau_chi, law.f_ref, recovery_rate=r))
    cd.check_history(rec)
    chi_off = float(rec.chi[2])
    expect = chi0 + (chi_off - chi0) * np.exp(-r * (t[2:] - t_off))
    # measured 2.5e-8 relative (Kvaerno5 at rtol 1e-9, global error); a wrong rate would be off by O(1) in the exponent
    np.testing.assert_allclose(np.asarray(rec.chi[2:]), expect, rtol=1e-7)
    assert float(rec.chi[-1]) < chi_off - 1e-3  # it did recover (measured 99 % of the way back at t = 100 s)


def test_a_short_step_of_drive_is_not_stepped_over():
    """A 0.5 s pulse inside 1e4 s of no drive: without stepping to the jumps the solver would take one step over
    it (the right-hand side is 0 at every stage outside it) and chi would not move."""
    law = _fast_law(1e-3)
    f, t_on, width = 2e-5, 100.0, 0.5
    pulse = cd.make_drive([0.0, t_on, t_on + width], [0.0, f, 0.0])
    hist = cd.averaged_history(PARAMS, COND, pulse, np.array([0.0, 50.0, 200.0, 1e4]), law)
    alone = cd.averaged_history(PARAMS, COND, cd.staircase([f], 1.0), np.array([0.0, width]), law)
    cd.check_history(hist)
    chi0 = float(cf.chi(PARAMS, COND, 0.0))
    moved = float(alone.chi[-1]) - chi0
    assert moved > 1e-3  # the pulse moves chi by 5e-3 (measured)
    assert float(hist.chi[1]) == chi0
    # achieved 7.3e-12 absolute: the pulse integrated as if alone (same solver, tolerances, another step sequence);
    # tol 1e-10 (14x)
    assert float(hist.chi[2]) == pytest.approx(float(alone.chi[-1]), abs=1e-10)
    # no drive after the pulse: chi holds, to the rounding of the solver's interpolation at t = 200 s (1 ulp measured)
    assert float(hist.chi[3]) == pytest.approx(float(hist.chi[2]), rel=1e-14)


def test_failed_solve_is_a_result_code_not_a_nan():
    drive = cd.staircase([2e-6, 1e-5, 2e-5], 1e3)
    t = np.array([0.0, 1e3, 2e3, 3e3])
    hist = cd.averaged_history(PARAMS, COND, drive, t, max_steps=3)
    assert int(hist.result) == Result.MAX_STEPS
    for name in ("chi", "modulus_ratio", "softening", "m_hat", "dV_rel"):
        assert np.all(np.isfinite(np.asarray(getattr(hist, name)))), name
    with pytest.raises(SolveError, match="max_steps"):
        cd.check_history(hist)
    with pytest.raises(SolveError):
        cd.synthetic_series(PARAMS, COND, drive, t, model="closed", chi_init=float("nan"))
    with pytest.raises(ValueError, match="strictly increasing"):
        cd.make_drive([0.0, 0.0], [1e-6, 2e-6])
    with pytest.raises(ValueError, match="t_save"):
        cd.averaged_history(PARAMS, COND, drive, np.array([-1.0, 1.0]))


def test_synthetic_series_is_seeded_and_exact_without_noise():
    drive = cd.staircase([2e-6, 1e-5, 2e-5], 100.0)
    t = cd.save_times(drive, 300.0, n_per_step=16)
    clean = cd.synthetic_series(PARAMS, COND, drive, t)
    hist = cd.averaged_history(PARAMS, COND, drive, t)
    np.testing.assert_array_equal(clean["dV_rel"], np.asarray(hist.dV_rel))
    np.testing.assert_array_equal(clean["f_hat"], np.asarray(hist.f_hat))
    a = cd.synthetic_series(PARAMS, COND, drive, t, noise_sd=1e-7, seed=3)
    b = cd.synthetic_series(PARAMS, COND, drive, t, noise_sd=1e-7, seed=3)
    c = cd.synthetic_series(PARAMS, COND, drive, t, noise_sd=1e-7, seed=4)
    np.testing.assert_array_equal(a["dV_rel"], b["dV_rel"])
    assert not np.array_equal(a["dV_rel"], c["dV_rel"])
    z = (a["dV_rel"] - clean["dV_rel"]) / 1e-7
    # statistical (seeded draws; the band is what any seed passes for this many points): achieved sd 1.09
    assert 0.5 < np.std(z) < 1.5 and z.size == t.size


@pytest.mark.long  # renders the Fig. 1(d) scene: make examples (CI runs both)
def test_scene_renders_a_png(tmp_path):
    from stzjax.scenes import compaction_steps

    drive = cd.staircase([2e-6, 1e-5, 2e-5], 100.0)
    scene = compaction_steps.compute(drive=drive, model="closed", n_per_step=16)
    # compaction grows with every step and every step's log-slope is negative (compaction after the jump)
    assert np.all(np.diff(scene.plateau_dh) < 0) and np.all(scene.slopes < 0)
    from stzjax.scenes._style import save

    out = tmp_path / "steps.png"
    fig = compaction_steps.plot(scene)
    assert len(fig.axes) == 3  # drive, thickness, modulus against time ...
    (inset,) = fig.axes[1].child_axes  # ... and the relaxation on a log-time inset
    assert inset.get_xscale() == "log" and fig.axes[2].get_xlabel() == "time t (s)"
    save(fig, out)
    assert out.stat().st_size > 20_000 and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
