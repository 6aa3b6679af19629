"""flexjax.experiments.rl_rewards: job list, commands, aggregation and plots (no training: that is the GPU run)."""

import csv
import json
import math
import sys

import pytest

from flexjax.cli import main as cli
from flexjax.cli import experiments_registry as registry
from flexjax.cli.commands.experiment import parse_options

rl = pytest.importorskip("flexjax.experiments.rl_rewards")


def test_full_job_list_covers_reward_forms_beta_sweep_and_trpo():
    names = [j.name for j in rl.job_list(quick=False)]
    assert names == ["ppo_r12", "ppo_r13_b2.5e+05", "ppo_r14_b5e+04", "ppo_r14_b1.5e+05", "ppo_r14_b2.5e+05",
                     "ppo_r14_b3.5e+05", "trpo_r12", "trpo_r14_b2.5e+05"]
    assert len(set(names)) == len(names)


def test_train_commands_parse_into_the_intended_jobs(tmp_path):
    from flexjax.cli.commands import train as train_cmd

    s = rl.defaults(quick=False)
    for job in rl.job_list(quick=False):
        cmd = rl.train_command(job, tmp_path / job.name, s, quick=False)
        assert cmd[:3] == [sys.executable, "-m", "flexjax.cli.main"]
        cfg = train_cmd.resolve(cli.build_parser(load="train").parse_args(cmd[3:]))
        assert (cfg.algo, cfg.reward, cfg.beta) == (job.algo, job.reward, job.beta)
        assert (cfg.arm.segments, cfg.arm.spring_layout, cfg.time_budget_s) == (4, "fitted", 900.0)
        assert cfg.action_mode == "target_position"
        if job.algo == "ppo":
            assert cfg.ppo_preset == "reach_episode"
            from flexjax.rl import train
            from flexjax.rl.envs.toy import PointMassConfig, PointMassReach

            env = PointMassReach(PointMassConfig(episode_length=500))  # the arm's episode, no MJX compile
            agent = train.make_agent_config(cfg, env)  # valid brax settings
            assert agent.num_envs == 1024 and agent.num_evals == 101
            assert (agent.batch_size, agent.num_minibatches) == (16, 64)  # the preset's minibatch
        else:
            assert cfg.num_envs == 512 and cfg.unroll_length == 500


