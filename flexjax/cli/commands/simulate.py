"""``flexjax simulate``: the step experiment on an arm preset.

Example (CPU, a few minutes): ``flexjax simulate --out out/simulate``
"""

from __future__ import annotations

import dataclasses
import math
import sys

from flexjax.cli.config_args import add_config_flags, add_override_flags, optional_view, resolve_args, resolve_config
from flexjax.plants.arm_config import ArmConfig


RESULTS = ("timeseries.npz", "timeseries.csv", "angles.png", "strains.png", "spectrum.png", "summary.json")

_ARM_HELP = dict(
    segments="segments per link",
    calibrated="sasaki_two_link with the drive springs and dampers identified against the published modes "
               "(default: on; --no-calibrated: the source's 23 N m/rad drives; see docs/physics.md)",
    joint_type="elastic joint between segments (sasaki_two_link)",
    spring_layout="where the elastic joints sit (fitted or uniform; see flexjax.model.spring_layout)",
)


def preset_arm(name: str, fields: tuple[str, ...] = ("segments", "calibrated", "joint_type", "spring_layout"),
               extra: tuple[str, ...] = (), **helps):
    """The arm settings of a command that builds any preset: :class:`ArmConfig`'s ``fields``, each
    unset (None) unless given, so the preset's own values hold, and ``extra`` fields with
    ArmConfig's default."""
    return optional_view(ArmConfig, (*fields, *extra), name, keep_defaults=extra, helps={**_ARM_HELP, **helps})


def _field(default, help: str | None = None, **meta):
    if help is not None:
        meta["help"] = help
    return dataclasses.field(default=default, metadata=meta)


SimulateArm = preset_arm("SimulateArm", extra=("dynamics",))


@dataclasses.dataclass(frozen=True)
class SimulateConfig:
    """The settings of ``flexjax simulate`` (each field is a flag; ``--set`` / ``--config`` take them too)."""

    preset: str = _field("sasaki_two_link", "arm preset")
    arm: SimulateArm = dataclasses.field(default_factory=SimulateArm)
    moves: tuple[float, ...] | None = _field(None, "target angle per joint in degrees", default_text="sasaki: 0 20 30")
    hold: float = _field(3.0, "seconds to hold the move (paper: 10)")
    back: float = _field(3.0, "seconds after returning to vertical (paper: 10)")
    tip_mass: float | None = _field(None, "override the tip payload mass [kg]", default_text="the preset's")
    out: str = _field("out/simulate", "output folder (checked writable before anything compiles)")
    overwrite: bool = _field(False, "replace the results of a previous simulate in --out (without it: refused)",
                             negatable=False)
    float64: bool = _field(False, "simulate in float64", negatable=False)


def add_parser(p):
    add_config_flags(p, SimulateConfig)
    add_override_flags(p, example="arm.segments=2")
    p.add_argument("--quiet", action="store_true", help="no progress bar or progress lines (the results still print)")


HOLD_WARN_DEG = 10.0  # simulate warns when a joint ends the hold further than this from its target


def hold_error_deg(result: dict, experiment) -> "np.ndarray":
    """Per joint, |mean angle - target| in degrees over the last quarter of the hold (the mean, so
    that the arm's own vibration about the target does not count)."""
    import numpy as np

    t, target = result["t"], result["target"]
    moved = np.all(np.isclose(target, np.asarray(experiment.moves)[None, :]), axis=1)
    late = (t >= experiment.t_move + 0.75 * experiment.hold) & moved
    if not np.any(late):
        return np.zeros(np.shape(result["q"])[-1])
    return np.rad2deg(np.abs(np.mean(result["q"][late], axis=0) - np.asarray(experiment.moves)))


def calibration_kwargs(preset: str, calibrated: bool | None) -> dict:
    """Preset kwargs for ``--calibrated``: on by default for sasaki_two_link, whose step
    experiment is what the calibration reproduces; an error for presets without one."""
    if preset == "sasaki_two_link":
        return {"calibrated": True if calibrated is None else calibrated}
    if calibrated is not None:
        raise ValueError(f"--calibrated: only the sasaki_two_link preset has a calibration, not {preset!r}")
    return {}


