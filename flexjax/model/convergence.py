"""Segment-count convergence of the segment model against beam theory.

For a single clamped link (rod data of a preset link, optional tip mass), the
first bending frequencies of the segment model are compared with the
Euler-Bernoulli cantilever, for a list of segment counts. The table also gives
the highest modal frequency, which sets the stable physics step and so the
cost of a configuration.
"""

from __future__ import annotations

import numpy as np

from flexjax.model import params as P
from flexjax.model import timestep as T
from flexjax.model.spec import ArmSpec


def clamped_link(spec: ArmSpec, params: P.ArmParams, link: int, segments: int, tip_mass: float, joint_type=None,
                 spring_layout=None):
    """(spec, params) of link ``link`` of an arm, clamped at its root, with a tip point mass."""
    z = np.zeros(0)
    s = ArmSpec(
        name=f"{spec.name}_link{link}_clamped", segments=(segments,), joint_axes=(), clamped=True,
        drive_compliance=False, joint_type=joint_type or spec.joint_type, sections=(spec.sections[link],),
        spring_layout=spring_layout or spec.spring_layout,
    )
    p = P.make_params(
        link_length=[float(params.link_length[link])], section_size=[np.asarray(params.section_size[link])],
        youngs_modulus=[float(params.youngs_modulus[link])], shear_modulus=[float(params.shear_modulus[link])],
        link_mass=[float(params.link_mass[link])], structural_damping=[0.0], tip_mass=tip_mass, tip_size=1e-4,
        elbow_mass=z, armature=z, joint_damping=z, drive_stiffness=z, drive_damping=z, torque_limit=z,
        servo_kp=z, servo_ki=z, servo_kd=z, gravity=[0, 0, 0], strain_lever=0.0,
    )
    return s, p


def convergence_table(spec, params, link: int = -1, segment_counts=(2, 3, 4, 5, 6, 8, 11, 16, 24), tip_mass=None,
                      n_modes: int = 3, joint_type=None, spring_layout=None):
    """Rows of (segments, freqs [n_modes] Hz, rel. errors vs Euler-Bernoulli, f_max Hz, substeps).

    ``tip_mass`` defaults to the preset's payload when ``link`` is the last link.
    """
    link = link % spec.n_links
    if tip_mass is None:
        tip_mass = float(params.tip_mass) if link == spec.n_links - 1 else 0.0
    inertia = np.asarray(P.second_moments(spec, params))[link, 0]
    ei = float(params.youngs_modulus[link]) * float(inertia)
    length = float(params.link_length[link])
    ref = T.cantilever_frequencies(length, ei, float(params.link_mass[link]) / length, tip_mass, n_modes)
    rows = []
    for n in segment_counts:
        s, p = clamped_link(spec, params, link, n, tip_mass, joint_type, spring_layout)
        f = T.bending_frequencies(s, p, n_modes)
        f = np.concatenate([f, np.full(n_modes - len(f), np.nan)])  # n segments carry only n modes
        choice = T.choose_timestep(s, p, include_servo=False)
        rows.append(dict(segments=n, freqs_hz=f.tolist(), rel_error=(f / ref - 1).tolist(),
                         f_max_hz=choice.f_max_hz, substeps=choice.substeps))
    return dict(link=link, tip_mass=tip_mass, euler_bernoulli_hz=ref.tolist(), rows=rows)


def first_within(table: dict, tolerance: float = 0.02) -> list[int | None]:
    """For each mode, the smallest segment count from which the error stays below ``tolerance``."""
    n_modes = len(table["euler_bernoulli_hz"])
    out = []
    for k in range(n_modes):
        ok = [bool(abs(r["rel_error"][k]) < tolerance) for r in table["rows"]]  # NaN (mode absent) fails
        first = None
        for i in range(len(ok)):
            if all(ok[i:]):
                first = table["rows"][i]["segments"]
                break
        out.append(first)
    return out


def format_table(table: dict) -> str:
    ref = table["euler_bernoulli_hz"]
    lines = [f"link {table['link']} clamped, tip mass {table['tip_mass']:.3f} kg; Euler-Bernoulli: "
             + ", ".join(f"{f:.2f}" for f in ref) + " Hz",
             f"{'n':>4} | " + " | ".join(f"f{k + 1} [Hz] (err %)" for k in range(len(ref))) + " | f_max [Hz] | substeps/2ms"]
    for r in table["rows"]:
        cells = " | ".join(f"{f:8.2f} ({100 * e:+5.2f})" for f, e in zip(r["freqs_hz"], r["rel_error"]))
        lines.append(f"{r['segments']:>4} | {cells} | {r['f_max_hz']:10.0f} | {r['substeps']:>5}")
    within = first_within(table)
    lines.append("within 2% from n = " + ", ".join(f"mode {k + 1}: {n}" for k, n in enumerate(within)))
    return "\n".join(lines)