def _fake_job(out, steps, sps, tip, strain, held_tip, held_strain, curve):
    out.mkdir(parents=True)
    (out / "summary.json").write_text(json.dumps({"steps": steps, "wall_time_s": 100.0,
                                                  "final": {"stopped_early": True}}))
    with open(out / "progress.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["elapsed_s", "steps", "episode_return", "tip_error", "steps_per_sec"])
        for i, (ret, err) in enumerate(curve):
            w.writerow([10.0 * (i + 1), 1000 * (i + 1), ret, err, sps[i]])
    (out / "eval").mkdir()
    ev = {"nominal": {"final_tip_error": tip, "strain_rms": strain, "success_rate": 0.5,
                      "strain_dev_rms": 0.5 * strain},
          "held_out": {"final_tip_error": held_tip, "strain_rms": held_strain, "success_rate": 0.25},
          "baseline": {"final_tip_error": 0.125, "strain_rms": 6e-6, "success_rate": 0.0,
                       "strain_dev_rms": 4.25e-6}}
    (out / "eval" / "eval.json").write_text(json.dumps(ev))


def test_collect_plot_and_table_from_job_outputs(tmp_path):
    jobs = {j.name: j for j in rl.job_list(quick=False)}
    rows = {}
    for k, (name, job) in enumerate(jobs.items()):
        _fake_job(tmp_path / name, 5000 + k, [1e4, 3e4, 2e4], 0.01 * (k + 1), 1e-5 * (k + 1), 0.02 * (k + 1),
                  2e-5 * (k + 1), [(-50.0, 0.2), (-20.0, 0.1), (-10.0, 0.05)])
        rows[name] = rl.collect(job, tmp_path / name)
    r = rows["ppo_r14_b1.5e+05"]
    assert r["steps"] == 5003 and r["steps_per_s_median"] == 2e4 and r["stopped_early"] is True
    assert (r["nominal_final_tip_error"], r["held_out_strain_rms"]) == (0.04, 8e-5)
    assert math.isnan(r["nominal_settled_rate"])  # not in the report: NaN, not a crash
    assert r["curve"]["tip_error"] == [0.2, 0.1, 0.05]
    files = rl.plot(tmp_path, rows)
    assert sorted(p.name for p in files) == ["beta_sweep.png", "learning_curves.png", "reward_forms.png"]
    assert all(p.stat().st_size > 5000 for p in files)
    table = rl.format_table(rows)
    assert "ppo_r14_b3.5e+05" in table and "40.0" in table  # job 3 (β 1.5e5): 0.04 m -> 40.0 mm
    assert r["baseline_final_tip_error"] == 0.125 and "servo" in table and "125.0" in table
    # the deviation from the pose's static strain: job 3's 2e-5 m -> 20 µε, the servo's 4.25 µε
    assert r["nominal_strain_dev_rms"] == 2e-5 and "20.00" in table and "4.25" in table
    assert math.isnan(r["held_out_strain_dev_rms"])  # an older report without it: NaN, not a crash
    from flexjax.cli.commands import train as train_cmd

    s = rl.defaults(quick=False) | {"action_mode": "target_position", "ppo_preset": "reach_rep10"}
    cmd = rl.train_command(rl.Job("ppo", "r12"), tmp_path / "pos", s, quick=False)
    cfg = train_cmd.resolve(cli.build_parser(load="train").parse_args(cmd[3:]))
    assert (cfg.action_mode, cfg.ppo_preset) == ("target_position", "reach_rep10")


def test_rerun_over_trained_and_evaluated_jobs_runs_nothing_and_reports(tmp_path, monkeypatch, capsys):
    """A results folder copied back from the GPU machine (no checkpoints, no policies) gives
    the table, metrics.json and the plots without a training or evaluation subprocess."""
    for k, job in enumerate(rl.job_list(quick=False)):
        _fake_job(tmp_path / job.name, 5000 + k, [1e4, 3e4, 2e4], 0.01 * (k + 1), 1e-5, 0.02, 2e-5,
                  [(-50.0, 0.2), (-20.0, 0.1), (-10.0, 0.05)])
    started = []
    monkeypatch.setattr(rl.subprocess, "Popen", lambda cmd, **kw: started.append(cmd))
    metrics = rl.run(tmp_path, quick=False)
    assert started == []
    assert "already evaluated (kept)" in capsys.readouterr().out
    assert json.loads((tmp_path / "metrics.json").read_text())["jobs"]["trpo_r12"]["eval_rc"] == 0
    assert metrics["jobs"]["ppo_r12"]["nominal_final_tip_error"] == 0.01
    assert all((tmp_path / f).stat().st_size > 5000 for f in ("beta_sweep.png", "learning_curves.png", "reward_forms.png"))


def test_a_job_subset_is_trained_and_the_table_shows_every_job_in_the_folder(tmp_path, monkeypatch):
    """A sweep run a few jobs per GPU call into one folder: only the selected jobs start; the rows
    of jobs trained earlier (outputs in the folder) and of jobs never run (NaN) are all reported."""
    _fake_job(tmp_path / "ppo_r12", 5000, [1e4, 3e4, 2e4], 0.01, 1e-5, 0.02, 2e-5,
              [(-50.0, 0.2), (-20.0, 0.1), (-10.0, 0.05)])
    started = []

    class FinishedAtOnce:
        def __init__(self, cmd, **kw):
            started.append(cmd)
            self.returncode = 0

        def poll(self):
            return 0

    monkeypatch.setattr(rl.subprocess, "Popen", FinishedAtOnce)
    monkeypatch.setattr(rl.time, "sleep", lambda s: None)
    metrics = rl.run(tmp_path, quick=False, jobs="ppo_r14_b5e+04, ppo_r14_b3.5e+05", parallel=2, ppo_evals=11,
                     ppo_steps=61_440_000)
    trained = {cmd[cmd.index("--out") + 1] for cmd in started if "train" in cmd}
    assert all(json.loads(cmd[cmd.index("--agent") + 1])["num_evals"] == 11 for cmd in started if "train" in cmd)
    assert all(cmd[cmd.index("--timesteps") + 1] == "61440000" for cmd in started if "train" in cmd)
    assert trained == {str(tmp_path / "ppo_r14_b5e+04"), str(tmp_path / "ppo_r14_b3.5e+05")}
    assert metrics["jobs"]["ppo_r12"]["nominal_final_tip_error"] == 0.01  # trained in an earlier call
    assert math.isnan(metrics["jobs"]["trpo_r12"]["steps"]) and len(metrics["jobs"]) == 8
    assert rl.select_jobs({j.name: j for j in rl.job_list(False)}, ["trpo_r12"]) == ["trpo_r12"]
    with pytest.raises(ValueError, match="jobs: unknown.*ppo_r15"):
        rl.run(tmp_path, quick=False, jobs="ppo_r12,ppo_r15")


def test_missing_outputs_give_nan_rows(tmp_path):
    job = rl.Job("ppo", "r14", 5e4)
    r = rl.collect(job, tmp_path / "never_ran")
    assert math.isnan(r["steps"]) and math.isnan(r["nominal_final_tip_error"]) and r["curve"]["steps"] == []


def test_options_are_checked(tmp_path):
    with pytest.raises(ValueError, match="unknown.*budget"):
        rl.run(tmp_path, quick=True, budgett_s=5)
    with pytest.raises(ValueError, match="budget_s"):
        rl.run(tmp_path, quick=True, budget_s=0)
    with pytest.raises(ValueError, match="parallel"):
        rl.run(tmp_path, quick=True, parallel=0)
    with pytest.raises(ValueError, match="ppo_evals: must be >= 1"):
        rl.run(tmp_path, quick=True, ppo_evals=0)
    with pytest.raises(ValueError, match="ppo_steps: must be >= 1"):
        rl.run(tmp_path, quick=True, ppo_steps=0)
    with pytest.raises(ValueError, match="takes no options"):
        registry.run("modal_lqr", tmp_path, quick=True, budget_s=5)


def test_set_parsing():
    assert parse_options(["budget_s=600", "spring_layout=fitted", "parallel=7"]) == {
        "budget_s": 600, "spring_layout": "fitted", "parallel": 7}
    with pytest.raises(ValueError, match="--set"):
        parse_options(["budget_s"])


def test_run_parallel_runs_all_and_reports_exit_codes(tmp_path):
    cmds = {"ok": [sys.executable, "-c", "print('hi')"], "bad": [sys.executable, "-c", "raise SystemExit(3)"],
            "ok2": [sys.executable, "-c", "import time; time.sleep(0.2)"]}
    codes = rl.run_parallel(cmds, {n: tmp_path / f"{n}.log" for n in cmds}, parallel=2)
    assert codes == {"ok": 0, "bad": 3, "ok2": 0}
    assert (tmp_path / "ok.log").read_text().strip() == "hi"
