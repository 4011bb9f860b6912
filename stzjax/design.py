"""Where to measure next: candidate measurements ranked by expected information gain about chosen parameters.

    stzjax design [DATASET] --target alpha[0] [--families soft,diss] [--modes 1,2,3] [--f-hat ...]
                  [--pressures-MPa ...] [--posterior NC]

The parameters theta are the model's physical ones: chi0, chi1_S, chi1_P, log10 p0, log10 epsM, log10 alpha at
every pressure, log10 Q0^-1 of every condition (those without dissipation data at their prior, the half-normal's
in log10, linearized at its median) and, with the power law, log10 alpha_ref and n. Their current uncertainty is the
covariance Sigma of posterior draws: a calibration's posterior.nc, or by default the Laplace approximation at the
MAP (the MAP's inverse Hessian, sampled and mapped to theta).

A candidate is one new point: an observable family (softening, compaction or dissipation); a condition (wave and
pressure: the dataset's, or a new pressure, where alpha is the power law's prediction plus its scatter or the free
law's prior, and v0 and the drive frequency follow a log-log fit over the dataset's conditions); a drive frequency
(the condition's times a mode number: the n-th longitudinal mode); and a drive f_hat, measured with noise sd sigma
(the family's: the file's median sigma, else the fitted one, else half its prior scale). Linearizing its prediction
y(theta) (jax.jacfwd, J_k at each of `n_jacobian` posterior draws), the point updates the covariance by rank one,
Sigma'_k = Sigma - u_k u_k^T / (J_k Sigma J_k^T + sigma^2), u_k = Sigma J_k^T; with Sigma' the mean of Sigma'_k over
the draws, the expected information gain about the target block T is the Gaussian one,

    gain = 1/2 (log det Sigma_TT - log det Sigma'_TT)     (nats; log(sd now / sd after) for one target),

and the target's sd after the point is sqrt(Sigma'_tt). (Averaging the covariance, not the per-draw gains, keeps a
point whose value depends on a parameter the data do not know yet, e.g. a Q^-1 point's unknown baseline, from
being ranked by its luckiest draws.) A second mode at an existing condition cannot yet be written to a dataset
(conditions.csv holds one drive frequency per wave and pressure): such candidates are what-ifs for planning.
"""

from __future__ import annotations

import dataclasses
import re

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .calibration.adapter import data_conditions, f_scale_of, reference_forward, reference_modulus0, stz_params_from
from .calibration.priors import GLOBAL_SITES
from .calibration.spec import ModelSpec
from .data.read import same_pressure
from .params import Condition, take_rows

__all__ = [
    "Candidate", "DesignResult", "candidate_grid", "design", "laplace_draws", "parse_target", "plot_design",
]

FAMILY_LABEL = {"soft": "softening", "comp": "compaction", "diss": "dissipation"}


@dataclasses.dataclass(frozen=True)
class Candidate:
    """One candidate measurement: family ("soft", "comp", "diss"), wave ("S", "P"), pressure (Pa: one of the
    dataset's, or a new one), mode number, drive f_hat."""

    family: str
    wave: str
    p: float
    mode: int
    f_hat: float


@dataclasses.dataclass
class DesignResult:
    """The ranking: one dict per candidate (family, wave, p_MPa, new_pressure, mode, f_hat, omega_rad_s, noise_sd,
    gain_nats, target_sd_now, target_sd_after (the target's first entry)), best first; the target's names."""

    target: list
    rows: list
    n_draws: int
    source: str


def theta_layout(spec: ModelSpec) -> list[tuple[str, int]]:
    """(name, size) of the blocks of theta: the globals, log10_alpha (n_p), log10_Qinv0 (k: one per condition) and,
    with the power law, its log10_alpha_ref and alpha_n (design appends the blocks of new pressures after these)."""
    out = [(name, 1) for name in GLOBAL_SITES] + [("log10_alpha", spec.data.n_pressures),
                                                  ("log10_Qinv0", len(spec.data.cond_p))]
    if spec.alpha_law == "power":
        out += [("log10_alpha_ref", 1), ("alpha_n", 1)]
    return out


