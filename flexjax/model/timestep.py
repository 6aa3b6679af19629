"""A stable physics step from the segment model's highest mode, and checks of its modes.

A rigid-segment rod with real E is stiff: its highest segment mode is in the
kHz range, and MuJoCo's (semi-implicit) Euler step is only stable for
omega_max * dt < 2 (joint dampers are integrated implicitly and do not
restrict the step; joint springs and the servo's proportional gain, which is
evaluated every physics step, do). We linearise about the reference posture
(mass matrix from C MuJoCo's ``mj_fullM``, spring stiffness on the diagonal),
solve K v = omega^2 M v (:func:`flexjax.model.modes.modal_frequencies`), and choose

    dt = control_dt / ceil(control_dt / (margin * 2 / omega_max)),

so a whole number of substeps fills each control period with
omega_max * dt <= 2 * margin. A user-forced step is refused when
omega_max * dt > 2 * MAX_FORCED_FRACTION.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import scipy.optimize

from flexjax.model.layout import Layout
from flexjax.model.mjcf import build_model
from flexjax.model.modes import mass_matrix, modal_frequencies, stiffness_matrix
from flexjax.model.params import ArmParams
from flexjax.model.spec import ArmSpec

from flexjax.model.stability import DEFAULT_MARGIN, MAX_FORCED_FRACTION  # noqa: F401  (re-exported)


@dataclasses.dataclass(frozen=True)
class TimestepChoice:
    physics_dt: float  # s
    substeps: int  # physics steps per control step
    omega_max: float  # rad/s, highest modal frequency
    stability_number: float  # omega_max * physics_dt (stable below 2)

    @property
    def f_max_hz(self) -> float:
        return self.omega_max / (2 * math.pi)


def choose_timestep(
    spec: ArmSpec, params: ArmParams, margin: float = DEFAULT_MARGIN, include_servo: bool = True, model=None
) -> TimestepChoice:
    """Physics step and substeps per control step (see module docstring). ``model``: the built
    ``mujoco.MjModel`` of ``spec`` and ``params`` (any timestep), so that it is not built again.

    Raises ``ValueError`` if ``spec.physics_dt`` is forced and unstable or does
    not divide ``spec.control_dt``.
    """
    if not 0 < margin <= MAX_FORCED_FRACTION:
        raise ValueError(f"margin: must be in (0, {MAX_FORCED_FRACTION}], got {margin!r}")
    freqs, _ = modal_frequencies(spec, params, model=model, include_servo=include_servo)
    omega_max = 2 * math.pi * float(freqs[-1])
    if include_servo:
        # The servo's velocity feedback is explicit (unlike MuJoCo's implicit
        # joint dampers): it is stable for kd dt / armature < 2, which we fold
        # in as an equivalent frequency kd / armature.
        kd = np.asarray(params.servo_kd, dtype=float)
        arm = np.maximum(np.asarray(params.armature, dtype=float), 1e-12)
        if kd.size:
            omega_max = max(omega_max, float(np.max(kd / arm)))
    if spec.physics_dt is not None:
        substeps = round(spec.control_dt / spec.physics_dt)
        if abs(substeps * spec.physics_dt - spec.control_dt) > 1e-9 * spec.control_dt:
            raise ValueError(
                f"physics_dt: {spec.physics_dt!r} s must divide control_dt = {spec.control_dt} s into whole substeps"
            )
        number = omega_max * spec.physics_dt
        if number > 2 * MAX_FORCED_FRACTION:
            stable = 2 * MAX_FORCED_FRACTION / omega_max
            raise ValueError(
                f"physics_dt: {spec.physics_dt:.3g} s is unstable for this model (highest mode "
                f"{omega_max / (2 * math.pi):.1f} Hz, omega*dt = {number:.2f} >= {2 * MAX_FORCED_FRACTION}); "
                f"allowed range (0, {stable:.3g}] s, or leave physics_dt=None to choose it"
            )
        return TimestepChoice(spec.physics_dt, substeps, omega_max, number)
    if omega_max == 0.0:
        substeps = 1
    else:
        substeps = max(1, math.ceil(spec.control_dt / (margin * 2.0 / omega_max)))
    dt = spec.control_dt / substeps
    return TimestepChoice(dt, substeps, omega_max, omega_max * dt)


# --- validation against Euler-Bernoulli beam theory ---------------------------

def cantilever_eigenvalues(mass_ratio: float, n_modes: int = 3) -> np.ndarray:
    """Roots lambda_i = beta_i L of the clamped-free beam with a tip point mass.

    Frequency equation: 1 + cos l cosh l + mu l (cos l sinh l - sin l cosh l) = 0,
    mu = tip mass / beam mass. Solved by bracketing sign changes + brentq.
    """
    def f(x):
        return 1 + math.cos(x) * math.cosh(x) + mass_ratio * x * (math.cos(x) * math.sinh(x) - math.sin(x) * math.cosh(x))

    # scale by cosh to keep the function O(1) at large x
    def g(x):
        return f(x) / math.cosh(x)

    roots, grid = [], np.linspace(1e-3, 4 * math.pi * (n_modes + 1), 20000)
    values = [g(x) for x in grid]
    for a, b, fa, fb in zip(grid[:-1], grid[1:], values[:-1], values[1:]):
        if fa * fb < 0:
            roots.append(scipy.optimize.brentq(g, a, b, xtol=1e-14))
            if len(roots) == n_modes:
                break
    return np.array(roots)


def cantilever_frequencies(length, ei, mass_per_length, tip_mass, n_modes: int = 3) -> np.ndarray:
    """Euler-Bernoulli clamped-free natural frequencies (Hz) with a tip point mass."""
    lam = cantilever_eigenvalues(tip_mass / (mass_per_length * length), n_modes)
    return lam**2 * math.sqrt(ei / (mass_per_length * length**4)) / (2 * math.pi)


def bending_frequencies(spec: ArmSpec, params: ArmParams, n_modes: int = 3) -> np.ndarray:
    """First bending frequencies (Hz) of a clamped single-link model, one per pair.

    A round rod bends alike in x and y; modes come in pairs and each pair is
    reported once. Torsion modes (hinge3) are excluded by taking only modes
    whose shape lives on the x-axis hinges.
    """
    if not spec.clamped:
        raise ValueError("bending_frequencies: needs a clamped single-link spec (spec.clamped=True)")
    freqs, modes = modal_frequencies(spec, params, include_servo=False)
    layout = Layout.of(spec)
    x_dofs = [layout.dof_index(n) for n, j in enumerate(layout.joints) if j.axis == "x"]
    if spec.joint_type == "ball":
        x_dofs = [layout.dof_index(n) for n, j in enumerate(layout.joints)]  # ball: first dof = x
    weight = np.sum(modes[x_dofs] ** 2, axis=0) / np.sum(modes**2, axis=0)
    picked = [f for f, w in zip(freqs, weight) if w > 0.5 and f > 0]
    return np.array(picked[:n_modes])


def stable_model(spec: ArmSpec, params: ArmParams, margin: float = DEFAULT_MARGIN, include_servo: bool = True):
    """``mujoco.MjModel`` of the segment model at the physics step :func:`choose_timestep` picks."""
    return build_model(spec, params, timestep=choose_timestep(spec, params, margin, include_servo).physics_dt)


# --- where each mode's energy sits ---------------------------------------------

ENERGY_CATEGORIES = ("drive", "bend_in", "bend_out", "torsion")
_CATEGORY_WORDS = {"drive": "drive", "bend_in": "bending in plane", "bend_out": "bending out of plane",
                   "torsion": "torsion"}
_SPRING_CATEGORY = {"x": "bend_in", "y": "bend_out", "z": "torsion"}


def dof_groups(spec: ArmSpec) -> list[tuple[str, str]]:
    """(group, category) of every dof of the segment model, in dof order.

    Groups: ``"joint k motor (a)"`` and ``"joint k drive spring (a)"`` (category
    ``drive``: the motor-side hinge, held by the servo's kp when it is in the
    stiffness, and the harmonic-drive spring; k counts actuated joints from 1, a
    is the joint axis) and, per link i (from 1), ``"link i bending in plane"``
    (spring dofs about x: the plane the pitch joints move the links in),
    ``"link i bending out of plane"`` (about y) and ``"link i torsion"`` (about
    the link axis z). A ball joint's three dofs are x, y, z in that order.
    """
    layout = Layout.of(spec)
    out = []
    for j in layout.joints:
        if j.kind in ("motor", "drive"):
            what = "motor" if j.kind == "motor" else "drive spring"
            out += [(f"joint {j.index + 1} {what} ({j.axis})", "drive")] * (3 if j.axis == "ball" else 1)
        else:
            for axis in ("x", "y", "z") if j.axis == "ball" else (j.axis,):
                cat = _SPRING_CATEGORY[axis]
                out.append((f"link {j.link + 1} {_CATEGORY_WORDS[cat]}", cat))
    return out


def mode_energy_breakdown(spec: ArmSpec, mass: np.ndarray, stiffness: np.ndarray, modes: np.ndarray,
                          groups: list[tuple[str, str]] | None = None, rigid_tol: float = 1e-9) -> dict:
    """Where each mode's kinetic and elastic energy sit, per joint / link and axis.

    For a mode shape ``v`` (a column of ``modes``, dofs ``i``) the kinetic energy
    share of dof ``i`` is ``v_i (M v)_i / v'Mv`` and the elastic share
    ``v_i (K v)_i / v'Kv`` (the modal energy split over the coordinates; with a
    non-diagonal M or K single entries can be slightly negative, the shares of a
    mode always sum to 1). With the diagonal spring stiffness the elastic share
    is each spring's own strain energy ``k_i v_i^2 / 2`` (the servo's kp counts
    as the motor hinge's spring). For an undamped mode ``K v = omega^2 M v``, so
    the two splits coincide; they are kept apart for shapes that are not exact
    eigenvectors (a reduced or measured shape). Shares are summed over the groups of
    :func:`dof_groups` and over the four categories ``drive``, ``bend_in``,
    ``bend_out``, ``torsion``. Rigid modes (``v'Kv <= rigid_tol v'Mv``) have no
    elastic energy: their elastic shares are 0 and their label ``"rigid"``.

    Args:
      spec: the arm (dof layout).
      mass, stiffness: [nv, nv] (e.g. :func:`flexjax.model.modes.mass_matrix`,
        :func:`flexjax.model.modes.stiffness_matrix`;
        a posture linearisation's K may include gravity's stiffness).
      modes: [nv, n] mode shapes (columns).
      groups: [(group, category)] per dof (default :func:`dof_groups`; pass one
        for a subset of dofs).

    Returns dict: ``groups`` [G] names, ``kinetic`` / ``elastic`` [n, G] shares,
    ``categories`` (= ``ENERGY_CATEGORIES``), ``kinetic_category`` /
    ``elastic_category`` [n, 4] shares, ``label`` [n] (the group holding the most
    of the mode's kinetic + elastic energy, e.g. ``"joint 1 motor (z)"``,
    ``"link 2 bending out of plane"``), ``label_share`` [n] (that group's mean of
    the two shares).
    """
    groups = dof_groups(spec) if groups is None else groups
    mass, stiffness, modes = (np.asarray(a, dtype=float) for a in (mass, stiffness, modes))
    if len(groups) != mass.shape[0]:
        raise ValueError(f"groups: {len(groups)} entries for {mass.shape[0]} dofs")
    names = list(dict.fromkeys(g for g, _ in groups))
    g_of = np.zeros((len(groups), len(names)))
    c_of = np.zeros((len(groups), len(ENERGY_CATEGORIES)))
    for i, (g, c) in enumerate(groups):
        g_of[i, names.index(g)] = 1.0
        c_of[i, ENERGY_CATEGORIES.index(c)] = 1.0
    ke = modes * (mass @ modes)  # [nv, n]
    pe = modes * (stiffness @ modes)
    ke_tot, pe_tot = ke.sum(axis=0), pe.sum(axis=0)
    rigid = pe_tot <= rigid_tol * ke_tot
    ke = ke / ke_tot
    pe = np.where(rigid, 0.0, pe / np.where(rigid, 1.0, pe_tot))
    kinetic, elastic = ke.T @ g_of, pe.T @ g_of
    both = np.where(rigid[:, None], kinetic, 0.5 * (kinetic + elastic))
    top = np.argmax(both, axis=1)
    label = ["rigid" if r else names[t] for r, t in zip(rigid, top)]
    return dict(groups=names, kinetic=kinetic, elastic=elastic, categories=ENERGY_CATEGORIES,
                kinetic_category=ke.T @ c_of, elastic_category=pe.T @ c_of, label=label,
                label_share=both[np.arange(len(top)), top])


def modal_energy(spec: ArmSpec, params: ArmParams, model=None, include_servo: bool = True) -> dict:
    """:func:`flexjax.model.modes.modal_frequencies` with :func:`mode_energy_breakdown` of every mode.

    Returns the breakdown's dict plus ``freqs_hz`` [nv] (ascending, rigid = 0).
    """
    if model is None:

        model = build_model(spec, params, timestep=spec.control_dt)
    freqs, modes = modal_frequencies(spec, params, model, include_servo)
    out = mode_energy_breakdown(spec, mass_matrix(model), stiffness_matrix(spec, params, model, include_servo), modes)
    return dict(freqs_hz=freqs, **out)


def format_mode_energy(breakdown: dict, n_modes: int = 8, min_hz: float = 1e-6) -> str:
    """Table of the first ``n_modes`` non-rigid modes: frequency, label (its share), category shares [%].

    A share cell reads ``kinetic`` alone when the kinetic and elastic shares agree
    to 0.05 % (always, for exact undamped modes), else ``kinetic/elastic``.
    """
    cats = breakdown["categories"]
    head = (f"{'Hz':>8}  {'where the energy is (most)':<30} {'share':>6}  "
            + "  ".join(f"{_CATEGORY_WORDS[c]:>20}" for c in cats))
    lines = [head, "-" * len(head)]
    shown = 0
    for i, f in enumerate(breakdown["freqs_hz"]):
        if f <= min_hz or breakdown["label"][i] == "rigid":
            continue
        cells = []
        for k in range(len(cats)):
            a, b = 100 * breakdown["kinetic_category"][i, k], 100 * breakdown["elastic_category"][i, k]
            cells.append(f"{abs(a):.1f}" if abs(a - b) < 0.05 else f"{a:.1f}/{b:.1f}")
        lines.append(f"{f:8.2f}  {breakdown['label'][i]:<30} {100 * breakdown['label_share'][i]:5.1f}%  "
                     + "  ".join(f"{c:>20}" for c in cells))
        shown += 1
        if shown == n_modes:
            break
    lines.append("(shares of each mode's kinetic and elastic energy, %; kinetic = elastic for an undamped mode)")
    return "\n".join(lines)
