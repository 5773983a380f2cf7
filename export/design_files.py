"""Channel-map and sequence files: the contract between co-design, simulation and hardware.

`channels.json` (format `truss-channels/1`) says which air channel every beam is on, and
`sequences.json` (format `truss-sequences/1`) gives one open-loop valve pattern per task.
Both carry the hash of the truss they were made for; sequences also carry the hash of the
channel map. Loaders refuse a file for another truss, an unknown version, a channel out of
range, a channel whose beams are not one connected piece, a map that breaks the truss's
mirror symmetry and a wrong beam count, with a message naming the file and the part.

A design folder is self-contained: `truss.json` beside `channels.json` is the exact truss
its files were made for (`save_design_truss`), and `find_truss` is the one lookup every
command (`truss-codesign train/evaluate/export/build-sheet`, `truss-host sil/play`) uses
to find it; `load_design_channels` reads a folder's truss and channel map with it.
See docs/formats.md. Imports numpy and `sim` only.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sim.buildable import channel_problems
from sim.jsonio import FileFormatError, atomic_write_json, canonical_hash, check_format, read_json
from sim.truss import Truss, load_truss, save_truss

CHANNELS_FORMAT = "truss-channels/1"
SEQUENCES_FORMAT = "truss-sequences/1"
DESIGN_TRUSS = "truss.json"  # the truss of a design folder, beside its channels.json
EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def channels_hash(channels: np.ndarray, contraction: np.ndarray | None) -> str:
    """Hash of what a channel map defines physically: every beam's channel and contraction."""
    con = None if contraction is None else np.asarray(contraction).tolist()
    return canonical_hash({"channels": np.asarray(channels).tolist(), "contraction": con})


@dataclass(frozen=True, eq=False)
class ChannelMap:
    """Channel of every beam (E,) (-1 = passive) and optional contraction settings (E,)."""

    channels: np.ndarray
    contraction: np.ndarray | None
    truss_hash: str
    truss_name: str = ""

    @property
    def hash(self) -> str:
        """Hash of what the map defines physically (`channels_hash`)."""
        return channels_hash(self.channels, self.contraction)


