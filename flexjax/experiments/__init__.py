"""Controller, feed-forward and RL experiments run by ``flexjax experiment`` (registered in flexjax/cli/experiments_registry.py)."""
