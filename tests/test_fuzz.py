"""Hostile input, property-based (hypothesis): thousands of malformed dataset folders and command lines.

Invariant of the loader: every mutated copy of the shipped dataset either loads, and then is exactly what the files
say (every non-blank row kept, every value finite and in range, written back and read again unchanged, the
same as the original where the mutation only reordered rows), or raises `DataError` whose message names the file
(and the column and data row where the error has them). Never another exception, never a silent wrong load.
Invariant of the CLI: a malformed argument ends in argparse's usage error (exit 2) or a one-line `error: ...`
(SystemExit with a message), never a traceback.

The case counts are printed (pytest -s) and asserted: `hypothesis.settings(max_examples=...)` per property.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
# one worker runs the file, so that the last test sees every property's case count
pytestmark = pytest.mark.xdist_group("test_fuzz")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from stzjax.data import DataError, load_dataset, reconstructed_path, write_dataset  # noqa: E402

SHIPPED = Path(reconstructed_path())
CSV_FILES = ("conditions.csv", "softening.csv", "compaction.csv")
ORIGINAL = load_dataset(SHIPPED)
TEXT = {name: (SHIPPED / name).read_text(encoding="utf-8") for name in (*CSV_FILES, "metadata.json")}
FUZZ = settings(deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
                derandomize=True, database=None)
N_CELL, N_ROWS, N_BYTES, N_META, N_CLI = 1500, 400, 400, 300, 400
COUNTS: dict[str, int] = {}

HOSTILE_CELLS = st.one_of(
    st.sampled_from(["", " ", "nan", "NaN", "-nan", "inf", "-inf", "Infinity", "1e400", "-1e400", "1e-400", "0", "-0",
                     "-1", "1,5", "5%", "0x10", "1_000", "true", "None", "null", "S", "P", "s", "X", "SP", "\u00a0",
                     "1e6", "1e9", "1e30", "-1e-6", "0.5", "141", "0.000141", "\u2212" "0.1", "\ufeff1", "\x00",
                     "\"1\"", "'1'", "1 2", "1e", "e1", ".", "-", "+"]),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.floats(min_value=-1e12, max_value=1e12).map(lambda x: f"{x:.6g}"),
    st.text(max_size=12),
)


def _write_folder(root: Path, texts: dict, raw: dict | None = None) -> Path:
    folder = root / "ds"
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    for name, text in texts.items():
        if text is not None:
            (folder / name).write_text(text, encoding="utf-8", newline="")
    for name, data in (raw or {}).items():
        (folder / name).write_bytes(data)
    return folder


def _data_rows(text: str) -> int:
    import csv

    rows = list(csv.reader(io.StringIO(text.lstrip("\ufeff"))))[1:]
    return sum(1 for r in rows if any(c.strip() for c in r))


def _check_outcome(folder: Path, texts: dict, same_as_original: bool = False):
    """Load `folder`; assert the invariant; return 'loaded' or 'rejected'."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # unknown extra columns are a warning, not an error
            ds = load_dataset(folder)
    except DataError as e:
        msg = str(e)
        assert e.file is not None and Path(e.file).name in msg, msg
        assert Path(e.file).name in (*CSV_FILES, "metadata.json", "ds"), e.file
        if e.column is not None:
            assert f"column '{e.column}'" in msg, msg
        if e.row is not None:
            assert f"data row {e.row}" in msg, msg
        return "rejected"
    # Loaded: nothing dropped, every value finite and physical, and the files' content, bit for bit.
    n_soft = _data_rows(texts["softening.csv"])
    assert len(ds.softening) == n_soft
    if texts.get("compaction.csv") is not None:
        assert len(ds.compaction) == _data_rows(texts["compaction.csv"])
    assert len(ds.conditions) == _data_rows(texts["conditions.csv"])
    for curves in (ds.softening, ds.compaction):
        for name in ("p", "f_hat", "value"):
            v = np.asarray(getattr(curves, name), float)
            assert np.all(np.isfinite(v)), name
        assert np.all(np.asarray(curves.p) > 0) and np.all(np.asarray(curves.f_hat) > 0)
    assert np.all(np.asarray(ds.conditions.p) > 0) and np.all(np.isfinite(ds.conditions.v0))
    assert np.all(np.isfinite(ds.conditions.omega)) and np.all(np.asarray(ds.conditions.omega) > 0)
    assert np.all(np.asarray(ds.conditions.v0) > 0)
    if same_as_original:
        assert ds == ORIGINAL
    out = folder.parent / "written"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        write_dataset(out, ds)
    assert load_dataset(out) == ds
    return "loaded"


