"""Batched mass-spring simulator: B designs of one truss advanced together, no Python loop over
designs, beams or nodes.

Model. Joints are point masses (`physics.node_masses`). Every beam is an axial spring with a
dashpot; an active beam's rest length moves toward its channel's commanded length (extended
when the channel is pressurised, contracted when vented) at the actuator speed, so it never
jumps. Gravity acts on every joint; a light linear drag stands for air and joint friction.
The ground is the plane z = 0: contact is a velocity-level constraint (a joint may not sink),
the normal impulse is whatever stops it, and Coulomb friction removes tangential velocity up to
mu times that impulse, so a joint sticks while the push is below mu N and slides at
(F - mu N) / m above it. Integration is symplectic Euler at a step below the stability bound
that `sim.physics.stable_time_step` computes.

Layout. State is stored node-major with designs last, positions and velocities `(V, 3, B)`,
so per-design parameters (friction, stiffness, speed, mass) broadcast along the last axis.
Public accessors return `(B, V, 3)` arrays.

Backends. `backend="compiled"` (the default; TRUSS_SIM_BACKEND=numpy in the environment
makes every simulator of a process and its children use the reference instead) runs `advance(n)` as one numba kernel
(`sim.kernel`), designs in parallel over numba's threads; `backend="numpy"` runs the numpy
step below, n times, and is the reference: the compiled kernel performs the same
floating-point operations in the same order, so both give bit-identical states in float64
and float32. Without numba the numpy step runs.
"""

from __future__ import annotations

import copy
import os
import threading
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from sim import compiled
from sim.errors import TrussError
from sim.physics import Physics, default_time_step, node_masses, stable_time_step
from sim.truss import Truss, truss_from_dict

_NO_FORCE = np.zeros((1, 1, 1))  # the kernel's external-force argument when there is none
BACKENDS = ("compiled", "numpy")
# A Simulator's arrays with the designs on the last axis (besides channels and valves).
_PER_DESIGN_ARRAYS = (
    "masses",
    "_k",
    "_step_len",
    "_mu",
    "_dtm",
    "_len_off",
    "_len_on",
    "x",
    "v",
    "_len_prev",
    "rest",
    "target",
    "z_min",
    "_dn",
    "_dvt",
)


class SimulationError(TrussError, ValueError):
    """Bad arguments to the simulator (shapes, channels, a time step beyond the stable bound)."""


def resolve_backend(backend: str | None) -> str:
    """The backend a Simulator uses: `backend`, or when None the environment's
    TRUSS_SIM_BACKEND, or "compiled". "compiled" falls back to "numpy" (with one line on
    stderr, once per process) when numba cannot be imported."""
    where = "backend"
    if backend is None:
        where, backend = "TRUSS_SIM_BACKEND", os.environ.get("TRUSS_SIM_BACKEND") or "compiled"
    if backend not in BACKENDS:
        raise SimulationError(f"{where}: expected one of {', '.join(BACKENDS)}, got {backend!r}")
    if backend == "compiled" and not compiled.available():
        return "numpy"
    return backend


@dataclass(frozen=True)
class Variation:
    """Per-design multipliers of the nominal physics, each scalar or shape (B,). 1 = nominal."""

    friction: np.ndarray | float = 1.0
    stiffness: np.ndarray | float = 1.0
    speed: np.ndarray | float = 1.0
    mass: np.ndarray | float = 1.0


def contracted_lengths(truss: Truss, contraction: np.ndarray | None) -> np.ndarray:
    """Vented length of every beam, (B, E) or (E,): the build length, or longer when a beam's
    contraction setting c (1..levels) stops it early: max(build, extended - c * per_level).
    Passive beams keep their build length whatever their setting."""
    build = truss.build_lengths
    if contraction is None:
        return build.copy()
    c = np.asarray(contraction)
    a = truss.actuator
    if c.shape[-1] != truss.n_beams:
        raise SimulationError(
            f"contraction: expected {truss.n_beams} settings per design, got {c.shape[-1]}"
        )
    if c.min() < 1 or c.max() > a.contraction_levels:
        raise SimulationError(f"contraction: settings must be in 1..{a.contraction_levels}")
    stop = a.extended_length_m - c * a.contraction_per_level_m
    return np.where(truss.passive, build, np.maximum(build, stop))


