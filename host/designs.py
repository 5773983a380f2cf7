"""Design files as the host needs them: channel maps, sequences and policies, through export's
loaders (which validate them against the truss)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from host.plant import default_channels
from sim.truss import Truss


def channel_array(obj: Any) -> np.ndarray:
    """A ChannelMap, a policy's channels or a plain list -> (E,) int64 array."""
    return np.asarray(getattr(obj, "channels", obj), dtype=np.int64)


def load_policy_file(path: str) -> Any:
    """An exported ONNX policy (export.policy.load_policy)."""
    from export.policy import load_policy

    return load_policy(path)


def plant_design(
    truss: Truss, channels_path: str | None, policy_path: str | None
) -> tuple[np.ndarray, np.ndarray | None]:
    """Channel map (E,) and contraction settings (E,) or None the emulator's plant is built
    with: channels.json, else the policy's, else `default_channels`."""
    if channels_path:
        from export.design_files import load_channels

        cmap = load_channels(channels_path, truss)
        return channel_array(cmap), cmap.contraction
    if policy_path:
        pol = load_policy_file(policy_path)
        if pol.truss.hash != truss.hash:
            raise ValueError(
                f"{policy_path}: the policy was made for truss {pol.truss.name!r} "
                f"(hash {pol.truss.hash}), not {truss.name!r} (hash {truss.hash})"
            )
        return channel_array(pol.channels), pol.channel_map.contraction
    return default_channels(truss), None


def find_truss(channels_path: str, truss_path: str | None = None) -> Truss:
    """The truss a design folder was made for: `truss_path`, else truss.json beside
    channels.json, else the example truss named in channels.json (examples/<name>.json),
    checked against the hash channels.json carries (the same search as truss-codesign)."""
    from sim.jsonio import FileFormatError, read_json
    from sim.truss import load_truss

    if truss_path:
        return load_truss(truss_path)
    doc = read_json(channels_path)
    name = str(doc.get("truss_name", "")) if isinstance(doc, dict) else ""
    here = Path(channels_path).parent
    root = Path(__file__).resolve().parents[1]
    for path in (here / "truss.json", Path("examples") / f"{name}.json",
                 root / "examples" / f"{name}.json"):  # fmt: skip
        if path.is_file():
            truss = load_truss(path)
            if truss.hash == doc.get("truss_hash"):
                return truss
    raise FileFormatError(
        f"{channels_path}: cannot find its truss (hash {doc.get('truss_hash')}); give --truss"
    )
