"""flexjax bench: a tiny CPU run writes JSON with the expected structure."""

import json

import jax
import pytest

from flexjax.plants.arm_config import ArmConfig
import flexjax.bench as bench
from flexjax.bench.config import GRAD_MODES
from flexjax.bench.sections.grad import bench_grad
from flexjax.bench.sections.mujoco import bench_mujoco


def test_bench_tiny_cpu_run_writes_expected_json(tmp_path):
    out = tmp_path / "bench.json"
    cfg = bench.BenchConfig(
        sections=("physics", "mujoco", "mjwarp", "modal"), arm=ArmConfig(segments=1), batch_sizes=(2,), steps=5, repeats=1,
        compare_batch=0, mujoco_batch_sizes=(1, 2), mujoco_threads=1, modal_segments=(2, 3),
        modal_reference_segments=8,
    )
    result = bench.run_bench(cfg, out=out, log=lambda s: None)
    data = json.loads(out.read_text())
    assert data["errors"] == {}, data["errors"]
    meta = data["meta"]
    for key in ("device_kind", "platform", "versions", "settings", "cpu_count", "wall_s"):
        assert key in meta
    for key in ("jax", "jaxlib", "mujoco", "mjx", "python"):
        assert meta["versions"][key]
    # one MJX batch size: each is another ~30 s compile on a 2-core CPU
    assert meta["settings"]["batch_sizes"] == [2] and meta["settings"]["steps"] == 5

    phys = data["sections"]["physics"]
    assert [r["batch"] for r in phys["rows"]] == [2]
    assert phys["largest_batch"] == 2 and phys["oom"] is None
    for r in phys["rows"]:
        assert r["finite"]
        for key in ("compile_s", "median_s", "control_steps_per_s", "physics_steps_per_s", "sim_s_per_wall_s"):
            assert r[key] > 0
        assert r["physics_steps_per_s"] == pytest.approx(r["control_steps_per_s"] * phys["substeps"])
    c = data["sections"]["mujoco"]
    assert [r["batch"] for r in c["rows"]] == [1, 2] and all(r["finite"] for r in c["rows"])
    assert "not installed" in data["sections"]["mjwarp"]["mujoco_warp"] or data["sections"]["mjwarp"]["mujoco_warp"] == "installed"

    modal = data["sections"]["modal"]
    assert [(r["spring_layout"], r["segments"]) for r in modal["rows"]] == [
        ("uniform", 2), ("uniform", 3), ("fitted", 2), ("fitted", 3)]
    assert all(len(r["bending_hz"]) >= 2 and r["substeps"] >= 1 for r in modal["rows"])
    assert "mjx_best" in data["summary"] and data["summary"]["mjx_all_finite"] is True
    assert "MJX physics" in bench.format_table(result)


@pytest.mark.slow
def test_bench_physics_comparisons_per_env_params_and_observe(tmp_path):
    # also_dynamics: the same sweep with another dynamics in the same run (here the chain step again, the
    # cheap one on a CPU: its ratio to itself is about 1), with its rows in the table
    cfg = bench.BenchConfig(sections=("physics",), arm=ArmConfig(segments=1, dynamics="chain"), batch_sizes=(2,),
                            steps=5, repeats=1, compare_batch=2, also_dynamics=("chain",))
    result = bench.run_bench(cfg, out=tmp_path / "b.json", log=lambda s: None)
    assert result["errors"] == {}, result["errors"]
    phys = result["sections"]["physics"]
    comps = phys["comparisons"]
    assert {(c["observe"], c["per_env_params"]) for c in comps} == {(False, False), (False, True), (True, False)}
    assert all(c["control_steps_per_s"] > 0 for c in comps)
    (row,) = phys["dynamics_rows"]
    assert row["dynamics"] == "chain" and row["batch"] == 2 and row["finite"]
    assert row["ratio_to_main"] == pytest.approx(row["control_steps_per_s"] / phys["rows"][0]["control_steps_per_s"])
    assert 0.2 < row["ratio_to_main"] < 5
    assert f"{row['ratio_to_main']:.2f}x" in bench.format_table(result)
    with pytest.raises(ValueError, match="also_dynamics"):
        bench.BenchConfig(also_dynamics=("warp",))


def test_bench_config_rejects_bad_input():
    with pytest.raises(ValueError, match="sections"):
        bench.BenchConfig(sections=("nope",))
    with pytest.raises(ValueError, match="dynamics"):
        ArmConfig(dynamics="nope")
    with pytest.raises(ValueError, match="batch_sizes"):
        bench.BenchConfig(batch_sizes=(0,))
    # the physics sweep's default is the device's: a few small batches on a CPU, up to 65536 on a GPU
    from flexjax.bench import config as bc

    assert bench.BenchConfig().physics_batch_sizes() == (bc.GPU_BATCH_SIZES if jax.default_backend() == "gpu"
                                                         else bc.CPU_BATCH_SIZES)
    assert max(bc.CPU_BATCH_SIZES) <= 64 and max(bc.GPU_BATCH_SIZES) == 65536
    assert bench.BenchConfig(batch_sizes=(3, 2)).physics_batch_sizes() == (3, 2)


