"""Procedural low-poly meshes for the plant: strawberry fruit, calyx and leaflets.

Each function returns ``(vertices, indices, normals)`` as plain lists, ready for
``createVisualShape(GEOM_MESH, vertices=..., indices=..., normals=...)``. Low triangle counts
keep the tiny renderer fast.
"""

from __future__ import annotations

import itertools
import math

Mesh = tuple[list[list[float]], list[int], list[list[float]]]


def _normalise(v: list[float]) -> list[float]:
    n = math.sqrt(sum(c * c for c in v)) or 1.0
    return [c / n for c in v]


def strawberry_profile(radius: float, height: float, t: float) -> tuple[float, float]:
    """(z, r) of the fruit's surface of revolution at parameter t in [0, 1] (top to tip).

    The top (t=0) sits at z = +0.3·height, the tip (t=1) at z = -0.7·height; the widest
    ring (radius ``radius``) lies a little below the top, like a conical strawberry.
    """
    z = 0.3 * height - t * height
    shoulder = 0.22
    if t < shoulder:
        r = radius * (0.55 + 0.45 * math.sin(0.5 * math.pi * t / shoulder))
    else:
        s = (t - shoulder) / (1.0 - shoulder)
        r = radius * (1.0 - s ** 1.6) ** 0.75
    return z, max(r, 0.0)


def strawberry_mesh(radius: float, height: float, segments: int = 12, rings: int = 8) -> Mesh:
    """A conical strawberry around the local z axis (top up), origin near the widest ring."""
    verts: list[list[float]] = []
    norms: list[list[float]] = []
    idx: list[int] = []
    verts.append([0.0, 0.0, 0.3 * height])  # top pole
    norms.append([0.0, 0.0, 1.0])
    ring_start = []
    for k in range(1, rings):
        t = k / rings
        z, r = strawberry_profile(radius, height, t)
        z2, r2 = strawberry_profile(radius, height, min(1.0, t + 1e-3))
        dz, dr = z2 - z, r2 - r  # tangent in (r, z)
        ring_start.append(len(verts))
        for s in range(segments):
            a = 2.0 * math.pi * s / segments
            c, si = math.cos(a), math.sin(a)
            verts.append([r * c, r * si, z])
            # outward normal is perpendicular to the profile tangent (dr, dz)
            nr, nz = -dz, dr
            if nr < 0:
                nr, nz = -nr, -nz
            norms.append(_normalise([nr * c, nr * si, nz]))
    tip = len(verts)
    verts.append([0.0, 0.0, -0.7 * height])
    norms.append([0.0, 0.0, -1.0])
    first = ring_start[0]
    for s in range(segments):
        idx += [0, first + s, first + (s + 1) % segments]
    for a, b in itertools.pairwise(ring_start):
        for s in range(segments):
            s1 = (s + 1) % segments
            idx += [a + s, b + s, b + s1, a + s, b + s1, a + s1]
    last = ring_start[-1]
    for s in range(segments):
        idx += [tip, last + (s + 1) % segments, last + s]
    return verts, idx, norms


def calyx_mesh(radius: float, sepals: int = 8, droop: float = 0.004) -> Mesh:
    """A star of flat sepals around the local z axis, drooping slightly at the tips (z <= 0)."""
    verts: list[list[float]] = [[0.0, 0.0, 0.001]]
    norms: list[list[float]] = [[0.0, 0.0, 1.0]]
    idx: list[int] = []
    half = math.pi / sepals * 0.55
    for k in range(sepals):
        a = 2.0 * math.pi * k / sepals
        base = len(verts)
        for da, rr, dz in ((-half, 0.35 * radius, 0.0), (0.0, radius, -droop), (half, 0.35 * radius, 0.0)):
            verts.append([rr * math.cos(a + da), rr * math.sin(a + da), dz])
            norms.append(_normalise([0.3 * math.cos(a), 0.3 * math.sin(a), 1.0]))
        idx += [0, base, base + 1, 0, base + 1, base + 2]
        # underside so the calyx is visible from below
        idx += [0, base + 1, base, 0, base + 2, base + 1]
    return verts, idx, norms


def leaflet_mesh(length: float, width: float, angle: float, offset: float = 0.0, segments: int = 8) -> Mesh:
    """A flat elliptic leaflet in the local y-z plane (normal +x), growing along -z.

    ``angle`` turns the leaflet's midrib from -z towards +y (radians); ``offset`` shifts its base
    down along -z. Both faces are emitted so the leaflet shows from either side.
    """
    verts: list[list[float]] = []
    norms: list[list[float]] = []
    idx: list[int] = []
    ca, sa = math.cos(angle), math.sin(angle)

    def place(u: float, v: float) -> list[float]:
        # u along the midrib, v across; rotate in the y-z plane
        y = u * sa + v * ca
        z = -offset - (u * ca - v * sa)
        return [0.0, y, z]

    for side_normal in (1.0, -1.0):
        start = len(verts)
        verts.append(place(0.0, 0.0))
        norms.append([side_normal, 0.0, 0.0])
        for k in range(1, segments):
            u = length * k / segments
            half_w = 0.5 * width * math.sin(math.pi * k / segments)
            for v in (-half_w, half_w):
                verts.append(place(u, v))
                norms.append([side_normal, 0.0, 0.0])
        tip = len(verts)
        verts.append(place(length, 0.0))
        norms.append([side_normal, 0.0, 0.0])
        tris: list[tuple[int, int, int]] = [(start, start + 1, start + 2)]
        for k in range(segments - 2):
            a = start + 1 + 2 * k
            tris += [(a, a + 2, a + 3), (a, a + 3, a + 1)]
        last = start + 1 + 2 * (segments - 2)
        tris.append((last, tip, last + 1))
        for t in tris:
            idx += list(t) if side_normal > 0 else [t[0], t[2], t[1]]
    return verts, idx, norms


def merge(*meshes: Mesh) -> Mesh:
    """Concatenate meshes into one (indices shifted)."""
    verts: list[list[float]] = []
    idx: list[int] = []
    norms: list[list[float]] = []
    for v, i, n in meshes:
        base = len(verts)
        verts += v
        norms += n
        idx += [base + k for k in i]
    return verts, idx, norms


def prism_mesh(radius: float, length: float, sides: int = 6) -> Mesh:
    """A low-poly open prism along local -z from 0 to -length (a stem segment; no end caps)."""
    verts: list[list[float]] = []
    norms: list[list[float]] = []
    idx: list[int] = []
    for s in range(sides):
        a = 2.0 * math.pi * s / sides
        c, si = math.cos(a), math.sin(a)
        for z in (0.0, -length):
            verts.append([radius * c, radius * si, z])
            norms.append([c, si, 0.0])
    for s in range(sides):
        a0, a1 = 2 * s, 2 * ((s + 1) % sides)
        idx += [a0, a0 + 1, a1 + 1, a0, a1 + 1, a1]
    return verts, idx, norms