def _count(kind: str, outcome: str) -> None:
    COUNTS[f"{kind}:{outcome}"] = COUNTS.get(f"{kind}:{outcome}", 0) + 1


def _split(text: str) -> tuple[str, list[str]]:
    lines = text.splitlines(keepends=True)
    return lines[0], lines[1:]


@settings(FUZZ, max_examples=N_CELL)
@given(file=st.sampled_from(CSV_FILES), data=st.data(), value=HOSTILE_CELLS)
def test_a_hostile_cell_is_rejected_by_name_or_loaded_exactly(tmp_path_factory, file, data, value):
    head, body = _split(TEXT[file])
    header = head.strip().split(",")
    i = data.draw(st.integers(0, len(body) - 1), label="row")
    j = data.draw(st.integers(0, len(header) - 1), label="column")
    cells = body[i].rstrip("\n").split(",")
    cells[j] = value.replace("\n", " ").replace("\r", " ").replace(",", ";")
    body = body[:i] + [",".join(cells) + "\n"] + body[i + 1:]
    texts = {**TEXT, file: head + "".join(body)}
    folder = _write_folder(tmp_path_factory.mktemp("cell"), texts)
    _count("cell", _check_outcome(folder, texts))


@settings(FUZZ, max_examples=N_ROWS)
@given(file=st.sampled_from(CSV_FILES), data=st.data(),
       op=st.sampled_from(["duplicate", "delete", "shuffle", "drop_column", "rename_column", "duplicate_column",
                           "extra_field", "missing_field", "blank_lines", "header_only", "no_header"]))
def test_row_and_column_damage_is_rejected_by_name_or_loaded_exactly(tmp_path_factory, file, data, op):
    head, body = _split(TEXT[file])
    header = head.strip().split(",")
    same = False
    if op == "duplicate":
        i = data.draw(st.integers(0, len(body) - 1))
        body = body[:i + 1] + [body[i]] + body[i + 1:]
    elif op == "delete":
        i = data.draw(st.integers(0, len(body) - 1))
        body = body[:i] + body[i + 1:]
    elif op == "shuffle":
        body = data.draw(st.permutations(body))
        same = True  # rows in any order: the same dataset
    elif op in ("drop_column", "rename_column", "duplicate_column"):
        j = data.draw(st.integers(0, len(header) - 1))
        rows = [head.strip().split(",")] + [b.rstrip("\n").split(",") for b in body]
        if op == "drop_column":
            rows = [r[:j] + r[j + 1:] for r in rows]
        elif op == "rename_column":
            rows[0][j] = data.draw(st.sampled_from([rows[0][j].upper(), rows[0][j] + "_x", "", "p_kPa", "f_hat "]))
        else:
            rows = [r + [r[j]] for r in rows]
        head, body = ",".join(rows[0]) + "\n", [",".join(r) + "\n" for r in rows[1:]]
    elif op == "extra_field":
        i = data.draw(st.integers(0, len(body) - 1))
        body[i] = body[i].rstrip("\n") + ",1\n"
    elif op == "missing_field":
        i = data.draw(st.integers(0, len(body) - 1))
        body[i] = ",".join(body[i].rstrip("\n").split(",")[:-2]) + "\n"
    elif op == "blank_lines":
        i = data.draw(st.integers(0, len(body)))
        body = body[:i] + ["\n", " , ,\n"][: data.draw(st.integers(1, 2))] + body[i:]
        same = body[i:i + 1] == ["\n"] and len(body) == len(_split(TEXT[file])[1]) + 1
    elif op == "header_only":
        body = []
    elif op == "no_header":
        head = ""
    texts = {**TEXT, file: head + "".join(body)}
    folder = _write_folder(tmp_path_factory.mktemp("rows"), texts)
    outcome = _check_outcome(folder, texts, same_as_original=same)
    if op in ("duplicate", "header_only", "no_header", "missing_field"):
        assert outcome == "rejected", op  # a duplicated point, no data or a short row can never load
    if op == "shuffle":
        assert outcome == "loaded"
    _count("rows", outcome)


