"""Physical parameters of the simulated truss and the explicit integrator's stability bound.

SI units throughout. The defaults describe a PneuMesh-scale truss, not the authors' unit-mass
model (their `data/table.json` reference values: unit masses, k = 2e5 N/m, 1 ms step, velocity
damping 0.99 per step). Reasons for each value are on its line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np


@dataclass(frozen=True)
class Physics:
    """Parameters of the mass-spring model. Per-design randomisation scales some of them."""

    gravity_m_per_s2: float = 9.81
    # Joint (printed hub + fittings) mass; every node also carries half of each beam it holds.
    joint_mass_kg: float = 0.03
    # Telescopic air cylinder: ~50 g of tube, piston and seals. A table of 150 beams is ~9 kg.
    beam_mass_kg: float = 0.05
    # Axial stiffness of a beam at its end stop. 1e4 N/m sags a beam < 2 mm under the table's
    # weight (< 1 % strain), stiff enough to be a truss, soft enough for a 1 ms explicit step.
    stiffness_n_per_m: float = 1.0e4
    # Axial dashpot of a beam (seal friction, air). Gives a beam mode ~20 % of critical damping.
    axial_damping_n_s_per_m: float = 5.0
    # Linear drag on every joint, 1/s: air plus the joints' rotational friction, lumped. The
    # authors used 10/s (0.99 per 1 ms step). 3/s settles a dropped table within ~2.5 s and
    # costs under 1 % of its weight at actuator speed (9 kg x 3/s x 0.024 m/s = 0.65 N).
    drag_per_s: float = 3.0
    # Coulomb friction of the feet on the floor (printed feet on a wooden floor; the authors: 0.8).
    friction: float = 0.8
    # Time step. None = the largest "nice" step below 0.6 of the stability bound.
    time_step_s: float | None = None

    def with_overrides(self, overrides: dict[str, float]) -> Physics:
        """A copy with the truss file's `physics` overrides applied."""
        return replace(self, **overrides)

    @staticmethod
    def names() -> list[str]:
        return [f.name for f in fields(Physics)]


def node_masses(n_nodes: int, beams: np.ndarray, p: Physics) -> np.ndarray:
    """Lumped mass of every joint: its own mass plus half of each beam it holds (kg)."""
    degree = np.bincount(beams.ravel(), minlength=n_nodes)
    return p.joint_mass_kg + 0.5 * p.beam_mass_kg * degree


def max_angular_frequency(n_nodes: int, beams: np.ndarray, masses: np.ndarray, k: float) -> float:
    """Upper bound on the highest natural frequency (rad/s) of the spring network.

    Gershgorin's theorem on M^-1 K: a node of mass m held by springs k_j cannot vibrate faster
    than sqrt(2 sum_j k_j / m). The bound holds for every geometry the truss can take, so the
    step it implies stays stable while the truss moves.
    """
    degree = np.bincount(beams.ravel(), minlength=n_nodes)
    return float(np.sqrt(np.max(2.0 * k * degree / masses)))


def stable_time_step(n_nodes: int, beams: np.ndarray, masses: np.ndarray, p: Physics) -> float:
    """Largest stable step (s) of symplectic Euler with stiffness-proportional axial damping.

    For a mode of frequency w and damping ratio z, the step is stable while
    w dt <= 2 (sqrt(1 + z^2) - z). The axial dashpot c gives z = c w / (2 k) at frequency w.
    """
    w = max_angular_frequency(n_nodes, beams, masses, p.stiffness_n_per_m)
    zeta = p.axial_damping_n_s_per_m * w / (2.0 * p.stiffness_n_per_m)
    return 2.0 * (math.sqrt(1.0 + zeta * zeta) - zeta) / w


def default_time_step(bound: float) -> float:
    """The largest of 1, 2 or 5 x 10^k seconds that is at most 0.6 of the stability bound."""
    target = 0.6 * bound
    exp = math.floor(math.log10(target))
    for m in (5.0, 2.0, 1.0):
        if m * 10.0**exp <= target:
            return m * 10.0**exp
    return 10.0**exp  # unreachable: 1 x 10^floor(log10(t)) <= t