def parse_target(spec: ModelSpec, target: str) -> tuple[list[int], list[str]]:
    """Indices into theta and names of a target: comma-separated chi0, chi1_S, chi1_P, log10_p0, log10_epsM,
    alpha (every pressure) or alpha[j] / log10_alpha[j]. Raises ValueError naming the choices."""
    offsets, names_all, start = {}, [], 0
    for name, size in theta_layout(spec):
        offsets[name] = start
        names_all += [name] if size == 1 else [f"{name}[{j}]" for j in range(size)]
        start += size
    idx = []
    for part in (p.strip() for p in target.split(",") if p.strip()):
        m = re.fullmatch(r"(?:log10_)?alpha(?:\[(\d+)\])?", part)
        if m:
            n_p = spec.data.n_pressures
            js = range(n_p) if m.group(1) is None else [int(m.group(1))]
            for j in js:
                if not 0 <= j < n_p:
                    raise ValueError(f"target {part!r}: the dataset has {n_p} pressures (alpha[0] .. alpha[{n_p - 1}])")
                idx.append(offsets["log10_alpha"] + j)
        elif part in GLOBAL_SITES or (part in ("log10_alpha_ref", "alpha_n") and part in offsets):
            idx.append(offsets[part])
        else:
            extra = ", log10_alpha_ref, alpha_n" if "alpha_n" in offsets else ""
            raise ValueError(f"unknown target {part!r}: choose from {', '.join(GLOBAL_SITES)}, alpha, alpha[j]{extra}")
    if not idx:
        raise ValueError("empty target: name at least one parameter")
    return idx, [names_all[i] for i in idx]


def laplace_draws(map_result, n: int = 2000, seed: int = 0) -> dict:
    """n draws of every site (constrained, deterministic sites included) from the Laplace approximation at a
    MAPResult: Normal(MAP, inverse Hessian) in the unconstrained space, mapped through the model's transforms."""
    from jax.flatten_util import ravel_pytree
    from numpyro.infer.util import constrain_fn

    spec = map_result.spec
    u0, unravel = ravel_pytree({k: jnp.asarray(v) for k, v in map_result.unconstrained.items()})
    cov = np.asarray(map_result.inverse_mass_matrix())
    u = np.random.default_rng(seed).multivariate_normal(np.asarray(u0), cov, size=n)
    con = jax.jit(jax.vmap(lambda x: constrain_fn(spec.model, (), spec.observed, unravel(x),
                                                  return_deterministic=True)))(jnp.asarray(u))
    return {k: np.asarray(v) for k, v in con.items()}


def _theta_draws(spec: ModelSpec, draws: dict) -> np.ndarray:
    """(n, d) theta of every draw; conditions without a baseline site get NaN (filled by the prior in design)."""
    n = np.asarray(draws["chi0"]).reshape(-1).shape[0]
    cols = [np.asarray(draws[k], float).reshape(n, 1) for k in GLOBAL_SITES]
    cols.append(np.asarray(draws["log10_alpha"], float).reshape(n, -1))
    q0 = np.full((n, len(spec.data.cond_p)), np.nan)
    if "log10_Qinv0" in draws:
        q0[:, spec.data.diss_rows] = np.asarray(draws["log10_Qinv0"], float).reshape(n, -1)
    cols.append(q0)
    if spec.alpha_law == "power":
        cols += [np.asarray(draws[k], float).reshape(n, 1) for k in ("log10_alpha_ref", "alpha_n")]
    return np.concatenate(cols, axis=1)


def candidate_grid(spec: ModelSpec, families=("soft", "diss"), modes=(1,), f_hat=None,
                   pressures=None) -> list[Candidate]:
    """Every (family, wave, pressure, mode, f_hat): f_hat default 9 values log-spaced over the data's drive range;
    pressures (Pa) default the dataset's, and any others are new conditions for each of the dataset's waves."""
    d = spec.data
    if f_hat is None:
        f_hat = np.geomspace(d.f.min(), d.f.max(), 9)
    bad = [f for f in families if f not in FAMILY_LABEL]
    if bad:
        raise ValueError(f"unknown families {bad}: choose from {list(FAMILY_LABEL)}")
    if pressures is None:
        keys = [(str(d.cond_wave[r]), float(d.cond_p[r])) for r in range(len(d.cond_p))]
    else:
        if any(not (np.isfinite(p) and p > 0) for p in pressures):
            raise ValueError(f"pressures must be positive (Pa), got {list(pressures)}")
        keys = [(w, float(p)) for w in dict.fromkeys(d.cond_wave.tolist()) for p in pressures]
    return [Candidate(fam, w, p, int(m), float(f)) for fam in families for w, p in keys for m in modes for f in f_hat]


