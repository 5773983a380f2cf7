"""What the SIL emulator (`host.sil`) does wrong on purpose: bytes dropped, corrupted or
delayed on the wire, the device going silent or resetting. Standard library only, so that
`truss-host` reads its options' defaults here without loading the emulator.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Faults:
    """Fault injection. Rates are per byte and apply to both directions of the wire."""

    drop: float = 0.0  # a byte is lost
    corrupt: float = 0.0  # one random bit of a byte flips
    delay: float = 0.0  # the stream stalls for delay_ms before this byte
    delay_ms: float = 20.0
    silent_after_s: float | None = None  # from then on the device sends nothing ...
    silent_for_s: float | None = None  # ... for this long (None: for good)
    reset_after_s: float | None = None  # the device resets once, cause "external"
    seed: int = 0

    @property
    def on_wire(self) -> bool:
        """Whether any fault touches the byte stream (firmware mode then needs a proxy pty)."""
        return bool(self.drop or self.corrupt or self.delay or self.silent_after_s is not None)
