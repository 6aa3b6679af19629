"""bench: the benchmark sections behind ``flexjax bench`` (a table and JSON)."""

from flexjax._util.lazy import lazy_exports

_EXPORTS = {
    "BenchConfig": "flexjax.bench.bench",
    "run_bench": "flexjax.bench.bench",
    "format_table": "flexjax.bench.bench",
}

__all__ = [*_EXPORTS]
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
