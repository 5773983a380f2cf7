"""rerun recording of a host run: the twin's truss in 3D (`twin/...`), the plant's truth beside
it when the SIL emulator reports it (`plant/...`), valve masks commanded and acknowledged
(`valves/commanded`, `valves/acked`), loop timing (`timing/*_ms`) and link counters
(`link/*`), and for a goal-conditioned run its waypoints, the goal under way and the body
centre's path on the floor (`goal/...`), on two timelines: `step` (control step) and
`wall_time` (seconds since start)."""

from __future__ import annotations

import os

import numpy as np
import rerun as rr

from host.plant import mask_to_valves
from sim.rerun_truss import log_ground, log_truss, open_recording
from sim.truss import Truss

PLANT_OFFSET_M = np.array([0.0, 0.6, 0.0])  # the plant is drawn beside the twin, not on it


def _on_floor(xy: np.ndarray) -> np.ndarray:
    """World x, y (N, 2) -> points (N, 3) on the floor."""
    xy = np.asarray(xy, dtype=np.float32).reshape(-1, 2)
    return np.concatenate([xy, np.zeros((len(xy), 1), np.float32)], axis=1)


class RunRecorder:
    """Logs a run step by step; `close()` flushes the file."""

    def __init__(
        self,
        truss: Truss,
        channels: np.ndarray,
        path: str | os.PathLike | None = None,
        spawn: bool = False,
        application_id: str = "truss-host",
    ) -> None:
        self.truss = truss
        self.channels = np.where(np.asarray(channels) < 0, 0, np.asarray(channels))
        self.rec = open_recording(application_id, path, spawn)
        log_ground(self.rec)
        self.rec.log("plant", rr.Transform3D(translation=PLANT_OFFSET_M), static=True)

    def _time(self, step: int, wall_time: float) -> None:
        self.rec.set_time("step", sequence=step)
        self.rec.set_time("wall_time", duration=wall_time)

    def log_step(
        self,
        step: int,
        wall_time: float,
        twin_positions: np.ndarray,
        commanded: int,
        acked: int,
        timing_ms: dict[str, float],
        link: dict[str, float],
        plant_positions: np.ndarray | None = None,
        plant_mask: int | None = None,
    ) -> None:
        """One control step: truss frames, masks, timing and link counters."""
        self._time(step, wall_time)
        C = self.truss.n_channels
        log_truss(
            self.rec, "twin", self.truss, twin_positions, self.channels, mask_to_valves(acked, C)
        )
        if plant_positions is not None:
            pm = acked if plant_mask is None else plant_mask
            log_truss(
                self.rec, "plant", self.truss, plant_positions, self.channels, mask_to_valves(pm, C)
            )
        self.rec.log("valves/commanded", rr.Scalars(float(commanded)))
        self.rec.log("valves/acked", rr.Scalars(float(acked)))
        for name, ms in timing_ms.items():
            self.rec.log(f"timing/{name}_ms", rr.Scalars(float(ms)))
        for name, value in link.items():
            self.rec.log(f"link/{name}", rr.Scalars(float(value)))

    def log_waypoints(self, points: np.ndarray, beside_plant: bool = False) -> None:
        """A goal run's waypoints (N, 2), world x, y, at `goal/waypoints` from step 0; drawn
        beside the plant, as `plant/...` is, when the run observes the plant."""
        if beside_plant:
            self.rec.log("goal", rr.Transform3D(translation=PLANT_OFFSET_M), static=True)
        self._time(0, 0.0)
        self.rec.log(
            "goal/waypoints", rr.Points3D(_on_floor(points), radii=0.02, colors=[255, 255, 255])
        )

    def log_goal(
        self, step: int, wall_time: float, current: np.ndarray | None, path: np.ndarray
    ) -> None:
        """The goal the policy observes at this step, world x, y (2,) (`goal/current`, cleared
        once the run is done: None), and the body centre's path so far (K, 2) (`goal/path`)."""
        self._time(step, wall_time)
        if current is None:
            self.rec.log("goal/current", rr.Clear(recursive=False))
        else:
            self.rec.log(
                "goal/current", rr.Points3D(_on_floor(current), radii=0.035, colors=[255, 200, 0])
            )
        self.rec.log(
            "goal/path", rr.LineStrips3D([_on_floor(path)], radii=0.004, colors=[255, 200, 0])
        )

    def log_event(self, step: int, wall_time: float, text: str) -> None:
        """A note on the timeline (link lost, reconnected, device reset, end of run)."""
        self._time(step, wall_time)
        self.rec.log("events", rr.TextLog(text))

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()
