"""Headless rendering (OSMesa on CPU): frames show the arm, move with it, and the
no-GL path fails with a clear message. C MuJoCo drives the model, no MJX compile."""

import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from flexjax.viz import render

render.configure_gl()  # MUJOCO_GL before mujoco is imported (if it is not yet)
from flexjax.model.params import sasaki_two_link
from flexjax.plants.simulate import StepExperiment

ROOT = pathlib.Path(__file__).resolve().parent.parent
FLEXJAX = [sys.executable, "-m", "flexjax.cli.main"]


@pytest.fixture(scope="module")
def run():
    spec, params = sasaki_two_link(segments=2)
    return spec, params, render.preview_step_experiment(spec, params, StepExperiment(t_move=0.05, hold=0.4, back=0.1))


@pytest.mark.xdist_group("render_run")  # one worker builds the module fixture once
def test_frames_not_blank_and_follow_the_arm(run):
    spec, params, r = run
    model = r["model"]
    targets = render.target_tip_positions(model, r["target"])
    frames = render.render_frames(model, r["qpos"], times=r["t"], fps=20, height=120, width=160, targets=targets)
    assert frames.shape == (11, 120, 160, 3) and frames.dtype == np.uint8
    gray = frames.astype(float).mean(axis=-1)
    assert gray.reshape(len(frames), -1).std(axis=1).min() > 10.0  # not blank
    # the arm moves: a frame during the move differs from the first (at rest)
    diff = np.abs(frames[6].astype(float) - frames[0].astype(float)).mean()
    assert diff > 0.5, diff
    # consecutive frames during the move change too
    assert np.abs(frames[4].astype(float) - frames[3].astype(float)).mean() > 0.05
    # the green target marker is visible once the target moves away from the tip
    green = (frames[6, ..., 1] > 150) & (frames[6, ..., 0] < 100) & (frames[6, ..., 2] < 100)
    assert green.sum() > 5


@pytest.mark.xdist_group("render_run")
def test_tiles_labels_and_strain_panel(run):
    spec, params, r = run
    model = r["model"]
    eps = r["strain"][:, 0, 0]
    frames = render.render_frames([model, model], [r["qpos"], r["qpos"][::-1].copy()], times=r["t"], fps=10,
                                  height=100, width=140, labels=["a", "b"], strain=[eps, eps], strain_panel=True)
    assert frames.shape[1] == 100 and frames.shape[2] == 2 * 140 + 320
    # the two tiles show different postures (one is played backwards)
    assert np.abs(frames[1, :, :140].astype(float) - frames[1, :, 140:280].astype(float)).mean() > 0.5
    # the panel's cursor moves with time
    panel = frames[:, :, 280:].astype(float)
    assert np.abs(panel[0] - panel[-1]).mean() > 0.05
    with pytest.raises(ValueError, match="strain_panel"):
        render.render_frames(model, r["qpos"], strain_panel=True)
    with pytest.raises(ValueError, match="qpos"):
        render.render_frames(model, r["qpos"][:, :3])


@pytest.mark.xdist_group("render_run")
def test_bend_scale_scales_only_spring_joints(run):
    spec, params, r = run
    model = r["model"]
    q = r["qpos"][10]
    scaled = render._scale_bending(model, q, 3.0)
    springs = [model.jnt_qposadr[j] for j in range(model.njnt) if model.joint(j).name.startswith("link")]
    others = [a for a in range(model.nq) if a not in springs]
    np.testing.assert_allclose(scaled[springs], 3.0 * q[springs])
    np.testing.assert_allclose(scaled[others], q[others])


@pytest.mark.xdist_group("render_run")
def test_write_gif_and_mp4(tmp_path, run):
    frames = np.random.default_rng(0).integers(0, 255, (4, 31, 41, 3), dtype=np.uint8)
    gif = render.write_video(tmp_path / "a.gif", frames, fps=10)
    from PIL import Image

    with Image.open(gif) as im:
        assert im.n_frames == 4 and im.size == (41, 31)
    with pytest.raises(ValueError, match="suffix"):
        render.write_video(tmp_path / "a.avi", frames)


