"""``flexjax modes``: modal frequencies of a preset and the segment-convergence table."""

from __future__ import annotations

import dataclasses
import pathlib

from flexjax.cli.commands.simulate import preset_arm
from flexjax.cli.config_args import add_config_flags, add_override_flags, resolve_args, resolve_config
from flexjax.model.spring_layout import FITTED

ModesArm = preset_arm("ModesArm", calibrated="sasaki_two_link's identified drive springs (default: on; as in "
                                             "flexjax simulate)")


def _field(default, help: str, **meta):
    return dataclasses.field(default=default, metadata=dict(help=help, **meta))


@dataclasses.dataclass(frozen=True)
class ModesConfig:
    """The settings of ``flexjax modes`` (each field is a flag; ``--set`` / ``--config`` take them too)."""

    preset: str = _field("sasaki_two_link", "arm preset")
    arm: ModesArm = dataclasses.field(default_factory=ModesArm)
    posture: tuple[float, ...] | None = _field(
        None, "also the modes about the static equilibrium at these motor angles (deg, one per joint): motors "
              "held, gravity's stiffness and the springs' sag included", metavar="DEG", default_text="none")
    convergence: tuple[int, ...] = _field((2, 3, 4, 5, 6, 8, 11, 16, 24),
                                          "segment counts for the clamped-link convergence table (fitted springs: "
                                          "those up to 8)", nargs="*", default_text="2 3 4 5 6 8 11 16 24")
    out: str | None = _field(None, "write modes.json here", default_text="none")


def add_parser(p):
    add_config_flags(p, ModesConfig)
    add_override_flags(p, example="arm.segments=2")


def run(args) -> int:
    args = resolve_args(args, resolve_config(ModesConfig, args))
    import numpy as np

    from flexjax.model import convergence, params, timestep
    from flexjax._util import io
    from flexjax.cli.commands.simulate import calibration_kwargs

    kwargs = calibration_kwargs(args.preset, args.calibrated)
    if args.segments is not None:
        kwargs["segments"] = args.segments
    if args.joint_type is not None:
        kwargs["joint_type"] = args.joint_type
    if args.spring_layout is not None:
        kwargs["spring_layout"] = args.spring_layout
    spec, prm = params.preset(args.preset, **kwargs)
    energy = timestep.modal_energy(spec, prm, include_servo=True)
    freqs = energy["freqs_hz"]
    choice = timestep.choose_timestep(spec, prm)
    nonzero = freqs[freqs > 1e-6]
    label = {True: " (calibrated drives)", False: " (source drives, uncalibrated)"}.get(kwargs.get("calibrated"), "")
    print(f"{spec.name}{label}: segments {spec.segments}, {spec.joint_type}, {spec.spring_layout} springs; "
          "lowest modes (servo locked, Hz): " + ", ".join(f"{f:.2f}" for f in nonzero[:8]))
    print(f"highest mode {choice.f_max_hz:.0f} Hz -> physics dt {choice.physics_dt * 1e6:.1f} us, "
          f"{choice.substeps} substeps per control step")
    print()
    print(timestep.format_mode_energy(energy, n_modes=8))
    at_posture = None
    if args.posture is not None:
        if len(args.posture) != spec.n_joints:
            raise ValueError(f"--posture: needs {spec.n_joints} motor angles in degrees (one per joint), "
                             f"got {len(args.posture)}")
        at_posture = posture_modes(spec, prm, np.deg2rad(args.posture))
        print(f"about the equilibrium at motor angles {tuple(args.posture)} deg (motors held, gravity included), Hz: "
              + ", ".join(f"{f:.2f} ({a})" for f, a in zip(at_posture["freqs_hz"][:8], at_posture["axes"][:8])))
        print(timestep.format_mode_energy(at_posture["energy"], n_modes=8))
    counts = tuple(args.convergence)
    if spec.spring_layout == "fitted":  # the fitted tables stop at 8 segments per link
        skipped = [n for n in counts if n not in FITTED]
        counts = tuple(n for n in counts if n in FITTED)
        if skipped:
            print(f"\n(convergence: no fitted table for {', '.join(map(str, skipped))} segments; "
                  "--spring-layout uniform for those)")
    tables = []
    for link in range(spec.n_links):
        table = convergence.convergence_table(spec, prm, link, counts, joint_type=args.joint_type)
        print()
        print(convergence.format_table(table))
        tables.append(table)
    if args.out:
        path = io.write_json(pathlib.Path(args.out) / "modes.json", dict(
            preset=args.preset, calibrated=kwargs.get("calibrated"), segments=spec.segments,
            joint_type=spec.joint_type, spring_layout=spec.spring_layout, freqs_hz=np.asarray(freqs),
            physics_dt=choice.physics_dt, substeps=choice.substeps, convergence=tables,
            mode_labels=energy["label"], energy_groups=energy["groups"], kinetic_share=energy["kinetic"],
            elastic_share=energy["elastic"], energy_categories=list(energy["categories"]),
            kinetic_category_share=energy["kinetic_category"], elastic_category_share=energy["elastic_category"],
            posture_deg=args.posture, posture_modes=at_posture))
        print(f"wrote {path}")
    return 0


def posture_modes(spec, prm, posture) -> dict:
    """Modes about the static equilibrium at motor angles ``posture`` [nj] rad (motors held).

    Returns ``freqs_hz`` [n] ascending, ``axes`` [n]: the joint axis ('x' pitch, 'y'
    out of plane, 'z' yaw/torsion) holding most of each mode's kinetic energy, and
    ``energy``: :func:`flexjax.model.timestep.mode_energy_breakdown` of the modes (held
    motors are not dofs here; gravity's stiffness is in the elastic shares).
    """
    import jax
    import numpy as np

    from flexjax.model import modes as modal, timestep
    from flexjax.model.layout import model_arrays

    with jax.enable_x64(True):  # the stiffnesses span five decades: float32 eigenvalues are off by ~5 %
        lin = modal.linearise(spec, prm, posture=posture)
        modes = modal.arm_modes(spec, prm, lin)
        modes = jax.tree.map(np.asarray, modes)
        idx = np.array(lin.dofs)
        stiff = np.asarray(modal.dof_stiffness(spec, model_arrays(spec, prm)["jnt_stiffness"], xp=jax.numpy))[idx]
    groups = timestep.dof_groups(spec)
    energy = timestep.mode_energy_breakdown(spec, np.asarray(lin.M), np.diag(stiff) + np.asarray(lin.Kg),
                                            modes["shapes"], groups=[groups[i] for i in idx])
    energy["freqs_hz"] = modes["freq_hz"]
    axes = sorted(modes["share"])
    share = np.stack([modes["share"][a] for a in axes])
    return dict(freqs_hz=modes["freq_hz"], axes=[axes[i] for i in np.argmax(share, axis=0)], energy=energy)
