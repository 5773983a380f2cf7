"""What `truss-codesign check` checks beyond the file format: everything a later command
would refuse or trip over, each finding one line naming the part.

- Mirror symmetry (when the file names a plane): every joint has a mirror joint within the
  tolerance, every beam a mirror beam, and mirror beams are both passive or both active
  (`sim.mirror`, which the GA and the file loaders use).
- Layout: channel growing, the GA's own start (`codesign.gene.grow_channels`), finds a
  buildable channel map; it cannot when active beams in or across the mirror plane have no
  self-mirrored channel, or no channel grows to them.
- Legs: no `leg*` group at all is a warning (every joint may then touch the ground, so no
  design ever counts as fallen for putting its body down).
- Settle: the truss standing under gravity, every valve vented, for the seconds every
  rollout settles from (`sim.engine.settled_start`). Reported: the sag (the largest drop of a
  joint relative to the lowest joint, against the build geometry), the lowest non-leg joint
  and the joints on the ground. A collapse is an error: a non-leg joint on the ground (every
  design would start fallen), or a sag beyond `SAG_LIMIT_FRAC` of the truss's height.
- Rigidity: the rank of the rigidity matrix of the vented truss (every beam a bar at its
  build length; 3V - 6 for a rigid body). A lower rank is a mechanism, named by the joints
  that move in the motions the beams do not resist beyond the 6 rigid ones; a warning,
  since a mechanism that holds its shape under gravity can still walk (the settle test says
  whether it does).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from codesign.gene import GrowthError, grow_channels
from codesign.half_graph import half_graph
from codesign.tasks import CONTACT_M, non_leg_nodes
from sim.engine import settled_start
from sim.mirror import SymmetryError, beam_mirror, node_mirror
from sim.truss import Truss

SAG_LIMIT_FRAC = 0.10
"""Largest sag while settling, as a fraction of the truss's build height, that is not a
collapse. Stiff beams (1e4 N/m) hold a sound truss within millimetres: the table sags 1.0 %
of its 0.55 m, the quadruped example 0.4 % of its 0.28 m, the small truss 0.1 %; a truss
that folds under its own weight sags tens of percent. 10 % is ten times the table's sag."""
RANK_TOL = 1e-9  # singular values below this fraction of the largest are zero
SHOW = 8  # joints named in one line at most


@dataclass
class Settle:
    """The settle test's measures (metres; joints by index)."""

    height_m: float  # build height: highest joint above the lowest
    sag_m: float  # largest drop of a joint relative to the lowest joint
    sag_joint: int
    lowest_non_leg: tuple[int, float] | None  # (joint, height) or None without leg groups
    grounded: list[int]  # joints below CONTACT_M after settling
    grounded_non_leg: list[int]

    @property
    def sag_frac(self) -> float:
        return self.sag_m / self.height_m if self.height_m > 0 else 0.0

    def problem(self) -> str | None:
        """The collapse in one line, or None when the truss stands."""
        sag = (
            f"sag {self.sag_m:.3f} m at joint {self.sag_joint} = {100 * self.sag_frac:.1f} % "
            f"of the {self.height_m:.3f} m height (limit {100 * SAG_LIMIT_FRAC:g} %)"
        )
        down = (
            f"joints {joints(self.grounded_non_leg)}, in no leg group, rest on the ground "
            "after settling, so every design would start fallen"
        )
        if self.sag_frac > SAG_LIMIT_FRAC:
            return "the truss collapses under its own weight: " + (
                f"{sag}; {down}" if self.grounded_non_leg else sag
            )
        if self.grounded_non_leg:
            return f"{down} (upside down, or a leg missing from the leg groups?); {sag}"
        return None

    def summary(self) -> str:
        low = "none (no leg groups)"
        if self.lowest_non_leg is not None:
            low = f"{self.lowest_non_leg[0]} at {self.lowest_non_leg[1]:.3f} m"
        return (
            f"sag {self.sag_m:.4f} m ({100 * self.sag_frac:.1f} % of {self.height_m:.3f} m, "
            f"limit {100 * SAG_LIMIT_FRAC:g} %), lowest non-leg joint {low}, on the ground: "
            f"joints {joints(self.grounded) or 'none'}"
        )


@dataclass
class Rigidity:
    """Rank of the vented truss's rigidity matrix and the joints of its mechanism, if any."""

    rank: int
    rigid_rank: int  # 3V - 6
    moving: list[int] = field(default_factory=list)

    @property
    def dof(self) -> int:
        return self.rigid_rank - self.rank

    def summary(self) -> str:
        if self.dof <= 0:
            return f"rank {self.rank} = 3V - 6: rigid"
        return (
            f"rank {self.rank} of 3V - 6 = {self.rigid_rank}: a mechanism with {self.dof} "
            f"degree{'s' * (self.dof > 1)} of freedom moving joints {joints(self.moving)}"
        )


