"""The built wheel works on its own: installed into a fresh virtual environment outside the checkout,
`stzjax predict` and `stzjax calibrate` (on the shipped dataset, which is package data) run.

No network: the wheel is built with the running interpreter's setuptools (--no-build-isolation), and
the new environment sees the already-installed dependencies through a .pth file naming this
interpreter's site-packages. A path line in a .pth only extends sys.path (the .pth files of that
folder are not processed), so the editable-install finder that maps `stzjax` to the checkout stays
inactive there: stzjax is imported from the wheel, which the test checks.
"""

from __future__ import annotations

import json
import math
import os
import pathlib
import shutil
import site
import subprocess
import sys

import pytest

# one worker runs the whole file: its module fixtures are computed once
pytestmark = [pytest.mark.examples, pytest.mark.xdist_group("test_install")]

ROOT = pathlib.Path(__file__).resolve().parent.parent
# Copied to a scratch folder to build from: a build in the checkout would write build/ and
# *.egg-info there, and a stale build/lib (e.g. a module deleted since) would end up in the wheel.
NOT_SOURCES = shutil.ignore_patterns(".git", ".venv", "build", "dist", "results", "*.egg-info",
                                     "__pycache__", ".pytest_cache", ".ipynb_checkpoints")


def _run(cmd, *, cwd, env=None, timeout=300) -> subprocess.CompletedProcess:
    p = subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True, text=True,
                       timeout=timeout)
    assert p.returncode == 0, (f"{' '.join(map(str, cmd))} exited {p.returncode}\n"
                               f"--- stdout\n{p.stdout[-4000:]}\n--- stderr\n{p.stderr[-4000:]}")
    return p


@pytest.fixture(scope="module")
def venv(tmp_path_factory) -> dict:
    tmp = tmp_path_factory.mktemp("install")
    src, wheels, env_dir = tmp / "src", tmp / "wheels", tmp / "venv"
    shutil.copytree(ROOT, src, ignore=NOT_SOURCES)
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index",
          "--disable-pip-version-check", "-q", "-w", wheels, src], cwd=tmp, timeout=300)
    (wheel,) = wheels.glob("stzjax-*.whl")

    _run([sys.executable, "-m", "venv", "--without-pip", env_dir], cwd=tmp, timeout=120)
    python = env_dir / "bin" / "python"
    # Install before the dependencies become visible, so pip sees no other stzjax to replace.
    _run([sys.executable, "-m", "pip", "--python", python, "install", "--no-deps", "--no-index",
          "--disable-pip-version-check", "-q", wheel], cwd=tmp, timeout=120)
    purelib = _run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                   cwd=tmp).stdout.strip()
    deps = [p for p in site.getsitepackages() if os.path.isdir(p)]
    (pathlib.Path(purelib) / "zz_dependencies_of_the_test.pth").write_text("\n".join(deps) + "\n")

    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    env.update(JAX_PLATFORMS="cpu", PYTHONNOUSERSITE="1", MPLBACKEND="Agg")
    work = tmp / "work"  # cwd of the installed commands: not the checkout
    work.mkdir()
    return {"python": python, "bin": env_dir / "bin", "purelib": pathlib.Path(purelib), "env": env,
            "work": work, "wheel": wheel}


def test_wheel_carries_the_package_data(venv):
    import zipfile

    names = set(zipfile.ZipFile(venv["wheel"]).namelist())
    for name in ("stzjax/element_table.npz", "stzjax/fidelity_table.json",
                 *(f"stzjax/data/reconstructed/{f}" for f in
                   ("conditions.csv", "softening.csv", "compaction.csv", "metadata.json"))):
        assert name in names, name


def test_imports_stzjax_from_the_wheel(venv):
    out = _run([venv["python"], "-c", "import stzjax, stzjax.data as d; print(stzjax.__file__); "
                "print(d.reconstructed_path())"], cwd=venv["work"], env=venv["env"]).stdout.split("\n")
    module, shipped = pathlib.Path(out[0]).resolve(), pathlib.Path(out[1]).resolve()
    purelib = venv["purelib"].resolve()
    assert module.is_relative_to(purelib) and not module.is_relative_to(ROOT), module
    assert shipped == purelib / "stzjax" / "data" / "reconstructed", shipped


def test_installed_predict(venv):
    out = _run([venv["bin"] / "stzjax", "predict", "--wave", "S", "--p-MPa", "0.141", "--f", "1e-5",
                "--json"], cwd=venv["work"], env=venv["env"], timeout=120).stdout
    res = json.loads(out)
    for key in ("model", "condition", "params", "f_hat", "softening", "compaction"):
        assert key in res, key
    assert res["condition"]["wave"] == "S" and res["f_hat"] == [1e-5]
    (soft,) = res["softening"]
    assert math.isfinite(soft) and soft < 0, soft


def test_installed_calibrate_on_the_shipped_data(venv):
    out = venv["work"] / "calibration"
    _run([venv["bin"] / "stzjax", "calibrate", "--warmup", "30", "--samples", "30", "--chains", "1",
          "--out", out], cwd=venv["work"], env=venv["env"], timeout=600)
    assert (out / "report.md").is_file()
    assert (out / "posterior.nc").is_file()