def test_mp4_from_the_imageio_ffmpeg_wheel(tmp_path):
    ffmpeg = pytest.importorskip("imageio_ffmpeg")  # the video extra (in dev)
    # smooth frames (H.264 is lossy): a bright square moving right on a gradient; odd sizes are cropped even
    y, x = np.mgrid[0:31, 0:41]
    frames = np.stack([np.stack([4 * x, 6 * y, np.full_like(x, 90)], axis=-1) for _ in range(5)]).astype(np.uint8)
    for k in range(5):
        frames[k, 10:20, 5 + 6 * k:15 + 6 * k] = 250
    mp4 = render.write_video(tmp_path / "a.mp4", frames, fps=10)
    reader = ffmpeg.read_frames(str(mp4))
    meta = next(reader)
    back = np.stack([np.frombuffer(f, np.uint8).reshape(30, 40, 3) for f in reader])
    assert meta["size"] == (40, 30) and len(back) == 5
    assert np.abs(back.astype(float) - frames[:, :30, :40]).mean() < 8.0  # the same pictures, up to compression
    # the square moved: the decoded frames are the frames in their order
    assert np.abs(back[4].astype(float) - back[0]).mean() > 5.0
    assert not list(tmp_path.glob(".*tmp*"))  # written atomically, nothing left behind


def test_mp4_without_the_video_extra_names_it(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # import fails as if not installed
    frames = np.zeros((2, 8, 8, 3), np.uint8)
    with pytest.raises(ValueError, match=r"flexjax\[video\]"):
        render.write_video(tmp_path / "a.mp4", frames)
    assert not (tmp_path / "a.mp4").exists()


def test_cli_simulate_compare_and_npz(tmp_path):
    from flexjax.cli.main import main

    out = tmp_path / "r.gif"
    rc = main(["render", "--from", "simulate", "--engine", "mujoco", "--segments", "2", "--hold", "0.2", "--back",
               "0.1", "--fps", "10", "--size", "96x72", "--strain-panel", "--compare", "tip_mass=0.1,0.2",
               "--save-npz", "--out", str(out)])
    assert rc == 0 and out.exists()
    data = np.load(tmp_path / "r.npz")
    assert data["qpos"].ndim == 3 and data["qpos"].shape[0] == 2
    again = tmp_path / "again.gif"
    assert main(["render", "--npz", str(tmp_path / "r.npz"), "--size", "96x72", "--fps", "5", "--out", str(again)]) == 0
    assert again.exists()
    assert main(["render", "--from", "simulate", "--engine", "mujoco", "--compare", "bogus=1", "--out", str(out)]) == 2


def _no_gl(env_update, cmd):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env.update(env_update)
    return subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env, timeout=120)


def test_no_gl_backend_gives_a_clear_error(tmp_path):
    out = _no_gl({"MUJOCO_GL": "not-a-backend"},
                 FLEXJAX + ["render", "--from", "simulate", "--engine", "mujoco", "--out", str(tmp_path / "x.gif")])
    assert out.returncode == 1, out.stderr
    assert "no OpenGL backend" in out.stderr and "libosmesa6" in out.stderr
    assert "Traceback" not in out.stderr
    # glfw without a display: the library call raises RenderBackendError, not a crash
    code = ("from flexjax.viz import render\n"
            "try:\n    render.check_gl()\nexcept render.RenderBackendError as e:\n    print('CLEAR', e)\n")
    out = _no_gl({"MUJOCO_GL": "glfw"}, [sys.executable, "-c", code])
    assert out.returncode == 0 and "CLEAR no OpenGL backend" in out.stdout, out.stdout + out.stderr


def test_backend_choice_respects_environment():
    assert render.choose_gl_backend({"MUJOCO_GL": "EGL"}) == "egl"
    assert render.choose_gl_backend({"PYOPENGL_PLATFORM": "osmesa"}) == "osmesa"


def test_preview_matches_the_simulated_rollout():
    # flexjax simulate's rollout (default dynamics: the chain step, jitted with CPU fusion on) against
    # the C MuJoCo preview; 10 s on a 2-core CPU (with mjx.step this was a slow test)
    import jax

    from flexjax.plants.simulate import run_step_experiment

    spec, params = sasaki_two_link(segments=1)
    ex = StepExperiment(hold=0.3, back=0.1)
    with jax.enable_x64(True):
        sim_run = run_step_experiment(spec, params, ex, verbose=False, return_qpos=True)
    preview = render.preview_step_experiment(spec, params, ex)
    np.testing.assert_allclose(preview["qpos"], sim_run["qpos"], atol=1e-8)
    np.testing.assert_allclose(preview["strain"], sim_run["strain"], atol=1e-10)


