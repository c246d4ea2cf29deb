"""A licence-free body surface rigged to the SMPL 22-joint skeleton, posed by linear blend skinning.

The shipped asset ``assets/body_smpl22.npz`` (built by ``scripts/build_body_asset.py`` from the
CC0 Anny/MakeHuman body) is a closed ~4,000-vertex neutral adult in the canonical T-pose (y up,
facing +z, left side +x, metres, pelvis joint at the origin), with at most 4 joint influences per
vertex and 64 anchor vertices spread over the surface by farthest-point sampling.

Posing follows :func:`scenemi.core.skeleton.forward_kinematics`: ``local_rotmats[..., 0]`` is
``global_orient`` and ``transl`` is the world position of the pelvis joint.  With a subject
:class:`~scenemi.core.skeleton.Skeleton` the surface follows the subject's joints: joint ``j`` carries
its vertices by ``x -> R_j (x - r_j) + p_j``, with ``(p_j, R_j)`` the subject's posed joint and
``r_j`` the mesh's own rest joint.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from scenemi.errors import InputError
from scenemi.core.skeleton import NUM_JOINTS, PARENTS, Skeleton, forward_kinematics

ASSET_DIR = Path(__file__).resolve().parents[1] / "assets"
DEFAULT_ASSET = ASSET_DIR / "body_smpl22.npz"
NUM_ANCHORS = 64
DEFAULT_CHUNK = 256   # frames per step; small chunks stay in cache on a CPU

_FIELDS = ("vertices", "faces", "skin_indices", "skin_weights", "rest_joints", "anchors", "meta")


@dataclass(frozen=True, eq=False)
class BodyModel:
    vertices: torch.Tensor      # (V, 3) float32 rest (T-pose) vertices, canonical frame
    faces: torch.Tensor         # (F, 3) int64
    skin_indices: torch.Tensor  # (V, K) int64 joint index of each influence (K <= 4)
    skin_weights: torch.Tensor  # (V, K) float32, rows sum to 1
    rest_joints: torch.Tensor   # (22, 3) float32, the mesh's own rest joints; [0] = origin
    anchors: torch.Tensor       # (64,) int64 vertex indices
    meta: dict
    path: str | None = None
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    # ------------------------------------------------------------------ loading
    @classmethod
    def load(cls, path: str | os.PathLike | None = None) -> "BodyModel":
        """Load a body asset (default: the shipped ``assets/body_smpl22.npz``)."""
        path = Path(DEFAULT_ASSET if path is None else path)
        if not path.is_file():
            raise InputError(path, "body asset not found" + (
                " (rebuild it with scripts/build_body_asset.py)" if path == DEFAULT_ASSET else ""))
        try:
            with np.load(path, allow_pickle=False) as z:
                missing = [k for k in _FIELDS if k not in z.files]
                if missing:
                    raise InputError(path, f"not a body asset: missing arrays {missing}")
                arr = {k: np.asarray(z[k]) for k in _FIELDS}
        except InputError:
            raise
        except Exception as exc:  # zipfile.BadZipFile, ValueError, OSError, EOFError ...
            raise InputError(path, f"unreadable body asset ({type(exc).__name__}: {exc})") from exc
        return cls._from_arrays(arr, path)

    @classmethod
    def _from_arrays(cls, a: dict, path: Path) -> "BodyModel":
        def bad(msg: str):
            return InputError(path, f"malformed body asset: {msg}")

        v, f, si, sw, rj, an = (a[k] for k in _FIELDS[:-1])
        if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4 or not np.issubdtype(v.dtype, np.floating):
            raise bad(f"vertices must be float (V, 3), got {v.dtype} {v.shape}")
        if not np.isfinite(v).all():
            raise bad("vertices are not finite")
        nv = len(v)
        if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0 or not np.issubdtype(f.dtype, np.integer):
            raise bad(f"faces must be integer (F, 3), got {f.dtype} {f.shape}")
        if f.min() < 0 or f.max() >= nv:
            raise bad(f"face indices outside [0, {nv})")
        if si.shape != sw.shape or si.ndim != 2 or si.shape[0] != nv or not 1 <= si.shape[1] <= 8:
            raise bad(f"skin_indices {si.shape} / skin_weights {sw.shape} must both be (V={nv}, K<=8)")
        if not np.issubdtype(si.dtype, np.integer) or si.min() < 0 or si.max() >= NUM_JOINTS:
            raise bad(f"skin_indices must be integers in [0, {NUM_JOINTS})")
        if not np.isfinite(sw).all() or (sw < 0).any() or not np.allclose(sw.sum(1), 1.0, atol=1e-4):
            raise bad("skin_weights must be non-negative and sum to 1 per vertex")
        if rj.shape != (NUM_JOINTS, 3) or not np.isfinite(rj).all():
            raise bad(f"rest_joints must be finite (22, 3), got {rj.shape}")
        if an.ndim != 1 or len(an) == 0 or not np.issubdtype(an.dtype, np.integer) \
                or an.min() < 0 or an.max() >= nv:
            raise bad(f"anchors must be vertex indices in [0, {nv})")
        try:
            meta = json.loads(str(a["meta"]))
            if not isinstance(meta, dict):
                raise ValueError("not an object")
        except ValueError as exc:
            raise bad(f"meta is not a JSON object ({exc})") from exc
        return cls(
            vertices=torch.from_numpy(v.astype(np.float32)),
            faces=torch.from_numpy(f.astype(np.int64)),
            skin_indices=torch.from_numpy(si.astype(np.int64)),
            skin_weights=torch.from_numpy(sw.astype(np.float32)),
            rest_joints=torch.from_numpy(rj.astype(np.float32)),
            anchors=torch.from_numpy(an.astype(np.int64)),
            meta=meta,
            path=os.fspath(path),
        )

    # ------------------------------------------------------------------ properties
    @property
    def num_vertices(self) -> int:
        return int(self.vertices.shape[0])

    def skeleton(self) -> Skeleton:
        """The mesh's own rest skeleton."""
        return Skeleton.from_rest_joints(self.rest_joints.double().numpy())

    def height(self) -> float:
        """Standing height of the rest mesh (lowest to highest vertex), metres."""
        y = self.vertices[:, 1]
        return float(y.max() - y.min())

    def to(self, device: torch.device | str) -> "BodyModel":
        """A copy with every tensor on ``device``."""
        return BodyModel(**{k: getattr(self, k).to(device) for k in _FIELDS[:-1]}, meta=self.meta, path=self.path)

    # ------------------------------------------------------------------ posing
    def joint_transforms(self, local_rotmats, transl, skeleton=None):
        """Per-joint skinning transforms: rotations (..., 22, 3, 3) and translations (..., 22, 3).

        ``A_j = [R_j, p_j - R_j @ r_j]`` with (p_j, R_j) from :func:`forward_kinematics` on the
        subject skeleton (default: the mesh's own) and r_j the mesh's rest joints.
        """
        local_rotmats, transl, _ = _as_tensors(local_rotmats, transl)
        dtype, device = local_rotmats.dtype, local_rotmats.device
        offsets = self._offsets(skeleton, dtype, device)
        joints, glob = forward_kinematics(local_rotmats, transl, offsets)
        rest = self.rest_joints.to(device=device, dtype=dtype)
        t = joints - (glob @ rest[:, :, None])[..., 0]
        return glob, t

    def pose(self, local_rotmats, transl, skeleton=None, *, chunk: int = DEFAULT_CHUNK):
        """Posed vertices (..., V, 3) by linear blend skinning.

        Args:
            local_rotmats: (..., 22, 3, 3) local joint rotations, [..., 0] = global_orient.
            transl: (..., 3) world position of the pelvis joint.
            skeleton: the subject's :class:`Skeleton` (or its (22, 3) offsets); None = the mesh's own.
            chunk: frames posed at a time (bounds the temporary memory).
        Numpy in -> numpy out; torch in -> torch out (differentiable).
        """
        return self._skin(local_rotmats, transl, skeleton, None, chunk)

    def anchor_points(self, local_rotmats, transl, skeleton=None, *, chunk: int = DEFAULT_CHUNK):
        """Posed anchor vertices (..., 64, 3); cheap, only the anchors are skinned."""
        return self._skin(local_rotmats, transl, skeleton, self.anchors, chunk)

    def _offsets(self, skeleton, dtype, device) -> torch.Tensor:
        if skeleton is None:
            rest = self.rest_joints
            off = torch.cat([torch.zeros_like(rest[:1]), rest[1:] - rest[list(PARENTS[1:])]], 0)
        elif isinstance(skeleton, Skeleton):
            off = torch.from_numpy(skeleton.offsets)
        else:
            off = torch.as_tensor(skeleton)
            if off.shape[-2:] != (NUM_JOINTS, 3):
                raise ValueError(f"skeleton offsets must be (..., 22, 3), got {tuple(off.shape)}")
        return off.to(device=device, dtype=dtype)

    def _skin_matrix(self, vertex_ids, dtype, device) -> torch.Tensor:
        """The constant sparse map from per-joint transforms to posed vertices.

        x_v = sum_k w_vk A_{j_vk} [r_v; 1] is linear in the 22 (3 x 4) transforms A_j, so with
        A laid out as (22 * 4, 3) rows, x = S @ A where S[v, 4 j + c] = sum_k [j_vk = j] w_vk [r_v; 1]_c:
        a (V, 88) matrix with at most 4 * 4 non-zeros a row.
        """
        key = ("all" if vertex_ids is None else "anchors", dtype, str(device))
        S = self._cache.get(key)
        if S is None:
            v, idx, w = self.vertices.cpu(), self.skin_indices.cpu(), self.skin_weights.cpu()
            if vertex_ids is not None:
                vertex_ids = vertex_ids.cpu()
                v, idx, w = v[vertex_ids], idx[vertex_ids], w[vertex_ids]
            n, k = idx.shape                                    # built on the CPU, then moved
            vh = torch.cat([v, torch.ones_like(v[:, :1])], 1).double()            # (n, 4)
            rows = torch.arange(n)[:, None, None].expand(n, k, 4)
            cols = idx[:, :, None] * 4 + torch.arange(4)                            # (n, k, 4)
            vals = w.double()[:, :, None] * vh[:, None, :]
            keep = (vals != 0).reshape(-1)
            S = torch.sparse_coo_tensor(
                torch.stack([rows.reshape(-1), cols.reshape(-1)])[:, keep], vals.reshape(-1)[keep],
                (n, NUM_JOINTS * 4), check_invariants=True,
            ).coalesce()
            if vertex_ids is not None:                                              # few rows: dense
                S = S.to_dense()
            S = S.to(device=device, dtype=dtype)
            self._cache[key] = S
        return S

    def _skin(self, local_rotmats, transl, skeleton, vertex_ids, chunk):
        local_rotmats, transl, is_np = _as_tensors(local_rotmats, transl)
        dtype, device = local_rotmats.dtype, local_rotmats.device
        batch = torch.broadcast_shapes(local_rotmats.shape[:-3], transl.shape[:-1])
        local_rotmats = local_rotmats.expand(batch + (NUM_JOINTS, 3, 3)).reshape(-1, NUM_JOINTS, 3, 3)
        transl = transl.expand(batch + (3,)).reshape(-1, 3)
        offsets = self._offsets(skeleton, dtype, device)
        per_frame_offsets = offsets.dim() > 2
        if per_frame_offsets:
            offsets = offsets.expand(batch + (NUM_JOINTS, 3)).reshape(-1, NUM_JOINTS, 3)
        S = self._skin_matrix(vertex_ids, dtype, device)
        rest = self.rest_joints.to(device=device, dtype=dtype)
        nv = S.shape[0]

        n = local_rotmats.shape[0]
        chunk = max(1, int(chunk))
        # written chunk by chunk into one buffer (no concatenation copy); differentiable
        res = local_rotmats.new_empty((n, nv, 3))
        for s in range(0, n, chunk):
            e = min(n, s + chunk)
            b = e - s
            off = offsets[s:e] if per_frame_offsets else offsets
            joints, glob = forward_kinematics(local_rotmats[s:e], transl[s:e], off)
            t = joints - (glob @ rest[:, :, None])[..., 0]                         # (b, 22, 3)
            A = torch.cat([glob, t[..., None]], -1)                                # (b, 22, 3, 4)
            A = A.permute(1, 3, 0, 2).reshape(NUM_JOINTS * 4, b * 3)              # (88, b * 3)
            x = torch.sparse.mm(S, A) if S.is_sparse else S @ A                   # (V, b * 3)
            res[s:e] = x.reshape(nv, b, 3).transpose(0, 1)
        res = res.reshape(batch + (nv, 3))
        return res.detach().cpu().numpy() if is_np else res


def _as_tensors(local_rotmats, transl):
    """Tensors in the rotations' float dtype (float32 or float64) and device."""
    is_np = isinstance(local_rotmats, np.ndarray) or isinstance(transl, np.ndarray)
    R = torch.as_tensor(local_rotmats)
    if R.shape[-3:] != (NUM_JOINTS, 3, 3):
        raise ValueError(f"local_rotmats must be (..., 22, 3, 3), got {tuple(R.shape)}")
    dtype = R.dtype if R.dtype in (torch.float32, torch.float64) else torch.float32
    t = torch.as_tensor(transl, device=R.device)
    if t.shape[-1:] != (3,):
        raise ValueError(f"transl must be (..., 3), got {tuple(t.shape)}")
    return R.to(dtype), t.to(dtype), is_np
