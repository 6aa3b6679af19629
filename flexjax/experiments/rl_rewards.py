"""RL experiments (docs/train.md): reward forms R12 / R13 / R14, the β sweep, TRPO vs PPO on one budget.

Jobs (full version):

* reward forms with PPO: R12, R13 (β = 2.5e5), R14 (β = 2.5e5);
* the β sweep of R14 with PPO: β = 5e4, 1.5e5, 2.5e5 (shared with the above), 3.5e5;
* TRPO with R12 and with R14 (β = 2.5e5), for R12 / R14 with both trainers and
  the TRPO-vs-PPO learning curves.

Every job is a ``flexjax train`` subprocess with the same wall-clock budget
(``--time-budget``; compile included), so the learning curves compare on one
clock. ``parallel`` jobs run side by side: on one GPU they share the card, so
their env steps/s are shares of it (``flexjax bench --sections ppo,trpo``
measures a trainer alone). Each trained policy is then scored by ``flexjax
eval`` (deterministic policy; nominal arm and held-out perturbed arms): final
tip error, post-settle strain RMS about ε_st, success rate; beside them the
scripted servo baseline on the same targets (``flexjax eval``'s ``baseline``).

Writes into ``out_dir``: one folder per job (the training outputs, ``eval/``),
``metrics.json`` (per job: steps, wall, steps/s, nominal and held-out scores),
``beta_sweep.png`` (final tip error and post-settle strain vs β),
``reward_forms.png`` (R12 / R13 / R14 side by side) and ``learning_curves.png``
(tip error and eval return vs wall-clock, TRPO vs PPO); prints the table.

Options (``flexjax experiment rl_rewards --set KEY=VALUE``): ``budget_s``
(per job, default 900; quick 60), ``parallel`` (jobs at a time, default 1),
``segments`` / ``spring_layout`` (default 4 / fitted: 3 modes within 0.6 %),
``dynamics`` (``mjx``, or ``chain``: the articulated-body step, same physics),
``action_mode`` (the reach env's, default ``target_position``), ``ppo_preset``
(:data:`flexjax.rl.agents.ppo.PRESETS`, default ``reach_episode``; both the best on a
CPU, docs/train.md),
``ppo_envs`` (1024), ``trpo_envs`` (512), ``ppo_evals`` (brax evaluations per PPO
run, the learning curve's points, default 101; each is a whole episode of its
eval envs, so a budget-limited GPU run at thousands of envs wants about 11), ``ppo_steps`` (each
PPO run's env-step budget, default 1.5e8: the run ends at it or at ``budget_s``, whichever comes
first; e.g. ``ppo_steps=61440000`` with a generous ``budget_s`` matches runs by steps, not time),
``episodes`` / ``held_out`` (eval, 64 / 8), ``jobs`` (the names of the jobs to train and evaluate in this run,
comma-separated, e.g. ``jobs=ppo_r14_b5e+04,ppo_r14_b3.5e+05``; default all:
the table and plots always show every job whose outputs are in the folder, so
a sweep too long for one GPU call is run a few jobs at a time into one folder). Quick: two PPO jobs (R12, R14) and TRPO R14 on the 1-segment arm with
a handful of envs: checks the pipeline, not learning.

Re-running into the same folder continues: a job with a ``summary.json`` is not
retrained (nor re-evaluated if its ``eval/eval.json`` is there), one with
checkpoints only (killed) resumes for another budget. A job
whose training fails (the paper saw R14 training diverge above β ≈ 2.5e5–3e5)
shows as empty (null) with its exit code, and the experiment then ends with an
error naming every failed job and its log (``flexjax experiment`` exits 1). PPO's logged return is brax's deterministic
evaluation, TRPO's the mean return of its stochastic training episodes; the
``flexjax eval`` scores compare the two on equal terms.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import pathlib
import subprocess
import sys
import time

import numpy as np

BETAS = (5e4, 1.5e5, 2.5e5, 3.5e5)
BETA_REF = 2.5e5


@dataclasses.dataclass(frozen=True)
class Job:
    algo: str
    reward: str
    beta: float = BETA_REF

    @property
    def name(self) -> str:
        return f"{self.algo}_{self.reward}" + ("" if self.reward == "r12" else f"_b{self.beta:.3g}")


def job_list(quick: bool) -> list[Job]:
    if quick:
        return [Job("ppo", "r12"), Job("ppo", "r14"), Job("trpo", "r14")]
    jobs = [Job("ppo", "r12"), Job("ppo", "r13")]
    jobs += [Job("ppo", "r14", b) for b in BETAS]
    return jobs + [Job("trpo", "r12"), Job("trpo", "r14")]


def defaults(quick: bool) -> dict:
    # action mode and PPO preset: the best on a CPU (docs/train.md)
    shared = dict(parallel=1, spring_layout="fitted", dynamics="auto", action_mode="target_position",
                  ppo_preset="reach_episode", jobs="all")
    if quick:
        return dict(shared, budget_s=60.0, segments=1, ppo_envs=16, trpo_envs=4, episodes=4, held_out=2, ppo_evals=3,
                    ppo_steps=640)  # two iterations of 16 envs x 5 steps x 2 x 2 (the quick agent below)
    # ppo_evals: brax evaluations per PPO run (its learning curve's points); each is a full episode of
    # its eval envs, so at thousands of envs on a GPU a budget-limited run wants few (e.g. 11)
    # ppo_steps: the PPO runs' step budget beside budget_s (whichever ends first ends the run)
    return dict(shared, budget_s=900.0, segments=4, ppo_envs=1024, trpo_envs=512, episodes=64, held_out=8,
                ppo_evals=101, ppo_steps=150_000_000)


def select_jobs(jobs: dict[str, Job], selection) -> list[str]:
    """The names of ``jobs`` that ``selection`` (``"all"``, ``"a,b"`` or a list of names) asks for."""
    if selection == "all":
        return list(jobs)
    names = [n.strip() for n in selection.split(",")] if isinstance(selection, str) else list(selection)
    unknown = [n for n in names if n not in jobs]
    if unknown or not names:
        raise ValueError(f"jobs: unknown {unknown or names!r}; choose 'all' or names from {', '.join(jobs)}")
    return [n for n in jobs if n in names]


def train_command(job: Job, out: pathlib.Path, s: dict, quick: bool) -> list[str]:
    cmd = [sys.executable, "-m", "flexjax.cli.main", "train", "--algo", job.algo, "--reward", job.reward,
           "--beta", repr(job.beta), "--segments", str(s["segments"]), "--spring-layout", s["spring_layout"],
           "--dynamics", s["dynamics"], "--action-mode", s["action_mode"],
           "--time-budget", repr(float(s["budget_s"])), "--checkpoint-every", "5", "--out", str(out)]
    if job.algo == "ppo":
        n = int(s["ppo_envs"])
        # many short epochs (one progress row each) so that a budget-limited run has a learning curve;
        # the batch is the preset's, fitted to num_envs by flexjax.rl.train
        agent = ({"num_envs": n, "num_evals": int(s["ppo_evals"])}
                 if not quick else {"num_envs": n, "batch_size": n // 2, "num_minibatches": 4,
                                    "num_evals": int(s["ppo_evals"]),
                                    "num_eval_envs": 4, "unroll_length": 5, "policy_hidden": [16, 16],
                                    "value_hidden": [16, 16]})
        steps = int(s["ppo_steps"])
        cmd += ["--num-envs", str(n), "--timesteps", str(steps), "--ppo-preset", s["ppo_preset"],
                "--agent", json.dumps(agent)]
    else:
        n = int(s["trpo_envs"])
        agent = ({"value_batch_size": 4096} if not quick else
                 {"value_batch_size": 16, "policy_hidden": [16, 16], "value_hidden": [16, 16]})
        unroll = 500 if not quick else 10
        steps = 10**9 if not quick else 2 * n * unroll
        cmd += ["--num-envs", str(n), "--unroll-length", str(unroll), "--timesteps", str(steps),
                "--agent", json.dumps(agent)]
    return cmd


def eval_command(out: pathlib.Path, s: dict) -> list[str]:
    return [sys.executable, "-m", "flexjax.cli.main", "eval", "--policy", str(out), "--episodes", str(s["episodes"]),
            "--held-out", str(s["held_out"]), "--out", str(out / "eval"), "--overwrite"]  # a retrained job's is redone


def run_parallel(commands: dict[str, list[str]], logs: dict[str, pathlib.Path], parallel: int) -> dict[str, int]:
    """Run the commands, ``parallel`` at a time; stdout+stderr to each log. Returns exit codes."""
    pending, running, codes = list(commands), {}, {}
    env = dict(os.environ)
    if parallel > 1:
        # side-by-side JAX processes on one accelerator: each takes a share of its memory, not 75 %
        env.setdefault("XLA_PYTHON_CLIENT_MEM_FRACTION", f"{min(0.75, 0.9 / parallel):.3f}")
    while pending or running:
        while pending and len(running) < parallel:
            name = pending.pop(0)
            f = open(logs[name], "w")
            running[name] = (subprocess.Popen(commands[name], stdout=f, stderr=subprocess.STDOUT, env=env), f,
                             time.time())
            print(f"  started {name} (log {logs[name]})", flush=True)
        time.sleep(1.0)
        for name, (proc, f, t0) in list(running.items()):
            if proc.poll() is not None:
                f.close()
                codes[name] = proc.returncode
                del running[name]
                status = "done" if proc.returncode == 0 else f"FAILED rc={proc.returncode}"
                print(f"  {name}: {status} after {time.time() - t0:.0f} s", flush=True)
    return codes


def _read_csv(path: pathlib.Path) -> dict[str, list[float]]:
    from flexjax.rl.train import read_progress

    return read_progress(path) if path.is_file() else {}


def collect(job: Job, out: pathlib.Path) -> dict:
    """One job's figures from its training outputs and eval report (NaN where missing)."""
    row = {"algo": job.algo, "reward": job.reward, "beta": job.beta}
    summary = json.loads((out / "summary.json").read_text()) if (out / "summary.json").is_file() else {}
    prog = _read_csv(out / "progress.csv")
    sps = [v for v in prog.get("steps_per_sec", []) if math.isfinite(v)]
    row.update(steps=summary.get("steps", math.nan), wall_s=summary.get("wall_time_s", math.nan),
               steps_per_s_median=float(np.median(sps)) if sps else math.nan,
               stopped_early=bool(summary.get("final", {}).get("stopped_early", False)))
    ev = json.loads((out / "eval" / "eval.json").read_text()) if (out / "eval" / "eval.json").is_file() else {}
    for split in ("nominal", "held_out", "baseline"):
        res = ev.get(split) or {}
        for k in ("final_tip_error", "strain_rms", "strain_vib_rms", "success_rate", "settled_rate",
                  "strain_dev_rms", "strain_dev_band"):
            row[f"{split}_{k}"] = float(res.get(k, math.nan))
    row["curve"] = {k: prog.get(k, []) for k in ("elapsed_s", "steps", "episode_return", "tip_error")}
    return row


