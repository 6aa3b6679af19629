"""viz: plots (matplotlib, no display needed) and MuJoCo rendering to GIF / MP4."""

from flexjax._util.lazy import lazy_exports

_EXPORTS = {
    "configure_gl": "flexjax.viz.render",
    "render_rollout": "flexjax.viz.render",
    "write_video": "flexjax.viz.render",
    "joint_angles": "flexjax.viz.plots",
    "strains": "flexjax.viz.plots",
    "spectrum": "flexjax.viz.plots",
    "training_progress": "flexjax.viz.plots",
}

__all__ = [*_EXPORTS]
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
