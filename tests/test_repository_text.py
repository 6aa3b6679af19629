"""The repository's text says what the product is, not how it was built.

Every tracked text file (raw benchmark output under benchmarks/results excepted; the READMEs
there are scanned) is scanned for words of the project's development history and for paths outside
the repository.
"""

import pathlib
import re
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
SKIP_DIRS = ("benchmarks/results/",)
THIS = "tests/test_repository_text.py"

# development history (case-insensitive)
HISTORY = {
    "a numbered session": r"\bsession \d",
    "a dated session": r"\bsession of \d{4}-",
    "an issue number": r"\bissue #\d",
    "a device call": r"\bdevice calls?\b",
    "an earlier try": r"\bearlier try",
    "struck-through text": r"~~",
    "open items": r"\bopen items\b",
    "a figure still to be measured": r"\bto be measured\b",
}
# paths outside the repository: everywhere, and /tmp/ in the docs
OUTSIDE = {"../shared": r"\.\./shared", "/work/": r"(?<![\w.])/work/",
           "a section of a specification outside the repository": r"\bSPEC (?:§|section )\d"}
OUTSIDE_IN_DOCS = {"/tmp/": r"(?<![\w.])/tmp/"}

# Files allowed a hit, with the reason in a comment; none today (the test fails on a stale entry too).
SPEC = "a section of a specification outside the repository"
ALLOWED: dict[str, set[str]] = {}


def _tracked_text_files():
    out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, text=True)
    if out.returncode != 0:
        pytest.skip("not a git checkout")
    for name in out.stdout.split("\0"):
        if not name or name == THIS or (name.startswith(SKIP_DIRS) and not name.endswith(".md")):
            continue
        path = ROOT / name
        if not path.is_file():
            continue
        data = path.read_bytes()
        if b"\0" in data:
            continue
        try:
            yield name, data.decode("utf-8")
        except UnicodeDecodeError:
            continue


def _hits(name: str, text: str) -> set[str]:
    rules = {**HISTORY, **OUTSIDE}
    if name.endswith(".md"):
        rules.update(OUTSIDE_IN_DOCS)
    return {what for what, pattern in rules.items() if re.search(pattern, text, re.I)}


def test_no_development_history_or_outside_paths():
    bad, seen = [], {}
    for name, text in _tracked_text_files():
        hits = _hits(name, text)
        seen[name] = hits
        extra = hits - ALLOWED.get(name, set())
        for what in sorted(extra):
            pattern = {**HISTORY, **OUTSIDE, **OUTSIDE_IN_DOCS}[what]
            lines = [i + 1 for i, line in enumerate(text.splitlines()) if re.search(pattern, line, re.I)]
            bad.append(f"{name}: {what} (lines {lines[:10]})")
    assert not bad, "\n".join(bad)
    stale = {n: w - seen.get(n, set()) for n, w in ALLOWED.items() if w - seen.get(n, set())}
    assert not stale, f"allowlist entries no longer needed (remove them): {stale}"


def test_the_patterns_catch_what_they_name():
    assert _hits("x.py", "measured in session 12 (issue #6)") == {"a numbered session", "an issue number"}
    assert _hits("x.md", "an earlier try, ~~old~~, see ../shared/SPEC.md and /tmp/out") == {
        "an earlier try", "struck-through text", "../shared", "/tmp/"}
    assert _hits("x.py", "OUT=/tmp/out") == set()
    assert _hits("x.md", "Session of 2026-12-18 (evening)") == {"a dated session"}
    assert _hits("x.py", "the SPEC §4 beam") == {"a section of a specification outside the repository"}
    assert _hits("x.md", "two device calls; Open items; GPU: to be measured") == {
        "a device call", "open items", "a figure still to be measured"}


# ---- measured figures in flexjax's docstrings and comments ---------------------------------------
# Docstrings and comments say what the code does and why; a measured figure (a speed, a run or
# compile time, a speed-up, a memory size, a card, a date) goes stale there, so it lives in
# docs/design.md or BENCHMARKS.md and the docstring names the section. Physical quantities
# (a 2 ms control step, a 10 s decay, 5x the rod mass) are not figures of a measurement: a time
# counts only beside a word of computing (compile, ran, took, fused, ...).
_NUM = r"\d+(?:\.\d+)?(?:e[+-]?\d+)?"
_TIME = rf"{_NUM}(?:\s*-\s*{_NUM})?\s*(?:s|ms|µs|us|min|minutes?|seconds?|hours?)\b"
_COMPUTING = (r"\b(?:compil\w*|ran|runs in|run time|took|takes|wall[- ]clock|per gradient|finish\w*|"
              r"faster|slower|fused|unfused|launch\w*|dispatch\w*|profiled?|benchmark\w*)\b")
