"""The chi law's spread of time scales over the pack's regions (issue 27 item 1; MODEL.md section 8b): the law
reduces to the single-rate law at zero spread, the exact per-level solution agrees with the diffrax integration of
the same law region by region, the regions' quadrature is converged at the widest spread, and a small step relaxes
on a straight line against log t whose slope is the step's change over the spread's width."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stzjax import chi_dynamics as cd
from stzjax import closed_form as cf
from stzjax.chi_dynamics import law as cd_law
from stzjax.chi_dynamics import series as cd_series
from stzjax.params import STZParams, reconstructed_condition

PARAMS = STZParams()
COND = reconstructed_condition("S", 0.141e6)
LEVELS = [2e-6, 1e-5, 3e-5, 1e-5, 0.0, 2e-5]  # up, down, drive off and on again
HOLD = 1e3


def _staircase(per_level=20):
    from stzjax.synthetic import series_times
    t = series_times(len(LEVELS), HOLD, per_level, first_s=1e-2)
    return t, np.asarray(cd.drive_at(cd.staircase(LEVELS, HOLD), jnp.asarray(t)))


@pytest.mark.long  # two compiles of the 64-region paths (~30 s): `make examples` (CI)
def test_zero_spread_is_the_single_rate_law():
    """A traced spread of 0 runs the SPREAD_NODES-region path: every region then has tau_chi, and the result is
    the single-rate law's (one region) to rounding, on both the exact path and the diffrax path."""
    t, f = _staircase(per_level=8)
    plan = cd.series_plan(t, f)
    assert cd_law.region_count(cd.ChiLaw()) == 1
    single, ok1 = cd.series_dV_rel(PARAMS, COND, cd.ChiLaw(), plan)
    spread, ok2 = jax.jit(lambda w: cd.series_dV_rel(PARAMS, COND, cd.ChiLaw(log10_rate_spread=w), plan))(0.0)
    assert bool(jnp.all(ok1)) and bool(jnp.all(ok2))
    scale = float(jnp.max(jnp.abs(single)))
    # measured 8e-16 (the same roots); 1e-12 of the largest |dV/V| allows another summation order
    assert float(jnp.max(jnp.abs(spread - single))) < 1e-12 * scale
    drive = cd.series_drive(t, f)
    h1 = cd.averaged_history(PARAMS, COND, drive, t, cd.ChiLaw())
    h24 = jax.jit(lambda w: cd.averaged_history(PARAMS, COND, drive, t, cd.ChiLaw(log10_rate_spread=w)))(0.0)
    cd.check_history(h1)
    cd.check_history(h24)
    # identical regions take identical steps: measured 1.6e-12 of the largest |dV/V| (the solve's rtol is 1e-9)
    np.testing.assert_allclose(np.asarray(h24.dV_rel), np.asarray(h1.dV_rel), rtol=0, atol=1e-10 * scale)


#: 6.0 is make examples' (a second diffrax compile and solve, ~28 s)
@pytest.mark.parametrize("spread", [2.0, pytest.param(6.0, marks=pytest.mark.long)])
def test_exact_path_matches_diffrax_with_a_spread(spread):
    """series_dV_rel (each region's exact per-level solution, region-averaged) against averaged_history (each
    region's Kvaerno5 solve at rtol 1e-11) on a staircase that rises, falls, stops and restarts."""
    t, f = _staircase()
    law = cd.ChiLaw(log10_tau_chi=2.0, log10_rate_spread=spread)
    dv, ok = cd.series_dV_rel(PARAMS, COND, law, cd.series_plan(t, f))
    ref = cd.averaged_history(PARAMS, COND, cd.series_drive(t, f), t, law, rtol=1e-11, atol=1e-15,
                              max_steps=1 << 17)
    cd.check_history(ref)
    assert bool(jnp.all(ok))
    span = float(np.ptp(np.asarray(ref.dV_rel)))
    assert span > 1e-5  # a meaningful comparison: the staircase compacts the pack
    # measured 6.2e-10 / 6.1e-10 of the span (spreads 2 / 6); the single-rate comparison's bound
    # (test_compaction_time) is 2e-7
    assert float(np.max(np.abs(np.asarray(dv) - np.asarray(ref.dV_rel)))) < 2e-7 * span


@pytest.mark.long  # 64 and 256 regions compiled (~24 s): `make examples` (CI)
def test_region_quadrature_is_converged_at_the_widest_spread():
    """SPREAD_NODES Gauss-Legendre regions against 4x as many at RATE_SPREAD_MAX: the region-averaged dV/V of a
    staircase."""
    assert cd_law.SPREAD_NODES >= 8 * cd_law.RATE_SPREAD_MAX
    t, f = _staircase(per_level=12)
    plan = cd.series_plan(t, f)
    law = cd.ChiLaw(log10_tau_chi=2.0, log10_rate_spread=cd_law.RATE_SPREAD_MAX)

    def averaged(n):
        laws, w = cd_law.region_laws(law, n)
        chi, ok = jax.vmap(lambda lw: cd_series._relaxed_single(PARAMS, COND, lw, plan))(laws)
        dv = jax.vmap(lambda c: cd_law.volume_change(PARAMS, COND, c, cd_law.m_hat_at(PARAMS, COND, c, plan.obs_f)))(chi)
        assert bool(jnp.all(ok))
        return np.asarray(jnp.einsum("r,ro->o", w, dv))

    got, ref = averaged(cd_law.SPREAD_NODES), averaged(4 * cd_law.SPREAD_NODES)
    np.testing.assert_array_equal(got, np.asarray(cd.series_dV_rel(PARAMS, COND, law, plan)[0]))
    err = np.max(np.abs(got - ref)) / np.ptp(ref)
    # measured 6.0e-5 of the span (the quadrature converges exponentially: 48 nodes give 5e-4); 5e-4 is a twentieth
    # of the noise of a series measured to 1 % of its change
    assert err < 5e-4, err