@settings(FUZZ, max_examples=N_BYTES)
@given(file=st.sampled_from(CSV_FILES + ("metadata.json",)), data=st.data(),
       op=st.sampled_from(["truncate", "utf16", "latin1", "bom", "random_bytes", "nul", "crlf", "empty"]))
def test_truncated_or_mis_encoded_files_are_rejected_by_name_or_loaded_exactly(tmp_path_factory, file, data, op):
    text = TEXT[file]
    raw = text.encode("utf-8")
    same = False
    if op == "truncate":
        raw = raw[: data.draw(st.integers(0, len(raw) - 1))]
    elif op == "utf16":
        raw = text.encode("utf-16")
    elif op == "latin1":
        raw = (text[:-1] + "\u00b5\u00e9\n").encode("latin-1")  # not UTF-8: a lone 0xB5 byte
    elif op == "bom":
        raw = b"\xef\xbb\xbf" + raw
        same = True
    elif op == "random_bytes":
        at = data.draw(st.integers(0, len(raw)))
        raw = raw[:at] + data.draw(st.binary(min_size=1, max_size=8)) + raw[at:]
    elif op == "nul":
        at = data.draw(st.integers(0, len(raw)))
        raw = raw[:at] + b"\x00" + raw[at:]
    elif op == "crlf":
        raw = text.replace("\n", "\r\n").encode("utf-8")
        same = True
    elif op == "empty":
        raw = b""
    texts = {k: v for k, v in TEXT.items() if k != file}
    folder = _write_folder(tmp_path_factory.mktemp("bytes"), texts, raw={file: raw})
    try:
        decoded = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        decoded = None
    if decoded is None:
        outcome = _check_outcome(folder, {**texts, file: ""})
        assert outcome == "rejected", op  # bytes that are not UTF-8 never load
    else:
        outcome = _check_outcome(folder, {**texts, file: decoded.replace("\r\n", "\n")}, same_as_original=same)
    if same:
        assert outcome == "loaded", op
    _count("bytes", outcome)


JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.floats(allow_nan=True, allow_infinity=True) | st.integers() | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner, max_size=3), max_leaves=6)


@settings(FUZZ, max_examples=N_META)
@given(data=st.data(), op=st.sampled_from(["delete", "set", "nest", "list", "truncate"]))
def test_malformed_metadata_is_rejected_by_name(tmp_path_factory, data, op):
    meta = json.loads(TEXT["metadata.json"])
    key = data.draw(st.sampled_from(["L_mm", "rho_kg_per_m3", "grain_diameter_mm", "provenance", "synthetic"])
                    | st.text(min_size=1, max_size=8), label="key")
    value = None
    if op == "delete":
        meta.pop(key, None)
    elif op == "set":
        value = data.draw(JSON_VALUES | st.sampled_from([-1.0, 0.0, 1e300, math.nan, "18.5", [18.5]]), label="value")
        meta[key] = value
    elif op == "nest":
        meta = {"metadata": meta}
    elif op == "list":
        meta = [meta]
    text = json.dumps(meta)  # NaN and inf are written as the non-standard tokens NaN, Infinity
    if op == "truncate":
        text = text[: data.draw(st.integers(0, len(text) - 1), label="cut")]
    texts = {**TEXT, "metadata.json": text}
    folder = _write_folder(tmp_path_factory.mktemp("meta"), texts)
    outcome = _check_outcome(folder, texts)
    required = key in ("L_mm", "rho_kg_per_m3")
    bad_value = not (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
                     and 0 < value < 1e6)
    if op in ("nest", "list", "truncate") or required and (op == "delete" or bad_value):
        assert outcome == "rejected", (op, key, value)
    _count("meta", outcome)


