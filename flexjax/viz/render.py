"""Render rollouts of the segment-model arm to GIF / MP4, headless.

    frames = render_frames(model, qpos)                    # qpos [T, nq] -> frames [F, H, W, 3]
    frames = render_frames([m, m], [qpos_a, qpos_b], labels=["0.1 kg", "0.2 kg"],
                           strain=[eps_a, eps_b], strain_panel=True)
    write_video("out/arm.gif", frames, fps=30)          # .mp4: the video extra (imageio-ffmpeg)
    (ep,) = eval_episodes("out/run/eval", ["nominal"], [0])  # an episode that flexjax eval kept
    frames = render_frames(ep["model"], ep["qpos"], times=ep["t"], targets=ep["target"])

Each frame shows the arm as MuJoCo draws it (rigid segments at their elastic
joint angles, so the links bend), a target marker sphere and the trace of the
tip path (user geoms added to ``renderer.scene``). Several trajectories are
tiled side by side with labels; an optional panel on the right plots the root
strain with a cursor at the frame's time (matplotlib Agg).

Real bending is small (the root strain is of order 1e-5); ``bend_scale``
multiplies the elastic joint angles *for drawing only* so the shape is visible.

**OpenGL backend.** MuJoCo picks its GL backend from ``MUJOCO_GL`` when
``mujoco`` is first imported. Importing this module first (or running
``flexjax render``) sets it when unset: ``egl`` on a machine with an NVIDIA
GPU, else ``osmesa`` when libOSMesa is installed, else ``egl`` (Mesa), else
``glfw`` with a display. If no backend works, :class:`RenderBackendError`
explains what to install instead of a crash.

:func:`preview_step_experiment` is a fast C-MuJoCo stand-in for
:func:`flexjax.plants.simulate.run_step_experiment` (same model, same PI servo law,
no MJX compile: seconds instead of minutes on a CPU), for previews and tests.
"""

from __future__ import annotations

import ctypes.util
import glob
import os
import pathlib
import re
import sys

import numpy as np

NO_GL_MESSAGE = (
    "no OpenGL backend: install libosmesa6 (Debian/Ubuntu: apt-get install -y libosmesa6) "
    "and set MUJOCO_GL=osmesa, or set MUJOCO_GL=egl on a GPU machine"
)
_SPRING_JOINT = re.compile(r"^link\d+_s\d+_")
_PATCHED: str | None = None  # backend swapped in by _headless_fallback


class RenderBackendError(RuntimeError):
    """No working OpenGL backend for MuJoCo's offscreen renderer."""


# --- GL backend ------------------------------------------------------------------

def choose_gl_backend(environ=None) -> str | None:
    """The ``MUJOCO_GL`` value to use: the environment's if set, else a guess.

    Guess: ``egl`` with an NVIDIA device, ``osmesa`` if libOSMesa is found,
    ``egl`` if libEGL is found, ``glfw`` with a ``DISPLAY``; ``None`` if none.
    """
    env = os.environ if environ is None else environ
    if env.get("MUJOCO_GL"):
        return env["MUJOCO_GL"].lower().strip()
    forced = env.get("PYOPENGL_PLATFORM", "").lower()
    if forced in ("egl", "osmesa"):
        return forced
    if sys.platform == "darwin":
        return "cgl"
    if glob.glob("/dev/nvidia[0-9]*") and ctypes.util.find_library("EGL"):
        return "egl"
    if ctypes.util.find_library("OSMesa"):
        return "osmesa"
    if ctypes.util.find_library("EGL"):
        return "egl"
    if env.get("DISPLAY") or env.get("WAYLAND_DISPLAY"):
        return "glfw"
    return None


def configure_gl() -> str | None:
    """Set ``MUJOCO_GL`` from :func:`choose_gl_backend` if unset and mujoco not yet imported."""
    if "MUJOCO_GL" not in os.environ and "mujoco" not in sys.modules:
        choice = choose_gl_backend()
        if choice:
            os.environ["MUJOCO_GL"] = choice
    return os.environ.get("MUJOCO_GL")



def _mujoco():
    try:
        import mujoco
    except RuntimeError as exc:  # e.g. an invalid MUJOCO_GL value
        raise RenderBackendError(f"{NO_GL_MESSAGE} ({exc})") from exc
    return mujoco