def plot(out_dir: pathlib.Path, rows: dict[str, dict]) -> list[pathlib.Path]:
    from flexjax._util.io import save_figure
    from flexjax.viz.plots import figure

    files = []
    sweep = sorted((r for r in rows.values() if r["algo"] == "ppo" and r["reward"] == "r14"), key=lambda r: r["beta"])
    if sweep:
        fig, axes = figure(2, 1, size=(6, 5))
        b = [r["beta"] for r in sweep]
        for split, mark in (("nominal", "o-"), ("held_out", "s--")):
            axes[0, 0].plot(b, [r[f"{split}_final_tip_error"] * 1e3 for r in sweep], mark, label=split)
            axes[1, 0].plot(b, [r[f"{split}_strain_rms"] * 1e6 for r in sweep], mark, label=split)
        _baseline_lines(axes[0, 0], axes[1, 0], sweep)
        axes[0, 0].set_ylabel("final tip error [mm]")
        axes[1, 0].set_ylabel("post-settle strain RMS [µε]")
        axes[1, 0].set_xlabel("β of R14 (dotted: the published best, 2.5e5)")
        for ax in axes[:, 0]:
            ax.axvline(BETA_REF, ls=":", color="k", lw=0.8)
        axes[0, 0].set_title("PPO, R14: β sweep")
        for ax in axes[:, 0]:
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
        files.append(save_figure(fig, out_dir / "beta_sweep.png"))
    forms = sorted((r for r in rows.values() if r["algo"] == "ppo" and r["beta"] == BETA_REF), key=lambda r: r["reward"])
    if forms:
        fig, axes = figure(1, 2, size=(9, 3.2))
        x = np.arange(len(forms))
        for j, (key, scale, label) in enumerate((("final_tip_error", 1e3, "final tip error [mm]"),
                                                 ("strain_rms", 1e6, "post-settle strain RMS [µε]"))):
            ax = axes[0, j]
            ax.bar(x - 0.2, [r[f"nominal_{key}"] * scale for r in forms], 0.4, label="nominal")
            ax.bar(x + 0.2, [r[f"held_out_{key}"] * scale for r in forms], 0.4, label="held-out")
            ax.set_xticks(x, [r["reward"].upper() for r in forms])
            ax.set_ylabel(label)
            ax.grid(alpha=0.3, axis="y")
        _baseline_lines(axes[0, 0], axes[0, 1], forms)
        for ax in axes[0]:
            ax.legend(fontsize=7)
        axes[0, 0].set_title("PPO: reward forms (β = 2.5e5)")
        files.append(save_figure(fig, out_dir / "reward_forms.png"))
    curves = [r for r in rows.values() if r["reward"] == "r14" and r["beta"] == BETA_REF and r["curve"]["elapsed_s"]]
    if curves:
        fig, axes = figure(2, 1, size=(6, 5))
        for r in curves:
            c = r["curve"]
            axes[0, 0].plot(c["elapsed_s"], c["episode_return"], ".-", label=r["algo"].upper())
            if c["tip_error"]:
                axes[1, 0].plot(c["elapsed_s"], np.asarray(c["tip_error"]) * 1e3, ".-", label=r["algo"].upper())
        axes[0, 0].set_ylabel("episode return (R14)")
        axes[1, 0].set_ylabel("tip error [mm]")
        axes[1, 0].set_xlabel("wall-clock since start, compile included [s]")
        axes[0, 0].set_title("TRPO vs PPO on one budget (R14, β = 2.5e5)")
        for ax in axes[:, 0]:
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
        files.append(save_figure(fig, out_dir / "learning_curves.png"))
    return files


