"""A simulated truss standing in for the real one: the SIL emulator's plant and the host's twin
both start here, one design (B = 1) settled under gravity with every valve vented."""

from __future__ import annotations

import numpy as np

from export.design_files import channels_hash
from sim.engine import Simulator, Variation, settled_start
from sim.truss import Truss


def default_channels(truss: Truss) -> np.ndarray:
    """A channel map for a truss that has none yet: active beams dealt round-robin over the
    truss's channels (passive beams get 0, which the simulator ignores). Only for trying the
    emulator out; a designed map comes from `channels.json` or the policy."""
    ch = np.zeros(truss.n_beams, dtype=np.int64)
    active = np.flatnonzero(~truss.passive)
    ch[active] = np.arange(active.size) % truss.n_channels
    return ch


def mask_to_valves(mask: int, n_channels: int) -> np.ndarray:
    """Valve bit mask (bit i = channel i) -> (C,) bool."""
    return (int(mask) >> np.arange(n_channels)) & 1 == 1


def valves_to_mask(valves: np.ndarray) -> int:
    """(C,) bool -> valve bit mask."""
    v = np.asarray(valves, dtype=bool).ravel()
    return int(np.dot(v, 1 << np.arange(v.size)))


def settled_simulator(
    truss: Truss,
    channels: np.ndarray,
    contraction: np.ndarray | None = None,
    variation: Variation | None = None,
) -> Simulator:
    """One-design simulator at the settled, vented pose (the same start as the GA's rollouts);
    `variation` scales friction, stiffness, actuator speed or mass (model mismatch)."""
    con = None if contraction is None else np.asarray(contraction)[None]
    sim = Simulator(
        truss, np.asarray(channels, dtype=np.int64)[None], contraction=con, variation=variation
    )
    sim.reset(settled_start(truss))
    sim.track_contacts = False
    return sim


class Plant:
    """The simulated truss driven by a valve mask, advanced to a given simulated time."""

    def __init__(
        self,
        truss: Truss,
        channels: np.ndarray,
        contraction: np.ndarray | None = None,
        variation: Variation | None = None,
    ) -> None:
        self.truss = truss
        self.channels = np.asarray(channels, dtype=np.int64)
        self.contraction = None if contraction is None else np.asarray(contraction)
        self.sim = settled_simulator(truss, self.channels, contraction, variation)
        self.mask = 0

    def identity(self) -> dict:
        """What the plant is: its truss (hash, name) and channel map (`channels_hash`, as
        `ChannelMap.hash` of the map the plant was built with), so the host can refuse a
        policy or design made for another."""
        return {
            "truss_hash": self.truss.hash,
            "truss_name": self.truss.name,
            "channels_hash": channels_hash(
                np.where(self.truss.passive, -1, self.channels), self.contraction
            ),
            "n_channels": self.truss.n_channels,
        }

    def set_mask(self, mask: int) -> None:
        """Apply a valve mask from now on; bits above the truss's channels drive nothing."""
        self.mask = int(mask)
        self.sim.set_valves(mask_to_valves(mask, self.truss.n_channels))

    def advance_to(self, sim_time: float, max_steps: int | None = None) -> int:
        """Step until `sim_time` seconds (at most `max_steps` steps); returns steps taken."""
        due = int(sim_time / self.sim.dt + 1e-6) - self.sim.steps
        n = max(0, due if max_steps is None else min(due, max_steps))
        if n:
            self.sim.advance(n)
        return n

    def state(self) -> dict:
        """The plant's true state as plain JSON-able values."""
        return {
            "sim_time_s": self.sim.time,
            "mask": self.mask,
            "positions": self.sim.positions[0].tolist(),
            "velocities": self.sim.velocities[0].tolist(),
            "rest_lengths": self.sim.rest_lengths[0].tolist(),
        }
