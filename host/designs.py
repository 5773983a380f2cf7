"""Design files as the host needs them: channel maps, sequences and policies, through export's
loaders (which validate them against the truss)."""

from __future__ import annotations

from typing import Any

import numpy as np

from host.plant import default_channels
from sim.truss import Truss


def channel_array(obj: Any) -> np.ndarray:
    """A ChannelMap, a policy's channels or a plain list -> (E,) int64 array."""
    return np.asarray(getattr(obj, "channels", obj), dtype=np.int64)


def load_channel_map(path: str, truss: Truss) -> np.ndarray:
    """channels.json -> (E,) channel of every beam (-1 for passive beams)."""
    from export.design_files import load_channels

    return channel_array(load_channels(path, truss))


def load_policy_file(path: str) -> Any:
    """An exported ONNX policy (export.policy.load_policy)."""
    from export.policy import load_policy

    return load_policy(path)


def plant_channels(truss: Truss, channels_path: str | None, policy_path: str | None) -> np.ndarray:
    """The channel map the emulator's plant is built with: channels.json, else the policy's,
    else `default_channels`."""
    if channels_path:
        return load_channel_map(channels_path, truss)
    if policy_path:
        pol = load_policy_file(policy_path)
        if getattr(pol.truss, "hash", pol.truss) != truss.hash:
            raise ValueError(f"{policy_path}: the policy was made for another truss")
        return channel_array(pol.channels)
    return default_channels(truss)
