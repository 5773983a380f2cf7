"""`truss-host`: run policies and sequences on the valve board or the SIL emulator.

Commands: `sil` (the emulator), `run` (closed loop with an ONNX policy), `play` (open-loop
sequence), `info`, `valves`, `monitor`. Errors print as one line `error: ...`, exit code 1
(`sim.cli_errors.run_cli`). Imports only sim, export's loaders, numpy, pyserial, onnxruntime,
rerun and click.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import TYPE_CHECKING

import click

from host import protocol as P
from host.faults import Faults
from host.link import RECONNECT_S
from sim.cli_errors import UserError, run_cli

if TYPE_CHECKING:
    import numpy as np

    from host.link import DeviceLink
    from host.run_recording import RunRecorder
    from host.twin import PlantLink
    from sim.truss import Truss


F = Faults()  # the emulator's fault defaults, defined once


def parse_mask(text: str) -> int:
    """`0x05`, `5` or `0b101` -> 5; refuses anything outside 0..0xFF."""
    try:
        mask = int(text, 0)
    except ValueError:
        raise UserError(f"valve mask {text!r} is not a number (try 0x05 or 0b101)") from None
    if not 0 <= mask <= 0xFF:
        raise UserError(f"valve mask {text} is outside 0..0xFF")
    return mask


@click.group()
def cli() -> None:
    """Drive a pneumatic truss: valve board, SIL emulator, policies and sequences."""


@cli.command()
@click.option(
    "--truss",
    "truss_path",
    type=click.Path(dir_okay=False),
    help="truss of the plant (default: the truss of --channels' design folder, else the policy's)",
)
@click.option(
    "--channels",
    "channels_path",
    type=click.Path(dir_okay=False),
    help="channels.json of the plant (default: the policy's, else round-robin)",
)
@click.option(
    "--policy",
    "policy_path",
    type=click.Path(dir_okay=False),
    help="take the plant's channel map from this policy",
)
@click.option("--speed", default=1.0, show_default=True, help="plant speed x real time")
@click.option("--link", "link_path", help="Unix socket reporting the plant's true state")
@click.option(
    "--firmware",
    envvar="TRUSS_SIL_FIRMWARE",
    help="run this firmware ELF in the simavr harness as the device [env TRUSS_SIL_FIRMWARE]",
)
@click.option("--harness", help="simavr harness binary (default build/firmware/truss-fw-sim)")
@click.option(
    "--board-channels", default=P.CHANNELS, show_default=True, help="channels HELLO reports"
)
@click.option("--drop", default=F.drop, help="rate of bytes lost (both directions)")
@click.option("--corrupt", default=F.corrupt, help="rate of bytes with one bit flipped")
@click.option("--delay", default=F.delay, help="rate of bytes that stall the stream")
@click.option("--delay-ms", default=F.delay_ms, show_default=True, help="length of one stall")
@click.option("--silent-after", type=float, help="stop sending after this many seconds")
@click.option("--silent-for", type=float, help="... for this long (default: for good)")
@click.option("--reset-after", type=float, help="reset the device once after this many seconds")
@click.option("--seed", default=F.seed, show_default=True, help="seed of the fault injection")
@click.option(
    "--friction-scale",
    default=1.0,
    show_default=True,
    help="plant friction x nominal (model mismatch against the twin)",
)
@click.option("--mass-scale", default=1.0, show_default=True, help="plant masses x nominal")
@click.option("--stiffness-scale", default=1.0, show_default=True, help="beam stiffness x nominal")
@click.option("--actuator-scale", default=1.0, show_default=True, help="actuator speed x nominal")
def sil(
    truss_path: str | None,
    channels_path: str | None,
    policy_path: str | None,
    speed: float,
    link_path: str | None,
    firmware: str | None,
    harness: str | None,
    board_channels: int,
    drop: float,
    corrupt: float,
    delay: float,
    delay_ms: float,
    silent_after: float | None,
    silent_for: float | None,
    reset_after: float | None,
    seed: int,
    friction_scale: float,
    mass_scale: float,
    stiffness_scale: float,
    actuator_scale: float,
) -> None:
    """SIL emulator: prints its pty path, then PINS/RESET/RXEND report lines."""
    from export.design_files import find_truss
    from host.designs import load_policy_file, plant_design
    from host.plant import Plant
    from host.sil import Emulator
    from sim.engine import Variation
    from sim.truss import load_truss

    for name, rate in (("drop", drop), ("corrupt", corrupt), ("delay", delay)):
        if not 0.0 <= rate <= 1.0:
            raise UserError(f"--{name} {rate} is not a rate in 0..1")
    if not 1 <= board_channels <= P.CHANNELS:
        raise UserError(f"--board-channels {board_channels} is outside 1..{P.CHANNELS}")
    scales = {
        "friction": friction_scale,
        "mass": mass_scale,
        "stiffness": stiffness_scale,
        "speed": actuator_scale,
    }
    for name, x in scales.items():
        if not x > 0:
            raise UserError(f"--{name}-scale {x}: give a positive multiplier")
    if truss_path:
        truss = load_truss(truss_path)
    elif channels_path:
        truss = find_truss(channels_path)
    elif policy_path:
        truss = load_policy_file(policy_path).truss
    else:
        raise UserError("give --truss, or --channels or --policy of a design (its truss is found)")
    channels, contraction = plant_design(truss, channels_path, policy_path)
    faults = Faults(drop, corrupt, delay, delay_ms, silent_after, silent_for, reset_after, seed)
    emu = Emulator(
        Plant(truss, channels, contraction, Variation(**scales)),
        speed=speed,
        faults=faults,
        link_path=link_path,
        board_channels=board_channels,
        firmware=firmware,
        harness=harness,
    )
    emu.run()
    click.echo(
        f"sil: plant ran {emu.plant.sim.time:.2f} s simulated at {emu.achieved_speed():.2f}x "
        f"real time; it could run {emu.realtime_factor():.1f}x",
        err=True,
    )


def port_option(f: Callable) -> Callable:
    """--port and --reconnect, shared by every command that talks to a device."""
    f = click.option(
        "--reconnect",
        default=RECONNECT_S,
        show_default=True,
        help="seconds to try reopening a port that disappeared",
    )(f)
    return click.option("--port", required=True, help="serial port, pty or socket://host:port")(f)


def control_options(f: Callable) -> Callable:
    """--clear and --deadman, for the commands that take control of the valves."""
    f = click.option(
        "--deadman",
        "deadman_ms",
        type=click.IntRange(P.DEADMAN_MIN_MS, P.DEADMAN_MAX_MS),
        help=f"deadman timeout in ms for this session (default: the device's, "
        f"{P.DEADMAN_DEFAULT_MS})",
    )(f)
    return click.option(
        "--clear", is_flag=True, help="clear a latched ESTOP or watchdog fault first"
    )(f)


def open_link(
    port: str,
    reconnect: float,
    channels: int = 0,
    control: bool | None = None,
    deadman_ms: int | None = None,
) -> DeviceLink:
    """A connected DeviceLink (HELLO checked) with its keep-alive running. `control` (not
    None) takes control of the device, clearing an earlier session's deadman fault (and
    ESTOP/watchdog faults when True), and sets the session's deadman timeout."""
    from host.link import DeviceLink

    sys.setswitchinterval(0.001)  # the keep-alive thread gets in while the twin computes
    link = DeviceLink(port, reconnect_s=reconnect)
    try:
        link.connect(channels=channels)
        if control is not None:
            link.take_control(clear=control)
            if deadman_ms is not None:
                link.set_deadman(deadman_ms)
    except BaseException:
        link.release_port()
        raise
    link.start_keepalive()
    return link


