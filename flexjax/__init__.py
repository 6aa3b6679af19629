"""flexjax: flexible-link robot arms in MuJoCo MJX, batched, differentiable, in JAX."""

from flexjax._util import xla_flags as _xla_flags

_xla_flags.apply()  # before JAX starts its CPU backend: see flexjax/_util/xla_flags.py

__version__ = "0.1.0"
