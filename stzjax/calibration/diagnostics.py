"""Convergence checks (R-hat, ESS, divergences) and the identifiability check (posterior vs prior width)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

RHAT_MAX = 1.01
ESS_MIN = 400
HDI_PROB = 0.94
#: posterior sd / prior sd above which a parameter counts as not (or only weakly) identified.
WEAK_RATIO = 0.5
#: alpha / w above which the softening barely depends on alpha (MODEL.md: w -> 0 limit).
ALPHA_OVER_W_BOUNDED = 3.0


@dataclass
class Diagnostics:
    max_rhat: float
    min_ess_bulk: float
    min_ess_tail: float
    n_divergent: int
    n_solver_failures: int
    failures: list = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.failures

    def text(self) -> str:
        head = (f"R-hat max {self.max_rhat:.4f} (<= {RHAT_MAX}), ESS bulk min {self.min_ess_bulk:.0f}, "
                f"tail min {self.min_ess_tail:.0f} (>= {ESS_MIN}), divergences {self.n_divergent} (0), "
                f"solver failures at accepted draws {self.n_solver_failures}")
        if self.ok:
            return head + ": all checks passed"
        return head + "\n" + "\n".join(f"WARNING: {f}" for f in self.failures)


def summary_table(idata, var_names):
    import arviz as az

    return az.summary(idata, var_names=list(var_names), hdi_prob=HDI_PROB, round_to="none")


def check(summary, n_divergent: int, n_solver_failures: int = 0) -> Diagnostics:
    rhat = summary["r_hat"].to_numpy(float)
    eb = summary["ess_bulk"].to_numpy(float)
    et = summary["ess_tail"].to_numpy(float)
    fails = []
    bad = summary.index[~(rhat <= RHAT_MAX)].tolist()
    if bad:
        fails.append(f"R-hat > {RHAT_MAX} for {', '.join(bad)}")
    bad = summary.index[~((eb >= ESS_MIN) & (et >= ESS_MIN))].tolist()
    if bad:
        fails.append(f"ESS (bulk or tail) < {ESS_MIN} for {', '.join(bad)}")
    if n_divergent:
        fails.append(f"{n_divergent} divergent transitions: the posterior geometry was not fully explored")
    return Diagnostics(float(np.nanmax(rhat)), float(np.nanmin(eb)), float(np.nanmin(et)), int(n_divergent),
                       int(n_solver_failures), fails)


def identifiability(post: dict, prior: dict, names, alpha_over_w=None):
    """Per parameter: prior sd, posterior sd, their ratio and a verdict.

    post/prior: name -> draws (flattened over chains). For per-pressure alpha, pass
    alpha_over_w (n_p,) = posterior median alpha / w_S: where the ratio is > 3 and the posterior
    is wide, alpha is only bounded below (the softening no longer depends on it).
    Returns a list of dict rows.
    """
    rows = []
    for name in names:
        a = np.asarray(post[name], float)
        b = np.asarray(prior[name], float)
        if a.ndim == 1:
            a, b = a[:, None], b[:, None]
        a, b = a.reshape(a.shape[0], -1), b.reshape(b.shape[0], -1)
        for j in range(a.shape[1]):
            sp, sq = float(np.std(a[:, j])), float(np.std(b[:, j]))
            ratio = sp / sq if sq > 0 else np.nan
            label = name if a.shape[1] == 1 else f"{name}[{j}]"
            if ratio < 0.1:
                verdict = "identified"
            elif ratio < WEAK_RATIO:
                verdict = "weakly identified"
            else:
                verdict = "not identified (posterior ~ prior)"
            lower = float(np.quantile(a[:, j], 0.03))
            if name == "log10_alpha" and alpha_over_w is not None and ratio >= 0.1 and alpha_over_w[j] > 1.0:
                verdict = f"bounded below only: alpha >= {10 ** lower:.3g} 1/s (97%); alpha >> w"
            rows.append({"parameter": label, "prior_sd": sq, "posterior_sd": sp, "ratio": ratio,
                         "verdict": verdict, "q03": lower})
    return rows


def hdi(x, prob: float = HDI_PROB) -> np.ndarray:
    """Narrowest interval holding `prob` of the draws; x (n_draws, ...) -> (..., 2)."""
    x = np.sort(np.asarray(x, float).reshape(np.shape(x)[0], -1), axis=0)
    n = x.shape[0]
    k = int(np.floor(prob * n))
    widths = x[k:] - x[: n - k]
    i = np.argmin(widths, axis=0)
    cols = np.arange(x.shape[1])
    out = np.stack([x[i, cols], x[i + k, cols]], axis=-1)
    return out


__all__ = [
    "Diagnostics", "ESS_MIN", "RHAT_MAX", "check", "hdi", "identifiability", "summary_table",
]