def describe(link: DeviceLink) -> str:
    """The device in a few words, from its HELLO."""
    h = link.info
    if h is None:
        return "no HELLO"
    return (
        f"board {h.board}, firmware {h.fw_major}.{h.fw_minor}, {h.channels} valves, "
        f"deadman {h.deadman_ms} ms"
    )


def loop_speed(speed: float | None, emulator: dict | None, port: str) -> float:
    """The emulator's speed (from its `info`), else --speed, else 1 (a real board). A --speed
    that differs from the emulator's is refused: the loop would hold every valve state for
    the wrong time and the run would mean nothing."""
    if speed is not None and not speed > 0:
        raise UserError(f"--speed {speed}: give a positive factor")
    if emulator is None:
        return speed or 1.0
    emulated = float(emulator["speed"])
    if speed is not None and abs(emulated - speed) > 1e-9 * emulated:
        raise UserError(
            f"--speed {speed:g}, but the emulator on {port} runs at {emulated:g}x "
            "real time; leave --speed out (the loop takes the emulator's)"
        )
    return emulated


def emulator_for(
    port: str, plant: PlantLink | None, truss: Truss, channels_hash: str, source: str
) -> dict | None:
    """The SIL emulator on `port` (None for a real board), refused when its plant is another
    truss or channel map than `source` was made for (`host.designs.check_plant`)."""
    from host.designs import check_plant
    from host.twin import emulator_info

    info = emulator_info(port, plant)
    check_plant(info, truss, channels_hash, source, port)
    return info


