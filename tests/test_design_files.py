"""Channel-map and sequence files: round trips, and every refusal the loaders promise."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from codesign.gene import grow_channels
from codesign.half_graph import half_graph
from export.design_files import (
    CHANNELS_FORMAT,
    Sequence,
    channel_map,
    load_channels,
    load_sequences,
    save_channels,
    save_sequences,
)
from sim.jsonio import FileFormatError
from sim.truss import load_truss

TABLE = load_truss("examples/table.json")
SMALL = load_truss("examples/small.json")


def _cmap(truss=TABLE, seed: int = 0, contraction: bool = False):
    hg = half_graph(truss)
    ch = hg.expand(grow_channels(hg, np.random.default_rng(seed)))
    con = np.full(truss.n_beams, 2) if contraction else None
    return channel_map(truss, ch, con)


def _write(path: Path, doc: dict) -> Path:
    path.write_text(json.dumps(doc))
    return path


@pytest.mark.parametrize("contraction", [False, True])
def test_round_trip(tmp_path: Path, contraction: bool) -> None:
    cm = _cmap(contraction=contraction)
    save_channels(tmp_path / "channels.json", TABLE, cm)
    back = load_channels(tmp_path / "channels.json", TABLE)
    assert (back.channels == cm.channels).all() and back.hash == cm.hash
    seqs = {
        "forward": Sequence(np.eye(4, 6, dtype=bool), 24.0, 3.0),
        "tilt": Sequence(np.ones((2, 6), dtype=bool), 12.0, 3.0),
    }
    save_sequences(tmp_path / "sequences.json", TABLE, back, seqs)
    got = load_sequences(tmp_path / "sequences.json", TABLE, back)
    assert set(got) == {"forward", "tilt"}
    assert (got["forward"].pattern == seqs["forward"].pattern).all()
    assert got["tilt"].seconds == 12.0 and got["tilt"].step_seconds == 3.0


def _doc(tmp_path: Path) -> dict:
    save_channels(tmp_path / "c.json", TABLE, _cmap())
    return json.loads((tmp_path / "c.json").read_text())


def test_refuses_another_truss(tmp_path: Path) -> None:
    save_channels(tmp_path / "c.json", SMALL, _cmap(SMALL))
    with pytest.raises(FileFormatError, match="made for another truss"):
        load_channels(tmp_path / "c.json", TABLE)


def test_refuses_unknown_version(tmp_path: Path) -> None:
    d = _doc(tmp_path)
    d["format"] = "truss-channels/9"
    with pytest.raises(FileFormatError, match="unsupported version"):
        load_channels(_write(tmp_path / "v.json", d), TABLE)
    assert CHANNELS_FORMAT == "truss-channels/1"


def test_refuses_channel_out_of_range(tmp_path: Path) -> None:
    d = _doc(tmp_path)
    k = int(np.flatnonzero(~TABLE.passive)[0])
    d["channels"][k] = 6
    with pytest.raises(FileFormatError, match=f"beam {k}: channel 6 is out of range"):
        load_channels(_write(tmp_path / "r.json", d), TABLE)


def test_refuses_wrong_beam_count(tmp_path: Path) -> None:
    d = _doc(tmp_path)
    d["channels"] = d["channels"][:-1]
    with pytest.raises(FileFormatError, match="149 entries, but the truss has 150 beams"):
        load_channels(_write(tmp_path / "n.json", d), TABLE)


def test_refuses_disconnected_or_asymmetric_channel(tmp_path: Path) -> None:
    d = _doc(tmp_path)
    ch = np.array(d["channels"])
    # Move one beam and its mirror into another channel far away: breaks connectivity or
    # leaves the map unchanged; pick a beam whose move breaks something.
    hg = half_graph(TABLE)
    for o in range(hg.n_orbits):
        r = hg.reps[o]
        bad = ch.copy()
        bad[r] = TABLE.channel_mirror[ch[r]] if not hg.self_orbit[o] else ch[r]
        if (bad != ch).any():
            break
    d["channels"] = bad.tolist()
    with pytest.raises(FileFormatError, match="not buildable"):
        load_channels(_write(tmp_path / "a.json", d), TABLE)
    d["channels"] = np.where(TABLE.passive, -1, 5).tolist()
    d["channels"][int(np.flatnonzero(~TABLE.passive)[0])] = 4
    d["channels"][int(np.flatnonzero(~TABLE.passive)[-1])] = 4
    with pytest.raises(FileFormatError, match="not one connected piece|mirror beam"):
        load_channels(_write(tmp_path / "d.json", d), TABLE)


def test_sequences_refuse_another_channel_map_and_bad_bits(tmp_path: Path) -> None:
    a, b = _cmap(seed=1), _cmap(seed=2)
    seqs = {"lower": Sequence(np.zeros((3, 6), dtype=bool), 12.0, 3.0)}
    save_sequences(tmp_path / "s.json", TABLE, a, seqs)
    with pytest.raises(FileFormatError, match="another channel map"):
        load_sequences(tmp_path / "s.json", TABLE, b)
    d = json.loads((tmp_path / "s.json").read_text())
    d["tasks"]["lower"]["pattern"][1] = [0, 1, 2, 0, 0, 0]
    with pytest.raises(FileFormatError, match=r"pattern\[1\]\[2\]: expected 0 or 1"):
        load_sequences(_write(tmp_path / "b.json", d), TABLE, a)
    d["tasks"]["lower"]["pattern"][1] = [0, 1]
    with pytest.raises(FileFormatError, match="expected 6 valve bits"):
        load_sequences(_write(tmp_path / "c.json", d), TABLE, a)


def test_export_does_not_import_torch_or_codesign() -> None:
    import subprocess
    import sys

    code = (
        "import sys, export.design_files; "
        "bad = [m for m in sys.modules if m.split('.')[0] in ('torch', 'codesign')]; "
        "assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