def _new_conditions(spec: ModelSpec, keys) -> dict:
    """The new (wave, p) conditions of candidates: v0 and w by a log-log fit over the dataset's conditions of that
    wave (the pressure laws of wave speed and drive frequency), each new pressure's index among the new ones."""
    d = spec.data
    v0 = np.asarray(d.dataset.conditions.v0, float)
    out = {"wave": [], "p": [], "v0": [], "omega": [], "pidx": []}
    new_p = sorted({p for _, p in keys})
    for wave, p in keys:
        sel = d.cond_wave == wave
        if sel.sum() < 2:
            raise ValueError(f"a new pressure for {wave} waves needs {wave} data at two pressures at least (the v0(p) "
                             "law is fitted over them)")
        lp = np.log(d.cond_p[sel])
        fit = lambda y: float(np.exp(np.polyval(np.polyfit(lp, np.log(y), 1), np.log(p))))  # noqa: E731
        out["wave"].append(wave)
        out["p"].append(p)
        out["v0"].append(fit(v0[sel]))
        out["omega"].append(fit(d.cond_omega[sel]))
        out["pidx"].append(new_p.index(p))
    return {k: np.asarray(v) for k, v in out.items()} | {"pressures": np.asarray(new_p)}


def _family_noise(spec: ModelSpec, draws: dict, noise: dict | None) -> dict:
    """Noise sd of a new point of each family: the override, the file's median sigma, the fitted sd's posterior
    median, else half the prior scale."""
    d, pri = spec.data, spec.priors
    out = {}
    for fam, scale in (("soft", pri.sigma_soft_scale), ("comp", pri.sigma_comp_scale), ("diss", pri.sigma_diss_scale)):
        s = d.family_sigma(fam)
        if noise and fam in noise:
            out[fam] = float(noise[fam])
        elif len(s) and np.any(np.isfinite(s)):
            out[fam] = float(np.nanmedian(s))
        elif f"sigma_{fam}" in draws:
            out[fam] = float(np.median(draws[f"sigma_{fam}"]))
        else:
            out[fam] = 0.5 * scale
    return out