def recorder_for(
    truss: Truss, channels: np.ndarray, rrd: str | None, spawn: bool
) -> RunRecorder | None:
    """A RunRecorder when --rrd or --spawn was given."""
    if not (rrd or spawn):
        return None
    from host.run_recording import RunRecorder

    return RunRecorder(truss, channels, rrd, spawn)


@cli.command()
@port_option
@click.option("--policy", "policy_path", required=True, type=click.Path(dir_okay=False))
@click.option(
    "--steps",
    type=int,
    help="control steps (default: the policy's episode; a goal run's time limits)",
)
@click.option(
    "--goal",
    "goal_text",
    metavar="X,Y",
    help="the goal of a policy that takes one: metres in the start frame (x forward, y left)",
)
@click.option(
    "--goal-file",
    type=click.Path(dir_okay=False),
    help="waypoints file (truss-goals/1), the goals one after another, instead of --goal",
)
@click.option("--rrd", type=click.Path(dir_okay=False), help="write a rerun recording here")
@click.option("--spawn", is_flag=True, help="stream to a rerun viewer instead")
@click.option(
    "--observer",
    type=click.Choice(["twin", "plant"]),
    default="twin",
    show_default=True,
    help="observation source (plant: SIL emulator only)",
)
@click.option("--link", "link_path", help="the SIL emulator's plant socket (sil --link)")
@click.option(
    "--speed",
    type=float,
    help="control periods / this; must match the emulator's speed [the emulator's, else 1]",
)
@control_options
def run(
    port: str,
    reconnect: float,
    clear: bool,
    deadman_ms: int | None,
    policy_path: str,
    steps: int | None,
    goal_text: str | None,
    goal_file: str | None,
    rrd: str | None,
    spawn: bool,
    observer: str,
    link_path: str | None,
    speed: float | None,
) -> None:
    """Closed loop: run an ONNX policy on the device, observing through the digital twin."""
    from host.designs import load_policy_file
    from host.link import vent_on_exit
    from host.runner import run_policy, run_steps
    from host.twin import PlantLink

    if rrd and spawn:
        raise UserError("give --rrd or --spawn, not both")
    if observer == "plant" and not link_path:
        raise UserError("--observer plant needs --link PATH (the SIL emulator's --link)")
    if steps is not None and steps < 1:
        raise UserError(f"--steps {steps}: give at least 1")
    if goal_text is not None and goal_file is not None:
        raise UserError("give --goal or --goal-file, not both")
    policy = load_policy_file(policy_path)
    waypoints = goal_waypoints(policy.goal, policy_path, goal_text, goal_file)
    plant = PlantLink(link_path) if link_path else None
    emulator = emulator_for(
        port, plant, policy.truss, policy.channel_map.hash, f"the policy {policy_path}"
    )
    speed = loop_speed(speed, emulator, port)
    recorder = recorder_for(policy.truss, policy.channels, rrd, spawn)
    try:
        with vent_on_exit(open_link(port, reconnect, policy.n_channels, clear, deadman_ms)) as link:
            n = run_steps(policy, steps, waypoints)
            plan = f"{n} steps"
            if waypoints is not None:  # the last waypoint reached or a time limit ends it sooner
                w = len(waypoints)
                plan = f"{w} waypoint{'s' if w > 1 else ''}, at most {n} steps"
            click.echo(
                f"run: {policy.task} policy, {plan} of {policy.control_period:g} s at "
                f"{speed:g}x, observer {observer}, on {port} ({describe(link)})"
            )
            result = run_policy(
                link, policy, steps, speed, observer, plant, recorder, waypoints=waypoints
            )
        summarize(result)
    finally:
        if recorder is not None:
            recorder.close()
        if plant is not None:
            plant.close()


