"""Progress bars of the long commands: simulate, tune, identify, eval. A forced bar
(``FLEXJAX_PROGRESS=1``) writes to stderr; quiet, or off a terminal, nothing is drawn."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest


def _quadratic(p):
    return jnp.sum((p["a"] - 2.0) ** 2)


@pytest.mark.parametrize("forced", ["1", None])
def test_tune_bar_shows_the_cost_only_when_drawn(forced, monkeypatch, capsys):
    from flexjax.fit.optimize import tune

    if forced:
        monkeypatch.setenv("FLEXJAX_PROGRESS", forced)
    else:
        monkeypatch.delenv("FLEXJAX_PROGRESS", raising=False)  # pytest's stderr is no terminal
    lines = []
    res = tune(_quadratic, {"a": jnp.asarray(1.0)}, "adam", steps=3, progress=lines.append)
    err = capsys.readouterr().err
    assert len(lines) == 3 and len(res.history) == 3
    if forced:
        assert "tune" in err and "cost " in err and "/3" in err
    else:
        assert err == ""


def test_tune_quiet_draws_no_bar_even_when_forced(monkeypatch, capsys):
    from flexjax.fit.optimize import tune

    monkeypatch.setenv("FLEXJAX_PROGRESS", "1")
    tune(_quadratic, {"a": jnp.asarray(1.0)}, "adam", steps=2, progress=None)
    out = capsys.readouterr()
    assert out.err == "" and out.out == ""


def test_identify_bar_is_labelled_and_quiet_is_silent(monkeypatch, capsys):
    from flexjax.fit.identify import identify_timeseries

    t = jnp.linspace(0.0, 1.0, 20)
    simulate = lambda f: {"y": f["k"] * t}  # noqa: E731
    monkeypatch.setenv("FLEXJAX_PROGRESS", "1")
    res = identify_timeseries(simulate, {"y": 3.0 * t}, {"k": 1.0}, ("y",), steps=5, optimizer="adam",
                              progress=lambda s: None, ad_mode="reverse")
    assert "identify" in capsys.readouterr().err and len(res.history) == 5
    identify_timeseries(simulate, {"y": 3.0 * t}, {"k": 1.0}, ("y",), steps=2, optimizer="adam", progress=None,
                        ad_mode="reverse")
    assert capsys.readouterr().err == ""


def test_simulate_bar_counts_simulated_seconds_and_replaces_the_chunk_lines(monkeypatch, capsys):
    from flexjax.model.params import sasaki_two_link
    from flexjax.plants.simulate import StepExperiment, run_step_experiment

    spec, params = sasaki_two_link(segments=1)
    ex = StepExperiment(t_move=0.01, hold=0.5, back=0.0)  # 255 steps: two chunks
    monkeypatch.setenv("FLEXJAX_PROGRESS", "1")
    run_step_experiment(spec, params, ex)
    out = capsys.readouterr()
    assert "simulate" in out.err and "/0.51" in out.err
    assert "compiled in" in out.out and "s simulated" not in out.out  # the bar, not the per-chunk lines
    run_step_experiment(spec, params, ex, verbose=False)  # flexjax simulate --quiet
    out = capsys.readouterr()
    assert out.err == "" and out.out == ""


def test_eval_bar_counts_the_sets_and_quiet_is_silent(tmp_path, monkeypatch, capsys):
    from flexjax.rl import evaluate as ev
    from flexjax.rl.agents import networks as nets
    from flexjax.rl.envs.toy import PointMassReach
    from flexjax.rl.export import export_policy

    env = PointMassReach()
    layers = nets.mlp_init(jax.random.PRNGKey(0), [env.observation_size, 4, env.action_size])
    snap, _ = ev.load_policy(export_policy(tmp_path / "policy.npz", {"layers": layers}, meta={"env": "toy"}))
    calls = []

    def episodes(env, snapshot, *args):  # the bar, not the rollout (tests/test_train_cli.py runs that)
        def run(keys, params=None, noise=None, scripted=False):
            calls.append(len(keys))
            T = env.config.episode_length
            return {"tip": np.ones((len(keys), T, 2)), "target": np.zeros((len(keys), 2)),
                    "reward": np.zeros((len(keys), T)), "done": np.zeros((len(keys), T)),
                    "truncation": np.zeros((len(keys), T))}
        return run

    monkeypatch.setattr(ev, "_episodes", episodes)
    cfg = ev.EvalConfig(episodes=2, held_out=0)
    monkeypatch.setenv("FLEXJAX_PROGRESS", "1")
    res = ev.evaluate_policy(snap, env, cfg)
    err = capsys.readouterr().err
    assert calls == [2] and res["nominal"]["episodes"] == 2
    assert "eval" in err and "/1 " in err and "nominal: 2 episodes" in err
    ev.evaluate_policy(snap, env, cfg, quiet=True)
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("command", [["simulate"], ["tune", "lqr"], ["identify", "synthetic"], ["eval", "--policy", "x"]])
def test_long_commands_take_quiet(command):
    from flexjax.cli.main import build_parser

    assert build_parser(load=command[0]).parse_args(command + ["--quiet"]).quiet is True