def run(args) -> int:
    args = resolve_args(args, resolve_config(SimulateConfig, args))
    import jax
    import numpy as np

    if args.float64:
        jax.config.update("jax_enable_x64", True)
    from flexjax._util import io
    from flexjax.model import params
    from flexjax.viz import plots
    from flexjax.plants.simulate import StepExperiment, run_step_experiment, summarize

    out = io.check_output_dir(args.out, RESULTS, args.overwrite)  # before any compile
    kwargs = calibration_kwargs(args.preset, args.calibrated)
    if args.segments is not None:
        kwargs["segments"] = args.segments
    if args.joint_type is not None:
        if args.preset != "sasaki_two_link":
            raise ValueError("--joint-type: only the sasaki_two_link preset takes a joint type")
        kwargs["joint_type"] = args.joint_type
    if args.spring_layout is not None:
        kwargs["spring_layout"] = args.spring_layout
    spec, prm = params.preset(args.preset, **kwargs)
    if args.tip_mass is not None:
        prm = prm.replace(tip_mass=np.asarray(args.tip_mass))
    moves = args.moves if args.moves is not None else ([0.0, 20.0, 30.0] if spec.n_joints == 3 else [20.0] * spec.n_joints)
    experiment = StepExperiment(moves=tuple(float(np.deg2rad(m)) for m in moves), hold=args.hold, back=args.back)
    if "calibrated" in kwargs:
        print("drives: " + ("calibrated to the published modes (--no-calibrated: the source's)" if kwargs["calibrated"]
                            else "the source's 23 N m/rad, uncalibrated"), flush=True)
    result = run_step_experiment(spec, prm, experiment, dynamics=args.dynamics, verbose=not args.quiet)
    series = {k: v for k, v in result.items() if k != "timing"}
    io.write_npz(out / "timeseries.npz", **series)
    cols = ["t"] + [f"q{j}" for j in range(spec.n_joints)] + [
        f"strain_link{i}_{d}" for i in range(spec.n_links) for d in ("pitch", "out")
    ]
    table = np.column_stack([result["t"], result["q"], result["strain"].reshape(len(result["t"]), -1)])
    io.write_text(out / "timeseries.csv", ",".join(cols) + "\n" + "\n".join(",".join(f"{v:.9g}" for v in row) for row in table) + "\n")
    plots.joint_angles(out / "angles.png", result["t"], result["q"], result["target"])
    plots.strains(out / "strains.png", result["t"], result["strain"], result["strain_paper"])
    hold = (result["t"] >= experiment.t_move) & (result["t"] < experiment.t_move + experiment.hold)
    hold_error = hold_error_deg(result, experiment)
    plots.spectrum(out / "spectrum.png", result["strain"][hold, 0, 0], spec.control_dt)
    summary = dict(preset=args.preset, calibrated=kwargs.get("calibrated"), segments=spec.segments,
                   joint_type=spec.joint_type, spring_layout=spec.spring_layout,
                   moves_deg=moves, hold_s=args.hold, back_s=args.back, **summarize(result, experiment, spec.control_dt),
                   timing=result["timing"], hold_error_deg=hold_error.tolist())
    io.write_json(out / "summary.json", summary)
    if np.max(hold_error) > HOLD_WARN_DEG:
        j = int(np.argmax(hold_error))
        print(f"warning: the arm does not hold the move: joint {j} ends the hold {hold_error[j]:.0f} deg from its "
              f"target (tip mass {float(np.asarray(prm.tip_mass)):g} kg; the drives' torque limits "
              f"{np.asarray(prm.torque_limit).tolist()} N m may not carry it)", file=sys.stderr, flush=True)
    print(f"strain spectrum peaks (Hz): {', '.join(f'{f:.2f}' for f in summary['strain_peaks_hz'])}")
    decay = summary["decay_time_s"]
    decay_text = (f"{decay:.2f} s" if math.isfinite(decay)
                  else f"not within the {args.hold:g} s hold (the paper holds 10 s: --hold 10)")
    print(f"steady link-1 strain after the move: {summary['steady_strain']:.3e}; decay to 5%: {decay_text}")
    print(f"compile {result['timing']['compile_s']:.1f} s, run {result['timing']['run_s']:.1f} s "
          f"({result['timing']['realtime_factor']:.2f}x real time)")
    print(f"wrote {out}/: timeseries.npz, timeseries.csv, angles.png, strains.png, spectrum.png, summary.json")
    return 0