def goal_waypoints(
    takes_goal: bool, policy_path: str, goal_text: str | None, goal_file: str | None
) -> np.ndarray | None:
    """The run's waypoints (N, 2) from --goal or --goal-file (None without either), refused
    when the policy takes no goal, or takes one and neither is given."""
    from sim.goals import load_goal_file, parse_goal
    from sim.jsonio import FileFormatError

    given = goal_text is not None or goal_file is not None
    if takes_goal and not given:
        raise UserError(
            f"the policy {policy_path} takes a goal: give --goal X,Y (metres in the start "
            "frame) or --goal-file WAYPOINTS.json"
        )
    if given and not takes_goal:
        option = "--goal" if goal_text is not None else "--goal-file"
        raise UserError(
            f"the policy {policy_path} takes no goal (its observation has no goal field): "
            f"leave out {option}"
        )
    if goal_text is not None:
        return parse_goal(goal_text, "--goal")[None]
    if goal_file is None:
        return None
    try:
        return load_goal_file(goal_file)
    except FileFormatError as e:
        raise UserError(f"--goal-file {e}") from None


def summarize(result) -> None:
    """The run's closing lines: steps, loop timing medians, travel, a goal run's waypoints,
    device counters."""
    med = result.timing_medians()
    parts = ", ".join(f"{k} {v:.2f} ms" for k, v in med.items())
    click.echo(f"done: {len(result.steps)} steps; median {parts}")
    for who, m in (("twin", result.twin_motion), ("plant", result.plant_motion)):
        if m is not None:  # the body's travel and heading, as the tasks measure them
            click.echo(
                f"{who}: moved {m['forward_m']:+.4f} m forward, {m['left_m']:+.4f} m left, "
                f"turned {m['heading_deg']:+.1f} deg"
            )
    if result.goals is not None:
        for line in result.goals.report():
            click.echo(line)
    st = result.final_status
    if st is not None:
        click.echo(
            f"device: rx_frames {st.rx_frames} crc_errors {st.crc_errors} framing_errors "
            f"{st.framing_errors} overruns {st.overruns} rejected {st.rejected}; valves vented"
        )


def sibling(path: str, given: str | None, name: str, option: str) -> str:
    """An explicit path, else `name` next to `path`; an error saying which option to give."""
    from pathlib import Path

    if given:
        return given
    candidate = Path(path).with_name(name)
    if candidate.exists():
        return str(candidate)
    raise UserError(f"no {name} next to {path}; give {option}")


@cli.command()
@port_option
@click.option("--sequences", "seq_path", required=True, type=click.Path(dir_okay=False))
@click.option("--task", required=True, help="task name in the sequences file")
@click.option(
    "--loops",
    type=int,
    help="times through the pattern [the sequence's seconds: a turn stops where it was scored]",
)
@click.option(
    "--truss",
    "truss_path",
    type=click.Path(dir_okay=False),
    help="truss file (default: found from channels.json, as truss-codesign does)",
)
@click.option(
    "--channels",
    "channels_path",
    type=click.Path(dir_okay=False),
    help="channel map (default: channels.json next to the sequences)",
)
@click.option("--rrd", type=click.Path(dir_okay=False), help="write a rerun recording here")
@click.option("--spawn", is_flag=True, help="stream to a rerun viewer instead")
@click.option("--link", "link_path", help="the SIL emulator's plant socket (sil --link)")
@click.option(
    "--speed",
    type=float,
    help="control periods / this; must match the emulator's speed [the emulator's, else 1]",
)
@control_options
def play(
    port: str,
    reconnect: float,
    clear: bool,
    deadman_ms: int | None,
    seq_path: str,
    task: str,
    loops: int | None,
    truss_path: str | None,
    channels_path: str | None,
    rrd: str | None,
    spawn: bool,
    link_path: str | None,
    speed: float | None,
) -> None:
    """Open loop: play a task's valve sequence from sequences.json."""
    from export.design_files import find_truss, load_channels, load_sequences
    from host.link import vent_on_exit
    from host.runner import play_sequence
    from host.twin import PlantLink, Twin

    if rrd and spawn:
        raise UserError("give --rrd or --spawn, not both")
    channels_file = sibling(seq_path, channels_path, "channels.json", "--channels")
    truss = find_truss(channels_file, truss_path)
    cmap = load_channels(channels_file, truss)
    seqs = load_sequences(seq_path, truss, cmap)
    if task not in seqs:
        raise UserError(f"{seq_path}: no task {task!r} (it has {', '.join(sorted(seqs))})")
    seq = seqs[task]
    if loops is not None and loops < 1:
        raise UserError(f"--loops {loops}: give at least 1")
    steps = loops * len(seq.pattern) if loops is not None else seq.played_steps()
    plant = PlantLink(link_path) if link_path else None
    emulator = emulator_for(port, plant, truss, cmap.hash, f"the design {channels_file}")
    speed = loop_speed(speed, emulator, port)
    recorder = recorder_for(truss, cmap.channels, rrd, spawn)
    try:
        with vent_on_exit(open_link(port, reconnect, truss.n_channels, clear, deadman_ms)) as link:
            twin = Twin(truss, cmap.channels, cmap.contraction)
            click.echo(
                f"play: {task}, {steps} steps of {seq.step_seconds:g} s "
                f"({steps * seq.step_seconds:g} s) at {speed:g}x, on {port} ({describe(link)})"
            )
            result = play_sequence(
                link, twin, seq.pattern, seq.step_seconds, steps, speed, plant, recorder
            )
        summarize(result)
    finally:
        if recorder is not None:
            recorder.close()
        if plant is not None:
            plant.close()


