"""Compiled step of `sim.engine.Simulator`: the same model and the same floating-point
operations as the numpy step, in one numba kernel that runs all n steps of `advance(n)`.

Each design is independent of the others. The kernel steps designs in blocks of up to
`BLOCK` (blocks in parallel with `prange`): it copies a block's state into local arrays with
the designs on the last, contiguous axis, steps them n times and writes them back, and every
inner loop runs across the block's designs, so that LLVM vectorises it (one SIMD lane per
design; `bench.sim_bench` measures blocks against one design at a time). A block of fewer
than `MIN_BLOCK` designs is too short for the vector loops and is stepped one design at a
time. Float division follows numpy's error model (a zero length
gives inf, as numpy's step does, instead of a checked branch that would stop the
vectorisation). Inside a step the kernel keeps the numpy step's operation order exactly: beam
pass; joint sums over the half-edges in their sorted order, the first term plus numpy's
pairwise sum of the others, as `np.add.reduceat` along the half-edge axis computes them
(for joints of up to `sim.compiled.MAX_DEGREE` beams; the engine refuses more); libm's
`hypot`; no fused multiply-add, no reassociation (`fastmath=False`). So both backends give
bit-identical positions, velocities and rest lengths in float64 and in float32. Every
constant reaches the kernel as a value of the state's dtype, so float32 arithmetic never
widens to float64.

numba compiles the kernel once per machine and dtype (`cache=True`: the cache lives beside
this module, or under `NUMBA_CACHE_DIR`); later processes load it from disk.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

# Order of the scalar constants in the `consts` argument (all of the state's dtype).
C_DT, DAMP, GDT, NEG_INV_DT, DT, TINY, ONE, ZERO = range(8)
BLOCK = 64  # most designs a block steps together (its local state stays in the L2 cache)
MIN_BLOCK = 16  # fewer designs than this are stepped one at a time


@njit(cache=True, nogil=True, fastmath=False, error_model="numpy")
def _pairwise_sum(fs, lo, n, c):
    """Sum of fs[lo + i, c] for i < n (8 <= n <= 128, numpy's pairwise block) in the order of numpy's
    pairwise sum (`pairwise_sum` of its add loops) of 8 to 128 terms: eight running sums
    combined as a tree, then the remainder one after another. (Below 8 terms numpy adds them
    one after another; `_advance_design` does that inline.)"""
    r0 = fs[lo, c]
    r1 = fs[lo + 1, c]
    r2 = fs[lo + 2, c]
    r3 = fs[lo + 3, c]
    r4 = fs[lo + 4, c]
    r5 = fs[lo + 5, c]
    r6 = fs[lo + 6, c]
    r7 = fs[lo + 7, c]
    i = lo + 8
    end = lo + n - n % 8
    while i < end:
        r0 = r0 + fs[i, c]
        r1 = r1 + fs[i + 1, c]
        r2 = r2 + fs[i + 2, c]
        r3 = r3 + fs[i + 3, c]
        r4 = r4 + fs[i + 4, c]
        r5 = r5 + fs[i + 5, c]
        r6 = r6 + fs[i + 6, c]
        r7 = r7 + fs[i + 7, c]
        i += 8
    s = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < lo + n:
        s = s + fs[i, c]
        i += 1
    return s


@njit(cache=True, nogil=True, fastmath=False, error_model="numpy")
def _advance_design(
    b,
    n_steps,
    x,
    v,
    rest,
    target,
    len_prev,
    z_min,
    dn_out,
    dvt_out,
    ext_force,
    has_ext,
    track_contacts,
    beam_i,
    beam_j,
    he_pos,
    he_row,
    he_start,
    k,
    step_len,
    mu,
    dtm,
    consts,
):
    """Advance design `b` by `n_steps` steps in place (the arguments as in `advance_serial`;
    the joint sums read `he_pos`, not `he_row`)."""
    V = x.shape[0]
    E = rest.shape[0]
    c_dt = consts[C_DT]
    damp = consts[DAMP]
    gdt = consts[GDT]
    neg_inv_dt = consts[NEG_INV_DT]
    dt = consts[DT]
    tiny = consts[TINY]
    one = consts[ONE]
    zero = consts[ZERO]
    xl = np.empty((V, 3), dtype=x.dtype)
    vl = np.empty((V, 3), dtype=x.dtype)
    zl = np.empty(V, dtype=x.dtype)
    dtml = np.empty(V, dtype=x.dtype)
    rl = np.empty(E, dtype=x.dtype)
    tl = np.empty(E, dtype=x.dtype)
    pl = np.empty(E, dtype=x.dtype)
    fs = np.empty((2 * E, 3), dtype=x.dtype)  # end forces, in half-edge order
    force = np.empty((V, 3), dtype=x.dtype)
    dn = np.zeros(V, dtype=x.dtype)
    dvt = np.zeros((V, 2), dtype=x.dtype)
    for a in range(V):
        for c in range(3):
            xl[a, c] = x[a, c, b]
            vl[a, c] = v[a, c, b]
        zl[a] = z_min[a, b]
        dtml[a] = dtm[a, b]
    for e in range(E):
        rl[e] = rest[e, b]
        tl[e] = target[e, b]
        pl[e] = len_prev[e, b]
    kb = k[b]
    sl = step_len[b]
    neg_sl = -sl
    mub = mu[b]
    for _ in range(n_steps):
        # Beams: length, rest-length ramp, axial force per unit length q, end forces.
        for e in range(E):
            i = beam_i[e]
            j = beam_j[e]
            d0 = xl[j, 0] - xl[i, 0]
            d1 = xl[j, 1] - xl[i, 1]
            d2 = xl[j, 2] - xl[i, 2]
            length = d0 * d0
            length = length + d1 * d1
            length = length + d2 * d2
            length = math.sqrt(length)
            step = tl[e] - rl[e]
            step = min(step, sl)
            step = max(step, neg_sl)
            r = rl[e] + step
            rl[e] = r
            ext = (length - r) * kb
            ext = ext + (length - pl[e]) * c_dt
            q = ext / length
            pl[e] = length
            f0 = d0 * q
            f1 = d1 * q
            f2 = d2 * q
            h = he_pos[e]
            fs[h, 0] = f0
            fs[h, 1] = f1
            fs[h, 2] = f2
            h = he_pos[E + e]
            fs[h, 0] = -f0
            fs[h, 1] = -f1
            fs[h, 2] = -f2
        # Joints: force sums, drag, gravity, ground contact, friction, positions.
        for a in range(V):
            h0 = he_start[a]
            h1 = he_start[a + 1]
            n_rest = h1 - h0 - 1
            if n_rest == 0:
                f0 = fs[h0, 0]
                f1 = fs[h0, 1]
                f2 = fs[h0, 2]
            elif n_rest < 8:  # the common case, all three components in one pass
                s0 = fs[h0 + 1, 0]
                s1 = fs[h0 + 1, 1]
                s2 = fs[h0 + 1, 2]
                for h in range(h0 + 2, h1):
                    s0 = s0 + fs[h, 0]
                    s1 = s1 + fs[h, 1]
                    s2 = s2 + fs[h, 2]
                f0 = fs[h0, 0] + s0
                f1 = fs[h0, 1] + s1
                f2 = fs[h0, 2] + s2
            else:
                f0 = fs[h0, 0] + _pairwise_sum(fs, h0 + 1, n_rest, 0)
                f1 = fs[h0, 1] + _pairwise_sum(fs, h0 + 1, n_rest, 1)
                f2 = fs[h0, 2] + _pairwise_sum(fs, h0 + 1, n_rest, 2)
            force[a, 0] = f0
            force[a, 1] = f1
            force[a, 2] = f2
            if has_ext:
                for c in range(3):
                    force[a, c] = force[a, c] + ext_force[a, c, b]
            m = dtml[a]
            vx = vl[a, 0] * damp + force[a, 0] * m
            vy = vl[a, 1] * damp + force[a, 1] * m
            vz = vl[a, 2] * damp + force[a, 2] * m
            vz = vz - gdt
            lim = xl[a, 2] * neg_inv_dt
            lim = max(vz, lim)
            dn[a] = lim - vz
            vz = lim
            nx = vx
            ny = vy
            if dn[a] != zero:  # else ratio = 1 - 0 / speed = 1: the same bits without hypot
                speed = math.hypot(vx, vy) + tiny
                ratio = dn[a] * mub
                ratio = ratio / speed
                ratio = one - ratio
                ratio = max(ratio, zero)
                nx = vx * ratio
                ny = vy * ratio
            if track_contacts:
                dvt[a, 0] = nx - vx
                dvt[a, 1] = ny - vy
            vl[a, 0] = nx
            vl[a, 1] = ny
            vl[a, 2] = vz
            xl[a, 0] = xl[a, 0] + nx * dt
            xl[a, 1] = xl[a, 1] + ny * dt
            z = xl[a, 2] + vz * dt
            xl[a, 2] = z
            zl[a] = min(zl[a], z)
    for a in range(V):
        for c in range(3):
            x[a, c, b] = xl[a, c]
            v[a, c, b] = vl[a, c]
        z_min[a, b] = zl[a]
        if n_steps > 0:
            dn_out[a, b] = dn[a]
            if track_contacts:
                dvt_out[a, 0, b] = dvt[a, 0]
                dvt_out[a, 1, b] = dvt[a, 1]
    for e in range(E):
        rest[e, b] = rl[e]
        len_prev[e, b] = pl[e]


@njit(cache=True, nogil=True, fastmath=False, error_model="numpy")
def _advance_block(
    b0,
    b1,
    n_steps,
    x,
    v,
    rest,
    target,
    len_prev,
    z_min,
    dn_out,
    dvt_out,
    ext_force,
    has_ext,
    track_contacts,
    beam_i,
    beam_j,
    he_pos,
    he_row,
    he_start,
    k,
    step_len,
    mu,
    dtm,
    consts,
):
    """Advance designs b0 .. b1 - 1 by `n_steps` steps in place, every inner loop across the
    block's designs (the arguments as in `advance_serial`; the joint sums read `he_row`, not
    `he_pos`). The beam pass keeps one force per beam
    (+q d, on its first end); the joint pass adds it, or subtracts it for a beam's second
    end (a - b is a + (-b) in IEEE arithmetic), in the half-edge order of `he_row`."""
    V = x.shape[0]
    E = rest.shape[0]
    nb = b1 - b0
    c_dt = consts[C_DT]
    damp = consts[DAMP]
    gdt = consts[GDT]
    neg_inv_dt = consts[NEG_INV_DT]
    dt = consts[DT]
    tiny = consts[TINY]
    one = consts[ONE]
    zero = consts[ZERO]
    ty = x.dtype
    xl = np.empty((V, 3, nb), dtype=ty)
    vl = np.empty((V, 3, nb), dtype=ty)
    zl = np.empty((V, nb), dtype=ty)
    dtml = np.empty((V, nb), dtype=ty)
    rl = np.empty((E, nb), dtype=ty)
    tl = np.empty((E, nb), dtype=ty)
    pl = np.empty((E, nb), dtype=ty)
    fb = np.empty((E, 3, nb), dtype=ty)  # beam e's force on its first end
    kb = np.empty(nb, dtype=ty)
    sl = np.empty(nb, dtype=ty)
    neg_sl = np.empty(nb, dtype=ty)
    mub = np.empty(nb, dtype=ty)
    q = np.empty(nb, dtype=ty)
    fx = np.empty((3, nb), dtype=ty)  # a joint's force sum
    terms = np.empty((he_start[V], nb), dtype=ty)  # a large joint's terms of one component
    dn = np.zeros((V, nb), dtype=ty)
    dvt = np.zeros((V, 2, nb), dtype=ty)
    for a in range(V):
        for c in range(3):
            for b in range(nb):
                xl[a, c, b] = x[a, c, b0 + b]
                vl[a, c, b] = v[a, c, b0 + b]
        for b in range(nb):
            zl[a, b] = z_min[a, b0 + b]
            dtml[a, b] = dtm[a, b0 + b]
    for e in range(E):
        for b in range(nb):
            rl[e, b] = rest[e, b0 + b]
            tl[e, b] = target[e, b0 + b]
            pl[e, b] = len_prev[e, b0 + b]
    for b in range(nb):
        kb[b] = k[b0 + b]
        sl[b] = step_len[b0 + b]
        neg_sl[b] = -sl[b]
        mub[b] = mu[b0 + b]
    for _ in range(n_steps):
        # Beams: length, rest-length ramp, axial force per unit length q (one loop), then
        # the end force q d (a second loop: together they are too many streams to vectorise).
        for e in range(E):
            i = beam_i[e]
            j = beam_j[e]
            for b in range(nb):
                d0 = xl[j, 0, b] - xl[i, 0, b]
                d1 = xl[j, 1, b] - xl[i, 1, b]
                d2 = xl[j, 2, b] - xl[i, 2, b]
                length = d0 * d0
                length = length + d1 * d1
                length = length + d2 * d2
                length = math.sqrt(length)
                step = tl[e, b] - rl[e, b]
                step = min(step, sl[b])
                step = max(step, neg_sl[b])
                r = rl[e, b] + step
                rl[e, b] = r
                ext = (length - r) * kb[b]
                ext = ext + (length - pl[e, b]) * c_dt
                q[b] = ext / length
                pl[e, b] = length
            for c in range(3):
                for b in range(nb):
                    fb[e, c, b] = (xl[j, c, b] - xl[i, c, b]) * q[b]
        # Joints: force sums, drag, gravity, ground contact, friction, positions.
        for a in range(V):
            h0 = he_start[a]
            h1 = he_start[a + 1]
            n_rest = h1 - h0 - 1
            row = he_row[h0]
            e0 = row % E
            if n_rest < 8:  # numpy adds up to 8 terms one after another
                if n_rest > 0:
                    r1 = he_row[h0 + 1]
                    e1 = r1 % E
                    for c in range(3):
                        for b in range(nb):
                            fx[c, b] = fb[e1, c, b] if r1 < E else -fb[e1, c, b]
                    for h in range(h0 + 2, h1):
                        rh = he_row[h]
                        eh = rh % E
                        if rh < E:
                            for c in range(3):
                                for b in range(nb):
                                    fx[c, b] = fx[c, b] + fb[eh, c, b]
                        else:
                            for c in range(3):
                                for b in range(nb):
                                    fx[c, b] = fx[c, b] - fb[eh, c, b]
                    if row < E:
                        for c in range(3):
                            for b in range(nb):
                                fx[c, b] = fb[e0, c, b] + fx[c, b]
                    else:
                        for c in range(3):
                            for b in range(nb):
                                fx[c, b] = fx[c, b] - fb[e0, c, b]
                else:
                    for c in range(3):
                        for b in range(nb):
                            fx[c, b] = fb[e0, c, b] if row < E else -fb[e0, c, b]
            else:
                for c in range(3):
                    for h in range(h0 + 1, h1):
                        rh = he_row[h]
                        eh = rh % E
                        for b in range(nb):
                            terms[h - h0 - 1, b] = fb[eh, c, b] if rh < E else -fb[eh, c, b]
                    for b in range(nb):
                        first = fb[e0, c, b] if row < E else -fb[e0, c, b]
                        fx[c, b] = first + _pairwise_sum(terms, 0, n_rest, b)
            if has_ext:
                for c in range(3):
                    for b in range(nb):
                        fx[c, b] = fx[c, b] + ext_force[a, c, b0 + b]
            touching = False
            for b in range(nb):
                m = dtml[a, b]
                vx = vl[a, 0, b] * damp + fx[0, b] * m
                vy = vl[a, 1, b] * damp + fx[1, b] * m
                vz = vl[a, 2, b] * damp + fx[2, b] * m
                vz = vz - gdt
                lim = xl[a, 2, b] * neg_inv_dt
                lim = max(vz, lim)
                d = lim - vz
                dn[a, b] = d
                touching = touching or d != zero
                vl[a, 0, b] = vx
                vl[a, 1, b] = vy
                vl[a, 2, b] = lim
            if touching:  # friction, design by design (libm's hypot does not vectorise)
                for b in range(nb):
                    vx = vl[a, 0, b]
                    vy = vl[a, 1, b]
                    nx = vx
                    ny = vy
                    if dn[a, b] != zero:  # else ratio = 1: the same bits without hypot
                        speed = math.hypot(vx, vy) + tiny
                        ratio = dn[a, b] * mub[b]
                        ratio = ratio / speed
                        ratio = one - ratio
                        ratio = max(ratio, zero)
                        nx = vx * ratio
                        ny = vy * ratio
                    if track_contacts:
                        dvt[a, 0, b] = nx - vx
                        dvt[a, 1, b] = ny - vy
                    vl[a, 0, b] = nx
                    vl[a, 1, b] = ny
            elif track_contacts:
                for b in range(nb):
                    dvt[a, 0, b] = zero
                    dvt[a, 1, b] = zero
            for b in range(nb):
                xl[a, 0, b] = xl[a, 0, b] + vl[a, 0, b] * dt
                xl[a, 1, b] = xl[a, 1, b] + vl[a, 1, b] * dt
                z = xl[a, 2, b] + vl[a, 2, b] * dt
                xl[a, 2, b] = z
                zl[a, b] = min(zl[a, b], z)
    for a in range(V):
        for c in range(3):
            for b in range(nb):
                x[a, c, b0 + b] = xl[a, c, b]
                v[a, c, b0 + b] = vl[a, c, b]
        for b in range(nb):
            z_min[a, b0 + b] = zl[a, b]
            if n_steps > 0:
                dn_out[a, b0 + b] = dn[a, b]
                if track_contacts:
                    dvt_out[a, 0, b0 + b] = dvt[a, 0, b]
                    dvt_out[a, 1, b0 + b] = dvt[a, 1, b]
    for e in range(E):
        for b in range(nb):
            rest[e, b0 + b] = rl[e, b]
            len_prev[e, b0 + b] = pl[e, b]


@njit(cache=True, nogil=True, fastmath=False, error_model="numpy")
def _advance_designs(b0, b1, n_steps, *args):
    """Designs b0 .. b1 - 1: as one block, or one at a time below `MIN_BLOCK` (both layouts
    take the arguments of `advance_serial` after `block`)."""
    if b1 - b0 >= MIN_BLOCK:
        _advance_block(b0, b1, n_steps, *args)
    else:
        for b in range(b0, b1):
            _advance_design(b, n_steps, *args)


@njit(cache=True, nogil=True, fastmath=False, error_model="numpy")
def advance_serial(n_steps, block, x, *args):
    """Advance every design by `n_steps` steps in place, in blocks of `block` designs one
    after another.

    State (designs last, as the Simulator stores it): x, v (V, 3, B); rest, target,
    len_prev (E, B); z_min (V, B). Outputs of the last step: dn_out (V, B) the normal
    impulse per unit mass, dvt_out (V, 2, B) the friction's change of tangential velocity
    (written only when `track_contacts`). ext_force (V, 3, B) float64 is added to the node
    forces when `has_ext`, in float64 and rounded to the state's dtype. Per design: k,
    step_len, mu (B,); dtm (V, B) = dt / mass. Half-edges are sorted by node: he_pos[e] is
    where beam e's force on its first end (+q d) goes, he_pos[E + e] where its force on its
    second end (-q d) goes, he_row[h] the inverse (the row e or E + e at place h), and joint
    `a` sums places he_start[a] .. he_start[a + 1] - 1. `consts` holds the scalars in the
    order of C_DT .. ZERO, in the state's dtype.
    """
    B = x.shape[2]
    for i in range((B + block - 1) // block):
        _advance_designs(i * block, min(B, (i + 1) * block), n_steps, x, *args)


@njit(cache=True, nogil=True, fastmath=False, error_model="numpy", parallel=True)
def advance_parallel(n_steps, block, x, *args):
    """`advance_serial` with the blocks spread over numba's threads."""
    B = x.shape[2]
    for i in prange((B + block - 1) // block):
        _advance_designs(i * block, min(B, (i + 1) * block), n_steps, x, *args)
