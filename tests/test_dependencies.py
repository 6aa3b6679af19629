"""Every third-party package that flexjax imports is declared in pyproject.toml (a dependency or an extra)."""

import ast
import functools
import importlib.metadata
import pathlib
import re
import sys
import tomllib

ROOT = pathlib.Path(__file__).resolve().parent.parent

# imported only to report whether it is installed (never needed to run flexjax)
# (the optional extra ``mjwarp`` declares them; CI does not install it)
PROBES = {"mujoco_warp": "flexjax bench's mjwarp section, inside try/except: skipped when not installed",
          "warp": "the same section's import of warp-lang, in the same try block"}


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _declared() -> set[str]:
    """Distributions in the dependencies and the user-facing extras (not ``dev``, the test set)."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    extras = {k: v for k, v in project["optional-dependencies"].items() if k != "dev"}
    reqs = list(project["dependencies"]) + [r for extra in extras.values() for r in extra]
    return {_norm(re.match(r"[A-Za-z0-9._-]+", r).group(0)) for r in reqs}


@functools.lru_cache(maxsize=1)
def _imported_modules() -> dict[str, set[str]]:
    """Top-level module -> files of flexjax/ that import it (absolute imports only)."""
    found: dict[str, set[str]] = {}
    for path in sorted((ROOT / "flexjax").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                found.setdefault(name.split(".")[0], set()).add(str(path.relative_to(ROOT)))
    return {m: f for m, f in found.items() if m != "flexjax" and m not in sys.stdlib_module_names}


def test_every_imported_third_party_package_is_declared():
    declared = _declared()
    dists = importlib.metadata.packages_distributions()  # module -> installed distributions providing it
    modules = _imported_modules()
    assert {"jax", "numpy", "mujoco", "PIL", "tqdm"} <= set(modules)  # the scan sees flexjax's imports
    problems = []
    for module, files in sorted(modules.items()):
        if module in PROBES:
            continue
        providers = {_norm(d) for d in dists.get(module, [])}
        if not providers:
            problems.append(f"{module} (imported in {', '.join(sorted(files))}) is not installed here; declare it")
        elif not providers & declared:
            problems.append(f"{module} (imported in {', '.join(sorted(files))}) comes from {', '.join(sorted(providers))}, "
                            "declared nowhere in pyproject.toml")
    assert not problems, "\n".join(problems)
    assert _norm("Pillow") in declared and "tqdm" in declared and "tensorboardx" in declared


def test_probes_are_really_guarded():
    # a probe stays one only while every import of it sits in a try block
    for module in PROBES:
        for rel in _imported_modules().get(module, ()):
            tree = ast.parse((ROOT / rel).read_text())
            guarded = {id(n) for t in ast.walk(tree) if isinstance(t, ast.Try) for b in t.body for n in ast.walk(b)}
            imports = [n for n in ast.walk(tree) if isinstance(n, (ast.Import, ast.ImportFrom))
                       and any((a.name if isinstance(n, ast.Import) else n.module or "").split(".")[0] == module
                               for a in (n.names if isinstance(n, ast.Import) else [n]))]
            assert imports and all(id(n) in guarded for n in imports), (module, rel)