def test_small_step_relaxes_on_a_straight_line_in_log_time():
    """Linear relaxation from a log-uniform spread of rates: d dV / d log10 t = (dV(inf) - dV(0+)) / W between the
    spread's limits (MODEL.md section 8b). The pack first settles at f1 (every region: 1e8 s, far beyond the
    slowest region's time), then a 5 % step; the slope is read over the middle two decades of the spread."""
    width, f1 = 6.0, 1e-5
    f2 = 1.05 * f1
    law = cd.ChiLaw(log10_tau_chi=1.0, log10_rate_spread=width)
    centre = float(np.log10(cd.relaxation_time(PARAMS, COND, cd.ChiLaw(log10_tau_chi=1.0), f2)))
    t_settle = 1e8
    elapsed = np.concatenate([[0.0], 10.0 ** np.linspace(centre - 1.0, centre + 1.0, 9), [1e7]])
    t = np.concatenate([[0.0], t_settle + elapsed])
    f = np.concatenate([[f1], np.full(elapsed.size, f2)])
    dv, ok = cd.series_dV_rel(PARAMS, COND, law, cd.series_plan(t, f))
    dv = np.asarray(dv)[1:]
    assert bool(jnp.all(ok))
    final = float(cf.compaction(PARAMS, COND, f2))
    assert dv[-1] == pytest.approx(final, rel=1e-6)  # 1e7 s: every region at chi(f2)
    slope = np.polyfit(np.log10(elapsed[1:-1]), dv[1:-1], 1)[0]
    expected = (final - dv[0]) / width
    # the line's ends are e^{-10^-2} and e^{-10^2} from the spread's limits: 1 %; measured 0.17 % (with the step's
    # nonlinearity and the quadrature's ripple)
    assert slope == pytest.approx(expected, rel=0.03), (slope, expected)
    # the single-rate law makes the same change within ~1.3 decades: its slope there is steeper (measured 4.9x)
    one, _ = cd.series_dV_rel(PARAMS, COND, cd.ChiLaw(log10_tau_chi=1.0), cd.series_plan(t, f))
    one = np.asarray(one)[1:]
    mid = np.abs(np.log10(elapsed[1:-1]) - centre) < 0.3
    assert np.max(np.abs(np.gradient(one[1:-1], np.log10(elapsed[1:-1])))[mid]) > 3.0 * abs(expected)


@pytest.mark.parametrize("spread", [-0.5, 8.5, float("nan")])
def test_spread_outside_its_range_is_refused(spread):
    t, f = _staircase(per_level=4)
    with pytest.raises(ValueError, match="log10_rate_spread"):
        cd.series_dV_rel(PARAMS, COND, cd.ChiLaw(log10_rate_spread=spread), cd.series_plan(t, f))


@pytest.mark.long  # a diffrax solve of 64 regions at rtol 1e-11 (~25 s): `make examples` (CI)
def test_held_levels_match_the_diffrax_history_at_the_end_of_each_hold():
    """held_levels (the exact per-level path) against averaged_history (diffrax) on the same staircase: the regions'
    mean chi at the end of every hold (chi is continuous at a change of drive: the history's value at the next
    level's start), the fraction of each step's chi change, and the region-averaged dV/V and softening at the end of
    the last hold; a hold far longer than every region's time reaches the steady state (fraction 1, the closed form)."""
    levels = np.array([2e-6, 1e-5, 3e-5])
    law = cd.ChiLaw(log10_tau_chi=2.5, log10_rate_spread=3.0)
    held = cd.held_levels(PARAMS, COND, law, levels, HOLD)
    assert bool(jnp.all(held.ok))
    ends = HOLD * np.arange(1, levels.size + 1)
    ref = cd.averaged_history(PARAMS, COND, cd.staircase(levels, HOLD), ends, law, rtol=1e-11, atol=1e-15,
                              max_steps=1 << 17)
    cd.check_history(ref)
    np.testing.assert_allclose(np.asarray(held.chi), np.asarray(ref.chi), rtol=1e-9)
    assert float(held.dV_rel[-1]) == pytest.approx(float(ref.dV_rel[-1]), rel=1e-6)
    assert float(held.softening[-1]) == pytest.approx(float(ref.softening[-1]), rel=1e-6)
    start = np.concatenate([[float(cf.chi(PARAMS, COND, 0.0))], np.asarray(ref.chi)[:-1]])
    fraction = (np.asarray(ref.chi) - start) / (np.asarray(cf.chi(PARAMS, COND, levels)) - start)
    np.testing.assert_allclose(np.asarray(held.fraction), fraction, rtol=1e-6)
    # the low drive is far from steady after 1e3 s, the high drive nearly there
    assert float(held.fraction[0]) < 0.5 < float(held.fraction[-1]) < 1.0, np.asarray(held.fraction)
    long = cd.held_levels(PARAMS, COND, law, levels, 1e12)
    np.testing.assert_allclose(np.asarray(long.fraction), 1.0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(long.dV_rel), np.asarray(long.steady_dV_rel), rtol=1e-8)
    np.testing.assert_allclose(np.asarray(long.steady_dV_rel), np.asarray(cf.compaction(PARAMS, COND, levels)),
                               rtol=1e-12)
