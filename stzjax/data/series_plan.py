"""A measured compaction time series as drive levels and observations (`SeriesPlan`): which rows of
compaction_time.csv belong to which level of the drive, and when. Plain numpy, no physics: the calibration builds one
per condition, and stzjax.chi_dynamics.series solves the compactivity law on it."""

from __future__ import annotations

import equinox as eqx
import numpy as np


def checked_drive(times, levels) -> tuple[np.ndarray, np.ndarray]:
    """(times, levels) as 1-d float arrays of one length, times finite and strictly increasing, levels finite and
    >= 0 (ValueError otherwise): the one check of a drive protocol (chi_dynamics.law.make_drive calls it too)."""
    t = np.atleast_1d(np.asarray(times, dtype=float))
    f = np.atleast_1d(np.asarray(levels, dtype=float))
    if t.shape != f.shape or t.ndim != 1:
        raise ValueError(f"times and levels must be 1-d of one length, got {t.shape} and {f.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.diff(t) > 0)):
        raise ValueError(f"drive times must be finite and strictly increasing, got {t.tolist()}")
    if not (np.all(np.isfinite(f)) and np.all(f >= 0)):
        raise ValueError(f"drive levels must be finite and >= 0, got {f.tolist()}")
    return t, f


def level_starts(t_s, f_hat) -> tuple[np.ndarray, np.ndarray]:
    """(times (n_levels,) s, levels (n_levels,)) of a series' drive (rows sorted by time): a level starts at the first
    row and at every row whose f_hat differs from the row before, and holds that row's f_hat. t_s: (n,) s, finite and
    strictly increasing; f_hat: (n,) finite, >= 0 (ValueError otherwise)."""
    t, f = checked_drive(t_s, f_hat)
    change = np.concatenate([[True], f[1:] != f[:-1]])
    return t[change], f[change]


class SeriesPlan(eqx.Module):
    """A measured series as levels and observations (numpy arrays; `stack_plans` pads several to one shape).

    level_f: (n_levels,) drive of each level. level_hold: (n_levels,) s, time from its start to the next level's
    (the last: to the last row). obs_level: (n_obs,) level index of every observation, in row order. obs_elapsed:
    (n_obs,) s since the start of its level. obs_f: (n_obs,) drive in force at the observation."""

    level_f: np.ndarray
    level_hold: np.ndarray
    obs_level: np.ndarray
    obs_elapsed: np.ndarray
    obs_f: np.ndarray


def series_plan(t_s, f_hat) -> SeriesPlan:
    """SeriesPlan of a series whose rows are (t_s (n,) s, strictly increasing; f_hat (n,) >= 0); the pack is at
    rest (chi0) at the first row. Concrete numpy: built once per dataset, static under jit."""
    t = np.asarray(t_s, dtype=float)
    starts, levels = level_starts(t, f_hat)
    level = np.searchsorted(starts, t, side="right") - 1
    return SeriesPlan(level_f=levels, level_hold=np.diff(np.append(starts, t[-1])),
                      obs_level=level, obs_elapsed=t - starts[level], obs_f=np.asarray(f_hat, dtype=float))


def stack_plans(plans) -> SeriesPlan:
    """Several SeriesPlans as one with a leading series axis, padded to the longest: padding levels have no drive
    and no duration (chi does not move), padding observations repeat the series' last one (callers drop them)."""
    n_lv = max(p.level_f.shape[0] for p in plans)
    n_obs = max(p.obs_level.shape[0] for p in plans)

    def pad(x, n, value=None):
        return np.concatenate([x, np.full(n - x.shape[0], x[-1] if value is None else value, dtype=x.dtype)])

    return SeriesPlan(level_f=np.stack([pad(p.level_f, n_lv, 0.0) for p in plans]),
                      level_hold=np.stack([pad(p.level_hold, n_lv, 0.0) for p in plans]),
                      obs_level=np.stack([pad(p.obs_level, n_obs) for p in plans]),
                      obs_elapsed=np.stack([pad(p.obs_elapsed, n_obs) for p in plans]),
                      obs_f=np.stack([pad(p.obs_f, n_obs) for p in plans]))


__all__ = ["SeriesPlan", "checked_drive", "level_starts", "series_plan", "stack_plans"]
