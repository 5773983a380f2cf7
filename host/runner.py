"""The control loops: closed-loop `run_policy` and open-loop `play_sequence`.

Each control step: observe (twin or plant), decide (policy or sequence row), command the
device and wait for its ack, step the twin with the acknowledged mask, log, print a status
line, then sleep to the next period. Periods are wall-clock seconds divided by `speed`
(match the SIL emulator's `--speed`; 1 for a real board). The caller owns the link and vents
it on every exit path (`host.link.vent_on_exit`). A goal-conditioned policy walks waypoints
(`host.goals_run`): each step's observation holds the one under way.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TextIO

import numpy as np

from host import protocol as P
from host.device import NoReplyError
from host.goals_run import GoalRun
from host.link import DeviceFaulted, DeviceLink
from host.plant import valves_to_mask
from host.run_recording import RunRecorder
from host.twin import PlantLink, PlantObserver, Twin, observe
from sim.errors import SettingError
from sim.motion import motion
from sim.observation import start_frame_to_world, travel


@dataclass
class StepRecord:
    """What one control step did, for tests and summaries."""

    step: int
    commanded: int
    acked: int
    loop_ms: float
    timing_ms: dict[str, float]


@dataclass
class RunResult:
    steps: list[StepRecord] = field(default_factory=list)
    final_status: Any = None
    # Travel and heading since the start (`sim.motion.motion`: forward_m, left_m, heading_deg,
    # max_abs_heading_deg), as the tasks measure them, over the poses of every step.
    twin_motion: dict[str, float] | None = None
    plant_motion: dict[str, float] | None = None
    goals: GoalRun | None = None  # a goal-conditioned run's waypoints, reached or not

    def timing_medians(self) -> dict[str, float]:
        """Median milliseconds per step of each part of the loop."""
        if not self.steps:
            return {}
        keys = self.steps[0].timing_ms.keys()
        return {k: float(np.median([s.timing_ms[k] for s in self.steps])) for k in keys}


class StatusLine:
    """One line per step: rewritten in place on a terminal, appended otherwise."""

    def __init__(self, out: TextIO | None = None) -> None:
        self.out = out or sys.stdout
        self.tty = self.out.isatty()

    def show(self, text: str) -> None:
        if self.tty:
            self.out.write("\r\x1b[2K" + text)
        else:
            self.out.write(text + "\n")
        self.out.flush()

    def done(self) -> None:
        if self.tty:
            self.out.write("\n")
            self.out.flush()


def link_counters(link: DeviceLink) -> dict[str, float]:
    """Host-side and device-side link counters as numbers."""
    h, s = link.health, link.stats
    out = {
        "rtt_ms": h.last_rtt_ms,
        "retransmits": s.retransmits,
        "stale_replies": s.stale_replies,
        "bad_frames": s.bad_frames,
        "keepalives": h.keepalives,
        "reconnects": h.reconnects,
    }
    if h.device is not None:
        out.update(
            crc_errors=h.device.crc_errors,
            framing_errors=h.device.framing_errors,
            overruns=h.device.overruns,
            rejected=h.device.rejected,
        )
    return out


def health_text(link: DeviceLink, since: dict[str, float] | None = None) -> str:
    """`link ok` or `link noisy` (retransmits or damaged frames since `since`), then counters."""
    c = link_counters(link)
    word = "ok"
    if since is not None:
        lost = sum(c[k] - since.get(k, 0) for k in ("retransmits", "bad_frames"))
        word = "ok" if lost == 0 else "noisy"
    dev = ""
    if "crc_errors" in c:
        dev = f" dev crc {c['crc_errors']:.0f} framing {c['framing_errors']:.0f}"
    return (
        f"link {word} rtt {c['rtt_ms']:.1f} ms retx {c['retransmits']:.0f} "
        f"bad {c['bad_frames']:.0f}{dev}"
    )


class Loop:
    """Shared machinery of run and play: twin, optional plant link, recorder, pacing."""

    def __init__(
        self,
        link: DeviceLink,
        twin: Twin,
        period_s: float,
        speed: float = 1.0,
        recorder: RunRecorder | None = None,
        plant: PlantLink | None = None,
        status: StatusLine | None = None,
    ) -> None:
        if speed <= 0:
            raise SettingError(f"speed must be positive, got {speed}")
        self.link = link
        self.twin = twin
        self.period_s = period_s
        self.wall_period = period_s / speed
        self.recorder = recorder
        self.plant = plant
        self.status = status or StatusLine()
        self.result = RunResult()
        self.plant_start = None if plant is None else plant.state()["positions"]
        self.twin_frames = [twin.start[0]]  # one pose per step, for travel and heading
        self.plant_frames = [] if plant is None else [self.plant_start]
        self._counters = link_counters(link)
        self._warned_late = False
        self.t0 = time.monotonic()
        if recorder is not None:
            shown = link.on_note

            def note(msg: str) -> None:
                shown(msg)
                recorder.log_event(len(self.result.steps), time.monotonic() - self.t0, msg)

            link.on_note = note

    def command(self, mask: int) -> tuple[int, float]:
        """SET_VALVES and its ack; a device that latched a fault ends the run."""
        self.link.check()
        t = time.perf_counter()
        ack = self.link.set_valves(mask)
        ms = (time.perf_counter() - t) * 1000.0
        if ack.faults:
            raise DeviceFaulted(f"{self.link.url}: the device reports latched faults {ack.faults}")
        return ack.mask, ms

    def finish_step(
        self,
        k: int,
        n: int,
        commanded: int,
        acked: int,
        timing: dict[str, float],
        started: float,
        plant_state: dict | None,
    ) -> None:
        """Step the twin, log, show the status line, sleep to the next period. The recording
        shows twin and plant as they were when this step's mask was applied."""
        pose = self.twin.state()[0]
        if self.plant is not None and plant_state is None:
            plant_state = self.plant.state()
        t = time.perf_counter()
        self.twin.step(acked, self.period_s)
        timing["twin"] = (time.perf_counter() - t) * 1000.0
        self.twin_frames.append(self.twin.state()[0])
        if plant_state is not None:
            self.plant_frames.append(np.asarray(plant_state["positions"]))
        loop_ms = (time.perf_counter() - started) * 1000.0
        timing["loop"] = loop_ms
        self.result.steps.append(StepRecord(k, commanded, acked, loop_ms, dict(timing)))
        if loop_ms > 1000.0 * self.wall_period and not self._warned_late:
            self._warned_late = True
            self.link.note(
                f"note: a step took {loop_ms:.0f} ms, longer than the control period "
                f"({1000.0 * self.wall_period:.0f} ms at this speed): the loop runs late"
            )
        self.link.refresh_status()
        if self.recorder is not None:
            self.recorder.log_step(
                k,
                time.monotonic() - self.t0,
                pose,
                commanded,
                acked,
                timing,
                link_counters(self.link),
                None if plant_state is None else plant_state["positions"],
                None if plant_state is None else plant_state["mask"],
            )
        parts = " ".join(f"{key} {v:.2f}" for key, v in timing.items() if key != "loop")
        counters, self._counters = self._counters, link_counters(self.link)
        self.status.show(
            f"step {k + 1}/{n} mask 0x{acked:02x} loop {loop_ms:.1f} ms ({parts}) "
            f"{health_text(self.link, counters)}"
        )
        self.sleep_until(k + 1)

    def sleep_until(self, k: int) -> None:
        """Sleep to the start of step k, checking the link while waiting."""
        deadline = self.t0 + k * self.wall_period
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return
            time.sleep(min(left, 0.05))
            self.link.check()

    def end(self) -> RunResult:
        """Final device status and poses; the caller vents."""
        self.status.done()
        try:  # STATUS is the longest reply: on a noisy line it needs many tries
            self.result.final_status = self.link.request(P.Status(), P.StatusInfo, retries=100)
        except NoReplyError:
            self.result.final_status = None
        truss = self.twin.truss
        pose = self.twin.state()[0]
        plant = None if self.plant is None else self.plant.state()
        self.result.twin_motion = motion(truss, np.stack(self.twin_frames))
        if plant is not None:
            frames = np.stack([*self.plant_frames, plant["positions"]])
            self.result.plant_motion = motion(truss, frames)
        if self.recorder is not None:
            k, wall = len(self.result.steps), time.monotonic() - self.t0
            last = self.result.steps[-1].acked if self.result.steps else 0
            self.recorder.log_step(
                k,
                wall,
                pose,
                last,
                last,
                {},
                link_counters(self.link),
                None if plant is None else plant["positions"],
                None if plant is None else plant["mask"],
            )
            self.recorder.log_event(k, wall, "run ended; venting the valves")
        return self.result


