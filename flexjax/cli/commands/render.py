"""``flexjax render``: a rollout of the arm as a GIF or MP4, headless.

Examples::

    flexjax render --from simulate --segments 3 --out out/render.gif --strain-panel
    flexjax render --from simulate --engine mujoco --compare tip_mass=0.1,0.2 --out out/compare.mp4
    flexjax render --npz out/render.npz --out out/again.gif
    flexjax render --from eval out/trpo_r14/eval --episodes 0,3 --sets nominal,baseline --out out/policy.mp4

``--from eval DIR`` renders episodes of a ``flexjax eval`` folder (reach env): the trained
policy's arm, its target (green) and the tip's trace, each chosen episode (``--episodes``, of
the first ``--render-episodes`` that eval kept) of each chosen set (``--sets``) in its own tile;
the output defaults to DIR/render.gif. ``--from simulate`` runs a short step experiment (``--hold``/``--back``
seconds) and renders it; ``--engine mjx`` (default) uses the MJX plant (on a
CPU the first compile takes minutes), ``--engine mujoco`` the fast C-MuJoCo
preview with the same servo law. ``--npz`` renders a saved file that holds
``qpos`` (``--save-npz`` writes one; a file with joint angles ``q`` only is
drawn rigid).
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import sys

from flexjax.cli.commands.simulate import preset_arm
from flexjax.cli.config_args import add_config_flags, add_override_flags, resolve_args, resolve_config

RenderArm = preset_arm("RenderArm", fields=("segments", "calibrated", "joint_type"),
                       calibrated="sasaki_two_link's identified drive springs (default: on, or the npz's "
                                  "summary.json); as in flexjax simulate")


def _field(default, help: str, **meta):
    return dataclasses.field(default=default, metadata=dict(help=help, **meta))


@dataclasses.dataclass(frozen=True)
class RenderConfig:
    """The settings of ``flexjax render`` besides its source (each field is a flag; ``--set`` /
    ``--config`` take them too)."""

    out: str | None = _field(None, "output file, .gif or .mp4 (.mp4: the video extra)",
                             default_text="out/render.gif, with --from eval DIR/render.gif")
    episodes: str = _field("0", "--from eval: indices of the kept episodes to render, one tile each",
                           metavar="I,J,...")
    sets: str = _field("nominal", "--from eval: nominal, baseline (the scripted servo move on the same targets) "
                                  "and/or held_out, comma-separated", metavar="SET,...")
    preset: str | None = _field(None, "arm preset", default_text="sasaki_two_link, or the npz's summary.json")
    arm: RenderArm = dataclasses.field(default_factory=RenderArm)
    engine: str = _field("mjx", "mjx: the MJX plant (reference; slow first compile on CPU); mujoco: fast C-MuJoCo "
                                "preview", choices=("mjx", "mujoco"))
    moves: tuple[float, ...] | None = _field(None, "target angle per joint, degrees", default_text="0 20 30")
    hold: float = _field(1.0, "seconds to hold the move")
    back: float = _field(1.0, "seconds after returning to vertical")
    tip_mass: float | None = _field(None, "override the tip payload mass [kg]", default_text="the preset's")
    compare: str | None = _field(None, "one arm per value of an ArmParams field, side by side (e.g. "
                                       "tip_mass=0.1,0.2)", metavar="FIELD=V1,V2,...", default_text="none")
    fps: float = _field(30.0, "video frames per second")
    speed: float = _field(1.0, "simulated seconds per video second")
    size: str = _field("480x360", "tile size WIDTHxHEIGHT in pixels")
    strain_panel: bool = _field(False, "add the link-1 root strain plot, synchronised", negatable=False)
    bend_scale: float = _field(1.0, "draw elastic joint angles x this factor (1 = true shape; bending is small)")
    no_trace: bool = _field(False, "do not draw the tip path", negatable=False)
    save_npz: bool = _field(False, "also write OUT with suffix .npz (t, qpos, strain, target)", negatable=False)
    float64: bool = _field(False, "simulate in float64", negatable=False)


def add_parser(p):
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--from", dest="source", nargs="+", metavar="SOURCE",
                     help="'simulate': run the step experiment and render it; 'eval DIR': episodes of a flexjax eval "
                          "folder (a trained policy)")
    src.add_argument("--npz", default=None, help="render a saved time-series .npz holding qpos (or q)")
    add_config_flags(p, RenderConfig)
    add_override_flags(p, example="fps=15")


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"--size: expected WIDTHxHEIGHT like 480x360, got {text!r}") from None
    if not (16 <= w <= 4096 and 16 <= h <= 4096):
        raise ValueError(f"--size: width and height must be in [16, 4096], got {text!r}")
    return w, h


SIMULATE_ONLY = ("preset", "segments", "calibrated", "joint_type", "moves", "tip_mass", "compare")


def parse_source(args) -> tuple[str | None, "pathlib.Path | None"]:
    """``--from``: ``('simulate', None)``, ``('eval', DIR)`` or ``(None, None)`` with ``--npz``."""
    if args.source is None:
        return None, None
    kind, *rest = args.source
    if kind == "simulate" and not rest:
        return kind, None
    if kind == "eval" and len(rest) == 1:
        return kind, pathlib.Path(rest[0])
    raise ValueError(f"--from: expected 'simulate' or 'eval DIR', got {' '.join(args.source)!r}")


def parse_indices(text: str) -> list[int]:
    """``'0,3'`` -> [0, 3] (``--episodes``)."""
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"--episodes: expected comma-separated episode indices like 0,3, got {text!r}") from None
    if not values or min(values) < 0:
        raise ValueError(f"--episodes: expected indices >= 0 like 0,3, got {text!r}")
    return values


def _eval_episodes(args, eval_dir: pathlib.Path, render) -> dict:
    """The render inputs of ``--from eval DIR``."""
    for name in SIMULATE_ONLY:
        if getattr(args, name) is not None:
            flag = "--" + name.replace("_", "-")
            raise ValueError(f"{flag}: not used with --from eval (the arm is the evaluated one, stored in {eval_dir})")
    sets = [v.strip() for v in args.sets.split(",") if v.strip()]
    try:
        episodes = render.eval_episodes(eval_dir, sets, parse_indices(args.episodes))
    except ValueError as exc:
        field, _, rest = str(exc).partition(":")
        flag = {"set": "--sets", "episodes": "--episodes", "eval": "--from"}.get(field)
        raise ValueError(f"{flag}:{rest}" if flag else str(exc)) from exc
    one = len(episodes) == 1
    pick = lambda k: episodes[0][k] if one else [e[k] for e in episodes]  # noqa: E731
    strains = None if any(e["strain"] is None for e in episodes) else pick("strain")
    return dict(models=pick("model"), qlist=pick("qpos"), times=pick("t"), targets=pick("target"), strains=strains,
                labels=None if one else [e["label"] for e in episodes])


def parse_compare(text: str, prm) -> tuple[str, list[float]]:
    """``'tip_mass=0.1,0.2'`` -> ('tip_mass', [0.1, 0.2]), checked against the params fields."""
    import dataclasses

    if "=" not in text:
        raise ValueError(f"--compare: expected FIELD=V1,V2,..., got {text!r}")
    field, values = text.split("=", 1)
    field = field.strip()
    names = [f.name for f in dataclasses.fields(prm)]
    if field not in names:
        raise ValueError(f"--compare: unknown params field {field!r}; one of {', '.join(names)}")
    try:
        vals = [float(v) for v in values.split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"--compare: values must be numbers, got {values!r}") from None
    if not 1 <= len(vals) <= 9:
        raise ValueError(f"--compare: give 1 to 9 values, got {len(vals)}")
    return field, vals


def _spec_params(args, defaults: dict):
    import numpy as np

    from flexjax.model import params
    from flexjax.cli.commands.simulate import calibration_kwargs

    preset = args.preset or defaults.get("preset", "sasaki_two_link")
    calibrated = args.calibrated if args.calibrated is not None else defaults.get("calibrated")
    kwargs = calibration_kwargs(preset, calibrated)
    segments = args.segments if args.segments is not None else defaults.get("segments")
    if segments is not None:
        kwargs["segments"] = segments if isinstance(segments, int) else tuple(segments)
        if preset != "sasaki_two_link":
            kwargs["segments"] = int(np.atleast_1d(segments)[0])
    if defaults.get("spring_layout") is not None:  # the layout the series was simulated with
        kwargs["spring_layout"] = defaults["spring_layout"]
    joint_type = args.joint_type or defaults.get("joint_type")
    if joint_type is not None and preset == "sasaki_two_link":
        kwargs["joint_type"] = joint_type
    spec, prm = params.preset(preset, **kwargs)
    if args.tip_mass is not None:
        prm = prm.replace(tip_mass=np.asarray(args.tip_mass))
    return spec, prm


def _simulate(args, spec, prm_list, experiment):
    """Per env: dict(t, qpos, strain, target). Runs MJX (batched) or the C preview."""
    import numpy as np

    if args.engine == "mujoco":
        from flexjax.viz.render import preview_step_experiment

        return [preview_step_experiment(spec, p, experiment) for p in prm_list]
    from flexjax.plants.simulate import run_step_experiment

    if len(prm_list) == 1:
        r = run_step_experiment(spec, prm_list[0], experiment, return_qpos=True)
        return [r]
    import jax
    import jax.numpy as jnp

    from flexjax.plants.mjx_arm import ArmPlant
    from flexjax.plants.rollout import rollout_batch, stack_params
    from flexjax.plants.simulate import WithQpos
    from flexjax.model.timestep import choose_timestep
    from flexjax._util.xla_flags import compiler_options

    # The physics step is fixed by the nominal params: take the stiffest env's.
    nominal = min(prm_list, key=lambda p: choose_timestep(spec, p).physics_dt)
    plant = ArmPlant(spec, nominal, action_mode="target")
    targets = jnp.asarray(experiment.targets(spec.control_dt))
    n = len(prm_list)
    state = plant.init(nominal)
    states = jax.tree_util.tree_map(lambda x: jnp.stack([x] * n), state)
    actions = jnp.broadcast_to(targets, (n,) + targets.shape)
    print(f"simulating {n} arms in one vmapped rollout ({plant.dynamics} step, {len(targets)} control steps; "
          "compiling ...)", flush=True)
    # XLA's CPU fusion back on where the step allows it, as flexjax simulate (flexjax._util.xla_flags)
    rollout_fn = jax.jit(lambda p, s, a: rollout_batch(WithQpos(plant), p, s, a), compiler_options=compiler_options(plant))
    _, ys = rollout_fn(stack_params(prm_list), states, actions)
    ys = jax.tree_util.tree_map(np.asarray, ys)
    if not np.all(np.isfinite(ys["qpos"])):
        raise FloatingPointError("simulation produced NaN/inf")
    return [dict(t=ys["time"][b], qpos=ys["qpos"][b], strain=ys["strain"][b], target=np.asarray(targets))
            for b in range(n)]


def run(args) -> int:
    args = resolve_args(args, resolve_config(RenderConfig, args))
    from flexjax.viz.render import configure_gl

    configure_gl()  # before anything imports mujoco
    from flexjax.viz import render

    try:  # fail before minutes of simulation, not after
        render.check_gl()
    except render.RenderBackendError as exc:
        print(f"flexjax render: error: {exc}", file=sys.stderr)
        return 1
    import jax
    import numpy as np

    if args.float64:
        jax.config.update("jax_enable_x64", True)
    from flexjax._util import io
    from flexjax.model.timestep import stable_model
    from flexjax.plants.simulate import StepExperiment

    width, height = _size(args.size)
    kind, eval_dir = parse_source(args)
    out = pathlib.Path(args.out) if args.out else (eval_dir / "render.gif" if kind == "eval" else
                                                   pathlib.Path("out/render.gif"))
    if out.suffix.lower() not in (".gif", ".mp4"):
        raise ValueError(f"--out: suffix must be .gif or .mp4, got {out.name!r}")
    labels = None
    if kind == "eval":
        if args.save_npz:
            raise ValueError(f"--save-npz: not used with --from eval ({eval_dir}/trajectories.npz holds the episodes)")
        got = _eval_episodes(args, eval_dir, render)
        models, qlist, times, strains, targets, labels = (got[k] for k in ("models", "qlist", "times", "strains",
                                                                             "targets", "labels"))
    elif args.npz is not None:
        path = pathlib.Path(args.npz)
        if not path.exists():
            raise ValueError(f"--npz: no such file {path}")
        # --save-npz writes <name>.json beside it; `flexjax simulate` a summary.json
        summary = next((s for s in (path.with_suffix(".json"), path.with_name("summary.json")) if s.exists()), None)
        defaults = json.loads(summary.read_text()) if summary else {}
        spec, prm = _spec_params(args, defaults)
        data = dict(np.load(path, allow_pickle=False))
        model = stable_model(spec, prm)
        if "qpos" in data:
            qpos = data["qpos"]
            batched = qpos.ndim == 3
        elif "q" in data:
            print("note: the file has joint angles but no qpos: drawing a rigid arm (no link bending)", file=sys.stderr)
            q = data["q"]
            batched = q.ndim == 3
            qpos = np.stack([render.qpos_from_joint_angles(model, qb) for qb in q]) if batched else \
                render.qpos_from_joint_angles(model, q)
        else:
            raise ValueError(f"--npz: {path} holds neither 'qpos' nor 'q' (keys: {', '.join(sorted(data))})")
        qlist = list(qpos) if batched else [qpos]
        if qlist[0].shape[-1] != model.nq:
            raise ValueError(f"--npz: qpos has {qlist[0].shape[-1]} columns but {spec.name} with segments "
                             f"{spec.segments} has nq = {model.nq}; pass the matching --preset/--segments")
        n = len(qlist)
        t = data.get("t")
        times = ([t[b] for b in range(n)] if t.ndim == 2 else t) if t is not None else None
        strain = data.get("strain")
        strains = None if strain is None else ([strain[b][:, 0, 0] for b in range(n)] if batched else strain[:, 0, 0])
        target = data.get("target")
        targets = None
        if target is not None:
            targets = [render.target_tip_positions(model, target[b] if target.ndim == 3 else target) for b in range(n)]
        labels = [str(v) for v in data["labels"]] if "labels" in data else None
        models = model
    else:
        spec, prm = _spec_params(args, {})
        moves = args.moves if args.moves is not None else (
            [0.0, 20.0, 30.0] if spec.n_joints == 3 else [20.0] * spec.n_joints)
        experiment = StepExperiment(moves=tuple(float(np.deg2rad(m)) for m in moves), hold=args.hold, back=args.back)
        prm_list = [prm]
        if args.compare:
            field, values = parse_compare(args.compare, prm)
            base = np.asarray(getattr(prm, field), dtype=float)
            prm_list = [prm.replace(**{field: np.full_like(base, v)}) for v in values]
            labels = [f"{field}={v:g}" for v in values]
        from flexjax.model.params import validate_params

        for p in prm_list:
            validate_params(spec, p)
        if args.engine == "mjx":
            print("engine mjx: compiling the MJX rollout (minutes on a CPU; --engine mujoco previews in seconds)",
                  flush=True)
        results = _simulate(args, spec, prm_list, experiment)
        models = [stable_model(spec, p) for p in prm_list]
        qlist = [r["qpos"] for r in results]
        times = [r["t"] for r in results]
        strains = [r["strain"][:, 0, 0] for r in results]
        targets = [render.target_tip_positions(m, r["target"]) for m, r in zip(models, results)]
        if args.save_npz:
            npz = io.write_npz(out.with_suffix(".npz"), t=np.stack(times), qpos=np.stack(qlist),
                               strain=np.stack([r["strain"] for r in results]),
                               target=np.stack([r["target"] for r in results]),
                               **({"labels": np.array(labels)} if labels else {}))
            io.write_json(npz.with_suffix(".json"), dict(preset=args.preset or "sasaki_two_link",
                                                              segments=list(spec.segments), joint_type=spec.joint_type))
            print(f"wrote {npz}")
        if len(models) == 1:
            models, qlist, times, strains, targets = models[0], qlist[0], times[0], strains[0], targets[0]
    try:
        import time

        t0 = time.perf_counter()
        frames = render.render_frames(
            models, qlist, times=times, fps=args.fps, speed=args.speed,
            height=height, width=width, targets=targets, trace=not args.no_trace, labels=labels,
            strain=strains, strain_panel=args.strain_panel and strains is not None, bend_scale=args.bend_scale,
        )
        path = render.write_video(out, frames, fps=args.fps)
    except render.RenderBackendError as exc:
        print(f"flexjax render: error: {exc}", file=sys.stderr)
        return 1
    print(f"rendered {len(frames)} frames of {frames.shape[2]}x{frames.shape[1]} in {time.perf_counter() - t0:.1f} s "
          f"(MUJOCO_GL={render.active_backend()}); wrote {path}")
    return 0