# ------------------------------------------------------------------------------------------------ the CLI
ARG_WORDS = ["predict", "scene", "fit", "calibrate", "compare", "bench", "--model", "--element", "--alpha-law",
             "--warmup", "--samples", "--chains", "--seed", "--config", "--out", "--f", "--p", "--wave", "--set",
             "--only", "--quick", "nonlinear", "closed", "auto", "ode", "table", "free", "power", "-1", "0", "nan",
             "inf", "1e400", "abc", "/nonexistent/dir", "S", "P", "X", "--help-me", "--strict", "\u00e9", ""]


@settings(FUZZ, max_examples=N_CLI)
@given(argv=st.lists(st.sampled_from(ARG_WORDS), min_size=1, max_size=6))
def test_malformed_command_lines_end_in_a_usage_error_never_a_traceback(argv):
    """Every command runs its own argument checks; where it would start computing, a stand-in stops it (so an
    accepted command line costs nothing). What may come out: argparse's exit 2, --help's exit 0, a one-line
    `error: ...` exit, or the stand-in; a DataError, ValueError or any other exception is a failure."""
    from stzjax import cli

    _import_every_module()
    with pytest.MonkeyPatch.context() as mp:
        for target in ("stzjax.calibration.build_spec", "stzjax.calibration.auto_reference",
                       "stzjax.calibration.run_calibration",
                       "stzjax.calibration.compare.compare_models", "stzjax.forward.make_forward",
                       "stzjax.cli.cmd_bench", "stzjax.scenes.softening.render",
                       "stzjax.scenes.compaction.render", "stzjax.scenes.hysteresis.render",
                       "stzjax.scenes.resonance.render", "stzjax.scenes.compaction_steps.render"):
            mp.setattr(target, _refuse)
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            try:
                rc = cli.main(list(argv))
            except SystemExit as e:
                code = e.code
                if isinstance(code, str):
                    assert code.startswith(("error:", "--")) and "Traceback" not in code, code
                else:
                    assert code in (0, 2), (argv, code)  # 0: --help; 2: argparse's usage error
                _count("cli", "usage error")
                return
            except _Reached:
                _count("cli", "accepted (stopped before computing)")
                return
    pytest.fail(f"{argv}: returned {rc} without computing anything")


def _import_every_module():
    """Every stzjax module imported before the stand-ins go in: a module first imported while they are in place
    would keep a stand-in under a name it imported (`from ..forward import make_forward`) for the rest of the run."""
    import importlib
    import pkgutil

    import stzjax

    for info in pkgutil.walk_packages(stzjax.__path__, "stzjax."):
        importlib.import_module(info.name)


class _Reached(Exception):
    """Raised where a command would start computing: its arguments were accepted."""


def _refuse(*args, **kwargs):
    raise _Reached()


#: each property and the kind of case it counts
PROPERTIES = {"test_a_hostile_cell_is_rejected_by_name_or_loaded_exactly": ("cell", N_CELL),
              "test_row_and_column_damage_is_rejected_by_name_or_loaded_exactly": ("rows", N_ROWS),
              "test_truncated_or_mis_encoded_files_are_rejected_by_name_or_loaded_exactly": ("bytes", N_BYTES),
              "test_malformed_metadata_is_rejected_by_name": ("meta", N_META),
              "test_malformed_command_lines_end_in_a_usage_error_never_a_traceback": ("cli", N_CLI)}


def test_report_case_counts(request):
    """Runs last in this file (its tests share one worker: xdist_group): every property of this session ran its full
    count of cases. A property selected here that counted fewer (none at all included) fails this test."""
    total = sum(COUNTS.values())
    print(f"\nfuzzed cases: {total} ({json.dumps(COUNTS, sort_keys=True)})")
    selected = {item.originalname for item in request.session.items if item.path == request.path}
    ran = {name: kind_n for name, kind_n in PROPERTIES.items() if name in selected}
    if not ran:
        pytest.skip("run with the properties above (pytest -k) to count cases")
    for name, (kind, n) in ran.items():
        got = sum(v for k, v in COUNTS.items() if k.startswith(kind + ":"))
        assert got >= n, (name, kind, got, n)