def run_steps(policy: Any, steps: int | None, waypoints: np.ndarray | None = None) -> int:
    """Control steps of a run: `steps`, else for a goal run as many as its time limits allow
    (`GoalRun.max_steps`), else the policy's episode."""
    if steps is not None:
        return steps
    if waypoints is not None:
        return GoalRun(waypoints).max_steps(policy.control_period)
    return max(1, round(policy.episode_seconds / policy.control_period))


def run_policy(
    link: DeviceLink,
    policy: Any,
    steps: int | None = None,
    speed: float = 1.0,
    observer: str = "twin",
    plant: PlantLink | None = None,
    recorder: RunRecorder | None = None,
    status: StatusLine | None = None,
    on_step: Callable[[StepRecord], None] | None = None,
    waypoints: np.ndarray | None = None,
) -> RunResult:
    """Closed loop: observation -> policy -> SET_VALVES -> ack -> twin, every control period.

    A goal-conditioned policy (`policy.goal`) needs `waypoints` (N, 2), metres in the start
    frame, and a policy without a goal takes none. Before each step the observed body centre
    moves the run on through its waypoints (`host.goals_run.GoalRun`); the run ends when the
    last is reached or a leg's time runs out (before that step), or after `steps`
    (`run_steps`). `RunResult.goals` holds the account."""
    truss = policy.truss
    cmap = policy.channel_map
    if policy.goal and waypoints is None:
        raise SettingError(f"{policy.path}: the policy takes a goal; give it waypoints")
    if not policy.goal and waypoints is not None:
        raise SettingError(f"{policy.path}: the policy takes no goal, and no waypoints")
    route = None if waypoints is None else GoalRun(waypoints)
    twin = Twin(truss, cmap.channels, cmap.contraction)
    period = policy.control_period
    n_episode = max(1, round(policy.episode_seconds / period))
    n = run_steps(policy, steps, waypoints)
    if observer == "plant":
        if plant is None:
            raise SettingError("--observer plant needs the SIL emulator's --link socket")
        source: PlantObserver | None = PlantObserver(truss, plant)
    elif observer == "twin":
        source = None
    else:
        raise SettingError(f"observer must be 'twin' or 'plant', got {observer!r}")
    observed: Twin | PlantObserver = twin if source is None else source
    start = twin.start[0] if source is None else source.start
    loop = Loop(link, twin, period, speed, recorder, plant, status)

    def world(points: np.ndarray) -> np.ndarray:  # start frame -> world x, y
        return start_frame_to_world(truss, np.asarray(points)[None], start[None])[0]

    def log_goal(k: int) -> None:
        if recorder is not None and route is not None:
            current = route.current
            recorder.log_goal(
                k,
                time.monotonic() - loop.t0,
                None if current is None else world(current[None])[0],
                world(np.stack(route.path)),
            )

    if recorder is not None and route is not None:
        recorder.log_waypoints(world(route.waypoints), beside_plant=source is not None)
    for k in range(n):
        started = time.perf_counter()
        progress = min(1.0, k / n_episode)
        t = time.perf_counter()
        pos, vel = observed.state()
        plant_state = None if source is None else source.last
        goal = None
        if route is not None:
            route.update(k * period, travel(truss, pos[None], start[None])[0])
            if route.done:
                break
            goal = route.current
        obs = observe(truss, pos, vel, twin.mask, progress, start, goal)
        t_obs = (time.perf_counter() - t) * 1000.0
        t = time.perf_counter()
        mask = valves_to_mask(policy(obs))
        t_policy = (time.perf_counter() - t) * 1000.0
        acked, t_link = loop.command(mask)
        timing = {"observe": t_obs, "policy": t_policy, "link": t_link}
        log_goal(k)
        loop.finish_step(k, n, mask, acked, timing, started, plant_state)
        if on_step is not None:
            on_step(loop.result.steps[-1])
    if route is not None and not route.done:  # the steps ran out: the final pose counts
        pos, _ = observed.state()
        route.update(len(loop.result.steps) * period, travel(truss, pos[None], start[None])[0])
        route.stop()
    result = loop.end()
    log_goal(len(result.steps))
    result.goals = route
    return result


def play_sequence(
    link: DeviceLink,
    twin: Twin,
    pattern: np.ndarray,
    step_seconds: float,
    steps: int,
    speed: float = 1.0,
    plant: PlantLink | None = None,
    recorder: RunRecorder | None = None,
    status: StatusLine | None = None,
) -> RunResult:
    """Open loop: `steps` rows of `pattern` (S, C) looped, each held for `step_seconds`."""
    rows = np.asarray(pattern, dtype=bool)
    loop = Loop(link, twin, step_seconds, speed, recorder, plant, status)
    for k in range(steps):
        started = time.perf_counter()
        mask = valves_to_mask(rows[k % len(rows)])
        acked, t_link = loop.command(mask)
        loop.finish_step(k, steps, mask, acked, {"link": t_link}, started, None)
    return loop.end()
