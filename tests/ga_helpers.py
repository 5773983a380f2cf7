"""The small truss and short tasks the GA, refinement and evolve tests run on."""

from __future__ import annotations

from codesign.ga import GA, GAConfig
from codesign.gene import GeneSpec
from codesign.rollouts import EvalConfig, Evaluator
from codesign.tasks import TASKS, get_task, register_task, tilt_task, turn_task
from sim.truss import load_truss

SMALL_PATH = "examples/small.json"
SMALL = load_truss(SMALL_PATH)
TASK_NAMES = ("_ga_forward", "_ga_turn", "_ga_tilt")


def register_short_tasks() -> None:
    """Short versions of the table tasks so a run takes seconds, registered like a user would."""
    fwd = get_task("forward")
    register_task(type(fwd)(**{**fwd.__dict__, "name": "_ga_forward", "seconds": 3.0}))
    register_task(turn_task(90.0, name="_ga_turn", seconds=3.0))
    register_task(tilt_task(20.0, name="_ga_tilt", seconds=3.0))


def unregister_short_tasks() -> None:
    for n in TASK_NAMES:
        TASKS.pop(n, None)


def small_ga(seed: int = 0, workers: int = 1, **cfg) -> tuple[GA, Evaluator]:
    """A GA on the small truss with the short tasks, and its evaluator (a context manager)."""
    spec = GeneSpec(tasks=TASK_NAMES, n_steps=2)
    ev = Evaluator(SMALL, EvalConfig(TASK_NAMES), workers=workers)
    conf = GAConfig(**{"population": 6, "generations": 4, "loop_generations": 2, **cfg})
    return GA(SMALL, spec, conf, seed, ev), ev


def run_generations(ga: GA, n: int) -> None:
    for _ in range(n):
        ga.step()