@dataclass(frozen=True, eq=False)
class Sequence:
    """An open-loop valve pattern (n_steps, C) bool, looped for `seconds`, each row held for
    `step_seconds`."""

    pattern: np.ndarray
    seconds: float
    step_seconds: float

    def played_steps(self, period: float | None = None) -> int:
        """Control steps of `period` (default: a row's) in the sequence's seconds: what a
        player plays before it stops or holds its last row (a turn's seconds end at the row
        end the search scored, which need not end a loop)."""
        return max(1, round(self.seconds / (period or self.step_seconds)))

    def rows_played(self, n_steps: int, per_row: int = 1) -> np.ndarray:
        """The pattern row (n_steps,) a player plays at each control step, `per_row` steps to
        a row: the rows looped for the sequence's seconds, then the last one played held."""
        played = self.played_steps(self.step_seconds / per_row)
        return (np.minimum(np.arange(n_steps), played - 1) // per_row) % len(self.pattern)


def _fail(where: str, msg: str) -> None:
    raise FileFormatError(f"{where}: {msg}")


def _check_truss(d: dict, truss: Truss, where: str) -> None:
    h = d.get("truss_hash")
    if h != truss.hash:
        name = d.get("truss_name", "?")
        _fail(
            where,
            f"made for another truss ({name!r}, hash {h}); this truss "
            f"{truss.name!r} has hash {truss.hash}",
        )


def channel_map(
    truss: Truss, channels: np.ndarray, contraction: np.ndarray | None = None
) -> ChannelMap:
    """A validated ChannelMap for `truss` (raises FileFormatError when not buildable)."""
    d = _channels_doc(truss, np.asarray(channels), contraction)
    return channels_from_dict(d, truss, "channel map")


def _channels_doc(truss: Truss, channels: np.ndarray, contraction: np.ndarray | None) -> dict:
    return {
        "format": CHANNELS_FORMAT,
        "truss_hash": truss.hash,
        "truss_name": truss.name,
        "channels": [int(c) for c in channels],
        "contraction": None if contraction is None else [int(c) for c in contraction],
        "mirror": {
            "pairs": [list(p) for p in truss.mirror_pairs],
            "self_mirrored": list(truss.self_mirrored),
        },
    }


def channels_from_dict(d: object, truss: Truss, where: str = "channels") -> ChannelMap:
    """Validate a channel-map document against `truss`."""
    check_format(d, CHANNELS_FORMAT, where)
    assert isinstance(d, dict)
    _check_truss(d, truss, where)
    raw = d.get("channels")
    if not isinstance(raw, list):
        _fail(where, "channels: expected a list with one channel per beam")
    if len(raw) != truss.n_beams:
        _fail(where, f"channels: {len(raw)} entries, but the truss has {truss.n_beams} beams")
    for k, c in enumerate(raw):
        if isinstance(c, bool) or not isinstance(c, int):
            _fail(where, f"channels[{k}]: expected an integer channel, got {c!r}")
    ch = np.array(raw, dtype=np.int64)
    problems = channel_problems(truss, ch)
    if problems:
        _fail(where, f"not buildable: {problems[0]}")
    con = d.get("contraction")
    con_a = None
    if con is not None:
        if not isinstance(con, list) or len(con) != truss.n_beams:
            _fail(where, f"contraction: expected null or {truss.n_beams} settings, one per beam")
        lv = truss.actuator.contraction_levels
        for k, c in enumerate(con):
            if isinstance(c, bool) or not isinstance(c, int) or not 1 <= c <= lv:
                _fail(where, f"contraction[{k}]: expected a setting in 1..{lv}, got {c!r}")
        con_a = np.array(con, dtype=np.int64)
    mirror = d.get("mirror")
    if mirror is not None:
        if not isinstance(mirror, dict):
            _fail(where, "mirror: expected an object with 'pairs' and 'self_mirrored'")
        pairs = sorted(tuple(sorted(p)) for p in mirror.get("pairs", []))
        if pairs != sorted(tuple(sorted(p)) for p in truss.mirror_pairs) or sorted(
            mirror.get("self_mirrored", [])
        ) != sorted(truss.self_mirrored):
            _fail(where, "mirror: channel mirror map differs from the truss's")
    for a in (ch, con_a):
        if a is not None:
            a.setflags(write=False)
    return ChannelMap(ch, con_a, truss.hash, str(d.get("truss_name", "")))


def save_channels(path: str | os.PathLike, truss: Truss, cmap: ChannelMap) -> None:
    """Write `channels.json` atomically (refusing a map for another truss)."""
    if cmap.truss_hash != truss.hash:
        raise FileFormatError(f"{path}: the channel map was made for another truss")
    atomic_write_json(path, _channels_doc(truss, cmap.channels, cmap.contraction))


def load_channels(path: str | os.PathLike, truss: Truss) -> ChannelMap:
    """Read and validate `channels.json` for `truss`."""
    return channels_from_dict(read_json(path), truss, str(path))


def sequences_doc(truss: Truss, cmap: ChannelMap, sequences: dict[str, Sequence]) -> dict:
    """The JSON document of per-task sequences."""
    steps = {s.step_seconds for s in sequences.values()}
    if len(steps) > 1:
        raise ValueError("all sequences of one file share one step_seconds")
    return {
        "format": SEQUENCES_FORMAT,
        "truss_hash": truss.hash,
        "channels_hash": cmap.hash,
        "step_seconds": steps.pop() if steps else truss.step_seconds,
        "tasks": {
            name: {"pattern": s.pattern.astype(int).tolist(), "seconds": float(s.seconds)}
            for name, s in sequences.items()
        },
    }


def sequences_from_dict(
    d: object, truss: Truss, cmap: ChannelMap, where: str = "sequences"
) -> dict[str, Sequence]:
    """Validate a sequences document against `truss` and its channel map."""
    check_format(d, SEQUENCES_FORMAT, where)
    assert isinstance(d, dict)
    _check_truss(d, truss, where)
    if d.get("channels_hash") != cmap.hash:
        _fail(
            where,
            f"made for another channel map (channels_hash {d.get('channels_hash')}, "
            f"the given map has {cmap.hash})",
        )
    step = d.get("step_seconds")
    if isinstance(step, bool) or not isinstance(step, (int, float)) or not step > 0:
        _fail(where, f"step_seconds: expected a positive number, got {step!r}")
    tasks = d.get("tasks")
    if not isinstance(tasks, dict) or not tasks:
        _fail(where, "tasks: expected an object of task name -> {pattern, seconds}")
    out: dict[str, Sequence] = {}
    C = truss.n_channels
    for name, t in tasks.items():
        w = f"tasks.{name}"
        if not isinstance(t, dict):
            _fail(where, f"{w}: expected an object with 'pattern' and 'seconds'")
        pat = t.get("pattern")
        if not isinstance(pat, list) or not pat:
            _fail(where, f"{w}.pattern: expected a non-empty list of steps")
        for i, row in enumerate(pat):
            if not isinstance(row, list) or len(row) != C:
                _fail(where, f"{w}.pattern[{i}]: expected {C} valve bits (one per channel)")
            for j, b in enumerate(row):
                if b not in (0, 1) or isinstance(b, float):
                    _fail(where, f"{w}.pattern[{i}][{j}]: expected 0 or 1, got {b!r}")
        sec = t.get("seconds")
        if isinstance(sec, bool) or not isinstance(sec, (int, float)) or not sec > 0:
            _fail(where, f"{w}.seconds: expected a positive number, got {sec!r}")
        arr = np.array(pat, dtype=bool)
        arr.setflags(write=False)
        out[name] = Sequence(arr, float(sec), float(step))
    return out


def save_sequences(
    path: str | os.PathLike, truss: Truss, cmap: ChannelMap, sequences: dict[str, Sequence]
) -> None:
    """Write `sequences.json` atomically."""
    atomic_write_json(path, sequences_doc(truss, cmap, sequences), indent=None)


def load_sequences(
    path: str | os.PathLike, truss: Truss, channel_map: ChannelMap
) -> dict[str, Sequence]:
    """Read and validate `sequences.json` for `truss` and `channel_map`."""
    return sequences_from_dict(read_json(path), truss, channel_map, str(path))


def save_design_truss(folder: str | os.PathLike, truss: Truss) -> Path:
    """Write FOLDER/truss.json, the exact truss the folder's design files are made for
    (atomically), and read it back to check that it has the truss's hash. Returns its path."""
    path = Path(folder) / DESIGN_TRUSS
    save_truss(truss, path)
    again = load_truss(path)
    if again.hash != truss.hash:
        raise FileFormatError(f"{path}: reads back with hash {again.hash}, not {truss.hash}")
    return path


def find_truss(
    channels_path: str | os.PathLike, truss_path: str | os.PathLike | None = None
) -> Truss:
    """The truss a design folder's `channels.json` was made for: `truss_path` when given (an
    override; the loaders then refuse it if its hash differs), else truss.json beside
    channels.json, else the example named in channels.json (examples/<name>.json, from the
    working directory or this project's), each checked against the hash channels.json
    carries. The one lookup of every command that reads a design folder."""
    if truss_path:
        return load_truss(truss_path)
    doc = read_json(channels_path)
    if not isinstance(doc, dict):
        raise FileFormatError(f"{channels_path}: expected a JSON object")
    want = doc.get("truss_hash")
    beside = Path(channels_path).parent / DESIGN_TRUSS
    if beside.is_file():
        truss = load_truss(beside)
        if truss.hash != want:
            raise FileFormatError(
                f"{beside}: another truss (hash {truss.hash}) than {channels_path} was made "
                f"for (hash {want}); put that truss there, or pass --truss PATH"
            )
        return truss
    name = str(doc.get("truss_name", ""))
    for path in (Path("examples") / f"{name}.json", EXAMPLES / f"{name}.json"):
        if name and path.is_file():
            truss = load_truss(path)
            if truss.hash == want:
                return truss
    raise FileFormatError(
        f"{channels_path}: cannot find its truss (hash {want}): no {DESIGN_TRUSS} beside it "
        "(`truss-codesign evolve` writes one); put the truss there, or pass --truss PATH"
    )


def load_design_channels(
    folder: str | os.PathLike, truss_path: str | os.PathLike | None = None
) -> tuple[Truss, ChannelMap, dict]:
    """The truss of a design folder (`find_truss`), its validated DIR/channels.json and that
    file's JSON document."""
    path = Path(folder) / "channels.json"
    truss = find_truss(path, truss_path)
    return truss, load_channels(path, truss), read_json(path)