FIGURES = {
    "a speed": rf"{_NUM}\s*(?:(?:control|env|physics|training|sim)\s+)?(?:steps?|frames|it)(?:/s\b| per second\b)",
    "a speed-up": (rf"{_NUM}\s*(?:[x×]|times)\s*(?:faster|slower|speed-?up)|\bspeed-?up of {_NUM}|"
                   rf"{_NUM}\s*[x×](?!\s*\d)[^.;]{{0,30}}\b(?:C MuJoCo|the env steps/s|a whole frame|one env's time)|"
                   rf"\bcosts? (?:about )?{_NUM}\s*[x×](?!\s*\d)"),
    "a memory size": rf"{_NUM}\s*(?:[KMGT]i?B|kB)\b",
    "a card": r"\b(?:[AHV]100|H200|B200|A10G|L40S?|RTX ?\d{4}|TPU ?v\d)\b",
    "a date": r"\b20\d\d-[01]\d-[0-3]\d\b",
}
_TIMED = re.compile(rf"{_COMPUTING}.{{0,90}}?{_TIME}|{_TIME}.{{0,90}}?{_COMPUTING}", re.I | re.S)

# (path, what): allowed, with the reason
FIGURES_ALLOWED = {
    # the block size is derived from the H100's 132 multiprocessors: a property of the card, not a measurement
    ("flexjax/plants/fused_dynamics.py", "a card"),
}


def _code_text(source: str) -> list[tuple[int, str]]:
    """(first line, text) of every docstring and of every run of consecutive comment lines."""
    import ast
    import io
    import tokenize

    blocks, run, last = [], [], -2
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type != tokenize.COMMENT:
            continue
        line = tok.start[0]
        if run and line != last + 1:
            blocks.append(run)
            run = []
        run.append((line, tok.string.lstrip("#").strip()))
        last = line
    if run:
        blocks.append(run)
    out = [(b[0][0], " ".join(t for _, t in b)) for b in blocks]
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            doc = ast.get_docstring(node, clean=True)
            if doc:
                out.append((node.body[0].lineno, " ".join(doc.split())))
    return out


def _figures(text: str) -> set[str]:
    hits = {what for what, pattern in FIGURES.items() if re.search(pattern, text, re.I)}
    if _TIMED.search(text):
        hits.add("a run or compile time")
    return hits


def test_no_measured_figures_in_docstrings_or_comments():
    bad, seen = [], set()
    for name, text in _tracked_text_files():
        if not (name.startswith("flexjax/") and name.endswith(".py")):
            continue
        for line, block in _code_text(text):
            for what in sorted(_figures(block)):
                seen.add((name, what))
                if (name, what) not in FIGURES_ALLOWED:
                    bad.append(f"{name}:{line}: {what}: {block[:160]}")
    assert not bad, ("measured figures belong in docs/design.md or BENCHMARKS.md; name the section "
                     "in the docstring instead:\n" + "\n".join(bad))
    stale = FIGURES_ALLOWED - seen
    assert not stale, f"allowlist entries no longer needed (remove them): {stale}"


def test_the_figure_patterns_catch_figures_and_pass_physics():
    figures = {
        "ran 3.09e6 control steps/s at batch 65536": {"a speed"},
        "training 951 -> 3560 env steps/s": {"a speed"},
        "reverse mode ran the gradient 2x faster": {"a speed-up"},
        "it ran 2-6x slower on a CPU": {"a speed-up"},
        "9.7x C MuJoCo on 16 cores": {"a speed-up"},
        "a batch of 7 rollouts costs about 1.7x one": {"a speed-up"},
        "300 capsules cost 3x a whole frame": {"a speed-up"},
        "the chain step compiled in 3 s": {"a run or compile time"},
        "3.2 s fused, 2.8 ms with the pass disabled": {"a run or compile time"},
        "folded op by op, 11 s for the modal step matrices, once compiled 0.002 s": {"a run or compile time"},
        "did not finish in 10 minutes": {"a run or compile time"},
        "temp memory 156 MiB": {"a memory size"},
        "on one H200 the gradient": {"a card"},
        "(benchmarks/results/h100-2026-12-22/fused)": {"a date", "a card"},
    }
    for text, want in figures.items():
        assert _figures(text) == want, text
    physics = [
        "One control period (2 ms) under action",
        "episode_length: control steps per episode (500 x 2 ms, the paper's).",
        "a 10 s decay of the first mode, 3 / 10 / 20 Hz",
        "tip masses 0 ... 5x the rod mass; observer poles 5x the fastest plant mode",
        "2 x 200 ReLU hidden layers; 0.5-1.5x the nominal",
        "87.00 rad/s (3.6, 14.6, 27.5 % lower); beta = 2.5e5; within 1e-11",
        "grad_steps: control steps of the differentiated rollout (1000 = 2 s).",
        "held for 20 ms it moves the arm; from 0.5 s after each step",
        "the compile takes minutes on a CPU",
        "fit to its measured modes: 3 and 10 Hz and a 10 s decay of the first",
    ]
    for text in physics:
        assert _figures(text) == set(), text
    blocks = _code_text('"""Module doc, 3.09e6 steps/s."""\nx = 1  # a comment\n\n# and its\n# second run\n')
    assert [b for _, b in blocks] == ["a comment", "and its second run", "Module doc, 3.09e6 steps/s."]
