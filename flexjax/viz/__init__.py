"""viz: plots (matplotlib, no display needed) and MuJoCo rendering to GIF / MP4."""

from flexjax._util.lazy import lazy_exports

_MODULES = """
flexjax.viz.render: configure_gl render_rollout write_video
flexjax.viz.plots: joint_angles strains spectrum training_progress
"""

_EXPORTS, __getattr__, __dir__ = lazy_exports(__name__, _MODULES)
__all__ = [*_EXPORTS]
