"""Dataset folders: load and validate, and write (the generators of synthetic data are stzjax.synthetic: this
package imports no physics).

A dataset is a folder holding four files (full description with units in data/README.md):

    conditions.csv   wave, p_MPa, v0_m_per_s[, f_drive_Hz, f_hat_ref] one row per (wave, pressure)
    softening.csv    wave, p_MPa, f_hat, dmod_rel[, sigma]        required
    compaction.csv   wave, p_MPa, f_hat, dV_rel[, sigma]          optional
    compaction_time.csv  wave, p_MPa, t_s, f_hat, dV_rel[, sigma] optional: dV/V under a drive history
    dissipation.csv  wave, p_MPa, f_hat, Qinv[, sigma]            optional: internal friction Q^-1
    metadata.json    L_mm, rho_kg_per_m3, grain_diameter_mm, provenance, synthetic, generator

`load_dataset` turns a folder into a `Dataset` (SI units, rows sorted by wave S then P, pressure,
f_hat) or raises a `DataError` naming the file, column and row of every problem it finds.
`write_dataset` writes a `Dataset` so that `load_dataset` gives it back exactly, bit for bit.
stzjax.synthetic makes datasets from a forward model (`generate_synthetic`), the shipped one
(`generate_reconstructed`), and raw sweeps; the shipped dataset is `reconstructed_path()` (package data,
stzjax/data/reconstructed; MODEL.md section 7: the paper prints no data, so the shipped curves are
the paper's model, not measurements).

Numbers travel through text the same way in every path (loader, writer, generator): floats are
written with `repr` (the shortest string that reads back to the same double) and unit changes by
powers of ten (MPa -> Pa, mm -> m) are done in decimal arithmetic, so no rounding is added.

Modules (import order, no cycles):
    containers   Dataset, ConditionTable, Curves, DataError (and the problem collector)
    text         exact number <-> text conversions
    read         CSV / JSON reading, validation, load_dataset
    write        write_dataset
    sweeps       raw resonance sweeps: load_sweeps, write_sweeps
    shipped      reconstructed_path, sweeps_path (the package-data folders reconstructed/, sweeps_synthetic/)
"""

from __future__ import annotations

from .containers import ConditionTable, Curves, DataError, Dataset, Series
from .read import as_dataset, f_hat_problem, load_dataset
from .shipped import reconstructed_path, sweeps_path
from .sweeps import Sweeps, load_sweeps, write_sweeps
from .write import write_dataset

__all__ = [
    "as_dataset",
    "ConditionTable",
    "Curves",
    "DataError",
    "Dataset",
    "f_hat_problem",
    "load_dataset",
    "reconstructed_path",
    "Series",
    "Sweeps",
    "load_sweeps",
    "sweeps_path",
    "write_dataset",
    "write_sweeps",
]
