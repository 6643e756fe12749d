"""Triangle meshes ``(vertices (n, 3) [m], faces (m, 3))``: of coal geometries (meshes,
simplified by vertex clustering, and primitives), and the boxes, spheres and floor of a scene."""

from __future__ import annotations

from typing import Any

import numpy as np

#: ``(vertices (n, 3) [m], faces (m, 3))``.
Mesh = tuple[np.ndarray, np.ndarray]


def box_mesh(half: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A box centred at the origin, half sides ``half`` (3,) [m]."""
    x, y, z = half
    V = np.array([[sx * x, sy * y, sz * z] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    F = np.array(
        [
            [0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
            [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3],
        ]
    )  # fmt: skip
    return V, F


def cylinder_mesh(radius: float, half: float, n: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """A closed cylinder along z, half length ``half`` [m], ``n`` sides."""
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.column_stack([radius * np.cos(a), radius * np.sin(a)])
    V = np.vstack([np.column_stack([ring, np.full(n, -half)]),
                   np.column_stack([ring, np.full(n, half)]),
                   [[0, 0, -half], [0, 0, half]]])  # fmt: skip
    i = np.arange(n)
    j = (i + 1) % n
    bottom, top = np.full(n, 2 * n), np.full(n, 2 * n + 1)
    F = np.vstack([
        np.column_stack([i, j, n + j]), np.column_stack([i, n + j, n + i]),
        np.column_stack([bottom, j, i]), np.column_stack([top, n + i, n + j]),
    ])  # fmt: skip
    return V, F


def sphere_mesh(radius: float, n: int = 16, half: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """UV sphere (a capsule when ``half`` > 0: hemispheres apart by 2 half along z)."""
    th = np.linspace(0, np.pi, n + 1)
    ph = np.linspace(0, 2 * np.pi, 2 * n, endpoint=False)
    T, P = np.meshgrid(th, ph, indexing="ij")
    V = radius * np.column_stack(
        [(np.sin(T) * np.cos(P)).ravel(), (np.sin(T) * np.sin(P)).ravel(), np.cos(T).ravel()]
    )
    V[:, 2] += np.where(V[:, 2] >= 0, half, -half)
    m = 2 * n
    F = []
    for r in range(n):
        for c in range(m):
            a, b = r * m + c, r * m + (c + 1) % m
            F += [[a, a + m, b + m], [a, b + m, b]]
    return V, np.array(F)


def merge_meshes(parts: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """One mesh of several (faces renumbered)."""
    verts, faces, n = [], [], 0
    for V, F in parts:
        verts.append(V)
        faces.append(F + n)
        n += len(V)
    return np.vstack(verts), np.vstack(faces)


def floor_meshes(centre: np.ndarray, half: float, pitch: float = 0.5) -> tuple[Mesh, Mesh]:
    """A floor at z = 0: a thin plate, and strips every ``pitch`` m (two meshes)."""
    V, F = box_mesh(np.array([half, half, 0.004]))
    plate = (V + [centre[0], centre[1], -0.0045], F)
    strips = []
    for x in np.arange(-half, half + 1e-9, pitch):
        for hx, off in (([0.004, half, 0.0005], [x, 0.0]), ([half, 0.004, 0.0005], [0.0, x])):
            V, F = box_mesh(np.array(hx))
            strips.append((V + [centre[0] + off[0], centre[1] + off[1], 0.0003], F))
    return plate, merge_meshes(strips)


def cluster_mesh(V: np.ndarray, F: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Simplify a mesh by vertex clustering on a grid of ``cell`` metres."""
    keys = np.floor(V / cell).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    W = np.zeros((counts.size, 3))
    np.add.at(W, inverse, V)
    W /= counts[:, None]
    G = inverse[F]
    G = G[(G[:, 0] != G[:, 1]) & (G[:, 1] != G[:, 2]) & (G[:, 0] != G[:, 2])]
    if G.size:
        _, first = np.unique(np.sort(G, axis=1), axis=0, return_index=True)
        G = G[np.sort(first)]
    return W, G


def geometry_mesh(geometry: Any, cell: float = 0.0) -> tuple[np.ndarray, np.ndarray] | None:
    """Triangles of a coal geometry: ``(vertices (n, 3) [m], faces (m, 3))``, or None.

    Meshes (``BVHModel*``, vertices already scaled by the URDF's mesh scale), boxes,
    cylinders, spheres and capsules are supported. ``cell`` > 0 simplifies meshes of more than
    2000 triangles by vertex clustering on a grid of that size [m].
    """
    kind = type(geometry).__name__
    if kind.startswith("BVHModel") or kind == "Convex" or hasattr(geometry, "tri_indices"):
        n = geometry.num_tris
        if n == 0:
            return None
        V = np.asarray(geometry.vertices(), dtype=float).reshape(-1, 3)
        F = np.empty((n, 3), dtype=np.int64)
        for i in range(n):
            t = geometry.tri_indices(i)
            F[i] = t[0], t[1], t[2]
        if cell > 0 and n > 2000:
            V, F = cluster_mesh(V, F, cell)
        return V, F
    if kind == "Box":
        return box_mesh(np.asarray(geometry.halfSide, dtype=float))
    if kind == "Cylinder":
        return cylinder_mesh(float(geometry.radius), float(geometry.halfLength))
    if kind == "Sphere":
        return sphere_mesh(float(geometry.radius))
    if kind == "Capsule":
        return sphere_mesh(float(geometry.radius), half=float(geometry.halfLength))
    return None


def safe_name(name: str) -> str:
    """``name`` as a scene-node name: letters, digits and ``_-.`` kept, anything else ``_``
    (a ``/`` would open a new level of the scene tree)."""
    return "".join(c if c.isalnum() or c in "_-." else "_" for c in name)
