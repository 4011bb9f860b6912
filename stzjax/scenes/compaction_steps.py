"""Transient compaction under a drive staircase (Fig. 1(d) and its inset): drive, thickness change and modulus
against time, from the averaged compactivity law (stzjax.chi_dynamics; MODEL.md section 8, beyond the paper).

Each step of drive changes the thickness at once (m_hat follows the drive within a cycle) and then slowly, as
chi relaxes toward chi(f_hat) (Eq. 10) at the rate the plastic work sets, in every region of the pack at its own
time scale (a log-uniform spread of SCENE_RATE_SPREAD decades, MODEL.md section 8b: log-like relaxation). The inset shows the relaxation after
each step on a log-time axis; the caption states the fitted log-slope per step. The dotted plateaus are the
model's stationary values at chi = chi(f_hat): for the closed form the paper's Fig. 3 / Fig. 2 values, which the
paper's data points (taken near the end of each step) sample. Default model "auto": the nonlinear element at the
levels where the fidelity rule asks for it (chi_dynamics.element_factors).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .. import chi_dynamics as cd
from .. import closed_form as cf
from ..forward import make_forward
from ..params import STZParams, reconstructed_condition

P_DEFAULT = 0.141e6  # Pa
#: The log-slope window after each step, s (from 1 s to the next step).
SLOPE_WINDOW = (1.0, None)
FIRST_S = 1e-3  # first save time after a step, s
#: The scene's law: the default rate with a spread of time scales over SCENE_RATE_SPREAD decades across the pack's
#: regions (MODEL.md section 8b), which relaxes log-like as the paper's inset does. The paper gives neither number:
#: an illustration, not a fit (`stzjax calibrate` fits both to a measured series).
SCENE_RATE_SPREAD = 4.0


@dataclasses.dataclass(frozen=True)
class CompactionStepsScene:
    """history: the averaged History at t (s); drive: the staircase; slopes: (n_levels,) fitted
    d(dh)/d log10(t - t_k), m per decade; plateau_dh, plateau_softening: (n_levels,) the model's stationary
    values (at chi = chi(f_k), Eq. 10; the closed form's are the paper's Fig. 3 and Fig. 2 values); element_levels: (n_levels,) True where the nonlinear element set the factors;
    relaxation_s: (n_levels,) chi's linear relaxation time at each level (chi_dynamics.relaxation_time), s."""

    history: cd.History
    drive: cd.Drive
    law: cd.ChiLaw
    model: str
    p: float
    t_end: float
    slopes: np.ndarray
    plateau_dh: np.ndarray
    plateau_softening: np.ndarray
    element_levels: np.ndarray
    relaxation_s: np.ndarray


def compute(params: STZParams | None = None, law: cd.ChiLaw | None = None, drive: cd.Drive | None = None,
            p: float = P_DEFAULT, model: str = "auto", t_end: float | None = None,
            n_per_step: int = 64) -> CompactionStepsScene:
    """The scene's arrays: S waves at p (Pa, the reconstruction's condition), law default the default rate with a
    spread of SCENE_RATE_SPREAD decades (ChiLaw(log10_rate_spread=...); ChiLaw() is the single-rate law), drive default the Fig. 1(d)-like
    staircase (chi_dynamics.fig1d_staircase), model "auto" (the fidelity rule per level) or any chi_dynamics
    model. Raises SolveError if the solve fails."""
    params = params if params is not None else STZParams()
    law = law if law is not None else cd.ChiLaw(log10_rate_spread=SCENE_RATE_SPREAD)
    drive = drive if drive is not None else cd.fig1d_staircase()
    cond = reconstructed_condition("S", p)
    times = np.asarray(drive.times)
    t_end = float(times[-1] + (times[-1] - times[-2] if times.size > 1 else 1e3)) if t_end is None else t_end
    t = cd.save_times(drive, t_end, n_per_step=n_per_step, first_s=FIRST_S)
    chi0 = cf.chi(params, cond, 0.0)
    factors = cd.element_factors(params, cond, drive, model, chi0)
    hist = cd.averaged_history(params, cond, drive, t, law, factors=factors)
    cd.check_history(hist, f"compaction-steps scene (model {model})")
    levels = np.asarray(drive.levels)
    # the stationary values of the same model: its observables at chi = chi(f_k), each level's own time
    _, _, soft_ss, _, dv_ss = (np.asarray(x) for x in jax.vmap(
        lambda tk, fk: cd.observables_at(params, cond, factors, drive, tk, cf.chi(params, cond, fk)))(
        drive.times, drive.levels))
    element = np.asarray(make_forward(model).element_mask(params, cond, jnp.asarray(levels))) & (levels > 0)
    return CompactionStepsScene(
        history=hist, drive=drive, law=law, model=model, p=float(p), t_end=float(t_end),
        slopes=cd.log_slopes(hist, drive, SLOPE_WINDOW),
        plateau_dh=float(cond.L) * dv_ss,
        plateau_softening=soft_ss,
        element_levels=element,
        relaxation_s=np.asarray(cd.relaxation_time(params, cond, law, jnp.asarray(levels))),
    )


