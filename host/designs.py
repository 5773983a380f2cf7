"""Design files as the host needs them: channel maps, sequences and policies, through export's
loaders (which validate them against the truss)."""

from __future__ import annotations

from typing import Any

import numpy as np

from host.plant import default_channels
from sim.errors import TrussError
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
            raise PlantMismatchError(
                f"{policy_path}: the policy was made for truss {pol.truss.name!r} "
                f"(hash {pol.truss.hash}), not {truss.name!r} (hash {truss.hash})"
            )
        return channel_array(pol.channels), pol.channel_map.contraction
    return default_channels(truss), None


class PlantMismatchError(TrussError, ValueError):
    """The emulator's plant is another truss, channel map or speed than the run needs, or a
    policy was made for another truss than the plant's."""


def check_plant(
    info: dict | None, truss: Truss, channels_hash: str, source: str, port: str
) -> None:
    """Refuse to drive an emulator whose plant (`info`, its side channel's `info` reply; None
    for a real board) is another truss or channel map than `source` (the policy or the
    design files) was made for: the run would mean nothing, and say nothing about it."""
    if info is None:
        return
    if info.get("truss_hash") != truss.hash:
        raise PlantMismatchError(
            f"{source} is for truss {truss.name!r} (hash {truss.hash}), but the emulator on "
            f"{port} simulates truss {info.get('truss_name')!r} (hash {info.get('truss_hash')}); "
            "start `truss-host sil` with this design's truss and channels"
        )
    if info.get("channels_hash") != channels_hash:
        raise PlantMismatchError(
            f"{source} drives channel map {channels_hash}, but the emulator on {port} is built "
            f"with channel map {info.get('channels_hash')}; start `truss-host sil` with "
            "--policy or --channels of this design"
        )
