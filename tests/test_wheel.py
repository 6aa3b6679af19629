"""The wheel carries everything the ``flexjax`` command needs.

Build a wheel from a copy of the source tree, install it into a fresh virtualenv outside the
checkout and run the command there, from a folder that is not the checkout: ``--help``, a short
step experiment on a one-segment arm, the experiment list and one quick experiment.

The virtualenv gets its dependencies from this interpreter's site-packages (a ``.pth`` line,
which adds the folder without running its ``.pth`` files, so an editable install of this
checkout stays out of sight), so only the build requirements are fetched.
"""

import json
import os
import pathlib
import shutil
import subprocess
import sys
import sysconfig
import zipfile

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
SKIP = {".git", ".venv", ".venv-ci", ".jax_cache", "build", "dist", "out", "runs", "benchmarks", "tests"}


def _run(cmd, **kw):
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=900, **kw)
    assert out.returncode == 0, f"{cmd}\n--- stdout\n{out.stdout[-3000:]}\n--- stderr\n{out.stderr[-3000:]}"
    return out.stdout


@pytest.mark.slow
def test_wheel_installs_and_runs_outside_the_checkout(tmp_path):
    src = tmp_path / "src"
    shutil.copytree(ROOT, src, ignore=lambda d, names: [n for n in names if n in SKIP or n.endswith(".egg-info")
                                                        or n == "__pycache__"])
    dist = tmp_path / "dist"
    # pyproject's build requirements (setuptools, wheel) in pip's isolated build environment
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(dist), str(src)])
    (wheel,) = dist.glob("flexjax-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    for needed in ("flexjax/py.typed", "flexjax/experiments/modal_lqr.py", "flexjax/cli/main.py"):
        assert needed in names, needed
    assert any(n.endswith("dist-info/LICENSE") or "/licenses/LICENSE" in n for n in names), "no LICENSE"

    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)])
    site = pathlib.Path(sysconfig.get_paths(vars={"base": str(venv), "platbase": str(venv)})["purelib"])
    site.mkdir(parents=True, exist_ok=True)
    (site / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    py = venv / "bin" / "python"
    _run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "-q", str(wheel)])

    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    env.setdefault("JAX_PLATFORMS", "cpu")
    work = tmp_path / "work"
    work.mkdir()
    flexjax = str(venv / "bin" / "flexjax")
    where = _run([str(py), "-c", "import flexjax, sys; print(flexjax.__file__)"], cwd=work, env=env)
    assert str(venv) in where, where
    assert "simulate" in _run([flexjax, "--help"], cwd=work, env=env)
    _run([flexjax, "simulate", "--segments", "1", "--hold", "0.2", "--back", "0.2", "--out", "sim"], cwd=work, env=env)
    assert json.loads((work / "sim" / "summary.json").read_text())
    listing = _run([flexjax, "experiment", "--list"], cwd=work, env=env)
    assert "modal_lqr" in listing
    _run([flexjax, "experiment", "modal_lqr", "--quick", "--out", "exp"], cwd=work, env=env)
    assert (work / "exp" / "metrics.json").exists()
