"""The ray caster of `deeplo.synth.scene`: first hits of rays with the ground plane z = 0 and arrays of upright boxes,
vertical capped cylinders and spheres, compiled with numba.

`cast_rays` loops over the rays and, per ray, over the primitives its segment passes near (`_misses`); the hit of one
primitive is `_box_hit`, `_cylinder_hit` or `_sphere_hit`, each returning ``(t, nx, ny, nz)``: the ray parameter of
the hit and the unit normal facing the ray, ``t = best`` when the primitive has no hit nearer than ``best``.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def cast_rays(
    origins, dirs, t_max,
    box_c, box_h, box_cos, box_sin, box_r, box_label,
    cyl_xy, cyl_r, cyl_z, cyl_label,
    sph_c, sph_r, sph_label,
):  # fmt: skip
    """First hit of each ray ``origins[r] + t * dirs[r]`` (unit ``dirs``) with ``0 < t <= t_max``: its range (inf:
    none), unit normal facing the ray and label (-1: none; 0: the ground). Boxes are given by centre, half extents,
    cos and sin of their yaw, footprint radius and label; cylinders by axis xy, radius, z range and label; spheres by
    centre, radius and label."""
    n = len(dirs)
    out_t = np.full(n, np.inf)
    out_n = np.zeros((n, 3))
    out_label = np.full(n, -1, np.int8)
    for r in range(n):
        ox, oy, oz = origins[r, 0], origins[r, 1], origins[r, 2]
        dx, dy, dz = dirs[r, 0], dirs[r, 1], dirs[r, 2]
        best, nx, ny, nz, lab = t_max, 0.0, 0.0, 0.0, -1
        if dz != 0.0:  # ground plane z = 0
            t = -oz / dz
            if 0.0 < t <= best:
                best, nx, ny, nz, lab = t, 0.0, 0.0, -np.sign(dz), 0
        a = dx * dx + dy * dy
        inv_a = 1.0 / a if a > 1e-12 else 0.0
        for k in range(len(box_r)):
            if not _misses(ox, oy, dx, dy, inv_a, best, box_c[k, 0], box_c[k, 1], box_r[k]):
                t, hx, hy, hz = _box_hit(ox, oy, oz, dx, dy, dz, best, box_c, box_h, box_cos, box_sin, k)
                if t < best:
                    best, nx, ny, nz, lab = t, hx, hy, hz, box_label[k]
        for k in range(len(cyl_r)):
            if not _misses(ox, oy, dx, dy, inv_a, best, cyl_xy[k, 0], cyl_xy[k, 1], cyl_r[k]):
                t, hx, hy, hz = _cylinder_hit(ox, oy, oz, dx, dy, dz, a, best, cyl_xy, cyl_r, cyl_z, k)
                if t < best:
                    best, nx, ny, nz, lab = t, hx, hy, hz, cyl_label[k]
        for k in range(len(sph_r)):
            if not _misses(ox, oy, dx, dy, inv_a, best, sph_c[k, 0], sph_c[k, 1], sph_r[k]):
                t, hx, hy, hz = _sphere_hit(ox, oy, oz, dx, dy, dz, best, sph_c, sph_r, k)
                if t < best:
                    best, nx, ny, nz, lab = t, hx, hy, hz, sph_label[k]
        if lab >= 0:
            out_t[r] = best
            out_n[r, 0], out_n[r, 1], out_n[r, 2] = nx, ny, nz
            out_label[r] = lab
    return out_t, out_n, out_label


@numba.njit(cache=True, inline="always")
def _misses(ox, oy, dx, dy, inv_a, t_max, cx, cy, radius):
    """True if the ray segment [0, t_max] passes outside the xy circle (cx, cy, radius)."""
    wx, wy = cx - ox, cy - oy
    t = min(max((wx * dx + wy * dy) * inv_a, 0.0), t_max)
    ex, ey = wx - t * dx, wy - t * dy
    return ex * ex + ey * ey > radius * radius


@numba.njit(cache=True, inline="always")
def _slab(lo, ld, half, t_near, t_far, axis, k):
    """Clip [t_near, t_far] by the slab |x_k| <= half of a box; ``axis`` tracks the entry face."""
    if abs(ld) < 1e-12:  # parallel: inside the slab or never
        return (t_near, t_far, axis) if abs(lo) <= half else (np.inf, -np.inf, axis)
    t1, t2 = (-half - lo) / ld, (half - lo) / ld
    if t1 > t2:
        t1, t2 = t2, t1
    if t1 > t_near:
        t_near, axis = t1, k
    return t_near, min(t_far, t2), axis


@numba.njit(cache=True, inline="always")
def _box_hit(ox, oy, oz, dx, dy, dz, best, box_c, box_h, box_cos, box_sin, k):
    """The ray's entry into box ``k`` (slabs in the box's yawed frame), if nearer than ``best``."""
    c, s = box_cos[k], box_sin[k]
    px, py, pz = ox - box_c[k, 0], oy - box_c[k, 1], oz - box_c[k, 2]
    lx, ly = c * px + s * py, -s * px + c * py
    ldx, ldy = c * dx + s * dy, -s * dx + c * dy
    t_near, t_far, axis = _slab(lx, ldx, box_h[k, 0], -np.inf, np.inf, -1, 0)
    t_near, t_far, axis = _slab(ly, ldy, box_h[k, 1], t_near, t_far, axis, 1)
    t_near, t_far, axis = _slab(pz, dz, box_h[k, 2], t_near, t_far, axis, 2)
    if t_near > t_far or not 0.0 < t_near < best:
        return best, 0.0, 0.0, 0.0
    if axis == 0:
        g = -np.sign(ldx)
        return t_near, c * g, s * g, 0.0
    if axis == 1:
        g = -np.sign(ldy)
        return t_near, -s * g, c * g, 0.0
    return t_near, 0.0, 0.0, -np.sign(dz)


@numba.njit(cache=True, inline="always")
def _cylinder_hit(ox, oy, oz, dx, dy, dz, a, best, cyl_xy, cyl_r, cyl_z, k):
    """The ray's hit with cylinder ``k``'s mantle or the end cap facing it, the nearer, if nearer than ``best``."""
    rad = cyl_r[k]
    wx, wy = ox - cyl_xy[k, 0], oy - cyl_xy[k, 1]
    z0, z1 = cyl_z[k, 0], cyl_z[k, 1]
    hit, nx, ny, nz = best, 0.0, 0.0, 0.0
    if a > 1e-12:  # mantle
        b = wx * dx + wy * dy
        disc = b * b - a * (wx * wx + wy * wy - rad * rad)
        if disc >= 0.0:
            t = (-b - np.sqrt(disc)) / a
            if 0.0 < t < hit and z0 <= oz + t * dz <= z1:
                hit, nx, ny, nz = t, (wx + t * dx) / rad, (wy + t * dy) / rad, 0.0
    cap = z1 if dz < 0.0 else z0
    if (dz < 0.0 and oz > z1) or (dz > 0.0 and oz < z0):  # end cap facing the ray
        t = (cap - oz) / dz
        qx, qy = wx + t * dx, wy + t * dy
        if t < hit and qx * qx + qy * qy <= rad * rad:
            hit, nx, ny, nz = t, 0.0, 0.0, -np.sign(dz)
    return hit, nx, ny, nz


@numba.njit(cache=True, inline="always")
def _sphere_hit(ox, oy, oz, dx, dy, dz, best, sph_c, sph_r, k):
    """The ray's entry into sphere ``k``, if nearer than ``best``."""
    rad = sph_r[k]
    wx, wy, wz = ox - sph_c[k, 0], oy - sph_c[k, 1], oz - sph_c[k, 2]
    b = wx * dx + wy * dy + wz * dz
    disc = b * b - (wx * wx + wy * wy + wz * wz - rad * rad)
    if disc >= 0.0:
        t = -b - np.sqrt(disc)
        if 0.0 < t < best:
            return t, (wx + t * dx) / rad, (wy + t * dy) / rad, (wz + t * dz) / rad
    return best, 0.0, 0.0, 0.0
