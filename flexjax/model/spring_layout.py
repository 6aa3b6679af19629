"""Where the elastic joints of a segmented rod sit, and how stiff each one is.

Two layouts of the ``n`` springs of a link of length L (pitch l = L/n):

* ``"uniform"`` (the source model's equal pieces): springs at the
  midpoints x = (k + 1/2) l, each of stiffness E I / l. Converges to second
  order: 5 segments are +0.5 / +2.7 / +4.4 % off Euler-Bernoulli on link 2's
  first three bending modes, and 8 segments are needed for 2 %, 11 for 1 %.
* ``"fitted"`` (the presets' default, with 4 segments per link): the n
  positions and n stiffness factors chosen (by ``scripts/fit_spring_layout.py``)
  so that the chain's first min(n, 3) bending frequencies match a converged
  rod over a family of boundary conditions (clamped or pinned on a hub, tip
  masses 0 ... 5x the rod mass). Same cost per physics step as uniform (same
  bodies and joints), but 4 segments keep three modes of every preset link
  within 0.7 % (5: 0.4 %), where uniform needs 11. This is the
  pseudo-rigid-body idea (characteristic pivot and stiffness factor) applied
  to the first three modes instead of the static tip deflection.

Positions are in units of l from the link root, stiffness in units of E I / l,
so one table serves every rod; bodies between the springs are rigid pieces of
the rod with their share of its mass. The fit covers bending; torsion springs
(``hinge3``) take the same factors, which the fit does not check.
"""

from __future__ import annotations

import numpy as np

SPRING_LAYOUTS = ("uniform", "fitted")

# n: (spring positions / l, stiffness / (E I / l)). From scripts/fit_spring_layout.py;
# the comment is the worst error on modes 1..min(n,3) over the fit family
# (uniform layout's in brackets). n = 3 cannot fit three modes on both root
# conditions well: use 4 or more where the third mode matters.
FITTED = {
    1: ((0.272836,), (1.588948,)),  # 0.38 % (39.33 %)
    2: ((0.531496, 1.386597), (0.930668, 0.708477)),  # 3.34 % (40.87 %)
    3: ((0.343306, 1.415223, 2.423206), (0.999802, 0.846675, 0.984649)),  # 7.60 % (25.93 %)
    4: ((0.317411, 1.412818, 2.487252, 3.544232), (1.141692, 0.994525, 1.010209, 1.001954)),  # 0.58 % (9.62 %)
    5: ((0.358702, 1.444326, 2.553658, 3.603696, 4.585839),
        (1.120810, 0.910241, 0.955430, 1.013761, 1.089717)),  # 0.25 % (6.01 %)
    6: ((0.347903, 1.358698, 2.372973, 3.463049, 4.426151, 5.494566),
        (1.146634, 1.044236, 0.921512, 1.008240, 1.065878, 0.908681)),  # 0.16 % (4.11 %)
    7: ((0.409260, 1.428018, 2.412120, 3.415053, 4.504068, 5.492069, 6.542322),
        (1.008375, 1.111317, 1.002205, 0.984782, 0.979738, 0.993266, 1.002552)),  # 0.18 % (2.99 %)
    8: ((0.470065, 1.505709, 2.532229, 3.502064, 4.561200, 5.547024, 6.494524, 7.560453),
        (0.999676, 1.025251, 0.940640, 0.960827, 0.968809, 1.013472, 1.019971, 1.000914)),  # 0.17 % (2.28 %)
}


def spring_layout(layout: str, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(positions [n] in units of l = L/n from the root, stiffness factors [n] x E I / l)."""
    if layout == "uniform":
        return np.arange(n) + 0.5, np.ones(n)
    if layout == "fitted":
        if n not in FITTED:
            raise ValueError(f"spring_layout='fitted': tables exist for {min(FITTED)}..{max(FITTED)} segments per "
                             f"link, got {n}; for more, spring_layout='uniform' (within 1 % on three modes from 11)")
        positions, factors = FITTED[n]
        return np.asarray(positions, float), np.asarray(factors, float)
    raise ValueError(f"spring_layout: expected one of {SPRING_LAYOUTS}, got {layout!r}")


def body_lengths(layout: str, n: int) -> np.ndarray:
    """Lengths [n + 1] of the rigid bodies (root stub, n - 1 pieces, tip stub), units of l."""
    positions, _ = spring_layout(layout, n)
    return np.diff(np.concatenate([[0.0], positions, [float(n)]]))
