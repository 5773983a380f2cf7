"""rerun recording of a host run: the twin's truss in 3D (`twin/...`), the plant's truth beside
it when the SIL emulator reports it (`plant/...`), valve masks commanded and acknowledged
(`valves/commanded`, `valves/acked`), loop timing (`timing/*_ms`) and link counters
(`link/*`), on two timelines: `step` (control step) and `wall_time` (seconds since start)."""

from __future__ import annotations

import os

import numpy as np
import rerun as rr

from host.plant import mask_to_valves
from sim.rerun_truss import log_ground, log_truss, open_recording
from sim.truss import Truss

PLANT_OFFSET_M = np.array([0.0, 0.6, 0.0])  # the plant is drawn beside the twin, not on it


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

    def log_event(self, step: int, wall_time: float, text: str) -> None:
        """A note on the timeline (link lost, reconnected, device reset, end of run)."""
        self._time(step, wall_time)
        self.rec.log("events", rr.TextLog(text))

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()