def _headless_fallback(mujoco) -> bool:
    """mujoco was imported before MUJOCO_GL was chosen (glfw without display):
    swap in an offscreen context class. Returns True if one was installed."""
    gl = sys.modules.get("mujoco.rendering.classic.gl_context")
    if os.environ.get("MUJOCO_GL") or gl is None or getattr(gl, "_MUJOCO_GL", None) != "":
        return False  # an explicit MUJOCO_GL is the user's choice: honour it
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    choice = choose_gl_backend(env)
    if choice not in ("egl", "osmesa"):
        return False
    try:
        module = __import__(f"mujoco.{choice}", fromlist=["GLContext"])
    except Exception:  # noqa: BLE001 - any import failure means: no fallback
        return False
    gl.GLContext = module.GLContext
    global _PATCHED
    _PATCHED = choice
    return True


def make_renderer(model, height: int = 360, width: int = 480, samples: int | None = None):
    """A ``mujoco.Renderer`` (offscreen buffer enlarged as needed); call ``.close()``.

    ``samples``: multisample anti-aliasing; ``None`` = 0 under OSMesa (much
    faster software rendering; docs/design.md, "Rendering in software GL"),
    else the model's default (4).

    Raises:
      RenderBackendError: no OpenGL backend could create a context.
    """
    mujoco = _mujoco()
    model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), int(width))
    model.vis.global_.offheight = max(int(model.vis.global_.offheight), int(height))
    if samples is None:
        samples = 0 if os.environ.get("MUJOCO_GL", "").lower() == "osmesa" else int(model.vis.quality.offsamples)
    model.vis.quality.offsamples = int(samples)
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        # Headless, yet mujoco was imported before MUJOCO_GL was chosen (it
        # defaults to glfw): swap in an offscreen context *before* the first
        # attempt (a failed GLFW context cannot be retried in-process).
        _headless_fallback(mujoco)
    try:
        return _setup(mujoco, mujoco.Renderer(model, int(height), int(width)))
    except Exception as exc:  # noqa: BLE001 - FatalError, ImportError, AttributeError, ...
        raise RenderBackendError(
            f"{NO_GL_MESSAGE} (MUJOCO_GL={os.environ.get('MUJOCO_GL', '')!r}: {type(exc).__name__}: {exc})"
        ) from exc


def active_backend() -> str:
    """The MUJOCO_GL value mujoco's renderer uses in this process."""
    if _PATCHED:
        return _PATCHED
    gl = sys.modules.get("mujoco.rendering.classic.gl_context")
    name = getattr(gl, "_MUJOCO_GL", None) if gl is not None else None
    return name or os.environ.get("MUJOCO_GL", "") or "glfw"


def check_gl() -> str:
    """Create (and free) a tiny offscreen context; return the backend name.

    Raises:
      RenderBackendError: with :data:`NO_GL_MESSAGE` when none works.
    """
    mujoco = _mujoco()
    renderer = make_renderer(mujoco.MjModel.from_xml_string("<mujoco/>"), 16, 16)
    renderer.close()
    return active_backend()


def _setup(mujoco, renderer):
    # Shadows and reflections triple the cost of software (OSMesa) rendering
    # and add little to a thin arm; a brighter headlight replaces them.
    renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
    renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
    return renderer


def _brighten(model) -> None:
    model.vis.headlight.ambient[:] = np.maximum(model.vis.headlight.ambient, 0.35)
    model.vis.headlight.diffuse[:] = np.maximum(model.vis.headlight.diffuse, 0.6)


BACKGROUND = (236, 239, 243)


# --- kinematics helpers --------------------------------------------------------------

def _motor_qpos(model) -> list[int]:
    mujoco = _mujoco()
    out, n = [], 0
    while True:
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"j{n}_motor")
        if jid < 0:
            return out
        out.append(int(model.jnt_qposadr[jid]))
        n += 1


