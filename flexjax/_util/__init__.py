"""flexjax._util."""