def _baseline_lines(ax_tip, ax_strain, rows):
    """The scripted servo baseline's nominal scores (the same targets for every job) as dashed lines."""
    tip = [r["baseline_final_tip_error"] for r in rows if math.isfinite(r["baseline_final_tip_error"])]
    strain = [r["baseline_strain_rms"] for r in rows if math.isfinite(r["baseline_strain_rms"])]
    if tip:
        ax_tip.axhline(np.mean(tip) * 1e3, ls="--", color="gray", lw=1, label="servo baseline")
    if strain:
        ax_strain.axhline(np.mean(strain) * 1e6, ls="--", color="gray", lw=1, label="servo baseline")


def format_table(rows: dict[str, dict]) -> str:
    # strain µε: post-settle RMS about ε_st; dev µε: post-settle RMS of the deviation from the pose's
    # own static strain (what the pose-centred R13/R14 reward scores)
    head = (f"{'job':18s} {'steps':>10s} {'wall s':>7s} {'steps/s':>9s} | {'tip err mm':>10s} {'strain µε':>9s} "
            f"{'dev µε':>7s} {'success':>7s} | held-out {'tip mm':>7s} {'strain µε':>9s} {'dev µε':>7s} "
            f"{'success':>7s} | servo {'tip mm':>6s} {'dev µε':>7s}")
    lines = [head]
    for name, r in rows.items():
        lines.append(
            f"{name:18s} {r['steps']:>10.3g} {r['wall_s']:>7.0f} {r['steps_per_s_median']:>9.3g} | "
            f"{r['nominal_final_tip_error'] * 1e3:>10.1f} {r['nominal_strain_rms'] * 1e6:>9.1f} "
            f"{r['nominal_strain_dev_rms'] * 1e6:>7.2f} "
            f"{r['nominal_success_rate'] * 100:>6.0f}% |          {r['held_out_final_tip_error'] * 1e3:>7.1f} "
            f"{r['held_out_strain_rms'] * 1e6:>9.1f} {r['held_out_strain_dev_rms'] * 1e6:>7.2f} "
            f"{r['held_out_success_rate'] * 100:>6.0f}% | "
            f"      {r['baseline_final_tip_error'] * 1e3:>6.1f} {r['baseline_strain_dev_rms'] * 1e6:>7.2f}")
    return "\n".join(lines)