def test_exclusive_device_waits_for_a_lock_held_elsewhere(tmp_path, monkeypatch):
    """Timed bench parts wait while another process (here: another open file) holds FLEXJAX_BENCH_LOCK."""
    import fcntl
    import threading
    import time

    lock = tmp_path / "bench.lock"
    monkeypatch.setenv("FLEXJAX_BENCH_LOCK", str(lock))
    entered = threading.Event()

    def timed_part():
        with bench.exclusive_device():
            entered.set()

    with open(lock, "a") as other:
        fcntl.flock(other, fcntl.LOCK_EX)
        worker = threading.Thread(target=timed_part)
        worker.start()
        time.sleep(0.3)
        assert not entered.is_set()  # blocked while the lock is held elsewhere
        fcntl.flock(other, fcntl.LOCK_UN)
        worker.join(5)
    assert entered.is_set()

    monkeypatch.delenv("FLEXJAX_BENCH_LOCK")
    with bench.exclusive_device():  # unset: no lock, no file
        pass


def test_c_mujoco_timing_waits_for_the_device_lock(tmp_path, monkeypatch):
    """C MuJoCo's timed runs use every core: another bench process's compile must not run beside them."""
    import fcntl
    import threading

    lock = tmp_path / "bench.lock"
    monkeypatch.setenv("FLEXJAX_BENCH_LOCK", str(lock))
    cfg = bench.BenchConfig(sections=("mujoco",), arm=ArmConfig(segments=1), steps=2, repeats=1, mujoco_batch_sizes=(2,),
                            mujoco_threads=1)
    held = threading.Event()

    def hold_for_a_while():
        with open(lock, "a") as other:
            fcntl.flock(other, fcntl.LOCK_EX)
            held.set()
            threading.Event().wait(3.0)  # longer than building the C model, so the wait is logged (> 1 s)
            fcntl.flock(other, fcntl.LOCK_UN)

    holder = threading.Thread(target=hold_for_a_while)
    holder.start()
    held.wait(5)
    lines = []
    res = bench_mujoco(cfg, lines.append, None)
    holder.join(5)
    assert any("waited" in line for line in lines), lines
    assert [r["batch"] for r in res["rows"]] == [2] and res["rows"][0]["finite"]


def test_timed_runs_warm_up_then_time_repeats_and_log_the_warm_up():
    calls, lines = [], []
    timing = bench.timed_runs(lambda: calls.append(1), 3, lines.append)
    assert len(calls) == 4 and len(timing["times_s"]) == 3  # one warm-up, three timed
    assert timing["min_s"] <= timing["median_s"] and all(t >= 0 for t in timing["times_s"])
    assert len(lines) == 1 and lines[0].strip().startswith("warm-up call")


@pytest.mark.slow  # 84 s cold on the 2-core host; tests/test_autodiff.py checks forward mode through the chain arm
def test_grad_section_forward_mode_equals_reverse_mode():
    """``--grad-mode forward`` measures the same gradient as reverse mode (1 segment, 4 steps, float32)."""
    rows = {}
    for mode in GRAD_MODES:
        cfg = bench.BenchConfig(sections=("grad",), arm=ArmConfig(segments=1, dynamics="chain"), grad_batch_sizes=(2,),
                                grad_steps=4, repeats=1, grad_mode=mode)
        res = bench_grad(cfg, lambda s: None, None)
        assert res["mode"] == mode and res["adjoint"] == ("remat" if mode == "reverse" else "forward")
        (rows[mode],) = res["rows"]
        assert rows[mode]["grad_finite"]
    assert rows["forward"]["cost"] == pytest.approx(rows["reverse"]["cost"], rel=1e-6)
    for key, g in rows["reverse"]["grad"].items():
        assert any(abs(x) > 0 for x in g)
        assert rows["forward"]["grad"][key] == pytest.approx(g, rel=1e-4, abs=1e-6 * max(abs(x) for x in g))
    with pytest.raises(ValueError, match="grad_mode"):
        bench.BenchConfig(grad_mode="sideways")


def test_bench_mjwarp_steps_the_arm_and_matches_c_mujoco():
    """Where MuJoCo Warp is installed (optional; CPU here): its rows and its one-world check."""
    pytest.importorskip("mujoco_warp")
    from flexjax.bench.sections.mjwarp import bench_mjwarp

    cfg = bench.BenchConfig(sections=("mjwarp",), arm=ArmConfig(segments=1), batch_sizes=(2, 4), steps=2, repeats=1)
    res = bench_mjwarp(cfg, lambda s: None, None)
    assert res["benchmarked"] and [r["batch"] for r in res["rows"]] == [2, 4]
    assert all(r["finite"] and r["control_steps_per_s"] > 0 for r in res["rows"])
    check = res["check_vs_c_mujoco"]
    # float32 MuJoCo Warp against float64 C MuJoCo over 20 control steps of a 0.1 rad motion
    assert check["max_abs_qpos_change"] > 1e-2 and check["max_abs_qpos"] < 1e-4 * check["max_abs_qpos_change"]
    result = {"meta": {"device_kind": "cpu", "platform": "cpu", "versions": {"jax": "x", "mujoco": "y"}},
              "sections": {"mjwarp": res}}
    assert "MuJoCo Warp" in bench.format_table(result)
