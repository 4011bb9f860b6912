"""The documentation's tables are rendered from the committed results files (benchmarks/render.py): the pages
(README and docs/*.md) must match them, and the renderer must fail loudly on a missing block or file."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

import render


def test_readme_tables_match_committed_results():
    """Fails when a results file was regenerated without re-rendering the README, or the README's tables were
    edited by hand."""
    out = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "render.py"), "--check"],
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr + out.stdout


def test_every_block_is_in_exactly_one_page():
    texts = [(ROOT / p).read_text() for p in render.PAGES]
    for name in render.BLOCKS:
        assert sum(f"<!-- bench:{name} -->" in t and f"<!-- /bench:{name} -->" in t for t in texts) == 1, name


def test_rendered_numbers_follow_the_files(tmp_path):
    """A changed number in a results file changes the table (nothing is cached or typed in), and a target's
    verdict follows the measured value."""
    for f in ("calibration.json", "speed.json", "main_job.json", "integrators.json"):
        shutil.copy(ROOT / "benchmarks" / "results" / f, tmp_path / f)
    doc = json.loads((tmp_path / "main_job.json").read_text())
    doc["warm_s"], doc["met"] = 987.6, False
    (tmp_path / "main_job.json").write_text(json.dumps(doc))
    block = render.main_job_block(tmp_path)
    assert "warm 987.6 s" in block and "**not met**" in block
    cal = json.loads((tmp_path / "calibration.json").read_text())
    cal["runs"][0]["throughput"]["ess_bulk_per_s"] = 1.0
    (tmp_path / "calibration.json").write_text(json.dumps(cal))
    row = render.calibration_block(tmp_path).splitlines()[2]
    assert "| 1 |" in row and "**not met**" in row


def test_missing_block_or_file_is_an_error(tmp_path):
    with pytest.raises(SystemExit, match="no block <!-- bench:speed -->"):
        render.replace_blocks("no markers here", {"speed": "x"}, "README.md")
    with pytest.raises(SystemExit, match="speed.json not found"):
        render.speed_block(tmp_path)
    block = "<!-- bench:speed -->\nold\n<!-- /bench:speed -->"
    with pytest.raises(SystemExit, match="in 2 of the pages"):
        render.replace_in_pages({"A.md": block, "B.md": block}, {"speed": "x"})
    with pytest.raises(SystemExit, match="in 0 of the pages"):
        render.replace_in_pages({"A.md": "nothing"}, {"speed": "x"})
    assert render.replace_in_pages({"A.md": "a", "B.md": block}, {"speed": "new"})["B.md"] == block.replace("old", "new")
    text = "a\n<!-- bench:speed -->\nold\n<!-- /bench:speed -->\nb"
    assert render.replace_blocks(text, {"speed": "new"}, "R") == "a\n<!-- bench:speed -->\nnew\n<!-- /bench:speed -->\nb"
