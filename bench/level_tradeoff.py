"""How level the table can walk: the default search with the walking tasks' level limit set
to L degrees instead of `tasks.WALK_LEVEL_LIMIT_DEG`.

    python -m bench.level_tradeoff L[:smooth] OUT [EVOLVE OPTIONS...]

Replaces the registered `forward` and `turn_left` by `forward_task(level_limit_deg=L)` and
`turn_task(level_limit_deg=L)` in this process (the evaluation workers fork from it and
inherit them), then runs `truss-codesign evolve examples/table.json --out OUT` with the given
options. The pick's replay in OUT/pareto.json then tells which goals it meets at that limit;
its largest tabletop tilt while walking is the point of the trade-off front.

With `:smooth`, the walking scores lose 0.05 m (forward; 1 degree for the turn) per degree of
tilt beyond L - 2 and 0.15 m (3 degrees) more per degree beyond L, with no cap below the
floor: a smooth landscape instead of the cliff at the limit, to see which the search climbs.
"""

from __future__ import annotations

import dataclasses
import sys

import numpy as np

from codesign.tasks import forward_task, register_task, turn_task


def _smooth(limit: float, per_deg: float):
    def cost(m):
        t = m["max_tilt_deg"]
        return per_deg * (np.maximum(t - (limit - 2), 0) + 3 * np.maximum(t - limit, 0))

    return cost


def use_level(spec: str) -> None:
    """Register `forward` and `turn_left` with the level limit `spec` ("L" or "L:smooth") in
    this process (workers forked from it inherit them)."""
    limit_s, _, variant = spec.partition(":")
    limit = float(limit_s)
    fwd, turn = forward_task(level_limit_deg=limit), turn_task(level_limit_deg=limit)
    if variant == "smooth":
        fc, tc = _smooth(limit, 0.05), _smooth(limit, 1.0)
        raw_f, raw_t = forward_task(level_limit_deg=1e9).score, turn_task(level_limit_deg=1e9).score
        fwd = dataclasses.replace(fwd, score=lambda m: raw_f(m) - fc(m))
        turn = dataclasses.replace(turn, score=lambda m: raw_t(m) - tc(m))
    register_task(fwd, replace=True)
    register_task(turn, replace=True)


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print(__doc__)
        return 2
    use_level(argv[0])
    from codesign.cli import cli

    cli.main(["evolve", "examples/table.json", "--out", argv[1], *argv[2:]], standalone_mode=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
