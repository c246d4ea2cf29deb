"""Closed solids from open surfaces, and the mesh queries the rest of the package makes.

The catalogue models are open surfaces (no inside), so :func:`_solid_proxy` rebuilds each one as
a **closed solid**: its surface is rasterised into voxels (pitch 0.8 to 2 cm, 1/120 of its
largest side), the shell thickened by one voxel, closed cavities and cells walled in on 5 of the
6 axis directions filled (a sofa's body, a drawer unit; not the space under a table or above a
seat), the boundary extracted by surface nets and decimated (quadric, fast-simplification, else
open3d) to at most ``max_faces`` triangles. Its signed distance is therefore meaningful (every
edge is shared by an even number of faces), which the collision metric and the occupancy grid
need; thin parts come out 1 to 2 cm thicker than modelled. (The catalogue scales the result once
more to its box: :mod:`scenemi.data.rooms.catalogue`.)

Also here, for the catalogue and the placement: deterministic surface samples of triangles
(:func:`_sample_triangles`) and open3d ray casting (:func:`_raycaster`, :func:`_o3`).
"""
from __future__ import annotations

import numpy as np


def _sample_triangles(tri: np.ndarray, step: float) -> np.ndarray:
    """Deterministic points on triangles (F, 3, 3): a barycentric grid no coarser than ``step``."""
    if len(tri) == 0:
        return np.zeros((0, 3))
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    longest = np.maximum.reduce([np.linalg.norm(b - a, axis=1), np.linalg.norm(c - b, axis=1),
                                 np.linalg.norm(a - c, axis=1)])
    k = np.maximum(1, np.ceil(longest / step).astype(np.int64))
    out = [tri.reshape(-1, 3)]
    for kk in np.unique(k):
        sel = k == kk
        i, j = np.meshgrid(np.arange(kk + 1), np.arange(kk + 1), indexing="ij")
        m = (i + j) <= kk
        u = (i[m] / kk)[None, :, None]
        w = (j[m] / kk)[None, :, None]
        A, B, C = a[sel][:, None], b[sel][:, None], c[sel][:, None]
        out.append((A + u * (B - A) + w * (C - A)).reshape(-1, 3))
    return np.concatenate(out)


def _fill_solid(occ: np.ndarray) -> np.ndarray:
    """Fill closed cavities, and cells walled in along at least 5 of the 6 axis directions."""
    from scipy import ndimage

    hits = np.zeros(occ.shape, np.int8)
    for ax in range(3):
        hits += np.maximum.accumulate(occ, axis=ax).astype(np.int8)
        hits += np.flip(np.maximum.accumulate(np.flip(occ, ax), axis=ax), ax).astype(np.int8)
    return occ | (hits >= 5) | ndimage.binary_fill_holes(occ)


def _surface_nets(occ: np.ndarray, origin: np.ndarray, pitch: float) -> tuple[np.ndarray, np.ndarray]:
    """Closed surface between occupied and empty voxel centres (naive surface nets).

    ``occ[i, j, k]`` is the voxel centred at ``origin + pitch * (i, j, k)``. One vertex per dual cell
    with mixed corners (the mean of its sign-changing edge midpoints), one quad per sign-changing
    edge, wound so the normal points out. The result is closed (every edge has an even number of
    faces), possibly non-manifold where voxels touch along an edge only.
    """
    occ = np.pad(occ, 1)
    origin = np.asarray(origin, float) - pitch
    nx, ny, nz = occ.shape
    o = occ.astype(np.int8)
    corners = sum(o[i:nx - 1 + i, j:ny - 1 + j, k:nz - 1 + k] for i in (0, 1) for j in (0, 1) for k in (0, 1))
    active = (corners > 0) & (corners < 8)
    cid = np.full(active.shape, -1, np.int64)
    cells = np.argwhere(active)
    cid[active] = np.arange(len(cells))
    acc = np.zeros((len(cells), 3))
    cnt = np.zeros(len(cells))
    I, Jc, K = cells.T
    for ax in range(3):
        others = [a for a in range(3) if a != ax]
        for d1 in (0, 1):
            for d2 in (0, 1):
                off0 = [0, 0, 0]
                off0[others[0]], off0[others[1]] = d1, d2
                off1 = list(off0)
                off1[ax] = 1
                ch = occ[I + off0[0], Jc + off0[1], K + off0[2]] != occ[I + off1[0], Jc + off1[1], K + off1[2]]
                mid = cells[ch] + np.asarray(off0, float) + 0.5 * np.eye(3)[ax]
                acc[ch] += mid
                cnt[ch] += 1
    verts = origin + acc / cnt[:, None] * pitch
    faces = []
    for ax in range(3):
        sl0 = [slice(None)] * 3
        sl1 = [slice(None)] * 3
        sl0[ax], sl1[ax] = slice(None, -1), slice(1, None)
        a0, a1 = occ[tuple(sl0)], occ[tuple(sl1)]
        e = np.argwhere(a0 != a1)
        inside_low = a0[tuple(e.T)]
        i, j, k = e.T
        if ax == 0:
            q = [(i, j - 1, k - 1), (i, j, k - 1), (i, j, k), (i, j - 1, k)]
        elif ax == 1:
            q = [(i - 1, j, k - 1), (i - 1, j, k), (i, j, k), (i, j, k - 1)]
        else:
            q = [(i - 1, j - 1, k), (i, j - 1, k), (i, j, k), (i - 1, j, k)]
        q = np.stack([cid[c] for c in q], 1)
        q[~inside_low] = q[~inside_low][:, ::-1]
        faces.append(np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]]))
    return verts, np.concatenate(faces)