@dataclass
class Report:
    """Everything `check` found: errors and warnings as `part: message` lines, and measures."""

    errors: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    layout: str = ""
    settle: Settle | None = None
    rigidity: Rigidity | None = None


def joints(ids, n: int = SHOW) -> str:
    """Joint indices as text, the first n of them."""
    b = [int(x) for x in ids]
    return ", ".join(map(str, b[:n])) + (f" (and {len(b) - n} more)" if len(b) > n else "")


def layout_problems(truss: Truss) -> list[str]:
    """What stops the GA from starting on this truss, each as `part: message`: a mirror that
    does not hold (joints, beams, passive/active), or no buildable channel layout."""
    if truss.symmetry is not None:
        try:
            node_mirror(truss)
            beam_mirror(truss)
        except SymmetryError as e:
            return [f"symmetry: {e}"]
    try:
        grow_channels(half_graph(truss), np.random.default_rng(0))
    except GrowthError as e:
        return [f"channels: {e}"]
    return []


def settle_test(truss: Truss) -> Settle:
    """The truss settled under gravity, vented (the start of every rollout), against its
    build geometry."""
    build = truss.nodes
    pose = settled_start(truss)
    rel_b = build[:, 2] - build[:, 2].min()
    rel_s = pose[:, 2] - pose[:, 2].min()
    drop = rel_b - rel_s
    k = int(np.argmax(drop))
    nonleg = non_leg_nodes(truss)
    lowest = None
    if len(nonleg):
        j = int(nonleg[np.argmin(pose[nonleg, 2])])
        lowest = (j, float(pose[j, 2]))
    grounded = np.flatnonzero(pose[:, 2] < CONTACT_M)
    return Settle(
        height_m=float(rel_b.max()),
        sag_m=float(max(drop[k], 0.0)),
        sag_joint=k,
        lowest_non_leg=lowest,
        grounded=grounded.tolist(),
        grounded_non_leg=np.intersect1d(grounded, nonleg).tolist(),
    )


def rigidity(truss: Truss) -> Rigidity:
    """Rank of the rigidity matrix R (E x 3V; row e holds p_i - p_j at joint i's columns and
    p_j - p_i at joint j's) at the build geometry, and the joints of its mechanism: those
    outside the largest rigid cluster, a set of joints whose every pairwise distance each
    motion of the null space keeps (found greedily, the joints keeping most distances first)."""
    p = np.asarray(truss.nodes, dtype=np.float64)
    V, E = truss.n_nodes, truss.n_beams
    i, j = truss.beams[:, 0], truss.beams[:, 1]
    R = np.zeros((E, V, 3))
    R[np.arange(E), i] = p[i] - p[j]
    R[np.arange(E), j] = p[j] - p[i]
    _, s, vt = np.linalg.svd(R.reshape(E, 3 * V))
    rank = int((s > RANK_TOL * s.max()).sum())
    if rank >= 3 * V - 6:
        return Rigidity(rank, 3 * V - 6)
    u = vt[rank:].reshape(-1, V, 3)  # an orthonormal basis of the infinitesimal motions
    d = p[:, None] - p[None]  # (V, V, 3)
    rate = np.einsum("abx,kabx->kab", d, u[:, :, None] - u[:, None])  # distance changes
    change = np.sqrt((rate**2).sum(axis=0))
    kept = change <= 1e-6 * change.max()
    cluster: list[int] = []
    for k in np.argsort(-kept.sum(axis=1), kind="stable").tolist():
        if all(kept[k, m] for m in cluster):
            cluster.append(k)
    moving = sorted(set(range(V)) - set(cluster))
    return Rigidity(rank, 3 * V - 6, moving)


def check_truss(truss: Truss) -> Report:
    """Every check of the module docstring on a truss that loaded (the format is valid)."""
    rep = Report()
    rep.errors += layout_problems(truss)
    if not rep.errors:
        hg = half_graph(truss)
        rep.layout = (
            f"{hg.n_orbits} gene slots ({int(hg.self_orbit.sum())} self-mirrored "
            "beams); channel growing finds a buildable map"
        )
    if not len(truss.leg_nodes):
        rep.warnings.append(
            "groups: no leg group (a group named leg*): every joint may touch the ground, so a "
            "design that puts its body down never counts as fallen"
        )
    rep.settle = settle_test(truss)
    collapse = rep.settle.problem()
    if collapse:
        rep.errors.append(f"settle: {collapse}")
    rep.rigidity = rigidity(truss)
    if rep.rigidity.dof > 0:
        rep.warnings.append(f"rigidity: {rep.rigidity.summary()}")
    return rep