def _caption(scene: CompactionStepsScene) -> str:
    tau = 10.0 ** float(scene.law.log10_tau_chi)
    head = (rf"Averaged law $c_0 s_0\,\dot\chi = \langle s\dot\gamma^{{pl}}\rangle(1-\chi/\chi(\hat f))$ (MODEL.md "
            rf"section 8, beyond the paper), $\tau_\chi$ = {tau:.3g} s at $\hat f_{{ref}}$ = "
            f"{float(scene.law.f_ref):.0e}, "
            + (f"spread over the regions {float(scene.law.log10_rate_spread):g} decades (section 8b)"
               if float(scene.law.log10_rate_spread) > 0 else "one time scale")
            + f"; S waves, p = {scene.p / 1e6:g} MPa, L = "
            f"{1e3 * float(scene.history.L):.1f} mm; model {scene.model}")
    if scene.model == "auto":
        ks = [str(k + 1) for k in np.flatnonzero(scene.element_levels)]
        head += f" (nonlinear element at step{'s' if len(ks) != 1 else ''} {', '.join(ks) or 'none'})"
    lo, hi = SLOPE_WINDOW
    win = f"{lo:g} s $\\leq t-t_k \\leq$ " + ("next step" if hi is None else f"{hi:g} s")
    parts = [f"{k + 1}: {1e9 * s:.3g}" if np.isfinite(s) else f"{k + 1}: n/a" for k, s in enumerate(scene.slopes)]
    half = (len(parts) + 1) // 2
    taus = np.asarray(scene.relaxation_s)
    centre = "; the centre of the regions' spread" if float(scene.law.log10_rate_spread) > 0 else ""
    head += (f".\nRelaxation time of $\\chi$ near $\\chi(\\hat f_k)$ (law linearized{centre}): "
             f"{taus[0]:.2g} s at step 1 .. {taus[-1]:.2g} s at step {taus.size};\nsteps held much shorter than it creep (slope 1 in the log-log inset)")
    return (head + ".\nFitted log-slope $d(\\Delta h)/d\\log_{10}(t-t_k)$ per step k, " + win + " (nm/decade): "
            + "; ".join(parts[:half]) + ";\n" + "; ".join(parts[half:]) + ".")