def _odd_edges(faces: np.ndarray) -> int:
    """Edges with an odd number of faces (0 for a closed surface: parity inside tests work)."""
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, c = np.unique(e, axis=0, return_counts=True)
    return int((c % 2 == 1).sum())


def _clean(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop degenerate faces, pairs of faces on the same three vertices (decimation folds thin
    parts into such pairs; a parity inside test counts a coincident pair once) and unused vertices.
    Removing a pair keeps every edge's face count even."""
    f = np.asarray(f, np.int64)
    ok = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])
    f = f[ok]
    key = np.sort(f, axis=1)
    _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    if (cnt > 1).any():
        rank = np.zeros(len(f), np.int64)                 # occurrence number of each face in its group
        order = np.argsort(inv, kind="stable")
        starts = np.concatenate([[0], np.cumsum(cnt)[:-1]])
        rank[order] = np.arange(len(f)) - np.repeat(starts, cnt)
        keep = rank >= 2 * (cnt[inv] // 2)                # drop the first 2 * (c // 2) of each group
        f = f[keep]
    used, inv = np.unique(f.reshape(-1), return_inverse=True)
    return np.asarray(v, float)[used], inv.reshape(-1, 3)


def _outside_errors(v: np.ndarray, f: np.ndarray, n: int = 4000) -> int:
    """Points around the bounding box (1 to 30 cm outside it) that the ray-parity inside test of
    open3d calls inside: 0 for a sound closed mesh. A defect (an odd edge, a folded pair of faces)
    shows up along whole lines of rays, so it reaches these points too."""
    lo, hi = v.min(0), v.max(0)
    q = np.random.default_rng(0).uniform(lo - 0.3, hi + 0.3, (n, 3))
    q = q[((q < lo - 0.01) | (q > hi + 0.01)).any(1)]
    d = _raycaster(v, f).compute_signed_distance(_o3(q), nsamples=3).numpy()
    return int((d < 0).sum())


def _decimate(v: np.ndarray, f: np.ndarray, max_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """Quadric decimation to at most ``max_faces`` (fast-simplification, else open3d), kept closed:
    the first result with no open edge and no inside-test error around it; ValueError if none."""
    tries = []
    if len(f) <= max_faces:
        tries.append(lambda: (v, f))
    try:
        import fast_simplification

        tries.append(lambda: _clean(*fast_simplification.simplify(
            np.ascontiguousarray(v, np.float64), np.ascontiguousarray(f, np.int32), target_count=int(max_faces))))
    except ImportError:
        pass

    def o3d_decimate():
        import open3d as o3d

        m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(f.astype(np.int32)))
        m = m.simplify_quadric_decimation(int(max_faces))
        return _clean(np.asarray(m.vertices), np.asarray(m.triangles))

    tries.append(o3d_decimate)
    why = []
    for make in tries:
        dv, df = make()
        if len(df) == 0 or len(df) > max_faces:
            why.append(f"{len(df)} faces")
        elif _odd_edges(df):
            why.append(f"{_odd_edges(df)} open edges")
        elif _outside_errors(dv, df):
            why.append("inside test fails outside the object")
        else:
            return dv, df
    raise ValueError("no sound closed mesh after decimation (" + "; ".join(why) + ")")


def _solid_proxy(v: np.ndarray, f: np.ndarray, max_faces: int, pitch: float | None = None):
    """A closed, decimated solid around the surface (v, f) in the object frame; see the module doc."""
    from scipy import ndimage

    lo, hi = v.min(0), v.max(0)
    if pitch is None:
        pitch = float(np.clip((hi - lo).max() / 120.0, 0.008, 0.02))
    pts = _sample_triangles(v[f], 0.5 * pitch)
    org = lo - 2 * pitch
    idx = np.floor((pts - org) / pitch).astype(np.int64)
    occ = np.zeros(tuple(idx.max(0) + 3), bool)
    occ[tuple(idx.T)] = True
    occ = ndimage.binary_dilation(occ)
    occ = _fill_solid(occ)
    sv, sf = _surface_nets(occ, org + 0.5 * pitch, pitch)
    return _decimate(sv, sf, max_faces)


def _raycaster(v: np.ndarray, f: np.ndarray):
    import open3d as o3d

    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(o3d.core.Tensor(np.ascontiguousarray(v, np.float32)),
                     o3d.core.Tensor(np.ascontiguousarray(f, np.uint32)))
    return rc


def _o3(x):
    import open3d as o3d

    return o3d.core.Tensor(np.ascontiguousarray(x, np.float32))
