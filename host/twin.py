"""Digital twin: the simulator stepped with the valve states the device acknowledged.

A real board has no position sensors, so the policy's observation comes from the twin: it
starts at the same settled pose the policy was trained from and holds each acknowledged mask
for one control period. Against the SIL emulator, `PlantObserver` reads the plant's true state
from the emulator's side channel instead, to measure behaviour under model mismatch.
"""

from __future__ import annotations

import json
import socket

import numpy as np

from host.plant import mask_to_valves, settled_simulator
from sim.errors import TrussError
from sim.observation import build_observation
from sim.truss import Truss


class Twin:
    """The host's model of the truss, advanced by control periods."""

    def __init__(
        self, truss: Truss, channels: np.ndarray, contraction: np.ndarray | None = None
    ) -> None:
        self.truss = truss
        self.channels = np.asarray(channels, dtype=np.int64)
        self.sim = settled_simulator(truss, self.channels, contraction)
        self.start = self.sim.positions
        self.mask = 0

    def step(self, acked_mask: int, seconds: float) -> None:
        """Hold the acknowledged mask for `seconds` of simulated time."""
        self.mask = int(acked_mask)
        self.sim.set_valves(mask_to_valves(acked_mask, self.truss.n_channels))
        self.sim.run(seconds)

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """Joint positions and velocities (V, 3)."""
        return self.sim.positions[0], self.sim.velocities[0]

    def observation(self, progress: float, goal: np.ndarray | None = None) -> np.ndarray:
        """The policy's observation vector (D,) float32 from the twin's state; `goal` (2,) in
        the start frame for a policy that takes one."""
        pos, vel = self.state()
        return observe(self.truss, pos, vel, self.mask, progress, self.start[0], goal)


def observe(
    truss: Truss,
    positions: np.ndarray,
    velocities: np.ndarray,
    mask: int,
    progress: float,
    start: np.ndarray,
    goal: np.ndarray | None = None,
) -> np.ndarray:
    """`sim.observation.build_observation` for one truss state (D,), with the goal field when
    `goal` (2,) is given."""
    valves = mask_to_valves(mask, truss.n_channels)[None]
    goals = None if goal is None else np.asarray(goal)[None]
    return build_observation(
        truss, positions[None], velocities[None], valves, np.array([progress]), start[None], goals
    )[0]


class PlantLinkError(TrussError, RuntimeError):
    """The SIL emulator's side channel cannot be reached or answered nonsense."""


class PlantLink:
    """Client of the SIL emulator's side channel (`truss-host sil --link PATH`)."""

    def __init__(self, path: str, timeout: float = 2.0) -> None:
        self.path = path
        try:
            self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            self.sock.settimeout(timeout)
            self.sock.connect(path)
        except OSError as e:
            raise PlantLinkError(
                f"cannot reach the SIL emulator's plant link {path} ({e.strerror or e}); start "
                f"it with `truss-host sil --link {path}`"
            ) from None
        self._buf = b""

    def request(self, word: str) -> dict:
        """One request line (`state`, `info`) and its JSON reply."""
        try:
            self.sock.sendall(word.encode() + b"\n")
            while b"\n" not in self._buf:
                chunk = self.sock.recv(65536)
                if not chunk:
                    raise PlantLinkError(f"the SIL emulator closed its plant link {self.path}")
                self._buf += chunk
        except OSError as e:
            raise PlantLinkError(f"plant link {self.path}: {e}") from None
        line, _, self._buf = self._buf.partition(b"\n")
        doc = json.loads(line)
        if "error" in doc:
            raise PlantLinkError(f"plant link {self.path}: {doc['error']}")
        return doc

    def info(self) -> dict:
        """What the plant is and how fast it runs: speed, truss_hash, truss_name,
        channels_hash, n_channels (`host.sil`)."""
        return self.request("info")

    def state(self) -> dict:
        """The plant's state: sim_time_s, mask, positions (V, 3), velocities (V, 3) arrays."""
        doc = self.request("state")
        doc["positions"] = np.asarray(doc["positions"], dtype=np.float64)
        doc["velocities"] = np.asarray(doc["velocities"], dtype=np.float64)
        return doc

    def close(self) -> None:
        self.sock.close()


def emulator_info(port: str, plant: PlantLink | None = None) -> dict | None:
    """What the SIL emulator on `port` simulates (its `info` reply), from the socket every
    emulator opens for its port, else from `plant` (its --link); None when no emulator
    answers (a real board, or an emulator that is gone). Refuses a `plant` link of another
    emulator than the one on `port`: the run would observe one truss and drive another."""
    from host.sil import port_socket

    info = None
    path = port_socket(port)
    if path.exists():
        try:
            link = PlantLink(str(path))
        except PlantLinkError:  # a socket left behind by an emulator that was killed
            link = None
        if link is not None:
            try:
                info = link.info()
            finally:
                link.close()
    if plant is None:
        return info
    theirs = plant.info()
    if info is not None and theirs.get("port") != info.get("port"):
        raise PlantLinkError(
            f"{plant.path} is the plant link of the emulator on {theirs.get('port')}, not of "
            f"the one on {port}"
        )
    return info or theirs


class PlantObserver:
    """The plant's true state (SIL only) as the observation's source: `state()` reads it like
    `Twin.state()`, from the pose `start` the plant had when the run began."""

    def __init__(self, truss: Truss, link: PlantLink) -> None:
        self.truss = truss
        self.link = link
        self.start = link.state()["positions"]
        self.last: dict | None = None

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """Joint positions and velocities (V, 3) of the plant now; the whole reply in `last`."""
        self.last = s = self.link.state()
        return s["positions"], s["velocities"]
