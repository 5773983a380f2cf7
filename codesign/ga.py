"""The co-design GA: NSGA-II survival, mutation-only offspring, exploration loops and the elite
pool (Appendices A and D), with a JSON checkpoint after every generation.

One generation, with N = `population` and K = N // 2 survivors:

- At the start of an exploration loop (every `loop_generations` generations) the previous
  loop's front (rank 0 of its survivors) joins the elite pool, cut back to N by NSGA-II
  survival when it overflows. Then, if the pool is full (N members) its elites become the
  population and the pool is emptied (the paper's "duplicate the elites and clear the pool");
  otherwise N fresh random genes are grown and evaluated. Loop 0 always starts random.
- Every other generation, N - K children are mutated copies of binary-tournament winners
  among the survivors (rank, then crowding); some first take a few tasks' sequences from a
  second winner (`gene.crossover`), our addition: sequences are per task, so this mixes
  what two designs learned for different tasks. Survivors and children together are cut back to
  K by NSGA-II survival. Survivors are never re-evaluated: rollouts are deterministic.
- An archive keeps the non-dominated designs of everything evaluated (cut by crowding to
  `archive_size`), since a new loop replaces the population. The final front is the archive.

Specialists (`specialist_generations` S > 0, our addition): before the multi-task loops, the
GA spends S generations on each task alone, one task after the other, the same
mutation-only scheme with survival by that one objective (duplicates dropped), starting from
N random genes. Only that task is simulated; the others' objectives stay unknown (NaN) until
the phase ends; the phase's genes hold that task's sequence only, so every sequence mutation
changes what is simulated. Each task's best `n_keep // K` designs then seed the first multi-task loop,
random sequences for their other tasks, with random genes filling the population to N. Why: with four
objectives nearly every design is non-dominated, so NSGA-II's pressure on any one objective
is weak, and a channel layout that can do a rare motion (lowering the table level by a fifth)
was never found in 60 generations, while 20 generations on that task alone found one.
A posture task's first specialist generation (`posture_screen` L > 0) starts with held valve
states: random layouts are tried with every one of the 2^C states held throughout, one layout
after the other, until one reaches the task's floor, L layouts are tried or the next would
take the screen past `screen_rollouts` (the search's budget sets it); the rest of the N
random genes follow. A layout that can hold a posture usually can at only one or two of its
states, so random sequences seldom show it (docs/experiments.md).
Specialist stages (`stages`, our addition): instead of apart, the specialists evolve in
stages that build on each other. The posture tasks (`Task.pose`) come first, then the
others, the last named first (`stage_order`; on the table: lower, tilt, turn_left, forward).
The first stage starts from N random genes (for a posture, the held-state screen above
first); each later stage from the previous stage's survivors and their children. Survival
(duplicates dropped) and the tournaments rank a design first by how many of the earlier
stages' task floors it reaches, then by its objective on the stage's own task; only the
stages' tasks so far are simulated (the others stay NaN), and a child mutates the channels or
the sequence of one of those tasks. The last stage's survivors, every task then simulated,
seed the first multi-task loop, random genes filling the population to N. A layout keeps the
abilities it was selected for while it learns the next; the two schemes find layouts that
do every task on different seeds (docs/experiments.md).
`random_search=True` replaces every generation's offspring by fresh random genes (N per
generation), for baselines: same bookkeeping, no evolution.

Seeds: the GA's own Generator (saved in the checkpoint) draws genes, tournaments and
mutations; evaluation seeds are `SeedSequence(seed, spawn_key=(1, generation))`, extended per
fixed-size chunk by the Evaluator (`evaluate.chunk_seeds`), so a resumed run continues exactly
as an uninterrupted one would, on any executor.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from codesign import nsga2
from codesign.gene import Gene, GeneSpec, crossover, hold_postures, mutate, random_gene
from codesign.half_graph import half_graph
from codesign.tasks import TASKS
from sim.errors import SettingError
from sim.jsonio import FileFormatError
from sim.truss import Truss

CHECKPOINT_FORMAT = "truss-evolve-checkpoint/2"


@dataclass(frozen=True)
class GAConfig:
    """Sizes and schedule of the GA."""

    population: int = 64
    generations: int = 60
    loop_generations: int = 20
    archive_size: int = 64
    random_search: bool = False
    specialist_generations: int = 0  # single-task generations per task first (see module doc)
    reuse: bool = True  # reuse simulated (channels, task, sequence) objectives, see `GA`
    posture_screen: int = 16  # layouts tried with every held state first (`_held_start`)
    screen_rollouts: int | None = None  # most rollouts one task's screen spends (None: no cap)
    stages: bool = False  # specialists in stages that build on each other (module doc)


@dataclass
class Pool:
    """Genes with their objectives (N, K), maximised."""

    genes: list[Gene] = field(default_factory=list)
    F: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))

    def __len__(self) -> int:
        return len(self.genes)

    def take(self, idx: np.ndarray) -> Pool:
        return Pool([self.genes[i] for i in idx], self.F[idx])

    def __add__(self, other: Pool) -> Pool:
        if not len(self):
            return Pool(list(other.genes), other.F.copy())
        if not len(other):
            return Pool(list(self.genes), self.F.copy())
        return Pool(self.genes + other.genes, np.concatenate([self.F, other.F]))

    def to_json(self) -> dict:
        return {"genes": [g.to_json() for g in self.genes], "F": self.F.tolist()}

    @staticmethod
    def from_json(d: dict, k: int) -> Pool:
        F = np.array(d["F"], dtype=np.float64).reshape(-1, k)
        return Pool([Gene.from_json(g) for g in d["genes"]], F)


def front_of(pool: Pool, cap: int, rng: np.random.Generator) -> Pool:
    """Non-dominated members of a pool (duplicates dropped), cut to `cap` by crowding."""
    if not len(pool):
        return pool
    keys: dict[bytes, int] = {}
    for i, g in enumerate(pool.genes):
        keys.setdefault(g.key(), i)
    pool = pool.take(np.array(sorted(keys.values())))
    pool = pool.take(nsga2.fast_non_dominated_sort(-pool.F)[0])
    if len(pool) > cap:
        pool = pool.take(np.sort(nsga2.select(-pool.F, cap, rng)))
    return pool


def summary(F: np.ndarray, tasks: tuple[str, ...]) -> dict[str, dict[str, float]]:
    """Best and median of every objective known for the whole pool."""
    return {
        t: {"best": float(F[:, k].max()), "median": float(np.median(F[:, k]))}
        for k, t in enumerate(tasks)
        if not np.isnan(F[:, k]).any()
    }


Evaluate = Callable[..., np.ndarray]  # (genes, seed[, tasks]) -> objectives (N, K)


class GA:
    """State and steps of one co-design run; `step()` runs one generation.

    Reuse (`GAConfig.reuse`): given the channels (and contraction settings), task k's
    objective depends on sequence k alone and nominal rollouts are deterministic, so the GA
    remembers every simulated (channels, contraction, task, sequence) objective and simulates
    only the tasks of a gene it has not seen. A child whose mutation changed one task's
    sequence costs one task's rollout, not four. `evaluations` still counts designs (genes
    whose every objective is known), `rollouts` the task rollouts actually simulated. The
    memory is not checkpointed: a resumed run rebuilds it from its survivors, elites and
    archive, and re-simulating a forgotten pair gives the same objective, so a resumed run
    has the same designs and objectives as an uninterrupted one (it may simulate more).
    Turn it off when evaluations are noisy (physics variation).
    """

    def __init__(
        self, truss: Truss, spec: GeneSpec, cfg: GAConfig, seed: int, evaluate: Evaluate
    ) -> None:
        self.truss, self.spec, self.cfg, self.seed = truss, spec, cfg, int(seed)
        self.evaluate = evaluate
        self.hg = half_graph(truss)
        self.rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(0,)))
        k = len(spec.tasks)
        self.survivors = Pool(F=np.zeros((0, k)))
        self.elites = Pool(F=np.zeros((0, k)))
        self.archive = Pool(F=np.zeros((0, k)))
        self.generation = 0  # generations completed
        self.evaluations = 0  # designs with every objective known
        self.rollouts = 0  # task rollouts simulated (one design on one task)
        self.best_ever = np.full(k, -np.inf)
        self.memo: dict[bytes, float] = {}
        # Specialist phase: the task now evolving alone (K when done), its generations so far,
        # and the phase's generations in all.
        self.spec_task = 0 if self.specialists_on else k
        known = [TASKS.get(t) for t in spec.tasks]  # an evaluator may score tasks of its own
        self.pose = [i for i, t in enumerate(known) if t is not None and t.pose]
        self.stage_order = self.pose + [i for i in reversed(range(k)) if i not in self.pose]
        self.floors = np.array([-np.inf if t is None else t.floor_for(truss) for t in known])
        self.spec_gen = 0
        self.spec_used = 0

    def task_key(self, gene: Gene, k: int) -> bytes:
        """Memory key of task k's rollout; a one-task gene (specialist phase) holds only
        task k's sequence."""
        c = b"" if gene.contraction is None else gene.contraction.astype(np.int8).tobytes()
        seq = np.packbits(self._sequence(gene, k)).tobytes()
        return bytes([k]) + gene.half.astype(np.int8).tobytes() + c + seq

    def remember(self, pool: Pool) -> None:
        """Add a pool's known objectives to the reuse memory."""
        if self.cfg.reuse:
            for g, f in zip(pool.genes, pool.F, strict=True):
                for k in range(len(self.spec.tasks)):
                    if not np.isnan(f[k]):
                        self.memo[self.task_key(g, k)] = float(f[k])

    @property
    def n_keep(self) -> int:
        return max(1, self.cfg.population // 2)

    @property
    def specialists_on(self) -> bool:
        """Whether the run has a specialist phase (not for one task, nor random search)."""
        return (
            not self.cfg.random_search
            and len(self.spec.tasks) >= 2
            and self.cfg.specialist_generations > 0
        )

    @property
    def in_specialists(self) -> bool:
        return self.spec_task < len(self.spec.tasks)

    @property
    def total_generations(self) -> int:
        """Specialist generations plus the multi-task `generations`."""
        return self.specialist_total + self.cfg.generations

    @property
    def specialist_total(self) -> int:
        """Generations of the specialist phase (0 without it)."""
        return self.cfg.specialist_generations * len(self.spec.tasks) if self.specialists_on else 0

    def _evaluate(self, genes: list[Gene], columns: list[int] | None = None) -> Pool:
        """Objectives of `genes`: remembered ones reused, the rest simulated in one batch per
        task (a batch's cost grows with its size, so small batches would waste the reuse).
        With `columns` (the specialist phase), only those tasks, the others NaN; such genes
        still count as evaluated designs, as a random baseline's do. A one-task gene (the
        specialists evolved apart) holds only its task's sequence."""
        seed = np.random.SeedSequence(self.seed, spawn_key=(1, self.generation))
        tasks = self.spec.tasks
        K = len(tasks)
        if not self.cfg.reuse and columns is None:
            F = np.asarray(self.evaluate(genes, seed), dtype=np.float64)
            self.rollouts += len(genes) * K
        else:
            cols = list(range(K)) if columns is None else list(columns)
            F = np.full((len(genes), K), np.nan)
            keys = [{k: self.task_key(g, k) for k in cols} for g in genes]
            if self.cfg.reuse:
                for i, ks in enumerate(keys):
                    for k in cols:
                        F[i, k] = self.memo.get(ks[k], np.nan)
            asks, where = [], []  # one batch per task: every gene that task has not seen
            for k in cols:
                rows = np.flatnonzero(np.isnan(F[:, k]))
                if not len(rows):
                    continue
                sub = [
                    Gene(genes[i].half, self._sequence(genes[i], k)[None], genes[i].contraction)
                    for i in rows
                ]
                ss = np.random.SeedSequence(self.seed, spawn_key=(1, self.generation, k + 1))
                asks.append((sub, ss, (tasks[k],)))
                where.append((rows, k))
            for (rows, k), got in zip(where, self._ask(asks), strict=True):
                F[rows, k] = np.asarray(got)[:, 0]
                self.rollouts += len(rows)
            if self.cfg.reuse:
                for i, ks in enumerate(keys):
                    for k in cols:
                        self.memo[ks[k]] = float(F[i, k])
        self.evaluations += len(genes)
        known = ~np.isnan(F).all(axis=0)
        if len(genes):
            self.best_ever[known] = np.maximum(self.best_ever[known], F[:, known].max(axis=0))
        return Pool(genes, F)

    @staticmethod
    def _sequence(gene: Gene, k: int) -> np.ndarray:
        """Task k's sequence of a gene, or the only one of a one-task gene."""
        return gene.sequences[k if len(gene.sequences) > 1 else 0]

    def _ask(self, requests: list) -> list[np.ndarray]:
        """Several (genes, seed, tasks) evaluations at once when the evaluator takes them
        together (`Evaluator.many`), else one after the other."""
        many = getattr(self.evaluate, "many", None)
        if many is not None:
            return many(requests)
        return [self.evaluate(*r) for r in requests]

    def _task_spec(self, only: int | None) -> GeneSpec:
        """The gene spec, or that of one-task genes for task `only`."""
        return self.spec if only is None else replace(self.spec, tasks=(self.spec.tasks[only],))

    def random_genes(self, n: int, only: int | None = None) -> list[Gene]:
        """n random buildable genes; the GA (not random search) starts some posture
        sequences held (`gene.hold_postures`)."""
        spec = self._task_spec(only)
        genes = [random_gene(self.hg, spec, self.rng) for _ in range(n)]
        if not self.cfg.random_search:
            genes = [hold_postures(g, spec, self.rng) for g in genes]
        return genes

    def _offspring(self, n: int, only: int | None = None) -> list[Gene]:
        spec = self._task_spec(only)
        if only is None:
            rank, crowd = nsga2.rank_and_crowding(-self.survivors.F)
        else:  # one objective: rank by it, ties broken at random by the tournament
            rank = _ranks_desc(self.survivors.F[:, only : only + 1])[:, 0]
            crowd = np.zeros(len(rank))
        parents = nsga2.binary_tournament(rank, crowd, n, self.rng)
        partners = nsga2.binary_tournament(rank, crowd, n, self.rng)
        out = []
        for i, j in zip(parents.tolist(), partners.tolist(), strict=True):
            g = self.survivors.genes[i]
            if i != j and self.rng.random() < spec.p_crossover:
                g = crossover(g, self.survivors.genes[j], self.rng)
            out.append(mutate(self.hg, g, spec, self.rng))
        return out

    def _survive(self, pool: Pool, n: int) -> Pool:
        if len(pool) <= n:
            return pool
        return pool.take(np.sort(nsga2.select(-pool.F, n, self.rng)))

    @staticmethod
    def _survive_on(pool: Pool, n: int, k: int) -> Pool:
        """The n best distinct genes of a pool on objective k (earlier ones first on ties)."""
        return _best_distinct(pool, n, pool.F[:, k])

    def _specialist_step(self) -> Pool:
        """One generation of the specialist phase (module docstring); returns its pool."""
        if self.cfg.stages:
            return self._stage_step()
        N, S, K = self.cfg.population, self.cfg.specialist_generations, len(self.spec.tasks)
        k, g = self.spec_task, self.spec_gen
        if g == 0:
            new = self._held_start(self.random_genes(N, only=k), k)
            pool = new
        else:
            new = self._evaluate(self._offspring(N - self.n_keep, only=k), [k])
            pool = self.survivors + new
        self.survivors = self._survive_on(pool, self.n_keep, k)
        self.spec_gen += 1
        self.spec_used += 1
        if self.spec_gen >= S:
            # this task's best join the seeds of the first multi-task loop
            best = self._survive_on(self.survivors, max(1, self.n_keep // K), k)
            self.elites = self.elites + best
            self.spec_task, self.spec_gen = k + 1, 0
        return pool

    def stage_tasks(self) -> list[int]:
        """The tasks of the specialist stages so far, the current stage's last."""
        return self.stage_order[: self.spec_task + 1]

    def _stage_key(self, F: np.ndarray, ks: list[int]) -> np.ndarray:
        """Order of designs (higher first) in the stage of tasks `ks`: how many of the earlier
        stages' floors they reach, then their objective on the stage's task (unknown = worst;
        objectives lie within +-1e6)."""
        earlier = ks[:-1]
        n = (F[:, earlier] >= self.floors[earlier]).sum(axis=1)
        return n * 1e7 + np.clip(np.nan_to_num(F[:, ks[-1]], nan=-1e9), -1e6, 1e6)

    def _stage_survive(self, pool: Pool, ks: list[int]) -> Pool:
        """The n_keep first distinct genes of a pool by `_stage_key` (earlier ones on ties)."""
        return _best_distinct(pool, self.n_keep, self._stage_key(pool.F, ks))

    def _stage_offspring(self, n: int, ks: list[int]) -> list[Gene]:
        """n children of tournament winners by `_stage_key`, each mutating the channels or the
        sequence of one of the tasks `ks`."""
        key = self._stage_key(self.survivors.F, ks)
        rank = np.argsort(np.argsort(-key, kind="stable"), kind="stable")
        parents = nsga2.binary_tournament(rank, np.zeros(len(rank)), n, self.rng)
        spec = replace(self.spec, tasks=tuple(self.spec.tasks[k] for k in ks))
        out = []
        for i in parents.tolist():
            g = self.survivors.genes[i]
            m = mutate(self.hg, Gene(g.half, g.sequences[ks], g.contraction), spec, self.rng)
            child = Gene(m.half, g.sequences.copy(), m.contraction)
            child.sequences[ks] = m.sequences
            out.append(child)
        return out

    def _stage_step(self) -> Pool:
        """One generation of the specialist stages (module docstring); returns its pool."""
        N, S, K = self.cfg.population, self.cfg.specialist_generations, len(self.spec.tasks)
        ks = self.stage_tasks()
        if self.spec_task == 0 and self.spec_gen == 0:
            pool = self._first_stage(ks[0])
        else:
            children = self._stage_offspring(N - self.n_keep, ks)
            pool = self._evaluate(self.survivors.genes, ks) + self._evaluate(children, ks)
        self.survivors = self._stage_survive(pool, ks)
        self.spec_gen += 1
        self.spec_used += 1
        if self.spec_gen >= S:
            self.spec_task, self.spec_gen = self.spec_task + 1, 0
            if self.spec_task >= K:  # the last stage's survivors seed the first loop
                self.elites = self._evaluate(self.survivors.genes)
        return pool

    def _first_stage(self, k: int) -> Pool:
        """The first generation of the first stage (task k): N random whole genes, screened
        by `_held_start`."""
        genes = [
            hold_postures(random_gene(self.hg, self.spec, self.rng), self.spec, self.rng)
            for _ in range(self.cfg.population)
        ]
        return self._held_start(genes, k)

    def _held_start(self, genes: list[Gene], k: int) -> Pool:
        """The first generation of task k's specialists (one-task genes when evolved apart,
        whole genes in stages). For a posture task, layouts are tried with every held valve
        state as task k's sequence, one layout after the other, until one reaches the task's
        floor, `posture_screen` layouts are tried or the next would take the screen past
        `screen_rollouts`; the rest keep their random sequences."""
        from codesign.refine import constant_patterns

        if k not in self.pose or self.cfg.posture_screen <= 0:
            return self._evaluate(genes, [k])
        held = constant_patterns(*genes[0].sequences.shape[1:])
        cap, start = self.cfg.screen_rollouts, self.rollouts
        pool, n = Pool(F=np.zeros((0, len(self.spec.tasks)))), 0
        for g in genes[: self.cfg.posture_screen]:
            if cap is not None and self.rollouts - start + len(held) > cap:
                break
            tried = self._evaluate([_with_sequence(g, k, h) for h in held], [k])
            pool, n = pool + tried, n + 1
            if tried.F[:, k].max() >= self.floors[k]:
                break
        rest = genes[n:]  # empty when every layout of a small population was tried
        return pool + self._evaluate(rest, [k]) if rest else pool

    def _specialist_seeds(self) -> list[Gene]:
        """The specialists in the elite pool as whole genes: each keeps the channels and the
        sequence of the task it was evolved for and gets random sequences for the others.
        Empties the elite pool."""
        seeds = []
        if self.cfg.stages:  # the last stage's survivors, every task simulated
            seeds = list(self.elites.genes)
            self.elites = Pool(F=np.zeros((0, len(self.spec.tasks))))
            return seeds
        for g, f in zip(self.elites.genes, self.elites.F, strict=True):
            (k,) = np.flatnonzero(~np.isnan(f))
            full = hold_postures(random_gene(self.hg, self.spec, self.rng), self.spec, self.rng)
            full.sequences[k] = g.sequences[0]
            seeds.append(Gene(g.half.copy(), full.sequences, g.contraction))
        self.elites = Pool(F=np.zeros((0, len(self.spec.tasks))))
        return seeds

    def _seeded_start(self) -> Pool:
        """The first multi-task loop after the specialist phase: the specialists, their
        other tasks now simulated, and random genes up to the population size."""
        seeds = self._specialist_seeds()
        fill = max(0, self.cfg.population - len(seeds))
        return self._evaluate(seeds + self.random_genes(fill))

    def end_specialists_early(self) -> int:
        """Close a specialist phase that a safety stop cut short, so the run has designs to
        write: the best of the task in progress join the specialists found so far, all are
        simulated on every task, and they form the front. Returns how many were simulated
        (0 when no specialist generation has finished). The checkpoint is not updated: a
        resume continues the phase where it was cut."""
        if not self.in_specialists:
            return 0
        if self.cfg.stages:  # the current stage's survivors
            if not len(self.survivors):
                return 0
            new = self._evaluate(self.survivors.genes)
            self.archive = front_of(self.archive + new, self.cfg.archive_size, self.rng)
            return len(new)
        if self.spec_gen > 0:
            k, K = self.spec_task, len(self.spec.tasks)
            self.elites = self.elites + self._survive_on(
                self.survivors, max(1, self.n_keep // K), k
            )
        seeds = self._specialist_seeds()
        if not seeds:
            return 0
        new = self._evaluate(seeds)
        self.archive = front_of(self.archive + new, self.cfg.archive_size, self.rng)
        return len(seeds)

    def _start_loop(self) -> Pool | None:
        """Begin an exploration loop: returns the freshly evaluated pool, or None when the
        population was taken from the full elite pool (nothing new to evaluate yet)."""
        N = self.cfg.population
        if self.generation > 0:
            front = front_of(self.survivors, N, self.rng)
            self.elites = self._survive(self.elites + front, N)
        if len(self.elites) >= N:
            self.survivors = self._survive(self.elites, self.n_keep)
            self.elites = Pool(F=np.zeros((0, len(self.spec.tasks))))
            return None
        return self._evaluate(self.random_genes(N))

    def step(self) -> dict:
        """Run one generation; returns its history record."""
        N, g = self.cfg.population, self.generation
        phase = "multi-task"
        if self.in_specialists:
            k = self.stage_order[self.spec_task] if self.cfg.stages else self.spec_task
            phase = f"specialist:{self.spec.tasks[k]}"
            pool = self._specialist_step()
        else:
            if self.cfg.random_search:
                new = self._evaluate(self.random_genes(N))
                pool = self.survivors + new
            else:
                g -= self.spec_used
                new = None
                if g == 0 and self.spec_used:
                    new = self._seeded_start()
                elif g % self.cfg.loop_generations == 0:
                    new = self._start_loop()
                if new is None:
                    new = self._evaluate(self._offspring(N - self.n_keep))
                    pool = self.survivors + new
                else:
                    pool = new
            self.survivors = self._survive(pool, self.n_keep)
            self.archive = front_of(self.archive + new, self.cfg.archive_size, self.rng)
        self.generation += 1
        best = {
            t: (None if np.isinf(v) else v)
            for t, v in zip(self.spec.tasks, self.best_ever.tolist(), strict=True)
        }
        return {
            "generation": self.generation,
            "phase": phase,
            "evaluations": self.evaluations,
            "rollouts": self.rollouts,
            "elite_pool": len(self.elites),
            "front": len(self.archive),
            "objectives": summary(pool.F, self.spec.tasks),
            "best_ever": best,
        }

    # ------------------------------------------------------------- checkpoint
    def state(self) -> dict:
        """Everything needed to continue the run, JSON-able."""
        return {
            "format": CHECKPOINT_FORMAT,
            "truss_hash": self.truss.hash,
            "seed": self.seed,
            "spec": {**asdict(self.spec), "tasks": list(self.spec.tasks)},
            "config": asdict(self.cfg),
            "generation": self.generation,
            "evaluations": self.evaluations,
            "rollouts": self.rollouts,
            "best_ever": self.best_ever.tolist(),
            "specialists": {
                "task": self.spec_task,
                "generation": self.spec_gen,
                "used": self.spec_used,
            },
            "rng": self.rng.bit_generator.state,
            "survivors": self.survivors.to_json(),
            "elites": self.elites.to_json(),
            "archive": self.archive.to_json(),
            "memo": {k.hex(): v for k, v in self.memo.items()},
        }

    def load_state(self, d: dict) -> None:
        """Restore a checkpoint made by `state()` of a run with the same truss and settings."""
        if d.get("format") != CHECKPOINT_FORMAT:
            raise FileFormatError(
                f"checkpoint: format {d.get('format')!r}, expected {CHECKPOINT_FORMAT!r}"
            )
        if d["truss_hash"] != self.truss.hash:
            raise FileFormatError("checkpoint: made for another truss")
        mine = {**asdict(self.spec), "tasks": list(self.spec.tasks)}
        if d["spec"] != mine or d["seed"] != self.seed:
            raise FileFormatError(
                "checkpoint: made with other tasks, sequence length or seed "
                f"({d['spec']}, seed {d['seed']}); rerun without --resume or match them"
            )
        saved = {**asdict(GAConfig()), **d["config"]}  # settings added since: their defaults
        cfg = {k: v for k, v in saved.items() if k != "generations"}
        now = {k: v for k, v in asdict(self.cfg).items() if k != "generations"}
        if cfg != now:
            raise FileFormatError(f"checkpoint: made with other GA settings {cfg}")
        k = len(self.spec.tasks)
        self.generation = int(d["generation"])
        self.evaluations = int(d["evaluations"])
        self.best_ever = np.array(d["best_ever"], dtype=np.float64)
        self.rng.bit_generator.state = d["rng"]
        self.survivors = Pool.from_json(d["survivors"], k)
        self.elites = Pool.from_json(d["elites"], k)
        self.archive = Pool.from_json(d["archive"], k)
        self.rollouts = int(d["rollouts"])
        sp = d["specialists"]
        self.spec_task, self.spec_gen, self.spec_used = sp["task"], sp["generation"], sp["used"]
        self.memo = {bytes.fromhex(k): float(v) for k, v in d.get("memo", {}).items()}
        for pool in (self.survivors, self.elites, self.archive):
            self.remember(pool)


# ------------------------------------------------------------------- picking
def _best_distinct(pool: Pool, n: int, score: np.ndarray) -> Pool:
    """The n distinct genes of a pool (a repeat's first copy) with the highest `score` (one
    per gene), earlier ones first on ties, in pool order."""
    first: dict[bytes, int] = {}
    for i, g in enumerate(pool.genes):
        first.setdefault(g.key(), i)
    rows = np.array(sorted(first.values()), dtype=np.int64)
    order = rows[np.argsort(-score[rows], kind="stable")]
    return pool.take(np.sort(order[:n]))


def _with_sequence(gene: Gene, k: int, seq: np.ndarray) -> Gene:
    """The gene with task k's sequence (the only one of a one-task gene) replaced by seq."""
    if len(gene.sequences) == 1:
        return Gene(gene.half, seq[None], gene.contraction)
    out = gene.copy()
    out.sequences[k] = seq
    return out


def _ranks_desc(F: np.ndarray) -> np.ndarray:
    """Per objective, each row's rank (0 = best) among the rows, ties sharing the best rank."""
    out = np.zeros(F.shape, dtype=np.int64)
    for k in range(F.shape[1]):
        col = F[:, k]
        out[:, k] = (col[None, :] > col[:, None]).sum(axis=1)
    return out


def as_picked(
    F: np.ndarray, resolution: np.ndarray | None = None, enough: np.ndarray | None = None
) -> np.ndarray:
    """Objectives (N, K) as pick rules compare them: capped at `enough`, rounded to
    `resolution` (see `pick_order`)."""
    F = np.asarray(F, dtype=np.float64)
    if enough is not None:
        F = np.minimum(F, np.asarray(enough, dtype=np.float64))
    if resolution is not None:
        res = np.asarray(resolution, dtype=np.float64)
        unit = np.where(res > 0, res, 1.0)
        F = np.where(res > 0, np.round(F / unit) * unit, F)
    return F


def pick(
    F: np.ndarray,
    tasks: tuple[str, ...],
    rule: str = "worst-rank",
    resolution: np.ndarray | None = None,
    enough: np.ndarray | None = None,
    floor: np.ndarray | None = None,
    most_floors: bool = False,
) -> int:
    """Index of the design a rule chooses from a front of maximised objectives (N, K)."""
    return int(pick_order(F, tasks, rule, resolution, enough, floor, most_floors)[0])


def pick_order(
    F: np.ndarray,
    tasks: tuple[str, ...],
    rule: str = "worst-rank",
    resolution: np.ndarray | None = None,
    enough: np.ndarray | None = None,
    floor: np.ndarray | None = None,
    most_floors: bool = False,
) -> np.ndarray:
    """Front members from most to least preferred by a rule, on maximised objectives (N, K).

    - `worst-rank` (default): smallest worst-case rank across objectives; ties by rank sum;
    - `rank-sum`: smallest sum of per-objective ranks;
    - `best:TASK`: best on one task, ties by worst-case rank.

    Ranks are taken on objectives capped at `enough` (K,) (inf = no cap), so doing a task
    better than needed (a turn within 1 degree of its target rather than within 5) does not
    outrank a shortfall elsewhere, and rounded to `resolution` (K,) (0 = exact), so
    differences too small to matter (a tenth of a degree of tilt) do not outrank real ones.
    With `floor` (K,), members at or above every task's floor come first (each group in the
    rule's order): a design that does all tasks beats one that excels at three and fails one.
    With `most_floors` too, members come in groups by how many floors they reach, most first:
    one that does three tasks also beats one that does a single task however well it ranks.
    """
    F_raw = np.asarray(F, dtype=np.float64)
    reached = np.zeros(len(F_raw), dtype=np.int64)
    if floor is not None:
        reached = (F_raw >= floor).sum(axis=1)
        if not most_floors:
            reached = np.where(reached == F_raw.shape[1], 1, 0)
    F = as_picked(F_raw, resolution, enough)
    r = _ranks_desc(F)
    worst, total = r.max(axis=1), r.sum(axis=1)
    if rule == "worst-rank":
        order = np.lexsort((np.arange(len(F)), total, worst))
    elif rule == "rank-sum":
        order = np.lexsort((np.arange(len(F)), worst, total))
    elif rule.startswith("best:"):
        t = rule.split(":", 1)[1]
        if t not in tasks:
            raise SettingError(f"--pick {rule}: task {t!r} is not one of {', '.join(tasks)}")
        order = np.lexsort((np.arange(len(F)), worst, -F[:, tasks.index(t)]))
    else:
        raise SettingError(f"unknown pick rule {rule!r} (use worst-rank, rank-sum or best:TASK)")
    return order[np.argsort(-reached[order], kind="stable")]
