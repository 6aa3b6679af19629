"""The repository's text says what the product is, not how it was built.

Every tracked text file (raw benchmark output under benchmarks/results excepted) is scanned for
words of the project's development history and for paths outside the repository.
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
        if not name or name == THIS or name.startswith(SKIP_DIRS):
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