def run(out_dir: pathlib.Path, quick: bool = False, **options) -> dict:
    from flexjax._util import io

    s = defaults(quick)
    unknown = set(options) - set(s)
    if unknown:
        raise ValueError(f"options: unknown {sorted(unknown)}; rl_rewards takes {sorted(s)}")
    for k, v in options.items():
        s[k] = _option(k, v, s[k])
    if not (float(s["budget_s"]) > 0):
        raise ValueError(f"budget_s: must be > 0 seconds, got {s['budget_s']!r}")
    if int(s["parallel"]) < 1:
        raise ValueError(f"parallel: must be >= 1, got {s['parallel']!r}")
    if int(s["ppo_evals"]) < 1:
        raise ValueError(f"ppo_evals: must be >= 1, got {s['ppo_evals']!r}")
    if int(s["ppo_steps"]) < 1:
        raise ValueError(f"ppo_steps: must be >= 1 env step, got {s['ppo_steps']!r}")
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    jobs = {j.name: j for j in job_list(quick)}
    selected = select_jobs(jobs, s["jobs"])
    outs = {name: out_dir / name for name in jobs}
    done = [n for n in selected if (outs[n] / "summary.json").is_file()]
    print(f"rl_rewards: {len(selected)} of {len(jobs)} jobs ({', '.join(selected)}), {s['budget_s']:g} s each, "
          f"{s['parallel']} at a time; {s['segments']} {s['spring_layout']} segments per link", flush=True)
    t0 = time.time()
    if done:
        print(f"  already trained (kept): {', '.join(done)}", flush=True)
    todo = {n: train_command(j, outs[n], s, quick) + _continue_flag(outs[n])
            for n, j in jobs.items() if n in selected and n not in done}
    train = {n: 0 for n in done}
    train.update(run_parallel(todo, {n: out_dir / f"{n}.train.log" for n in todo}, int(s["parallel"])))
    trained = [n for n, rc in train.items() if rc == 0]
    # an evaluation of the kept training is kept too (so that a folder copied back from a GPU machine without
    # its checkpoints still gives the table and plots); one of a job trained in this run is redone
    evaluated = [n for n in trained if n in done and (outs[n] / "eval" / "eval.json").is_file()]
    if evaluated:
        print(f"  already evaluated (kept): {', '.join(evaluated)}", flush=True)
    to_eval = [n for n in trained if n not in evaluated]
    evals = {n: 0 for n in evaluated}
    evals.update(run_parallel({n: eval_command(outs[n], s) for n in to_eval},
                              {n: out_dir / f"{n}.eval.log" for n in to_eval}, int(s["parallel"])))
    rows = {n: collect(j, outs[n]) for n, j in jobs.items()}
    for n in rows:
        rows[n].update(train_rc=train.get(n), eval_rc=evals.get(n))
    files = plot(out_dir, rows)
    metrics = {"settings": s, "quick": quick, "wall_s": time.time() - t0, "jobs": rows}
    io.write_json(out_dir / "metrics.json", metrics)
    print(format_table(rows), flush=True)
    print(f"wrote {out_dir}/: metrics.json, " + ", ".join(p.name for p in files), flush=True)
    failed = failed_jobs(selected, train, evals, out_dir)
    if failed:
        from flexjax._util.errors import JobsFailed

        raise JobsFailed(f"rl_rewards: {len(failed)} of {len(selected)} jobs failed: "
                         + "; ".join(f"{n} ({why})" for n, why in failed.items()), failed)
    return metrics


