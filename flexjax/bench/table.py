"""The plain-text tables ``flexjax bench`` prints of a result."""

from __future__ import annotations

import json

__all__ = ["format_table"]


def _peer_row(r: dict) -> str:
    """One batch of a peer simulator (C MuJoCo, MuJoCo Warp): time per run and throughput."""
    return (f"{r['batch']:>7} {r['median_s'] * 1e3:>9.1f} ms {r['control_steps_per_s']:>13.4g} ctrl/s "
            f"{r['physics_steps_per_s']:>13.4g} phys/s")


def format_table(result: dict) -> str:
    """Plain-text tables of the main numbers."""
    lines = [f"device: {result['meta']['device_kind']} ({result['meta']['platform']}), "
             f"jax {result['meta']['versions']['jax']}, mujoco {result['meta']['versions']['mujoco']}"]
    sec = result["sections"]
    if "physics" in sec:
        p = sec["physics"]
        lines.append(f"\nMJX physics ({p.get('dynamics', 'mjx')} dynamics): {p['segments']} segments/link, {p['joint_type']}, "
                     f"{p.get('spring_layout', 'uniform')} springs, {p['substeps']} substeps "
                     f"of {p['physics_dt'] * 1e6:.1f} us per 2 ms control step")
        lines.append(f"{'batch':>7} {'obs':>4} {'pparam':>6} {'compile s':>9} {'run ms':>9} {'ctrl steps/s':>13} "
                     f"{'phys steps/s':>13} {'sim s/s':>9} {'finite':>6}")
        for r in p["rows"] + [c for c in p.get("comparisons", []) if "physics_steps_per_s" in c]:
            lines.append(f"{r['batch']:>7} {str(r['observe'])[0]:>4} {str(r['per_env_params'])[0]:>6} "
                         f"{r['compile_s']:>9.1f} {r['median_s'] * 1e3:>9.1f} {r['control_steps_per_s']:>13.4g} "
                         f"{r['physics_steps_per_s']:>13.4g} {r['sim_s_per_wall_s']:>9.4g} {str(r['finite']):>6}")
        if p.get("oom"):
            lines.append(f"  out of memory at batch {p['oom']['batch']}; largest that fit: {p['largest_batch']}")
        for r in p.get("dynamics_rows", []):
            if "control_steps_per_s" in r:
                lines.append(f"{r['batch']:>7} {r['dynamics']:>11} {r['compile_s']:>9.1f} {r['median_s'] * 1e3:>9.1f} "
                             f"{r['control_steps_per_s']:>13.4g} {r['physics_steps_per_s']:>13.4g} "
                             f"{r['ratio_to_main']:>8.2f}x {str(r['finite']):>6}")
            else:
                lines.append(f"{r['batch']:>7} {r['dynamics']:>11} out of memory")
    if "mujoco" in sec:
        c = sec["mujoco"]
        lines.append(f"\nC MuJoCo ({c['nthread']} threads, {c['control']}): one env one thread "
                     f"{c['single_thread_physics_steps_per_s']:.4g} physics steps/s")
        lines += [_peer_row(r) for r in c["rows"]]
    if sec.get("mjwarp", {}).get("rows"):
        w = sec["mjwarp"]
        lines.append(f"\nMuJoCo Warp {w['versions']['mujoco_warp']} on {w['device_name']} (position servos, "
                     f"{w['substeps']} steps per control step):")
        lines += [f"{_peer_row(r)} {str(r['finite']):>6}" for r in w["rows"]]
    if "grad" in sec:
        g = sec["grad"]
        lines.append(f"\ngrad ({g['steps']} control steps, {g.get('mode', 'reverse')} mode, adjoint={g.get('adjoint', g.get('remat'))}, "
                     f"wrt {g['wrt']}):")
        for r in g["rows"]:
            mem = (r.get("memory") or {}).get("temp_size_in_bytes")
            lines.append(f"{r['batch']:>7} compile {r['compile_s']:.1f} s, {r['median_s']:.3f} s/grad, "
                         f"temp {mem / 2**20 if mem else float('nan'):.0f} MiB, finite {r['grad_finite']}")
    for name in ("trpo", "ppo"):
        if name in sec:
            r = sec[name]
            lines.append(f"\n{name}: {r['num_envs']} envs, {r['segments']} segments: {r['env_steps_per_s']:.4g} env steps/s")
    if "modal" in sec:
        lines.append("\nmodal (clamped link 2, error vs Euler-Bernoulli):")
        for r in sec["modal"]["rows"]:
            lines.append(f"{r['joint_type']:>7} {r.get('spring_layout', 'uniform'):>7} n={r['segments']:>2} "
                         f"{' '.join(f'{e * 100:+6.1f}%' for e in r['error_vs_euler_bernoulli'])}  "
                         f"f_max {r['arm_highest_mode_hz']:7.0f} Hz  substeps {r['substeps']:>4}  "
                         f"C {r['c_control_step_s'] * 1e6:7.0f} us/ctrl")
    if "steps" in sec:
        st = sec["steps"]
        lines.append(f"\nphysics step margin (C MuJoCo servo steps, {st['duration_s']:g} s, vs "
                     f"{st['reference_substeps']} substeps):")
        for r in st["rows"]:
            lines.append(f"  margin {r['margin']:.2f} substeps {r['substeps']:>3} omega*dt {r['stability_number']:.2f}  "
                         f"tip max {r['tip_max_m'] * 1e3:.3f} mm  root moment {100 * r['moment_rel_rms']:.3f} % RMS")
    if "compile" in sec:
        for r in sec["compile"]["runs"]:
            lines.append(f"\ncompile {r['run']}: step total {r['step_total_s']:.1f} s "
                         f"(trace {r['trace_lower_s']:.1f} + compile {r['compile_s']:.1f}), process {r['process_wall_s']:.1f} s")
    if result.get("summary"):
        lines.append(f"\nsummary: {json.dumps(result['summary'], default=str)}")
    for name, tb in result.get("errors", {}).items():
        lines.append(f"\n{name} FAILED: {tb.strip().splitlines()[-1]}")
    return "\n".join(lines)