def design(spec: ModelSpec, draws: dict, target: str, candidates: list[Candidate], noise: dict | None = None,
           n_jacobian: int = 32, seed: int = 0, source: str = "posterior draws") -> DesignResult:
    """Rank `candidates` by expected information gain about `target` (parse_target) given posterior `draws` (a dict
    of site arrays, flattened over chains, e.g. laplace_draws or a posterior.nc's). Module docstring for the rule."""

    d, pri = spec.data, spec.priors
    t_idx, t_names = parse_target(spec, target)
    k = len(d.cond_p)
    # candidates -> rows of a virtual condition table: the dataset's k rows, then the new (wave, p) ones
    row_of = {}
    new_keys = []
    for c in candidates:
        key = (c.wave, c.p)
        if key in row_of:
            continue
        hit = [r for r in range(k) if d.cond_wave[r] == c.wave and same_pressure(float(d.cond_p[r]), c.p)]
        if hit:
            row_of[key] = hit[0]
        else:
            row_of[key] = k + len(new_keys)
            new_keys.append(key)
    new = _new_conditions(spec, new_keys) if new_keys else None
    m_rows = len(new_keys)
    m_p = 0 if new is None else len(new["pressures"])

    theta = _theta_draws(spec, draws)
    n_draws, d0 = theta.shape
    q0_cols = np.arange(len(GLOBAL_SITES) + d.n_pressures, len(GLOBAL_SITES) + d.n_pressures + k)
    missing = np.all(np.isnan(theta[:, q0_cols]), axis=0)
    # a baseline the data do not inform yet: its prior variance, independent of the rest, and the linearization at
    # its prior median (at prior draws, spread over two decades, the lucky small-baseline draws would dominate)
    # the half-normal prior in log10 (its median and variance), from draws as the free law's lag below
    log10_q0 = np.log10(np.abs(np.random.default_rng([seed, 1]).normal(0.0, pri.qinv0_prior_scale, 100_000)))
    theta[:, q0_cols[missing]] = np.median(log10_q0)
    # new pressures: alpha there (power law: its deviation from the law, N(0, scatter^2); free law: its prior,
    # log10 w_ref - log10 |z|, z ~ N(0, lag scale)), and the new conditions' baselines at their prior
    if spec.alpha_law == "power":
        a_mean, a_var = np.zeros(m_p), np.full(m_p, pri.alpha_scatter**2)
    else:
        lag = np.log10(np.abs(np.random.default_rng(seed).normal(0.0, pri.alpha_lag_scale, 100_000)))
        w_ref = np.array([np.exp(np.mean(np.log(new["omega"][new["pidx"] == j]))) for j in range(m_p)])
        a_mean, a_var = np.log10(w_ref) - np.median(lag), np.full(m_p, np.var(lag))
    extra_mean = np.concatenate([a_mean, np.full(m_rows, np.median(log10_q0))])
    theta = np.concatenate([theta, np.broadcast_to(extra_mean, (n_draws, len(extra_mean)))], axis=1)
    sigma = np.cov(theta, rowvar=False)
    fixed = np.concatenate([q0_cols[missing], d0 + np.arange(len(extra_mean))])
    sigma[fixed, fixed] = np.concatenate([np.full(int(missing.sum()), np.var(log10_q0)), a_var,
                                          np.full(m_rows, np.var(log10_q0))])
    base = {k_: np.median(np.asarray(v, float).reshape((n_draws,) + np.shape(v)[1:]), axis=0)
            for k_, v in draws.items() if k_ not in ("n_failed",)}
    fam_noise = _family_noise(spec, draws, noise)
    fams = np.array([c.family for c in candidates])
    rows = np.array([row_of[(c.wave, c.p)] for c in candidates])
    modes = np.array([c.mode for c in candidates], float)
    f = jnp.asarray([c.f_hat for c in candidates])
    sd_noise = np.array([fam_noise[c.family] for c in candidates])
    forward = reference_forward(spec.forward)
    n_g, n_p = len(GLOBAL_SITES), d.n_pressures

    def predict(th):
        vals = dict(base)
        for j, name in enumerate(GLOBAL_SITES):
            vals[name] = th[j]
        la = th[n_g:n_g + n_p]
        q0 = 10.0 ** jnp.concatenate([th[n_g + n_p:n_g + n_p + k], th[d0 + m_p:]])
        params = stz_params_from(vals)
        scale = f_scale_of(vals)
        cond = data_conditions(d, params, la, scale)
        if new is not None:
            dev = th[d0:d0 + m_p][jnp.asarray(new["pidx"])]
            if spec.alpha_law == "power":
                a_ref, n_exp = th[d0 - 2], th[d0 - 1]
                la_new = a_ref - n_exp * jnp.log10(jnp.asarray(new["p"]) / d.p_ref) + dev
            else:
                la_new = dev
            rho, L = float(d.dataset.rho), float(d.dataset.L)
            extra = Condition(is_p=jnp.asarray((new["wave"] == "P").astype(float)), p=jnp.asarray(new["p"]),
                              modulus0=jnp.asarray(rho * new["v0"] ** 2), omega=jnp.asarray(new["omega"]),
                              alpha=10.0**la_new, rho=jnp.full(m_rows, rho), L=jnp.full(m_rows, L))
            if d.convention("v0_state") == "reference":
                extra = reference_modulus0(params, extra, None)
            cond = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([jnp.broadcast_to(a, (k,)), b]), cond, extra)
        cond = take_rows(cond, rows)
        cond = eqx.tree_at(lambda c: c.omega, cond, cond.omega * jnp.asarray(modes))
        obs = forward(params, cond, f * scale)
        return jnp.where(jnp.asarray(fams == "soft"), obs.softening,
                         jnp.where(jnp.asarray(fams == "comp"), obs.compaction, obs.q_inverse + q0[rows]))

    rng = np.random.default_rng(seed)
    pick = rng.choice(n_draws, size=min(n_jacobian, n_draws), replace=False)
    jac = np.asarray(jax.jit(jax.vmap(jax.jacfwd(predict)))(jnp.asarray(theta[pick])))  # (K, n_cand, d)
    jac = np.where(np.isfinite(jac), jac, 0.0)
    s_tt = sigma[np.ix_(t_idx, t_idx)]
    u = np.einsum("de,kne->knd", sigma, jac)  # Sigma J^T per draw and candidate
    s = np.einsum("knd,knd->kn", jac, u) + sd_noise**2
    u_t = u[..., t_idx]
    # the target block's covariance after the point, averaged over the draws' linearizations
    after = s_tt[None] - np.mean(np.einsum("knt,kns->knts", u_t, u_t) / s[..., None, None], axis=0)
    gain = 0.5 * (np.linalg.slogdet(s_tt)[1] - np.linalg.slogdet(after)[1])
    sd_now, sd_after = np.sqrt(s_tt[0, 0]), np.sqrt(after[:, 0, 0])
    omega_of = np.concatenate([d.cond_omega, [] if new is None else new["omega"]])
    out = []
    for i in np.argsort(-gain):
        c = candidates[i]
        out.append({"family": FAMILY_LABEL[c.family], "wave": c.wave, "p_MPa": float(c.p / 1e6),
                    "new_pressure": bool(rows[i] >= k), "mode": c.mode, "f_hat": c.f_hat,
                    "omega_rad_s": float(omega_of[rows[i]] * c.mode), "noise_sd": float(sd_noise[i]),
                    "gain_nats": float(gain[i]), "target_sd_now": float(sd_now), "target_sd_after": float(sd_after[i])})
    return DesignResult(target=t_names, rows=out, n_draws=int(n_draws), source=source)


