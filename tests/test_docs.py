"""Run the doc examples marked ``<!-- test -->`` in docs/*.md and README.md, and every Python block.

A marked ```python block runs in a fresh interpreter; a marked ```bash block
runs line by line, and only ``flexjax ...`` lines are allowed (short commands).
``<!-- test slow -->`` marks a block that trains or fits for minutes on a CPU: it runs with
``-m slow``. Each runs in a temporary folder, so ``out/...`` paths land there. Every ```python
block of docs/ and README.md must be marked (``test_every_python_block_is_tested``), except the
rendering example, which needs an OpenGL backend (``<!-- needs opengl -->``).
"""

import os
import pathlib
import re
import shlex
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
_BLOCK = re.compile(r"<!--\s*test(\s+slow)?\s*-->\s*\n```(python|bash)\n(.*?)```", re.S)
_PYTHON = re.compile(r"(<!--[^>]*-->\s*\n)?```python\n", re.S)  # every python block, with its marker


def _pages():
    return [*sorted(DOCS.glob("*.md")), ROOT / "README.md"]
_BASH = re.compile(r"```bash\n(.*?)```", re.S)  # every bash block, tested or not


def examples():
    out = []
    for page in _pages():
        for n, match in enumerate(_BLOCK.finditer(page.read_text())):
            slow, lang, code = match.groups()
            marks = [pytest.mark.slow] if slow else []
            out.append(pytest.param(lang, code, id=f"{page.stem}-{n}-{lang}", marks=marks))
    return out


def test_every_python_block_is_tested():
    untested = []
    for page in _pages():
        for match in _PYTHON.finditer(page.read_text()):
            marker = match.group(1) or ""
            if "test" not in marker and "needs opengl" not in marker:
                line = page.read_text()[: match.start()].count("\n") + 1
                untested.append(f"{page.name}:{line}")
    assert not untested, f"python blocks without a <!-- test --> marker: {untested}"


def test_docs_have_tested_examples():
    assert len(examples()) >= 5


def _env():
    env = dict(os.environ)
    env["PATH"] = str(pathlib.Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
    env.setdefault("JAX_PLATFORMS", "cpu")
    # the suite's persistent compile cache (tests/conftest.py), so that a second run is fast
    env.setdefault("JAX_COMPILATION_CACHE_DIR", str(ROOT / ".jax_cache"))
    env.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
    return env


@pytest.mark.parametrize("lang,code", examples())
def test_doc_example_runs(lang, code, tmp_path):
    if lang == "python":
        cmds = [[sys.executable, "-c", code]]
    else:
        lines = [ln.split(" #")[0].strip() for ln in code.splitlines() if ln.strip() and not ln.startswith("#")]
        assert all(ln.startswith("flexjax ") for ln in lines), f"only short flexjax commands are tested: {lines}"
        cmds = [[sys.executable, "-m", "flexjax.cli.main"] + shlex.split(ln)[1:] for ln in lines]
    for cmd in cmds:
        out = subprocess.run(cmd, cwd=tmp_path, env=_env(), capture_output=True, text=True, timeout=900)
        assert out.returncode == 0, f"{cmd[-1][:200]}\n--- stdout\n{out.stdout[-2000:]}\n--- stderr\n{out.stderr[-4000:]}"


def test_docs_only_name_existing_commands():
    from flexjax.cli.main import COMMANDS

    for page in DOCS.glob("*.md"):
        bash = "\n".join(_BASH.findall(page.read_text()))
        for name in re.findall(r"^flexjax ([a-z]+)", bash, re.M):
            assert name in COMMANDS, f"{page.name}: unknown command flexjax {name}"


def _flexjax_lines(text):
    """Every ``flexjax ...`` command line of the page's bash blocks, continuations joined."""
    for block in _BASH.findall(text):
        for line in block.replace("\\\n", " ").splitlines():
            line = line.split(" #")[0].strip()
            if line.startswith("flexjax ") and not any(c in line for c in "|;&$<>"):
                yield line


def test_every_documented_command_line_parses():
    # the untested examples too: a renamed or removed flag must not survive in the docs
    from flexjax.cli import main as cli

    pages = [*DOCS.glob("*.md"), DOCS.parent / "README.md", DOCS.parent / "BENCHMARKS.md"]
    checked = 0
    for page in pages:
        for line in _flexjax_lines(page.read_text()):
            args = shlex.split(line)[1:]
            try:
                cli.build_parser(load=args[0]).parse_args(args)
            except SystemExit as exc:  # argparse's error exit (2); --help exits 0
                assert exc.code == 0, f"{page.name}: {line}"
            checked += 1
    assert checked >= 30
