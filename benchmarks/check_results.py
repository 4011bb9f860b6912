"""Is every committed result made at the code it depends on? (`make check-results`; not part of `make test` or CI,
which stay green between regenerations.)

    python benchmarks/check_results.py            # one line per results file, exit 1 if any fails
    python benchmarks/check_results.py --json     # the same as JSON

A results file (or folder) in benchmarks/results/ fails when
- it records no commit (machine.commit, commit, or the commit of every replication of its .jsonl), or one that is not
  in this repository's history, or one marked +dirty;
- its recorded commit is not a descendant of the last commit that touched the code it depends on. The dependencies
  are declared per study by the script that makes it (PRODUCERS) and computed from that script's imports: the script,
  the benchmark modules it imports, every stzjax module reached from them (stzjax's data files included), and
  constraints.txt (the package versions);
- nothing refers to it (an orphan): no page (README.md, docs/), no benchmark script and no notebook names it.
A PNG beside a JSON of the same study is judged with it; a replication log (.jsonl) with its summary.
"""

from __future__ import annotations

import argparse
import ast
import json
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BENCH = ROOT / "benchmarks"
RESULTS = BENCH / "results"

#: results file (stem, or folder name) -> the script that makes it, where its name does not start with the script's
#: own stem. "stzjax" means the installed CLI (its dependencies: the whole library).
PRODUCERS = {
    "calibration": "bench_calibration.py",
    "fidelity": "fidelity_map.py",
    "fidelity_map_P": "fidelity_map.py",
    "fidelity_map_S": "fidelity_map.py",
    "work_precision_linear": "integrators.py",
    "work_precision_nonlinear": "integrators.py",
    "work_precision_paths": "work_precision.py",
    "compare": "stzjax",
}
#: where a result may be referred to (an orphan is named by none of them)
REFERRERS = ("README.md", "docs/**/*.md", "benchmarks/*.py", "benchmarks/README.md", "notebooks/*.py", "data/README.md")


def git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()


def producer(name: str) -> str | None:
    """The script (file name in benchmarks/) that makes results entry `name` (file stem or folder), or None."""
    stem = re.sub(r"_(reps|runs(_w\d+)?|ecdf|check)$", "", name)
    for key in (name, stem):
        if key in PRODUCERS:
            return PRODUCERS[key]
    scripts = sorted((p.stem for p in BENCH.glob("*.py") if not p.stem.startswith("_")), key=len, reverse=True)
    for s in scripts:
        if name == s or name.startswith(s + "_"):
            return s + ".py"
    return None


def _imports(path: Path) -> set[str]:
    """Absolute module names a Python file imports (relative imports resolved against its package)."""
    tree = ast.parse(path.read_text(), str(path))
    rel = path.relative_to(ROOT).with_suffix("")
    package = list(rel.parts[:-1]) if rel.name != "__init__" else list(rel.parts[:-1])
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.add(mod)
            out |= {f"{mod}.{a.name}" for a in node.names}  # `from pkg import module`
    return out


def _module_file(name: str) -> Path | None:
    """The file of a stzjax module or a benchmarks/ module (None for anything else)."""
    parts = name.split(".")
    if parts[0] == "stzjax":
        base = ROOT.joinpath(*parts)
        for p in (base.with_suffix(".py"), base / "__init__.py"):
            if p.is_file():
                return p
        return None
    if len(parts) == 1 and (BENCH / f"{name}.py").is_file():
        return BENCH / f"{name}.py"
    return None


def dependencies(script: str) -> list[str]:
    """The paths (relative to the repository) whose changes make a result of `script` stale."""
    data_files = [p for p in (ROOT / "stzjax").rglob("*") if p.is_file() and p.suffix in (".npz", ".json")]
    if script == "stzjax":
        return ["stzjax", "constraints.txt"]
    todo, seen = [BENCH / script], set()
    while todo:
        f = todo.pop()
        if f in seen:
            continue
        seen.add(f)
        for name in _imports(f):
            # a package's __init__ comes with every module in it
            parts = name.split(".")
            for k in range(1, len(parts) + 1):
                p = _module_file(".".join(parts[:k]))
                if p is not None and p not in seen:
                    todo.append(p)
    if any("stzjax" in p.parts for p in seen):
        seen |= set(data_files)
    return sorted(str(p.relative_to(ROOT)) for p in seen) + ["constraints.txt"]


def recorded_commits(path: Path) -> list[str]:
    """Every commit a results entry records (a folder: its JSON files'; a .jsonl: every line's); [] if none."""
    if path.is_dir():
        return [c for p in sorted(path.rglob("*.json")) for c in recorded_commits(p)]
    if path.suffix == ".jsonl":
        out = []
        for line in path.read_text().splitlines():
            if line.strip():
                rec = json.loads(line)
                out.append(_commit_of(rec) or "")
        return out
    if path.suffix != ".json":
        return []
    doc = json.loads(path.read_text())
    c = _commit_of(doc) if isinstance(doc, dict) else None
    if c and c.startswith("mixed:"):
        return [x.strip() for x in c[len("mixed:"):].split(",") if x.strip()]
    return [c] if c else [""]