class Simulator:
    """B designs of one truss: channel maps, valve states and optional physics variations."""

    def __init__(
        self,
        truss: Truss,
        channels: np.ndarray,
        physics: Physics | None = None,
        contraction: np.ndarray | None = None,
        variation: Variation | None = None,
        dtype: type = np.float64,
        time_step: float | None = None,
        backend: str | None = None,
    ) -> None:
        self.backend = resolve_backend(backend)
        self.truss = truss
        self.physics = p = (physics or Physics()).with_overrides(truss.physics)
        self.dtype = np.dtype(dtype)
        ch = np.asarray(channels)
        if ch.ndim == 1:
            ch = ch[None]
        if ch.ndim != 2 or ch.shape[1] != truss.n_beams:
            raise SimulationError(
                f"channels: expected shape (B, {truss.n_beams}), got {np.shape(channels)}"
            )
        act = ~truss.passive
        bad = act & ((ch < 0) | (ch >= truss.n_channels))
        if bad.any():
            b, e = np.argwhere(bad)[0]
            raise SimulationError(
                f"channels[{b}][{e}]: channel {ch[b, e]} out of range 0..{truss.n_channels - 1}"
            )
        self.B = B = ch.shape[0]
        self.channels = np.where(act, ch, 0).astype(np.int64)
        var = variation or Variation()

        def per_design(x: np.ndarray | float, name: str) -> np.ndarray:
            a = np.asarray(x, dtype=np.float64)
            if a.ndim == 0:
                return np.full(B, float(a))
            if a.shape != (B,):
                raise SimulationError(
                    f"variation.{name}: expected a scalar or shape ({B},), got {a.shape}"
                )
            if (a <= 0).any():
                raise SimulationError(f"variation.{name}: multipliers must be positive")
            return a

        fr, ks, sp, ms = (
            per_design(getattr(var, n), n) for n in ("friction", "stiffness", "speed", "mass")
        )
        self._base_masses = node_masses(truss.n_nodes, truss.beams, p)
        self.stability_bound = self._stability_bound(ks, ms)
        dt = time_step or p.time_step_s or default_time_step(self.stability_bound)
        if dt > self.stability_bound:
            raise SimulationError(
                f"time step {dt:g} s exceeds the stability bound {self.stability_bound:g} s "
                "computed from stiffness and mass"
            )
        self.dt = float(dt)
        f = self.dtype.type
        cols = self._physics_columns(fr, ks, sp, ms)
        self.masses = cols["masses"]  # (V, B)
        self._k = cols["k"]  # (B,)
        self._step_len = cols["step_len"]  # (B,)
        self._mu = cols["mu"]  # (B,)
        self._dtm = cols["dtm"][:, None, :]  # (V, 1, B)
        self._c_dt = f(p.axial_damping_n_s_per_m / dt)
        self._damp = f(1.0 - p.drag_per_s * dt)
        self._gdt = f(p.gravity_m_per_s2 * dt)
        self._inv_dt = f(1.0 / dt)
        self._dt = f(dt)

        E, V = truss.n_beams, truss.n_nodes
        self._ends = np.concatenate([truss.beams[:, 0], truss.beams[:, 1]])  # (2E,)
        # Half-edges sorted by node: node forces are segment sums over this gather.
        he_node = np.concatenate([truss.beams[:, 0], truss.beams[:, 1]])
        # Half-edge h of beam e reads row e (+q d, the force on end i) or row E + e (-q d, on j).
        he_row = np.concatenate([np.arange(E), E + np.arange(E)])
        order = np.argsort(he_node, kind="stable")
        self._he_row = he_row[order]
        self._he_start = np.searchsorted(he_node[order], np.arange(V))
        self._he_bounds = np.append(self._he_start, 2 * E)  # node a: rows [a] .. [a + 1] - 1

        off = contracted_lengths(truss, contraction)
        off = np.broadcast_to(off, (B, E)).T  # (E, B)
        on = np.where(truss.passive[:, None], off, truss.actuator.extended_length_m)
        self._len_off = np.ascontiguousarray(off, dtype=self.dtype)
        self._len_on = np.ascontiguousarray(on, dtype=self.dtype)
        self._cols = np.arange(B)

        self.x = np.zeros((V, 3, B), dtype=self.dtype)
        self.v = np.zeros((V, 3, B), dtype=self.dtype)
        self._len_prev = np.zeros((E, B), dtype=self.dtype)
        self.track_contacts = True  # keep friction impulses for contact_forces (2 extra ops)
        self.rest = np.zeros((E, B), dtype=self.dtype)
        self.target = np.zeros((E, B), dtype=self.dtype)
        self.valves = np.zeros((B, truss.n_channels), dtype=bool)
        self.external_force = None  # (V, 3, B) newtons, or None
        self.z_min = np.zeros((V, B), dtype=self.dtype)
        self.time = 0.0
        self.steps = 0
        # The last step's normal impulse per unit mass and friction's change of tangential
        # velocity, which `contact_forces` reads. The numpy step's scratch buffers exist only
        # on that backend (dn and dvt are views into two of them there).
        if self.backend == "numpy":
            self._buf = {
                "ends": np.zeros((2 * E, 3, B), self.dtype),
                "diff": np.zeros((E, 3, B), self.dtype),
                "eb": np.zeros((4, E, B), self.dtype),
                "fv": np.zeros((2 * E, 3, B), self.dtype),
                "he": np.zeros((2 * E, 3, B), self.dtype),
                "force": np.zeros((V, 3, B), self.dtype),
                "vb": np.zeros((4, V, B), self.dtype),
                "vt": np.zeros((V, 2, B), self.dtype),
            }
            self._dn = self._buf["vb"][0]
            self._dvt = self._buf["vt"]
        else:
            self._dn = np.zeros((V, B), self.dtype)
            self._dvt = np.zeros((V, 2, B), self.dtype)
        degree = np.diff(self._he_bounds).max()
        if self.backend == "compiled" and degree > compiled.MAX_DEGREE:
            raise SimulationError(
                f"a joint holds {degree} beams; the compiled backend sums at most "
                f"{compiled.MAX_DEGREE} per joint in numpy's order: use backend='numpy'"
            )
        if self.backend == "compiled":
            self._topology_args = (
                # Unsigned indices: numba then reads them without a negative-index check.
                self._ends[:E].astype(np.uintp),
                self._ends[E:].astype(np.uintp),
                np.argsort(self._he_row).astype(np.uintp),  # each half-edge's place by node
                self._he_row.astype(np.int64),  # the row at each place
                self._he_bounds,
            )
            self._consts = np.array(
                [self._c_dt, self._damp, self._gdt, -self._inv_dt, self._dt]
                + [f(1e-30), f(1.0), f(0.0)],
                dtype=self.dtype,
            )
        self.reset()

    @property
    def _kernel_args(self) -> tuple:
        """The kernel's arguments after the state: topology, per-design parameters (views,
        so that `restart` writes through them) and the scalar constants."""
        per_design = (self._k, self._step_len, self._mu, self._dtm[:, 0, :])
        return (*self._topology_args, *per_design, self._consts)

    def _stability_bound(self, ks: np.ndarray, ms: np.ndarray) -> float:
        """The stable step bound for the stiffest and lightest of multipliers ks, ms (n,)."""
        p = self.physics
        worst = Physics(**{**p.__dict__, "stiffness_n_per_m": p.stiffness_n_per_m * ks.max()})
        return stable_time_step(
            self.truss.n_nodes, self.truss.beams, self._base_masses * ms.min(), worst
        )

    def _physics_columns(
        self, fr: np.ndarray, ks: np.ndarray, sp: np.ndarray, ms: np.ndarray
    ) -> dict[str, np.ndarray]:
        """Per-design parameters of designs with multipliers fr, ks, sp, ms (n,) each: joint
        masses (V, n) float64, and in the state's dtype stiffness, actuator step and friction
        (n,) and dt / mass (V, n). The constructor and `restart` both compute them here, so a
        restarted design gets exactly the numbers a new simulator would."""
        p, dt = self.physics, self.dt
        masses = self._base_masses[:, None] * ms[None, :]
        return {
            "masses": masses,
            "k": (p.stiffness_n_per_m * ks).astype(self.dtype),
            "step_len": (self.truss.actuator.speed_m_per_s * sp * dt).astype(self.dtype),
            "mu": (fr * p.friction).astype(self.dtype),
            "dtm": np.ascontiguousarray((dt / masses).astype(self.dtype)),
        }

    # ----------------------------------------------------------------- state
    def reset(self, positions: np.ndarray | None = None, rest: np.ndarray | None = None) -> None:
        """Put every design at `positions` (B, V, 3) or (V, 3) (default: build geometry) at rest,
        all valves vented and every beam at its vented length (or at `rest` (B, E))."""
        pos = self.truss.nodes if positions is None else np.asarray(positions, dtype=np.float64)
        pos = np.broadcast_to(pos, (self.B, self.truss.n_nodes, 3))
        self.x[:] = pos.transpose(1, 2, 0)
        self.v[:] = 0.0
        self.rest[:] = self._len_off if rest is None else np.asarray(rest).T
        self.valves[:] = False
        self.target[:] = self._len_off
        self.z_min[:] = self.x[:, 2]
        self._len_prev[:] = self.lengths().T
        self.time = 0.0
        self.steps = 0

    def restart(
        self, which: np.ndarray, positions: np.ndarray, variation: Variation | None = None
    ) -> None:
        """Start designs `which` (n,) indices over, the others carrying on untouched: at
        `positions` (n, V, 3), at rest, every valve vented and every beam at its vented length,
        with the physics multipliers of `variation` (scalars or (n,) each; None: nominal). A
        restarted design then moves exactly as it would in a new simulator of its own with
        that variation and this time step (tested), so episodes of different lengths can share
        one batch, each starting when the one before it in its slot ends. `time` and `steps`
        keep counting the simulator's steps, not the restarted designs'."""
        idx = np.asarray(which, dtype=np.int64).reshape(-1)
        n = len(idx)
        if n and (idx.min() < 0 or idx.max() >= self.B or len(np.unique(idx)) != n):
            raise SimulationError(f"restart: designs must be distinct indices in 0..{self.B - 1}")
        pos = np.asarray(positions, dtype=np.float64)
        if pos.shape != (n, self.truss.n_nodes, 3):
            raise SimulationError(
                f"restart: positions must be ({n}, {self.truss.n_nodes}, 3), got {pos.shape}"
            )
        if n == 0:
            return
        var = variation or Variation()
        mult = {}
        for name in ("friction", "stiffness", "speed", "mass"):
            a = np.broadcast_to(np.asarray(getattr(var, name), dtype=np.float64), (n,))
            if a.shape != (n,) or (a <= 0).any():
                raise SimulationError(
                    f"restart: variation.{name} must be positive, a scalar or ({n},)"
                )
            mult[name] = a
        bound = self._stability_bound(mult["stiffness"], mult["mass"])
        if self.dt > bound:
            raise SimulationError(
                f"restart: the time step {self.dt:g} s exceeds the stability bound {bound:g} s "
                "of the new designs' stiffness and mass"
            )
        cols = self._physics_columns(
            mult["friction"], mult["stiffness"], mult["speed"], mult["mass"]
        )
        self.masses[:, idx] = cols["masses"]
        self._k[idx] = cols["k"]
        self._step_len[idx] = cols["step_len"]
        self._mu[idx] = cols["mu"]
        self._dtm[:, 0, idx] = cols["dtm"]
        self.x[:, :, idx] = pos.transpose(1, 2, 0)
        self.v[:, :, idx] = 0.0
        self.rest[:, idx] = self._len_off[:, idx]
        self.target[:, idx] = self._len_off[:, idx]
        self.valves[idx] = False
        self.z_min[:, idx] = self.x[:, 2, idx]
        self._dn[:, idx] = 0.0
        self._dvt[:, :, idx] = 0.0
        d = self.x[self.truss.beams[:, 1]][..., idx] - self.x[self.truss.beams[:, 0]][..., idx]
        self._len_prev[:, idx] = np.sqrt((d * d).sum(axis=1))

    def take(self, which: np.ndarray) -> Simulator:
        """A simulator of designs `which` (n,) indices alone, in their current state: stepped
        on, each moves exactly as it would have here (designs never interact, and the time step
        stays this one's). A rollout drops designs whose outcome is settled this way."""
        idx = np.asarray(which, dtype=np.int64).reshape(-1)
        if len(idx) and (idx.min() < 0 or idx.max() >= self.B):
            raise SimulationError(f"take: designs must be indices in 0..{self.B - 1}")
        out = copy.copy(self)
        out.B = len(idx)
        out.channels, out.valves = self.channels[idx], self.valves[idx]
        out._cols = np.arange(out.B)
        for name in _PER_DESIGN_ARRAYS:
            setattr(out, name, np.ascontiguousarray(getattr(self, name)[..., idx]))
        ext = self.external_force
        if ext is not None and np.ndim(ext) and np.shape(ext)[-1] == self.B:
            out.external_force = np.ascontiguousarray(np.asarray(ext)[..., idx])
        if self.backend == "numpy":
            out._buf = {k: np.zeros((*b.shape[:-1], out.B), b.dtype) for k, b in self._buf.items()}
            out._buf["vb"][0] = out._dn
            out._buf["vt"][:] = out._dvt
            out._dn, out._dvt = out._buf["vb"][0], out._buf["vt"]
        return out

    def set_valves(self, valves: np.ndarray) -> None:
        """Command valve states (B, C) bool (or (C,) for all designs); beams then move toward
        their commanded lengths at the actuator speed."""
        v = np.asarray(valves, dtype=bool)
        v = np.broadcast_to(v, (self.B, self.truss.n_channels)) if v.ndim == 1 else v
        if v.shape != (self.B, self.truss.n_channels):
            raise SimulationError(
                f"valves: expected shape ({self.B}, {self.truss.n_channels}), got {v.shape}"
            )
        self.valves[:] = v
        bits = v[self._cols[None, :], self.channels.T]  # (E, B)
        np.copyto(self.target, np.where(bits, self._len_on, self._len_off))

    @property
    def positions(self) -> np.ndarray:
        """Joint positions (B, V, 3) in metres (a copy)."""
        return self.x.transpose(2, 0, 1).astype(np.float64)

    @property
    def velocities(self) -> np.ndarray:
        """Joint velocities (B, V, 3) in m/s (a copy)."""
        return self.v.transpose(2, 0, 1).astype(np.float64)

    @property
    def rest_lengths(self) -> np.ndarray:
        """Current rest length of every beam (B, E) in metres (a copy)."""
        return self.rest.T.astype(np.float64)

    def lengths(self) -> np.ndarray:
        """Current length of every beam (B, E) in metres."""
        x = self.x
        d = x[self.truss.beams[:, 1]] - x[self.truss.beams[:, 0]]
        return np.sqrt((d * d).sum(axis=1)).T.astype(np.float64)

    def contact_forces(self) -> np.ndarray:
        """Ground reaction on every joint during the last step (B, V, 3) in newtons: normal
        (z) and friction (x, y)."""
        out = np.zeros((self.truss.n_nodes, 3, self.B))
        out[:, 2] = self._dn * self.masses / self.dt
        out[:, :2] = self._dvt * (self.masses / self.dt)[:, None, :]
        return out.transpose(2, 0, 1)

    def energy(self) -> np.ndarray:
        """Mechanical energy per design (B,) in joules: kinetic + elastic + gravitational."""
        p = self.physics
        v = self.v.astype(np.float64)
        kinetic = 0.5 * (self.masses * (v * v).sum(axis=1)).sum(axis=0)
        stretch = self.lengths().T - self.rest.astype(np.float64)
        elastic = 0.5 * (self._k.astype(np.float64) * (stretch * stretch)).sum(axis=0)
        potential = (self.masses * p.gravity_m_per_s2 * self.x[:, 2]).sum(axis=0)
        return kinetic + elastic + potential

    # ------------------------------------------------------------- stepping
    def advance(self, n_steps: int) -> None:
        """Advance every design by n_steps time steps with the current valve states."""
        n = int(n_steps)
        if self.backend == "compiled":
            self._compiled_advance(n)
        else:
            for _ in range(n):
                self._step()
        self.steps += n
        self.time = self.steps * self.dt

    def run(self, seconds: float) -> None:
        """Advance by `seconds` (rounded to whole steps)."""
        self.advance(round(seconds / self.dt))

    def _compiled_advance(
        self, n: int, parallel: bool | None = None, block: int | None = None
    ) -> None:
        """All n steps in the compiled kernel: by default blocks of designs in parallel when
        numba has more than one thread, there is more than one design and this is the main thread
        (numba's default threading layer must not be entered by two threads at once; other
        threads, such as an emulator's, step their designs serially). `block` overrides the
        designs per block (1: one design at a time, as `bench.sim_bench` compares)."""
        if n <= 0:
            return
        if parallel is None:
            parallel = (
                self.B > 1
                and compiled.threads() > 1
                and threading.current_thread() is threading.main_thread()
            )
        # The push joins the force sum in float64, as numpy's `force += external_force` does
        # (exact for float32 pushes too: one float32 rounding of an exact float64 sum).
        ext = self.external_force
        if ext is not None:
            ext = np.ascontiguousarray(np.broadcast_to(ext, self.x.shape), dtype=np.float64)
        kern = compiled.kernels()
        # Blocks of designs step together (sim.kernel); in parallel, one block per thread
        # while that keeps blocks of at most BLOCK designs.
        if block is None:
            block = -(-self.B // compiled.threads()) if parallel else self.B
        (kern.advance_parallel if parallel else kern.advance_serial)(
            n,
            max(1, min(kern.BLOCK, block)),
            self.x,
            self.v,
            self.rest,
            self.target,
            self._len_prev,
            self.z_min,
            self._dn,
            self._dvt,
            _NO_FORCE if ext is None else ext,
            ext is not None,
            self.track_contacts,
            *self._kernel_args,
        )

    def _step(self) -> None:
        """One step of the numpy reference implementation."""
        b = self._buf
        x, v = self.x, self.v
        E = self.truss.n_beams
        # Beam vectors: one gather of both ends, one subtraction.
        np.take(x, self._ends, axis=0, out=b["ends"])
        d = b["diff"]
        np.subtract(b["ends"][E:], b["ends"][:E], out=d)
        length, ext, tmp, q = b["eb"]
        # |d| from explicit products: the same rounding for every design, whatever B is.
        np.multiply(d[:, 0], d[:, 0], out=length)
        np.multiply(d[:, 1], d[:, 1], out=tmp)
        length += tmp
        np.multiply(d[:, 2], d[:, 2], out=tmp)
        length += tmp
        np.sqrt(length, out=length)
        # Actuators move their rest length toward the target at a finite speed.
        np.subtract(self.target, self.rest, out=tmp)
        np.minimum(tmp, self._step_len, out=tmp)
        np.maximum(tmp, -self._step_len, out=tmp)
        self.rest += tmp
        # Axial force per unit length q = (k (L - r) + c dL/dt) / L. Under symplectic Euler
        # x_n - x_(n-1) = dt v_n exactly, so the length change over the last step is the rate.
        np.subtract(length, self.rest, out=ext)
        np.multiply(ext, self._k, out=ext)
        np.subtract(length, self._len_prev, out=tmp)
        tmp *= self._c_dt
        ext += tmp
        np.divide(ext, length, out=q)
        np.copyto(self._len_prev, length)
        np.multiply(d, q[:, None, :], out=b["fv"][:E])
        np.negative(b["fv"][:E], out=b["fv"][E:])
        # Node forces: signed segment sums over half-edges sorted by node.
        np.take(b["fv"], self._he_row, axis=0, out=b["he"])
        force = b["force"]
        np.add.reduceat(b["he"], self._he_start, axis=0, out=force)
        if self.external_force is not None:
            force += self.external_force
        v *= self._damp
        force *= self._dtm
        v += force
        v[:, 2] -= self._gdt
        # Ground: no joint may sink below z = 0 during this step; dn is the normal impulse / m.
        z, vz = x[:, 2], v[:, 2]
        dn, lim, speed, ratio = b["vb"]
        np.multiply(z, -self._inv_dt, out=lim)
        np.maximum(vz, lim, out=lim)
        np.subtract(lim, vz, out=dn)
        np.copyto(vz, lim)
        # Coulomb friction: remove tangential velocity up to mu * dn (all of it while sticking).
        vt = v[:, :2]
        if self.track_contacts:
            np.copyto(b["vt"], vt)
        np.hypot(vt[:, 0], vt[:, 1], out=speed)
        np.multiply(dn, self._mu, out=ratio)
        speed += 1e-30
        np.divide(ratio, speed, out=ratio)
        np.subtract(1.0, ratio, out=ratio)
        np.maximum(ratio, 0.0, out=ratio)
        vt *= ratio[:, None, :]
        if self.track_contacts:
            np.subtract(vt, b["vt"], out=b["vt"])
        # Positions.
        np.multiply(v, self._dt, out=force)
        x += force
        np.minimum(self.z_min, z, out=self.z_min)


@dataclass
class Trajectory:
    """A recorded rollout: `positions[t, b]` is design b's joints (V, 3) at `times[t]`.

    `cycle_s` is the period of the looped valve pattern played (None when nothing looped:
    a policy's actions, a hand-built or recorded trajectory). Travel counts whole cycles, so
    that a rollout ending mid-stride is not paid for its last lunge and a gait that stops
    walking is paid only the pace it keeps (`codesign.tasks.walked`)."""

    times: np.ndarray  # (T,) s
    positions: np.ndarray  # (T, B, V, 3) m
    valves: np.ndarray  # (T, B, C) bool, the valve state during the interval ending at times[t]
    z_min: np.ndarray  # (B, V) lowest height each joint reached, m
    cycle_s: float | None = None  # period of the looped pattern, s; None: no cycle
    step_s: float | None = None  # how long each pattern row is held, s; None: no pattern
    # (T, B) the tabletop's tilt at each frame, deg, when the recorder keeps it as it records
    # (codesign.env: an episode measured after every step); None: measured from positions.
    top_tilt_deg: np.ndarray | None = None

    def until(self, frame: int) -> Trajectory:
        """The rollout as it would have been had it ended at `frame` (a frame index): its
        frames up to that one. `z_min` stays the whole rollout's (the frames do not keep it),
        so a prefix counts as fallen when the whole rollout touched the ground."""
        return replace(
            self,
            times=self.times[: frame + 1],
            positions=self.positions[: frame + 1],
            valves=self.valves[: frame + 1],
            top_tilt_deg=None if self.top_tilt_deg is None else self.top_tilt_deg[: frame + 1],
        )

    def designs(self, which: slice | np.ndarray) -> Trajectory:
        """The rollout of the designs `which` (a slice or index array into B) alone."""
        return replace(
            self,
            positions=self.positions[:, which],
            valves=self.valves[:, which],
            z_min=self.z_min[which],
            top_tilt_deg=None if self.top_tilt_deg is None else self.top_tilt_deg[:, which],
        )

    @property
    def final(self) -> np.ndarray:
        """Joint positions at the end (B, V, 3)."""
        return self.positions[-1]


def rollout(
    sim: Simulator,
    patterns: np.ndarray,
    seconds: float,
    step_seconds: float | None = None,
    record_every_s: float | None = None,
    settled: Callable[[Simulator, np.ndarray], np.ndarray] | None = None,
) -> Trajectory:
    """Play valve patterns (B, S, C) bool, looping, for `seconds` from the simulator's current
    state; each pattern row is held for `step_seconds` (default: the truss's). Records the state
    every `record_every_s` (default: once per pattern row) and at the start. The trajectory's
    `cycle_s` is the pattern's period, rows x `step_seconds`.

    `settled(sim, rows)`, asked at every row end before the last with the designs still
    stepping (`rows`: their indices in the batch), names those (bool per design) whose outcome
    is already decided, such as a fall: they stop there, and their frames, valves and `z_min`
    stay as they were; the others step on, exactly as they would have, in a `Simulator.take`
    copy (so `sim` itself stays where the first designs stopped)."""
    pat = np.asarray(patterns, dtype=bool)
    if pat.ndim == 2:
        pat = np.broadcast_to(pat, (sim.B, *pat.shape))
    if pat.ndim != 3 or pat.shape[0] != sim.B or pat.shape[2] != sim.truss.n_channels:
        raise SimulationError(
            f"patterns: expected shape ({sim.B}, steps, {sim.truss.n_channels}), "
            f"got {np.shape(patterns)}"
        )
    step_s = step_seconds or sim.truss.step_seconds
    rec_s = record_every_s or step_s
    sub = max(1, round(rec_s / sim.dt))
    per_row = max(1, round(step_s / sim.dt))
    total = round(seconds / sim.dt)
    sim.z_min[:] = sim.x[:, 2]
    # Every design's latest state; `cur` steps the designs `rows` of it. Frames keep the
    # memory layout of `Simulator.positions` (numpy's reductions over them, in the measures,
    # add in an order that follows it).
    pos, vals, z_min = sim.positions, sim.valves.copy(), sim.z_min.T.astype(np.float64)
    cur, rows = sim, np.arange(sim.B)
    times, frames, valves = [0.0], [pos.copy(order="K")], [vals.copy()]
    done = 0
    while done < total:
        row = (done // per_row) % pat.shape[1]
        cur.set_valves(pat[rows, row])
        n = min(sub - done % sub, per_row - done % per_row, total - done)
        cur.advance(n)
        done += n
        frame = done % sub == 0 or done == total
        stops = settled is not None and done % per_row == 0 and done < total and cur.B > 0
        if frame or stops:
            pos[rows], vals[rows], z_min[rows] = cur.positions, cur.valves, cur.z_min.T
        if frame:
            times.append(done * sim.dt)
            frames.append(pos.copy(order="K"))
            valves.append(vals.copy())
        if stops:
            stop = np.asarray(settled(cur, rows), dtype=bool)
            if stop.any():
                keep = np.flatnonzero(~stop)
                cur, rows = cur.take(keep), rows[keep]
    z_min[rows] = cur.z_min.T
    return Trajectory(
        times=np.array(times),
        positions=np.stack(frames),
        valves=np.stack(valves),
        z_min=z_min,
        cycle_s=float(pat.shape[1] * step_s),
        step_s=float(step_s),
    )


def warm_up(dtype: type = np.float64) -> None:
    """Compile (or load from numba's cache) the kernels for `dtype` now: one step of two
    designs of a two-joint truss, serial and parallel. A parent calls this before it forks
    workers, so that they do not each compile."""
    if not compiled.available():
        return
    t = truss_from_dict(
        {
            "format": "truss/1",
            "nodes": [[0, 0, 0], [0.17, 0, 0]],
            "beams": [[0, 1]],
            "channels": {"count": 1},
            "actuator": {},
        }
    )
    sim = Simulator(t, np.zeros((2, 1), dtype=np.int64), dtype=dtype, backend="compiled")
    for parallel in (False, True):
        sim._compiled_advance(1, parallel)


_SETTLED: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}


def settled_start(truss: Truss, physics: Physics | None = None, seconds: float = 3.0) -> np.ndarray:
    """Joint positions (V, 3) of the truss standing still under gravity, all valves vented.
    Cached per truss and physics: every rollout of the GA starts from the same pose."""
    key = (truss.hash, physics, seconds)
    if key not in _SETTLED:
        sim = Simulator(truss, np.zeros((1, truss.n_beams), dtype=np.int64), physics)
        sim.run(seconds)
        _SETTLED[key] = (sim.positions[0], sim.velocities[0])
    return _SETTLED[key][0].copy()