def test_compare_arms_in_one_vmapped_rollout_match_the_c_preview_each():
    # flexjax render --engine mjx --compare: several arms in one vmapped, jitted rollout (the chain step,
    # CPU fusion on, as flexjax simulate) against C MuJoCo's preview of each arm alone
    import types

    import jax

    from flexjax.cli.commands.render import _simulate

    spec, params = sasaki_two_link(segments=1)
    arms = [params.replace(tip_mass=np.asarray(m)) for m in (0.05, 0.2)]
    ex = StepExperiment(hold=0.3, back=0.1)
    with jax.enable_x64(True):
        runs = _simulate(types.SimpleNamespace(engine="mjx"), spec, arms, ex)
    assert len(runs) == 2
    for arm, r in zip(arms, runs):
        preview = render.preview_step_experiment(spec, arm, ex)
        np.testing.assert_allclose(preview["qpos"], r["qpos"], atol=1e-8)
        np.testing.assert_allclose(preview["strain"], r["strain"], atol=1e-10)
    assert np.abs(runs[0]["strain"] - runs[1]["strain"]).max() > 1e-7  # the tip masses differ, so do the strains


@pytest.fixture(scope="module")
def eval_dir(tmp_path_factory):
    """``flexjax eval`` of a fixed policy on a 1-segment arm (chain step, torque actions: one compiled
    rollout, no baseline), 3 episodes of 80 steps, the first 2 kept for rendering."""
    import jax

    from flexjax.cli.main import main
    from flexjax.rl.agents import networks as nets
    from flexjax.rl.envs.reach import ReachEnv, ReachConfig
    from flexjax.plants.arm_config import ArmConfig
    from flexjax.rl.export import export_policy

    tmp = tmp_path_factory.mktemp("eval")
    env = ReachEnv(ReachConfig(arm=ArmConfig(segments=1, dynamics="chain"), episode_length=80, action_mode="torque"))
    layers = nets.mlp_init(jax.random.PRNGKey(1), [env.observation_size, 8, env.action_size], final_scale=0.3)
    layers[-1]["b"] = layers[-1]["b"] + 0.3  # a steady push: the arm swings visibly within 0.16 s
    path = export_policy(tmp / "policy.npz", {"layers": layers},
                         meta={"env": "reach", "segments": 1, "episode_length": 80, "action_mode": "torque",
                               "dynamics": "chain", "reward": "r14", "beta": 2.5e5})
    out = tmp / "eval"
    assert main(["eval", "--policy", str(path), "--episodes", "3", "--held-out", "0", "--render-episodes", "2",
                 "--quiet", "--out", str(out)]) == 0
    return out


@pytest.mark.xdist_group("render_eval")
def test_eval_keeps_float32_joint_trajectories_of_the_first_episodes(eval_dir):
    data = np.load(eval_dir / "trajectories.npz")
    qpos, tip = data["nominal_qpos"], data["nominal_tip"]
    assert qpos.dtype == np.float32 and qpos.shape[:2] == (2, 80) and tip.shape[:2] == (3, 80)
    assert data["nominal_mjcf"].shape == (1,) and "<mujoco" in str(data["nominal_mjcf"][0])  # one nominal arm
    # the rendered motion is the episode's own: the tip that MuJoCo's kinematics puts at the stored qpos
    # (on the stored MJCF) is the tip the eval recorded from the MJX arm at every step
    for e, ep in enumerate(render.eval_episodes(eval_dir, ["nominal"], [0, 1])):
        np.testing.assert_allclose(render.tip_positions(ep["model"], ep["qpos"]), tip[e], atol=2e-6)
        np.testing.assert_array_equal(ep["target"], data["nominal_target"][e])
        assert ep["label"] == f"nominal episode {e}"
    assert np.ptp(tip[0], axis=0).max() > 0.05  # the arm moves (m), so the check above is not about a still arm
    with pytest.raises(ValueError, match="episodes: 2 is not a kept nominal episode; kept: 0 to 1"):
        render.eval_episodes(eval_dir, ["nominal"], [2])
    with pytest.raises(ValueError, match="set: .* no 'held_out' episodes"):
        render.eval_episodes(eval_dir, ["held_out"], [0])



