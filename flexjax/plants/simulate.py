"""The step experiment on an MJX arm: move, hold, return.

Joint targets (motor side, built-in PI servo) step from the vertical posture to
``moves`` (rad per actuated joint), are held for ``hold`` s, then step back to
zero for ``back`` s. The result holds the time series every control step.
"""

from __future__ import annotations

import dataclasses
import time

import jax.numpy as jnp
import numpy as np

from flexjax.model import analysis
from flexjax._util import validate
from flexjax.model.params import ArmParams
from flexjax.plants.mjx_arm import ArmPlant
from flexjax.plants.rollout import rollout_in_chunks
from flexjax.model.spec import ArmSpec
from flexjax._util.xla_flags import compiler_options


@dataclasses.dataclass(frozen=True)
class StepExperiment:
    """Targets [nj] rad, applied at ``t_move``, held ``hold`` s, then zero for ``back`` s."""

    moves: tuple[float, ...] = (0.0, float(np.deg2rad(20.0)), float(np.deg2rad(30.0)))
    t_move: float = 0.1
    hold: float = 3.0
    back: float = 3.0

    def __post_init__(self):
        validate.nonnegative("t_move", self.t_move)
        validate.positive("hold", self.hold)
        validate.nonnegative("back", self.back)
        validate.in_range("moves", list(self.moves), -np.pi, np.pi)

    @property
    def duration(self) -> float:
        return self.t_move + self.hold + self.back

    def targets(self, control_dt: float) -> np.ndarray:
        """Target angles [T, nj] on the control grid."""
        n = int(round(self.duration / control_dt))
        t = np.arange(n) * control_dt
        on = (t >= self.t_move) & (t < self.t_move + self.hold)
        return on[:, None] * np.asarray(self.moves)[None, :]


class WithQpos:
    """A plant whose ``observe`` also returns the full MuJoCo ``qpos`` [nq] (for rendering).

    Delegates everything else to the wrapped plant, so it runs in any rollout.
    """

    def __init__(self, plant):
        self.plant = plant

    def __getattr__(self, name):
        return getattr(self.plant, name)

    def step(self, params, state, action):
        return self.plant.step(params, state, action)

    def observe(self, params, state):
        return dict(self.plant.observe(params, state), qpos=state.data.qpos)


def run_step_experiment(
    spec: ArmSpec, params: ArmParams, experiment: StepExperiment, verbose: bool = True, return_qpos: bool = False,
    dynamics: str = "auto",
):
    """Simulate the experiment; return a dict of numpy time series and timings.

    ``dynamics``: how the arm is stepped (:class:`~flexjax.plants.mjx_arm.ArmPlant`; ``"auto"``:
    the chain step for hinge arms, whose rollout is then jitted with XLA's CPU fusion on).

    With ``return_qpos=True`` the dict also holds ``qpos`` [T, nq], the full
    MuJoCo joint positions every control step (what :mod:`flexjax.viz.render` draws).

    ``verbose``: print the model and timings, and show the simulated time on a progress bar
    (:func:`flexjax._util.progress.progress`: on a terminal; elsewhere one line per chunk).
    """
    from flexjax._util.progress import bars_enabled, progress

    if len(experiment.moves) != spec.n_joints:
        raise ValueError(f"moves: need one angle per actuated joint ({spec.n_joints}), got {len(experiment.moves)}")
    t0 = time.perf_counter()
    plant = ArmPlant(spec, params, action_mode="target", dynamics=dynamics)
    targets = jnp.asarray(experiment.targets(spec.control_dt))
    if verbose:
        tc = plant.timestep_choice
        print(
            f"model: {spec.name}, segments {spec.segments}, {spec.joint_type}, {spec.spring_layout} springs, "
            f"nv = {plant.mj_model.nv}; "
            f"highest mode {tc.f_max_hz:.0f} Hz -> physics dt {tc.physics_dt * 1e6:.1f} us, "
            f"{tc.substeps} substeps per {spec.control_dt * 1e3:.1f} ms; {len(targets)} control steps; "
            f"{plant.dynamics} dynamics",
            flush=True,
        )
    observed = WithQpos(plant) if return_qpos else plant
    times = {}

    drawn = bars_enabled(quiet=not verbose)  # a bar replaces the per-chunk lines

    def report_compiled():
        times["compiled"] = time.perf_counter()
        if verbose:
            print(f"compiled in {times['compiled'] - t0:.1f} s; simulating {experiment.duration:.1f} s ...", flush=True)

    def report_progress(done, total):
        bar.update(done * spec.control_dt - bar.n)
        if verbose and not drawn and done < total:
            elapsed = time.perf_counter() - times["compiled"]
            print(f"  {done * spec.control_dt:5.2f} / {experiment.duration:.2f} s simulated, {elapsed:.0f} s elapsed, "
                  f"~{elapsed * (total - done) / done:.0f} s left", flush=True)

    # in chunks of one compiled program, so that a long CPU run reports progress
    with progress(total=round(len(targets) * spec.control_dt, 6), desc="simulate", unit="s", quiet=not verbose) as bar:
        ys = rollout_in_chunks(observed, params, plant.init(params), targets, on_compiled=report_compiled,
                               on_chunk=report_progress, compiler_options=compiler_options(plant))
    t1 = times["compiled"]
    t2 = time.perf_counter()
    if not np.all(np.isfinite(ys["q"])):
        raise FloatingPointError("simulation produced NaN/inf: check params (e.g. a forced physics_dt)")
    out = dict(t=ys["time"], target=np.asarray(targets), **{k: v for k, v in ys.items() if k != "time"})
    out["timing"] = dict(compile_s=t1 - t0, run_s=t2 - t1, realtime_factor=experiment.duration / (t2 - t1))
    return out


def summarize(result: dict, experiment: StepExperiment, dt: float) -> dict:
    """Spectral peaks, steady strain and decay of link-1 pitch strain after the move."""
    t = result["t"]
    eps = result["strain"][:, 0, 0]
    hold = (t >= experiment.t_move) & (t < experiment.t_move + experiment.hold)
    freqs, psd = analysis.power_spectrum(eps[hold], dt)
    tail = hold & (t >= experiment.t_move + 0.8 * experiment.hold)
    return dict(
        strain_peaks_hz=[f for f, _ in analysis.spectral_peaks(freqs, psd, n=3)],
        steady_strain=float(np.mean(eps[tail])),
        peak_strain=float(np.max(np.abs(eps[hold]))),
        decay_time_s=analysis.settling_time(t[hold], eps[hold], experiment.t_move),
        final_angles_deg=np.rad2deg(result["q"][hold][-1]).tolist(),
    )
