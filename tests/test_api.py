"""Every public name docs/api.md lists is importable from the package it is listed under, and every
package's ``__all__`` is listed there."""

import importlib
import pathlib
import re

DOC = pathlib.Path(__file__).resolve().parent.parent / "docs" / "api.md"


def _listed() -> dict[str, list[str]]:
    text = DOC.read_text()
    section = text.split("## Public names", 1)[1].split("\n## ", 1)[0]
    out = {}
    for line in section.splitlines():
        m = re.match(r"- `(flexjax[\w.]*)`: (.*)", line)
        if m:
            out[m.group(1)] = re.findall(r"`(\w+)`", m.group(2))
    return out


def test_every_listed_name_imports():
    listed = _listed()
    assert "flexjax" in listed and len(listed) >= 8
    for package, names in listed.items():
        module = importlib.import_module(package)
        for name in names:
            assert getattr(module, name) is not None, f"{package}.{name}"


def test_the_list_matches_each_package_all():
    for package, names in _listed().items():
        exported = [n for n in importlib.import_module(package).__all__ if n != "__version__"]
        assert sorted(names) == sorted(exported), package