def failed_jobs(selected, train: dict, evals: dict, out_dir: pathlib.Path) -> dict[str, str]:
    """Job name -> what failed (training or evaluation, its exit code and log) for the selected jobs."""
    failed = {}
    for n in selected:
        if train.get(n) not in (0, None):
            failed[n] = f"training exit code {train[n]}, log {out_dir / f'{n}.train.log'}"
        elif train.get(n) is None:
            failed[n] = "not trained"
        elif evals.get(n) not in (0, None):
            failed[n] = f"evaluation exit code {evals[n]}, log {out_dir / f'{n}.eval.log'}"
        elif evals.get(n) is None:
            failed[n] = "not evaluated"
    return failed


def _option(key: str, value, default):
    """``value`` as the type of ``default`` (a number where the default is one), naming ``key`` if not."""
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ValueError(f"{key}: expected true or false, got {value!r}")
        return value
    if isinstance(default, (int, float)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"{key}: expected a finite number, got {value!r}")
        if isinstance(default, int) and int(value) != value:
            raise ValueError(f"{key}: expected an integer, got {value!r}")
        return type(default)(value)
    if key == "jobs" and isinstance(value, list):
        return value
    if not isinstance(value, str):
        raise ValueError(f"{key}: expected a string, got {value!r}")
    return value


def _continue_flag(out: pathlib.Path) -> list[str]:
    """``--resume`` for a killed job with checkpoints; ``--overwrite`` for one killed before its first
    checkpoint (nothing of it to keep)."""
    from flexjax.rl.agents import checkpoint as ckpt

    if ckpt.list_checkpoints(out / "checkpoints"):
        return ["--resume"]
    return ["--overwrite"] if out.exists() else []
