"""Work-precision of the driven STZ element: runs the three studies in order, sharing their references.

    .venv/bin/python benchmarks/work_precision.py [--quick | --tiny] [--out benchmarks/results]
    .venv/bin/python benchmarks/work_precision.py --replot benchmarks/results/work_precision.json

1. integrators.py: diffrax solvers vs scipy peers, one steady period (integrators.json,
   work_precision_linear.png, work_precision_nonlinear.png, the printed table).
2. steady_vs_transient.py: stzjax.steady_state shooting vs transient vs scipy LSODA, end to end
   (steady_vs_transient.json, work_precision_paths.png).
3. gradients.py: the cost of gradients through the steady state (gradients.json).

Each study runs on its own with the same flags (--tiny: each study's smoke run, alpha/w = 3 only); the problem,
the references and the numpy element are in _common.py. Besides the three studies' files, this driver writes
work_precision.json, the three documents combined (the pre-split format, read by notebooks 05_speed_accuracy).
`stzjax bench` runs this file.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import gradients
import integrators
import steady_vs_transient
from _common import build_problems, document, write
from _common import main as cli

STUDY_FIELDS = ("task", "target_error", "p_Pa", "references", "points", "summary", "paths", "gradients")


def combine(mode, total_s, docs):
    """The studies' documents as one (the pre-split work_precision.json): their sections and fields merged."""
    merged = {}
    for d in docs:
        merged.update({k: v for k, v in d.items() if k not in merged})
    sections = {k: v for d in docs for k, v in d["section_s"].items()}
    return document(mode, total_s, sections, **{k: merged[k] for k in STUDY_FIELDS})


def run(mode, out):
    t_start = time.perf_counter()
    problems, t_ref = build_problems(mode)
    docs = [integrators.run(mode, out, problems, t_ref),
            steady_vs_transient.run(mode, out, problems, t_ref),
            gradients.run(mode, out)]
    total = time.perf_counter() - t_start
    write(out, "work_precision.json", combine(mode, total, docs), " (the three studies combined)")
    print(f"total {total:.1f} s")


def replot(doc, out, prefix):
    integrators.replot(doc, out, prefix)
    steady_vs_transient.replot(doc, out, prefix)


def main(argv=None):
    cli(__doc__, argv, "work_precision", "3 tolerances, f = 1e-4 only, fewer repeats (~3 min)", run, replot,
        "the three studies' smoke runs: alpha/w = 3, f = 1e-4, 1-2 tolerances, 1 repeat (seconds)")


if __name__ == "__main__":
    main()