@pytest.mark.xdist_group("render_eval")
def test_eval_episodes_take_each_held_out_arm_its_own_model(eval_dir, tmp_path):
    import json

    data = dict(np.load(eval_dir / "trajectories.npz"))
    xml = str(data["nominal_mjcf"][0])
    import re

    # episode 1's arm: the same, with its tip site 5 cm further out along the last segment
    longer = re.sub(r'(<site name="tip" pos="0 0 )([^"]+)"', lambda m: f'{m.group(1)}{float(m.group(2)) + 0.05}"', xml)
    assert longer != xml
    held = {f"held_out_{k[len('nominal_'):]}": v for k, v in data.items() if k.startswith("nominal_")}
    held["held_out_mjcf"] = np.array([xml, longer])
    np.savez(tmp_path / "trajectories.npz", **held)
    (tmp_path / "eval.json").write_text(json.dumps({"dt": json.loads((eval_dir / "eval.json").read_text())["dt"]}))
    a, b = render.eval_episodes(tmp_path, ["held_out"], [1, 1])[0], render.eval_episodes(tmp_path, ["held_out"], [0])[0]
    assert a["label"] == "held-out episode 1"
    tip_a, tip_b = render.tip_positions(a["model"], a["qpos"][:1]), render.tip_positions(b["model"], a["qpos"][:1])
    assert abs(np.linalg.norm(tip_a - tip_b) - 0.05) < 1e-9  # episode 1 is drawn on its own arm


@pytest.mark.xdist_group("render_eval")
def test_render_from_eval_draws_the_episodes_with_target_and_trace(eval_dir, tmp_path):
    (ep,) = render.eval_episodes(eval_dir, ["nominal"], [0])
    frames = render.render_frames(ep["model"], ep["qpos"], times=ep["t"], fps=25, height=120, width=160,
                                  targets=ep["target"]).astype(int)
    assert frames.shape == (5, 120, 160, 3)  # 0.16 s at 25 frames/s
    assert frames.reshape(len(frames), -1).std(axis=1).min() > 10.0  # not blank
    assert np.abs(frames[-1] - frames[0]).mean() > 0.5  # the arm moves
    assert np.abs(frames[2] - frames[1]).mean() > 0.05  # and consecutive frames differ
    orange = lambda f: (f[..., 0] > 200) & (f[..., 1] > 100) & (f[..., 1] < 180) & (f[..., 2] < 80)  # noqa: E731
    # the tip's trace: orange pixels that the same frame drawn without it lacks, more at the end than
    # at the start (how many depends on how far this episode's tip moves, a few pixels at this size)
    bare = render.render_frames(ep["model"], ep["qpos"], times=ep["t"], fps=25, height=120, width=160,
                                targets=ep["target"], trace=False).astype(int)
    trace_px = [int((orange(frames[i]) & ~orange(bare[i])).sum()) for i in (1, -1)]
    assert trace_px[1] > 0 and trace_px[1] >= trace_px[0], trace_px
    green = (frames[0, ..., 1] > frames[0, ..., 0] + 40) & (frames[0, ..., 1] > frames[0, ..., 2] + 40)
    assert green.sum() > 5  # the target marker
    # the command: two episodes side by side, written where asked
    from flexjax.cli.main import main

    gif = tmp_path / "policy.gif"
    assert main(["render", "--from", "eval", str(eval_dir), "--episodes", "0,1", "--size", "64x48", "--fps", "10",
                 "--out", str(gif)]) == 0
    from PIL import Image

    with Image.open(gif) as im:
        assert im.size == (128, 48) and im.n_frames == 2
    assert main(["render", "--from", "eval", str(eval_dir), "--episodes", "5", "--out", str(gif)]) == 2
    assert main(["render", "--from", "eval", str(eval_dir), "--segments", "2", "--out", str(gif)]) == 2
    assert main(["render", "--from", "eval", "--out", str(gif)]) == 2