def qpos_from_joint_angles(model, q) -> np.ndarray:
    """qpos [T, nq] with the motor joints at ``q`` [T, nj] rad and all springs/drives at rest
    (a rigid picture: use it when a saved run has joint angles but no qpos)."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    qpos = np.tile(np.asarray(model.qpos0, dtype=float), (len(q), 1))
    qpos[:, _motor_qpos(model)] = q
    return qpos


def tip_positions(model, qpos) -> np.ndarray:
    """World position of the ``tip`` site for each row of ``qpos`` [T, nq] -> [T, 3] m."""
    mujoco = _mujoco()
    data = mujoco.MjData(model)
    site = model.site("tip").id
    out = np.empty((len(qpos), 3))
    for k, row in enumerate(np.asarray(qpos, dtype=float)):
        data.qpos[:] = row
        mujoco.mj_kinematics(model, data)
        out[k] = data.site_xpos[site]
    return out


def target_tip_positions(model, joint_targets) -> np.ndarray:
    """Tip position [T, 3] of the rigid arm at the joint targets [T, nj] (the marker of a step move)."""
    targets = np.atleast_2d(np.asarray(joint_targets, dtype=float))
    unique, inverse = np.unique(targets, axis=0, return_inverse=True)
    return tip_positions(model, qpos_from_joint_angles(model, unique))[np.ravel(inverse)]


def _scale_bending(model, qpos: np.ndarray, scale: float) -> np.ndarray:
    """Multiply the elastic (spring) joint angles by ``scale`` (ball joints: their rotation angle)."""
    if scale == 1.0:
        return qpos
    mujoco = _mujoco()
    qpos = qpos.copy()
    for j in range(model.njnt):
        if not _SPRING_JOINT.match(model.joint(j).name):
            continue
        adr = int(model.jnt_qposadr[j])
        if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_BALL:
            quat = qpos[adr:adr + 4] / np.linalg.norm(qpos[adr:adr + 4])
            angle = 2 * np.arctan2(np.linalg.norm(quat[1:]), quat[0])
            axis = quat[1:] / max(np.linalg.norm(quat[1:]), 1e-300)
            half = angle * scale / 2
            qpos[adr:adr + 4] = np.concatenate([[np.cos(half)], np.sin(half) * axis])
        else:
            qpos[adr] *= scale
    return qpos


# --- scene decoration -----------------------------------------------------------------

def _add_sphere(mujoco, scene, pos, radius, rgba):
    if scene.ngeom >= scene.maxgeom:
        return
    mujoco.mjv_initGeom(scene.geoms[scene.ngeom], mujoco.mjtGeom.mjGEOM_SPHERE, np.array([radius, 0, 0]),
                        np.asarray(pos, float), np.eye(3).ravel(), np.asarray(rgba, np.float32))
    scene.ngeom += 1


def _add_segment(mujoco, scene, a, b, width_px, rgba):
    # A GL line, not a capsule: capsules cost more than the whole frame in OSMesa (docs/design.md).
    if scene.ngeom >= scene.maxgeom:
        return
    geom = scene.geoms[scene.ngeom]
    mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_LINE, np.zeros(3), np.zeros(3), np.eye(3).ravel(),
                        np.asarray(rgba, np.float32))
    mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_LINE, width_px, np.asarray(a, float), np.asarray(b, float))
    scene.ngeom += 1


def default_camera(model, azimuth: float = 35.0, elevation: float = -12.0):
    """Free camera looking at the arm from the side (the pitch plane is y-z)."""
    mujoco = _mujoco()
    cam = mujoco.MjvCamera()
    mujoco.mjv_defaultFreeCamera(model, cam)
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    reach = float(data.site_xpos[model.site("tip").id][2])
    cam.lookat[:] = [0.0, 0.0, 0.4 * reach]
    cam.distance = 2.0 * reach
    cam.azimuth, cam.elevation = azimuth, elevation
    return cam


# --- strain panel -------------------------------------------------------------------------

class StrainPanel:
    """Root-strain time series with a cursor, drawn with matplotlib Agg into an RGB array."""

    def __init__(self, times, series, labels, height: int, width: int, title: str = "link-1 root strain"):
        import matplotlib

        matplotlib.use("Agg", force=False)
        from matplotlib.figure import Figure
        from matplotlib.backends.backend_agg import FigureCanvasAgg

        dpi = 100
        self.fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi)
        FigureCanvasAgg(self.fig)
        ax = self.fig.add_subplot(1, 1, 1)
        for t, eps, label in zip(times, series, labels):
            ax.plot(t, np.asarray(eps) * 1e6, lw=1.0, label=label)
        ax.set_xlabel("time [s]")
        ax.set_ylabel("strain [1e-6]")
        ax.set_title(title, fontsize=9)
        ax.grid(True, alpha=0.3)
        if any(labels):
            ax.legend(fontsize=7, loc="upper right")
        self.ax = ax
        self.cursor = ax.axvline(0.0, color="k", lw=1.0, animated=True)
        import warnings

        with warnings.catch_warnings():  # tiny panels cannot fit every label; that is fine
            warnings.simplefilter("ignore", UserWarning)
            self.fig.tight_layout()
        self.size = (height, width)
        # Blitting: draw the static plot once, then only the cursor per frame.
        self.fig.canvas.draw()
        self._background = self.fig.canvas.copy_from_bbox(self.fig.bbox)

    def image(self, t: float) -> np.ndarray:
        """The panel with its cursor at time ``t`` s, uint8 [height, width, 3]."""
        canvas = self.fig.canvas
        canvas.restore_region(self._background)
        self.cursor.set_xdata([t, t])
        self.ax.draw_artist(self.cursor)
        img = np.asarray(canvas.buffer_rgba())[..., :3]
        return _fit(img, *self.size)


def _fit(img: np.ndarray, height: int, width: int) -> np.ndarray:
    """Crop/pad an image to exactly [height, width, 3] (white padding)."""
    out = np.full((height, width, 3), 255, np.uint8)
    h, w = min(height, img.shape[0]), min(width, img.shape[1])
    out[:h, :w] = img[:h, :w]
    return out


def _label(img: np.ndarray, text: str) -> np.ndarray:
    from PIL import Image, ImageDraw, ImageFont

    pil = Image.fromarray(img)
    draw = ImageDraw.Draw(pil)
    try:
        font = ImageFont.load_default(size=max(12, img.shape[0] // 22))
    except TypeError:  # Pillow < 10.1
        font = ImageFont.load_default()
    draw.rectangle([0, 0, img.shape[1], max(18, img.shape[0] // 14)], fill=(255, 255, 255))
    draw.text((6, 2), text, fill=(20, 20, 20), font=font)
    return np.asarray(pil)


# --- frames ------------------------------------------------------------------------------------

def _as_list(x, n):
    if isinstance(x, (list, tuple)):
        if len(x) != n:
            raise ValueError(f"expected one entry per trajectory ({n}), got {len(x)}")
        return list(x)
    return [x] * n


def render_frames(
    model,
    qpos,
    *,
    dt: float = 0.002,
    times=None,
    fps: float = 30.0,
    speed: float = 1.0,
    height: int = 360,
    width: int = 480,
    targets=None,
    trace: bool = True,
    trace_points: int = 300,
    labels=None,
    strain=None,
    strain_panel: bool = False,
    bend_scale: float = 1.0,
    camera=None,
) -> np.ndarray:
    """Render trajectories to frames.

    Args:
      model: ``mujoco.MjModel`` (e.g. ``ArmPlant.mj_model`` or :func:`flexjax.model.mjcf.build_model`),
        or a list with one model per trajectory.
      qpos: [T, nq] joint positions every control step, or a list of them (tiled side by side).
      dt: time between qpos rows in s (used when ``times`` is None).
      times: [T] s per row (one array, or a list per trajectory).
      fps: frames per second of the video; ``speed``: simulated seconds per real second.
      height, width: size of each tile in pixels.
      targets: world target(s) in m: [3], [T, 3], or a list per trajectory; drawn as a green sphere.
      trace: draw the tip path so far (at most ``trace_points`` capsules).
      labels: text per tile.
      strain: [T] (or [T, k]) strain per trajectory for the side panel.
      strain_panel: add the strain panel on the right (needs ``strain``).
      bend_scale: multiply elastic joint angles for drawing (1 = true shape).
      camera: a ``mujoco.MjvCamera``; default :func:`default_camera`.

    Returns:
      uint8 frames [F, H, W', 3].
    """
    mujoco = _mujoco()
    trajs = [np.asarray(q, dtype=float) for q in (qpos if isinstance(qpos, (list, tuple)) else [qpos])]
    n = len(trajs)
    models = _as_list(model, n)
    for k, (m, q) in enumerate(zip(models, trajs)):
        if q.ndim != 2 or q.shape[1] != m.nq:
            raise ValueError(f"qpos[{k}]: expected shape [T, nq={m.nq}], got {q.shape}")
    if fps <= 0 or speed <= 0:
        raise ValueError(f"fps, speed: must be > 0, got {fps}, {speed}")
    if strain_panel and strain is None:
        raise ValueError("strain_panel: needs strain time series (strain=...)")
    tlist = [np.asarray(t, float) for t in _as_list(times, n)] if times is not None else [
        np.arange(len(q)) * dt for q in trajs]
    labels = _as_list(labels, n) if labels is not None else [""] * n
    t_end = min(t[-1] for t in tlist)
    frame_t = np.arange(0.0, t_end + 1e-12, speed / fps)
    tips = [tip_positions(m, q) for m, q in zip(models, trajs)]
    tgt = []
    for k, g in enumerate(_as_list(targets, n)):
        if g is None:
            tgt.append(None)
            continue
        g = np.asarray(g, float)
        tgt.append(np.broadcast_to(g, (len(trajs[k]), 3)) if g.ndim == 1 else g)

    panel = None
    if strain_panel:
        series = [np.asarray(s, float) for s in _as_list(strain, n)]
        panel = StrainPanel(tlist, series, labels, height, max(320, int(width * 0.8)))

    renderers = {}
    frames = []
    try:
        for m in models:
            _brighten(m)
            if id(m) not in renderers:
                renderers[id(m)] = (make_renderer(m, height, width), mujoco.MjData(m),
                                    camera if camera is not None else default_camera(m))
        for ft in frame_t:
            tiles = []
            for k, (m, q) in enumerate(zip(models, trajs)):
                renderer, data, cam = renderers[id(m)]
                i = int(min(np.searchsorted(tlist[k], ft - 1e-12), len(q) - 1))
                data.qpos[:] = _scale_bending(m, q[i], bend_scale)
                mujoco.mj_kinematics(m, data)
                renderer.update_scene(data, camera=cam)
                scene = renderer.scene
                if tgt[k] is not None:
                    _add_sphere(mujoco, scene, tgt[k][i], 0.02, (0.1, 0.8, 0.2, 0.6))
                if trace and i > 0:
                    idx = np.unique(np.linspace(0, i, min(i, trace_points) + 1).astype(int))
                    path = tips[k][idx]
                    for a, b in zip(path[:-1], path[1:]):
                        _add_segment(mujoco, scene, a, b, 3.0, (0.95, 0.55, 0.1, 1.0))
                img = renderer.render().copy()
                img[img.max(axis=-1) == 0] = BACKGROUND  # the clear colour is black
                tiles.append(_label(img, labels[k]) if labels[k] else img)
            row = _tile(tiles)
            if panel is not None:
                row = np.concatenate([row, panel.image(ft)], axis=1)
            frames.append(row)
    finally:
        for renderer, _, _ in renderers.values():
            renderer.close()
    return np.stack(frames)


def _tile(tiles: list[np.ndarray]) -> np.ndarray:
    """Side by side for up to 4 tiles, else a grid of ceil(sqrt(n)) columns."""
    n = len(tiles)
    cols = n if n <= 4 else int(np.ceil(np.sqrt(n)))
    rows = []
    for r in range(0, n, cols):
        chunk = tiles[r:r + cols]
        chunk += [np.full_like(tiles[0], 255)] * (cols - len(chunk))
        rows.append(np.concatenate(chunk, axis=1))
    return np.concatenate(rows, axis=0)


# --- video files ------------------------------------------------------------------------------

MP4_MISSING = ("out: .mp4 needs the imageio-ffmpeg wheel (its own ffmpeg binary, no system package): "
               "pip install 'flexjax[video]'; or write a .gif")


def write_video(path, frames, fps: float = 30.0) -> pathlib.Path:
    """Write frames [F, H, W, 3] uint8 to ``.gif`` (Pillow) or ``.mp4`` (H.264 through the ffmpeg binary
    of the ``imageio-ffmpeg`` wheel, the ``video`` extra; :data:`MP4_MISSING` when it is not installed)."""
    from flexjax._util.io import atomic_write

    path = pathlib.Path(path)
    frames = np.asarray(frames, dtype=np.uint8)
    if frames.ndim != 4 or frames.shape[-1] != 3 or len(frames) == 0:
        raise ValueError(f"frames: expected [F, H, W, 3] with F >= 1, got {frames.shape}")
    suffix = path.suffix.lower()
    if suffix == ".gif":
        from PIL import Image

        images = [Image.fromarray(f) for f in frames]

        def write(f):
            images[0].save(f, format="GIF", save_all=True, append_images=images[1:],
                           duration=max(10, int(round(1000 / fps))), loop=0)

        return atomic_write(path, write)
    if suffix == ".mp4":
        return _write_mp4(path, frames, fps)
    raise ValueError(f"out: suffix must be .gif or .mp4, got {path.name!r}")


def _write_mp4(path: pathlib.Path, frames: np.ndarray, fps: float) -> pathlib.Path:
    try:
        import imageio_ffmpeg
    except ImportError:
        raise ValueError(MP4_MISSING) from None
    h, w = frames.shape[1] // 2 * 2, frames.shape[2] // 2 * 2  # yuv420p wants even sizes
    if h == 0 or w == 0:
        raise ValueError(f"frames: .mp4 needs frames of at least 2x2 pixels, got {frames.shape[2]}x{frames.shape[1]}")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.mp4")  # atomic: the file appears complete or not at all
    try:
        writer = imageio_ffmpeg.write_frames(str(tmp), (w, h), fps=float(fps), codec="libx264", pix_fmt_in="rgb24",
                                             pix_fmt_out="yuv420p", macro_block_size=2, ffmpeg_log_level="error")
        writer.send(None)  # start ffmpeg
        try:
            for f in frames:
                writer.send(np.ascontiguousarray(f[:h, :w]).tobytes())
        finally:
            writer.close()
        os.replace(tmp, path)
    except Exception as exc:  # noqa: BLE001 - ffmpeg's own errors, reported with the file's name
        tmp.unlink(missing_ok=True)
        raise RuntimeError(f"ffmpeg (imageio-ffmpeg) failed to write {path}: {exc}") from exc
    return path


def render_rollout(path, model, qpos, fps: float = 30.0, **kwargs) -> pathlib.Path:
    """:func:`render_frames` + :func:`write_video`."""
    return write_video(path, render_frames(model, qpos, fps=fps, **kwargs), fps=fps)


# --- episodes kept by flexjax eval -----------------------------------------------------------

EVAL_SETS = ("nominal", "baseline", "held_out")


def eval_episodes(eval_dir, sets=("nominal",), episodes=(0,)) -> list[dict]:
    """Episodes of a ``flexjax eval`` folder that kept their joint trajectories, ready for :func:`render_frames`.

    ``eval_dir`` holds ``eval.json`` and ``trajectories.npz``; the first ``render_episodes`` episodes of
    each set there hold ``<set>_qpos`` [K, T, nq] and ``<set>_mjcf``, the MJCF of the episodes' arm
    ([1]: one arm for all, [K]: one per episode).
    ``sets``: of :data:`EVAL_SETS`; ``episodes``: indices into the kept ones.

    Returns one dict per (set, episode), sets outermost: ``model`` (``mujoco.MjModel`` of the
    episode's arm), ``qpos`` [T, nq], ``t`` [T] s (the state after each control step), ``tip`` [T, 3]
    m (the eval's recorded tip), ``target`` [3] m, ``strain`` [T] (the reward's strain channel) and
    ``label``.
    """
    import json

    mujoco = _mujoco()
    eval_dir = pathlib.Path(eval_dir)
    traj_path, json_path = eval_dir / "trajectories.npz", eval_dir / "eval.json"
    for f in (traj_path, json_path):
        if not f.is_file():
            raise ValueError(f"eval: {eval_dir} is not a flexjax eval folder (no {f.name})")
    summary = json.loads(json_path.read_text())
    dt = float(summary["dt"])
    if not sets:
        raise ValueError("set: name at least one of " + ", ".join(EVAL_SETS))
    if not episodes:
        raise ValueError("episodes: give at least one episode index")
    out = []
    with np.load(traj_path, allow_pickle=False) as data:
        for name in sets:
            if name not in EVAL_SETS:
                raise ValueError(f"set: {name!r} is not one of {', '.join(EVAL_SETS)}")
            if f"{name}_tip" not in data:
                raise ValueError(f"set: {eval_dir} has no {name!r} episodes (sets there: "
                                 f"{', '.join(s for s in EVAL_SETS if f'{s}_tip' in data)})")
            if f"{name}_qpos" not in data:
                raise ValueError(f"set: the {name!r} episodes in {eval_dir} kept no joint trajectories (the toy env "
                                 "has none; for the reach env run flexjax eval with --render-episodes N > 0)")
            qpos, xml = data[f"{name}_qpos"], data[f"{name}_mjcf"]
            kept = len(qpos)
            models = {}
            for e in episodes:
                if isinstance(e, bool) or not isinstance(e, (int, np.integer)) or not 0 <= e < kept:
                    raise ValueError(f"episodes: {e!r} is not a kept {name} episode; kept: 0 to {kept - 1} (flexjax "
                                     "eval --render-episodes keeps more)")
                text = str(xml[e if len(xml) > 1 else 0])
                if text not in models:
                    models[text] = mujoco.MjModel.from_xml_string(text)
                T = qpos.shape[1]
                out.append(dict(model=models[text], qpos=np.asarray(qpos[e], float), t=dt * np.arange(1, T + 1),
                                tip=np.asarray(data[f"{name}_tip"][e], float),
                                target=np.asarray(data[f"{name}_target"][e], float),
                                strain=np.asarray(data[f"{name}_strain"][e], float) if f"{name}_strain" in data
                                else None,
                                label=f"{name.replace('_', '-')} episode {e}"))
    return out


# --- a fast C-MuJoCo preview of the step experiment ------------------------------------------

def preview_step_experiment(spec, params, experiment, margin: float = 0.5) -> dict:
    """Run :class:`flexjax.plants.simulate.StepExperiment` in C MuJoCo, no MJX compile.

    Same model (:func:`flexjax.model.mjcf.build_model` at the plant's physics step)
    and the same PI servo with velocity feedback and anti-windup as
    ``ArmPlant(action_mode="target")``, evaluated every physics substep; for
    previews and rendering. The MJX run (:func:`flexjax.plants.simulate.run_step_experiment`)
    remains the reference.

    Returns:
      dict with ``t`` [T] s, ``target`` [T, nj] rad, ``qpos`` [T, nq],
      ``q`` [T, nj] output-side angles, ``strain`` [T, nl, 2] root strain
      M / (Z E), each observed before the control step (as the MJX rollout).
    """
    mujoco = _mujoco()
    from flexjax.model.layout import Layout
    from flexjax.model.mjcf import SENSORS_PER_LINK, build_model
    from flexjax.model.params import section_moduli
    from flexjax.model.timestep import choose_timestep

    if len(experiment.moves) != spec.n_joints:
        raise ValueError(f"moves: need one angle per actuated joint ({spec.n_joints}), got {len(experiment.moves)}")
    choice = choose_timestep(spec, params, margin, include_servo=True)
    model = build_model(spec, params, timestep=choice.physics_dt)
    data = mujoco.MjData(model)
    layout = Layout.of(spec)
    mq, md = np.array(layout.motor_qpos()), np.array(layout.motor_dofs())
    dq = np.array(layout.drive_qpos()) if spec.drive_compliance else None
    kp, ki, kd = (np.asarray(getattr(params, f), float) for f in ("servo_kp", "servo_ki", "servo_kd"))
    limit = np.asarray(params.torque_limit, float)
    ez = np.asarray(params.youngs_modulus, float)[:, None] * np.asarray(section_moduli(spec, params), float)
    targets = experiment.targets(spec.control_dt)
    nl = spec.n_links
    T = len(targets)
    out = dict(t=np.arange(T) * spec.control_dt, target=targets, qpos=np.empty((T, model.nq)),
               q=np.empty((T, spec.n_joints)), strain=np.empty((T, nl, 2)))
    integral = np.zeros(spec.n_joints)
    h = choice.physics_dt
    for k in range(T):
        mujoco.mj_forward(model, data)
        torque = data.sensordata[: nl * SENSORS_PER_LINK].reshape(nl, SENSORS_PER_LINK)[:, 3:]
        out["strain"][k] = torque[:, :2] / ez
        out["qpos"][k] = data.qpos
        out["q"][k] = data.qpos[mq] + (data.qpos[dq] if dq is not None else 0.0)
        for _ in range(choice.substeps):
            error = targets[k] - data.qpos[mq]
            new_integral = integral + error * h
            raw = kp * error + ki * new_integral - kd * data.qvel[md]
            data.ctrl[:] = np.clip(raw, -limit, limit)
            integral = np.where(np.abs(raw) > limit, integral, new_integral)
            mujoco.mj_step(model, data)
    if not np.all(np.isfinite(out["qpos"])):
        raise FloatingPointError("preview simulation produced NaN/inf")
    out["model"] = model
    return out
