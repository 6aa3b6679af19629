"""Private helpers of flexjax (io, validation, precision, XLA options, the mjx import,
device parallelism); not part of the public API."""
