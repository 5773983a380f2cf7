"""Perturbed worlds: what a design may meet instead of the nominal simulator.

One family serves the search, training and evaluation: `Randomization` holds the ranges,
`draw_episode` draws one world from them (always the same number of draws in the same order),
`place` turns and moves the standing pose to a world's start. `EVALUATION_RANGES` is the family
`truss-codesign evaluate` and the search's robust objectives use: random yaw and offset,
friction +-30 %, actuator speed +-20 %. `draw_worlds` gives a search its fixed set of them.

No gymnasium here: the search (`codesign.rollouts`) runs without the train extra.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Randomization:
    """Ranges (low, high) of what domain randomisation draws, uniformly, per episode."""

    friction: tuple[float, float] = (0.7, 1.3)
    """Multiplier of the floor's Coulomb friction."""
    stiffness: tuple[float, float] = (0.8, 1.2)
    """Multiplier of the beams' axial stiffness."""
    speed: tuple[float, float] = (0.8, 1.2)
    """Multiplier of the actuator speed."""
    mass: tuple[float, float] = (0.9, 1.1)
    """Multiplier of every joint's mass."""
    yaw_deg: tuple[float, float] = (-180.0, 180.0)
    """Start heading, degrees, about the truss's centroid."""
    offset_m: tuple[float, float] = (-0.5, 0.5)
    """Start offset along x and along y, metres (each drawn independently)."""

    def validate(self) -> None:
        """Raise ValueError naming the first empty or non-physical range."""
        for name in ("friction", "stiffness", "speed", "mass", "yaw_deg", "offset_m"):
            lo, hi = getattr(self, name)
            if not lo <= hi:
                raise ValueError(f"Randomization.{name}: low {lo} > high {hi}")
            if name in ("friction", "stiffness", "speed", "mass") and lo <= 0:
                raise ValueError(f"Randomization.{name}: multipliers must be positive, got {lo}")


EVALUATION_RANGES = Randomization(
    friction=(0.7, 1.3), stiffness=(1.0, 1.0), speed=(0.8, 1.2), mass=(1.0, 1.0)
)
"""The perturbed starts and worlds of `truss-codesign evaluate` and of the search's robust
objectives: random yaw and offset, friction +-30 %, actuator speed +-20 %."""


@dataclass(frozen=True)
class EpisodeDraw:
    """One world: physics multipliers and a start pose (nominal: all 1, yaw 0, offset 0)."""

    friction: float = 1.0
    stiffness: float = 1.0
    speed: float = 1.0
    mass: float = 1.0
    yaw_deg: float = 0.0
    offset_m: tuple[float, float] = (0.0, 0.0)


NOMINAL = EpisodeDraw()

EVAL_WORLDS = 50
"""How many perturbed worlds `truss-codesign evaluate` (and `codesign.heldout`) plays."""
GOAL_EVAL_WORLDS = 100
"""How many held-out worlds, each with a goal, `evaluate --task goto` plays."""
EVAL_SEED = 2026
"""The seed of those worlds; the search draws its own worlds on another stream, so these
stay held out."""


def draw_episode(rng: np.random.Generator, ranges: Randomization) -> EpisodeDraw:
    """One episode's randomisation, always the same number of draws in the same order."""
    u = {n: float(rng.uniform(*getattr(ranges, n))) for n in ("friction", "stiffness", "speed")}
    mass = float(rng.uniform(*ranges.mass))
    yaw = float(rng.uniform(*ranges.yaw_deg))
    off = (float(rng.uniform(*ranges.offset_m)), float(rng.uniform(*ranges.offset_m)))
    return EpisodeDraw(u["friction"], u["stiffness"], u["speed"], mass, yaw, off)


def draw_worlds(
    seed: int, n: int, ranges: Randomization = EVALUATION_RANGES
) -> tuple[EpisodeDraw, ...]:
    """The nominal world followed by n perturbed ones drawn from `ranges`, the same for the
    same seed (a search's worlds: `SeedSequence(seed, spawn_key=(7,))`, a stream nothing
    else draws from, so they are never the held-out worlds of `evaluate`)."""
    if n < 0:
        raise ValueError(f"worlds: {n} perturbed worlds, expected >= 0")
    rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(7,)))
    return (NOMINAL, *(draw_episode(rng, ranges) for _ in range(n)))


def place(start: np.ndarray, yaw_deg: float, offset_m: tuple[float, float]) -> np.ndarray:
    """A pose (V, 3) turned by yaw about its centroid and moved by an (x, y) offset."""
    c = start[:, :2].mean(axis=0)
    t = math.radians(yaw_deg)
    r = np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])
    out = start.copy()
    out[:, :2] = (start[:, :2] - c) @ r.T + c + np.asarray(offset_m)
    return out