def _commit_of(doc: dict) -> str | None:
    for getter in (lambda d: d["machine"]["commit"], lambda d: d["commit"], lambda d: d["meta"]["commit"]):
        try:
            c = getter(doc)
        except (KeyError, TypeError):
            continue
        if isinstance(c, str):
            return c
        if isinstance(c, list):
            return "mixed: " + ", ".join(c)
    return None


#: what a study writes beside its summary JSON: replication logs, figures, the datasets it made (inputs, no commit)
COMPANION = r"_(reps|runs(_w\d+)?|ecdf|data)$"


def entries(results: Path = RESULTS) -> dict[str, list[Path]]:
    """Results entries by name: a JSON with its PNGs, replication logs and data folder, or a folder."""
    out: dict[str, list[Path]] = {}
    for p in sorted(results.iterdir()):
        if p.name.startswith("."):
            continue
        key = p.name if p.is_dir() else p.stem
        out.setdefault(key, []).append(p)
    for key in list(out):
        base = re.sub(COMPANION, "", key)
        if base != key and base in out:
            out[base] += out.pop(key)
    # a figure with no JSON of its own belongs to a JSON of the script that draws it
    for key in [k for k, ps in out.items() if all(p.suffix == ".png" for p in ps)]:
        script = producer(key)
        owners = [k for k, ps in out.items() if k != key and producer(k) == script
                  and any(p.suffix == ".json" for p in ps)]
        if owners:
            out[min(owners, key=len)] += out.pop(key)
    return out


def referred(name: str, texts: dict[str, str]) -> bool:
    return any(name in t for t in texts.values())


def last_code_change(script: str) -> str:
    """The last commit that touched the code `script`'s results depend on (dependencies)."""
    return git("log", "-1", "--format=%H", "--", *dependencies(script))


def made_after(last: str, commit: str) -> bool:
    """Is `commit` a descendant of `last` (or `last` itself): made at code that includes that change?"""
    return subprocess.run(["git", "merge-base", "--is-ancestor", last, commit], cwd=ROOT,
                          capture_output=True).returncode == 0


def check(results: Path = RESULTS) -> list[dict]:
    """One row per results entry in `results`: entry, files, producer, commits, last_code_change, ok, problems."""
    texts = {}
    for pattern in REFERRERS:
        for p in ROOT.glob(pattern):
            if p.name != Path(__file__).name:
                texts[str(p.relative_to(ROOT))] = p.read_text(errors="replace")
    history = set(git("rev-list", "HEAD").split())
    rows = []
    for name, paths in entries(results).items():
        script = producer(name)
        problems = []
        commits = [c for p in paths if not re.search(COMPANION, p.stem) or p.suffix == ".jsonl"
                   for c in recorded_commits(p)]
        if not commits or any(not c for c in commits):
            problems.append("records no commit" + (" (some of its entries)" if any(commits) else ""))
        commits = [c for c in commits if c]
        if any(c.endswith("+dirty") for c in commits):
            problems.append("made at uncommitted code (+dirty)")
        clean = sorted({c.removesuffix("+dirty") for c in commits})
        unknown = [c for c in clean if c not in history]
        if unknown:
            problems.append(f"commit(s) not in this history: {', '.join(c[:9] for c in unknown)}")
        last = None
        if script is None:
            problems.append("no producing script is declared (check_results.PRODUCERS)")
        else:
            last = last_code_change(script)
            stale = [c for c in clean if c in history and not made_after(last, c)]
            if stale:
                problems.append(f"made at {', '.join(c[:9] for c in stale)}, before {last[:9]}, the last change to "
                                f"its code ({git('log', '-1', '--format=%s', last)[:60]}...)")
        files = [p.name for p in paths]
        if not any(referred(n, texts) for n in [name] + files):
            problems.append("orphan: no page, script or notebook refers to it")
        rows.append({"entry": name, "files": files, "producer": script, "commits": clean, "last_code_change": last,
                     "ok": not problems, "problems": problems})
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", action="store_true", help="print the table as JSON")
    a = ap.parse_args(argv)
    rows = check()
    if a.json:
        print(json.dumps(rows, indent=1))
    else:
        for r in rows:
            made = ", ".join(c[:9] for c in r["commits"]) or "-"
            print(f"{'ok  ' if r['ok'] else 'FAIL'} {r['entry']:<48s} {r['producer'] or '?':<24s} at {made}")
            for p in r["problems"]:
                print(f"       {p}")
    bad = sum(not r["ok"] for r in rows)
    print(f"{len(rows) - bad} of {len(rows)} results entries are current; {bad} fail", file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