def plot(scene: CompactionStepsScene):
    from ._style import plt

    h, drive = scene.history, scene.drive
    t = np.asarray(h.t)
    starts = np.asarray(drive.times)
    ends = np.append(starts[1:], scene.t_end)
    levels = np.asarray(drive.levels)
    n = levels.size
    colors = [plt.get_cmap("viridis")(0.9 * k / max(n - 1, 1)) for k in range(n)]
    dh_um = 1e6 * np.asarray(h.thickness_change)

    fig, (ax_f, ax_h, ax_m) = plt.subplots(3, 1, figsize=(8.0, 9.0), sharex=True,
                                           gridspec_kw={"height_ratios": [1.0, 2.2, 1.4]})
    for k in range(n):
        ax_f.plot([starts[k], ends[k]], [levels[k], levels[k]], color=colors[k], lw=2.2)
        if k + 1 < n:
            ax_f.plot([ends[k], ends[k]], [levels[k], levels[k + 1]], color="0.6", lw=0.8)
    ax_f.set_yscale("log")
    ax_f.set_ylabel(r"drive $\hat f$ (dimensionless)")
    ax_f.set_title("Transient compaction under a drive staircase (Fig. 1(d)), from the averaged $\\chi(t)$ law",
                   fontsize=10)
    ax_f.grid(True, which="both", alpha=0.25)

    ax_h.plot(t, dh_um, color="C3", lw=1.6, label=r"$\Delta h = L\,\Delta V/V$, averaged $\chi(t)$")
    for k in range(n):
        ax_h.plot([starts[k], ends[k]], [1e6 * scene.plateau_dh[k]] * 2, color="0.35", lw=0.9, ls=":",
                  label=r"stationary value, $\chi = \chi(\hat f)$ (Eqs. 10, 11)" if k == 0 else None)
    ax_h.set_ylabel(r"thickness change $\Delta h$ ($\mu$m)")
    ax_h.grid(True, alpha=0.25)
    ax_h.legend(fontsize=8, loc="lower left", bbox_to_anchor=(0.53, 0.04))

    ins = ax_h.inset_axes([0.07, 0.08, 0.42, 0.5])
    for k in range(n):
        sel = (t > starts[k]) & (t < ends[k])
        if sel.sum() < 2:
            continue
        dt = t[sel] - starts[k]
        relax = -(dh_um[sel] - dh_um[sel][0]) * 1e3  # nm of compaction since the first save after the step
        keep = relax > 0
        if keep.sum() >= 2:
            ins.plot(dt[keep], relax[keep], color=colors[k], lw=1.2)
    ins.set_xscale("log")
    ins.set_yscale("log")
    ins.set_xlim(FIRST_S, None)
    ins.set_ylim(1e-3, None)  # below a picometre nothing is measurable
    ins.axvline(SLOPE_WINDOW[0], color="0.5", lw=0.7, ls="--")
    ins.set_xlabel(r"$t - t_k$ (s), log", fontsize=7, labelpad=1)
    ins.set_ylabel(r"$-[\Delta h(t)-\Delta h(t_k^+)]$ (nm)", fontsize=7, labelpad=1)
    ins.tick_params(labelsize=6)
    ins.set_title("relaxation after each step", fontsize=7, pad=2)
    ins.grid(True, which="major", alpha=0.25)

    ax_m.plot(t, 100 * np.asarray(h.softening), color="C0", lw=1.6, label=r"$\mu(t)/\mu(\hat f\to 0) - 1$")
    for k in range(n):
        ax_m.plot([starts[k], ends[k]], [100 * scene.plateau_softening[k]] * 2, color="0.35", lw=0.9, ls=":",
                  label=r"stationary value, $\chi = \chi(\hat f)$ (Eqs. 8, 10)" if k == 0 else None)
    ax_m.set_ylabel(r"modulus change $\Delta\mu/\mu$ (%)")
    ax_m.set_xlabel("time t (s)")
    ax_m.grid(True, alpha=0.25)
    ax_m.legend(fontsize=8, loc="lower left")
    ax_m.set_xlim(starts[0], scene.t_end)
    fig.tight_layout()
    fig.text(0.5, -0.005, _caption(scene), ha="center", va="top", fontsize=7.5, wrap=True)
    return fig


def render(out_path, params: STZParams | None = None, **kw):
    """Write the scene's PNG; kw: as compute (law, drive, p, model, t_end, n_per_step)."""
    from ._style import save

    return save(plot(compute(params, **kw)), out_path)


__all__ = ["FIRST_S", "P_DEFAULT", "SCENE_RATE_SPREAD", "SLOPE_WINDOW", "CompactionStepsScene", "compute", "plot", "render"]