def plot_design(res: DesignResult, path) -> str:
    """Expected information gain against f_hat: one panel per family, one line per (condition, mode); the best
    candidate ringed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fams = list(dict.fromkeys(r["family"] for r in res.rows))
    fig, axes = plt.subplots(1, len(fams), figsize=(5.6 * len(fams), 4.4), squeeze=False, sharey=True)
    keys = sorted({(r["wave"], r["p_MPa"], r["mode"]) for r in res.rows}, key=lambda k: (k[0], k[1], k[2]))
    cmap = plt.get_cmap("viridis")
    pressures = sorted({k[1] for k in keys})
    best = res.rows[0]
    for ax, fam in zip(axes[0], fams):
        for wave, p, mode in keys:
            sel = sorted((r for r in res.rows if r["family"] == fam and (r["wave"], r["p_MPa"], r["mode"]) ==
                          (wave, p, mode)), key=lambda r: r["f_hat"])
            if not sel:
                continue
            col = cmap(pressures.index(p) / max(len(pressures) - 1, 1))
            ax.plot([r["f_hat"] for r in sel], [r["gain_nats"] for r in sel], "-" if wave == "S" else "--",
                    marker="o" if mode == 1 else "s", ms=3, color=col, lw=1.1,
                    label=f"{wave} {p:.3g} MPa" + ("" if mode == 1 else f", mode {mode}"))
        if best["family"] == fam:
            ax.plot(best["f_hat"], best["gain_nats"], "o", ms=12, mfc="none", mec="C3", mew=2, label="best")
        ax.set_xscale("log")
        ax.set_xlabel(r"drive amplitude $\hat f$ of the new point (dimensionless)")
        ax.set_title(f"new {fam} point", fontsize=10)
        ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel(f"expected information gain about {', '.join(res.target)} (nats)")
    axes[0, -1].legend(fontsize=6, ncol=2)
    fig.suptitle(f"Where to measure next ({res.source}; S solid, P dashed)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return str(path)
