"""``flexjax identify synthetic|calibrate``: system identification (see :mod:`flexjax.fit.identify`)."""

from __future__ import annotations

import dataclasses
import pathlib

from flexjax.cli.commands.simulate import preset_arm
from flexjax.cli.config_args import add_config_flags, add_override_flags, resolve_args, resolve_config
from flexjax.fit.autodiff import AD_CHOICES, resolve_mode

IdentifyArm = preset_arm("IdentifyArm", fields=("segments", "spring_layout"),
                         segments="calibrate: segments per link (default: the preset's, 4)",
                         spring_layout="calibrate: where the elastic joints sit (default: the preset's, fitted)")


def _field(default, help: str, **meta):
    return dataclasses.field(default=default, metadata=dict(help=help, **meta))


@dataclasses.dataclass(frozen=True)
class IdentifyCommandConfig:
    """The settings of ``flexjax identify`` besides the problem (each field is a flag; ``--set`` /
    ``--config`` take them too)."""

    arm: IdentifyArm = dataclasses.field(default_factory=IdentifyArm)
    steps: int = _field(60, "optimiser iterations")
    ad_mode: str = _field("auto", "synthetic: differentiate the rollout in reverse or forward mode (forward: one "
                                  "tangent per identified parameter, nothing stored; flexjax.fit.autodiff); auto "
                                  "(default): forward on a GPU, reverse on a CPU", choices=AD_CHOICES)
    out: str = _field("out/identify", "output folder")


def add_parser(p):
    p.add_argument("problem", choices=["synthetic", "calibrate"],
                   help="synthetic: recover E, tip_mass of the modal beam from a tip/strain series; "
                        "calibrate: fit the sasaki arm's drive stiffness/damping to 3/10/20 Hz and 10 s decay")
    add_config_flags(p, IdentifyCommandConfig)
    add_override_flags(p, example="steps=30")
    p.add_argument("--quiet", action="store_true", help="no progress bar or per-iteration lines (the result still prints)")


def run(args) -> int:
    args = resolve_args(args, resolve_config(IdentifyCommandConfig, args))
    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np

    from flexjax.fit import identify as idf
    from flexjax._util import io
    from flexjax.fit.optimize import save_result

    out = pathlib.Path(args.out)
    if args.steps < 1:
        raise ValueError(f"--steps: must be >= 1, got {args.steps}")
    if args.problem == "calibrate":
        from flexjax.model.params import sasaki_two_link

        kwargs = {k: v for k, v in dict(segments=args.segments, spring_layout=args.spring_layout).items()
                  if v is not None}
        spec, prm = sasaki_two_link(**kwargs)
        res = idf.calibrate_sasaki(spec, prm, steps=args.steps, progress=None if args.quiet else print)
        rep = res["report"]
        io.write_json(out / "calibrate.json", rep)
        save_result(res["result"], out, "calibrate_fit")
        for name in ("targets", "initial", "achieved"):
            print(f"{name:9s} freqs {np.round(rep[name]['freqs_hz'], 3)} Hz, decay {rep[name]['decay_s']:.3g} s")
        print(f"drive stiffness {np.round(rep['fitted']['drive_stiffness'], 4)} N m/rad, "
              f"drive damping {np.round(rep['fitted']['drive_damping'], 4)} N m s/rad")
        print(f"wrote {out}/calibrate.json")
        return 0
    truth = dict(youngs_modulus=6.4e9, tip_mass=2.453e-2)
    start = dict(youngs_modulus=5.5e9, tip_mass=3.0e-2)
    sim = idf.modal_timeseries_problem(tuple(truth))
    target = jax.tree_util.tree_map(np.asarray, sim({k: np.float64(v) for k, v in truth.items()}))
    ad_mode = resolve_mode(args.ad_mode, start)  # what "auto" means here, for the record
    res = idf.identify_timeseries(sim, target, start, ("tip", "strain"), steps=args.steps, ad_mode=ad_mode,
                                  progress=None if args.quiet else print)
    got = {k: float(v) for k, v in res.best_params.items()}
    err = {k: got[k] / truth[k] - 1 for k in truth}
    save_result(res, out, "synthetic", dict(truth=truth, start=start, identified=got, rel_error=err, ad_mode=ad_mode))
    print(f"identified {got}; relative error {err}")
    print(f"wrote {out}/synthetic.json")
    return 0
