"""bench: the benchmark sections behind ``flexjax bench`` (a table and JSON)."""

from flexjax._util.lazy import lazy_exports

_MODULES = """
flexjax.bench.bench: BenchConfig run_bench format_table
"""

_EXPORTS, __getattr__, __dir__ = lazy_exports(__name__, _MODULES)
__all__ = [*_EXPORTS]