@cli.command()
@port_option
def info(port: str, reconnect: float) -> None:
    """Print what the device's HELLO and STATUS say."""
    from host.link import vent_on_exit

    with vent_on_exit(open_link(port, reconnect)) as link:
        h = link.info
        st = link.status()
    assert h is not None
    faults = ", ".join(P.fault_names(st.faults)) or "none"
    click.echo(f"port: {port}")
    click.echo(f"protocol: {h.protocol}  firmware: {h.fw_major}.{h.fw_minor}  board: {h.board}")
    click.echo(f"channels: {h.channels}  deadman: {h.deadman_ms} ms")
    click.echo(f"reset cause: {h.reset_cause_name} (MCUSR 0x{h.mcusr:02x})")
    click.echo(f"definition hash: 0x{h.definition_hash:08x} (matches this host)")
    click.echo(f"valves: 0x{st.mask:02x}  faults: {faults}  uptime: {st.uptime_ms} ms")
    click.echo(
        f"counters: rx_frames {st.rx_frames} crc_errors {st.crc_errors} framing_errors "
        f"{st.framing_errors} overruns {st.overruns} rejected {st.rejected}"
    )


@cli.command()
@port_option
@click.argument("mask")
@click.option(
    "--for",
    "seconds",
    type=float,
    default=None,
    help="hold this long, then vent (default: until Ctrl-C)",
)
@control_options
def valves(
    port: str,
    reconnect: float,
    mask: str,
    seconds: float | None,
    clear: bool,
    deadman_ms: int | None,
) -> None:
    """Hold a valve mask (bench test); vents on exit."""
    import time

    from host.link import vent_on_exit

    m = parse_mask(mask)
    with vent_on_exit(open_link(port, reconnect, control=clear, deadman_ms=deadman_ms)) as link:
        ack = link.set_valves(m)
        click.echo(f"holding 0x{ack.mask:02x}" + (f" for {seconds:g} s" if seconds else ""))
        end = None if seconds is None else time.monotonic() + seconds
        while end is None or time.monotonic() < end:
            time.sleep(0.05)
            link.check()
            link.set_valves(m)
    click.echo("vented")


@cli.command()
@port_option
@click.option("--interval", default=0.5, show_default=True, help="seconds between lines")
@click.option("--count", type=int, help="stop after this many lines")
def monitor(port: str, reconnect: float, interval: float, count: int | None) -> None:
    """Stream STATUS: mask, faults, uptime and counters, one line each."""
    import time

    from host.link import vent_on_exit

    with vent_on_exit(open_link(port, reconnect)) as link:
        k = 0
        while count is None or k < count:
            st = link.status()
            faults = ",".join(P.fault_names(st.faults)) or "-"
            click.echo(
                f"uptime {st.uptime_ms / 1000:9.3f} s mask 0x{st.mask:02x} faults {faults} "
                f"rx {st.rx_frames} crc {st.crc_errors} framing {st.framing_errors} "
                f"overruns {st.overruns} rejected {st.rejected} rtt {link.health.last_rtt_ms:.1f} ms"
            )
            k += 1
            time.sleep(interval)
            link.check()


def main() -> None:
    """Entry point of `truss-host`: our errors as one line (`sim.cli_errors.run_cli`), SIGTERM and
    SIGHUP (`host.link.Terminated`, raised inside `vent_on_exit`) as `stopped by SIGTERM`."""
    from host.link import Terminated

    try:
        run_cli(cli, aborted="stopped by Ctrl-C")
    except Terminated as e:
        click.echo(f"stopped by {e}", err=True)
        sys.exit(143 if str(e) == "SIGTERM" else 129)


if __name__ == "__main__":
    main()
