"""Rotation conversions (torch, batched over any leading dims).

Conventions: matrices act on column vectors (``v' = R @ v``); quaternions are
``(w, x, y, z)``; the 6D representation (Zhou et al. 2019) is the first two
*columns* of the matrix, stored column after column ``(r00, r10, r20, r01, r11, r21)``.
Every function accepts numpy arrays too and then returns numpy (see ``_np_compat``).
"""
from __future__ import annotations

import functools

import numpy as np
import torch

_EPS = 1e-8


def _np_compat(fn):
    """Let a torch function take and return numpy arrays (float64 kept)."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        is_np = any(isinstance(a, np.ndarray) for a in args)
        if not is_np:
            return fn(*args, **kwargs)
        targs = [torch.from_numpy(np.ascontiguousarray(a)) if isinstance(a, np.ndarray) else a for a in args]
        out = fn(*targs, **kwargs)
        return out.numpy() if isinstance(out, torch.Tensor) else out

    return wrapper


@_np_compat
def axis_angle_to_matrix(aa: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula, with a Taylor expansion near angle 0 so the gradient stays finite."""
    theta2 = (aa * aa).sum(-1, keepdim=True)
    theta = torch.sqrt(theta2.clamp_min(_EPS * _EPS))
    small = theta2 < 1e-8
    # sin(t)/t and (1-cos t)/t^2 with their series where t is tiny
    a = torch.where(small, 1.0 - theta2 / 6.0, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(theta)) / (theta * theta))
    x, y, z = aa.unbind(-1)
    zero = torch.zeros_like(x)
    K = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], -1).reshape(aa.shape[:-1] + (3, 3))
    eye = torch.eye(3, dtype=aa.dtype, device=aa.device).expand(K.shape)
    return eye + a[..., None] * K + b[..., None] * (K @ K)


@_np_compat
def matrix_to_quaternion(R: torch.Tensor) -> torch.Tensor:
    """Shepperd's method: pick the largest of 4 candidates, stable near angle pi."""
    m00, m01, m02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    m10, m11, m12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    m20, m21, m22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    cand = torch.stack(
        [
            1.0 + m00 + m11 + m22,
            1.0 + m00 - m11 - m22,
            1.0 - m00 + m11 - m22,
            1.0 - m00 - m11 + m22,
        ],
        -1,
    )
    q_w = torch.stack([cand[..., 0], m21 - m12, m02 - m20, m10 - m01], -1)
    q_x = torch.stack([m21 - m12, cand[..., 1], m10 + m01, m02 + m20], -1)
    q_y = torch.stack([m02 - m20, m10 + m01, cand[..., 2], m21 + m12], -1)
    q_z = torch.stack([m10 - m01, m20 + m02, m21 + m12, cand[..., 3]], -1)
    allq = torch.stack([q_w, q_x, q_y, q_z], -2)  # (...,4,4)
    best = cand.argmax(-1)
    q = torch.gather(allq, -2, best[..., None, None].expand(best.shape + (1, 4))).squeeze(-2)
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    # canonical sign: w >= 0
    return torch.where(q[..., :1] < 0, -q, q)


@_np_compat
def quaternion_to_matrix(q: torch.Tensor) -> torch.Tensor:
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        -1,
    ).reshape(q.shape[:-1] + (3, 3))


@_np_compat
def quaternion_to_axis_angle(q: torch.Tensor) -> torch.Tensor:
    """Uses atan2 on (|v|, w): accurate for angles near 0 and near pi alike."""
    q = torch.where(q[..., :1] < 0, -q, q)
    v = q[..., 1:]
    s = v.norm(dim=-1, keepdim=True)
    angle = 2.0 * torch.atan2(s, q[..., :1])
    scale = torch.where(s < 1e-8, 2.0 / q[..., :1].clamp_min(_EPS), angle / s.clamp_min(1e-12))
    return v * scale


@_np_compat
def axis_angle_to_quaternion(aa: torch.Tensor) -> torch.Tensor:
    angle = aa.norm(dim=-1, keepdim=True)
    half = 0.5 * angle
    small = angle < 1e-6
    k = torch.where(small, 0.5 - angle * angle / 48.0, torch.sin(half) / angle.clamp_min(1e-12))
    return torch.cat([torch.cos(half), aa * k], -1)


@_np_compat
def matrix_to_axis_angle(R: torch.Tensor) -> torch.Tensor:
    return quaternion_to_axis_angle(matrix_to_quaternion(R))


@_np_compat
def matrix_to_rot6d(R: torch.Tensor) -> torch.Tensor:
    return R[..., :, :2].transpose(-1, -2).reshape(R.shape[:-2] + (6,))


@_np_compat
def rot6d_to_matrix(d6: torch.Tensor) -> torch.Tensor:
    """Gram-Schmidt on the two stored columns (Zhou et al. 2019)."""
    a1, a2 = d6[..., :3], d6[..., 3:]
    b1 = a1 / a1.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    a2 = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    b2 = a2 / a2.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    b3 = torch.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], -1)


@_np_compat
def axis_angle_to_rot6d(aa: torch.Tensor) -> torch.Tensor:
    return matrix_to_rot6d(axis_angle_to_matrix(aa))


@_np_compat
def rot6d_to_axis_angle(d6: torch.Tensor) -> torch.Tensor:
    return matrix_to_axis_angle(rot6d_to_matrix(d6))


@_np_compat
def rotation_between(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """The smallest rotation taking direction ``a`` to direction ``b`` (both (...,3)).

    For opposite vectors any perpendicular axis is valid; we pick one that is stable.
    """
    a = a / a.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    b = b / b.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    v = torch.cross(a, b, dim=-1)
    c = (a * b).sum(-1, keepdim=True)
    # half-angle quaternion (1 + c, v), normalised; degenerate when c == -1
    q = torch.cat([1.0 + c, v], -1)
    opposite = (1.0 + c) < 1e-7
    # a perpendicular axis: cross with the coordinate axis least aligned with a
    ex = torch.zeros_like(a)
    idx = a.abs().argmin(-1, keepdim=True)
    ex.scatter_(-1, idx, 1.0)
    perp = torch.cross(a, ex, dim=-1)
    perp = perp / perp.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    q = torch.where(opposite, torch.cat([torch.zeros_like(c), perp], -1), q)
    return quaternion_to_matrix(q)


@_np_compat
def euler_to_matrix(angles: torch.Tensor, order: str) -> torch.Tensor:
    """Intrinsic rotations as in BVH: ``order='ZXY'`` means R = Rz @ Rx @ Ry (angles in radians,
    last dim ordered like ``order``)."""
    mats = []
    for i, ax in enumerate(order.upper()):
        t = angles[..., i]
        c, s = torch.cos(t), torch.sin(t)
        o, z = torch.ones_like(t), torch.zeros_like(t)
        if ax == "X":
            m = [o, z, z, z, c, -s, z, s, c]
        elif ax == "Y":
            m = [c, z, s, z, o, z, -s, z, c]
        elif ax == "Z":
            m = [c, -s, z, s, c, z, z, z, o]
        else:
            raise ValueError(f"unknown rotation axis {ax!r} in order {order!r}")
        mats.append(torch.stack(m, -1).reshape(t.shape + (3, 3)))
    R = mats[0]
    for m in mats[1:]:
        R = R @ m
    return R


@_np_compat
def matrix_to_euler(R: torch.Tensor, order: str) -> torch.Tensor:
    """Inverse of :func:`euler_to_matrix` for the Tait-Bryan orders (XYZ, ZXY, ...), radians."""
    order = order.upper()
    if sorted(order) != ["X", "Y", "Z"]:
        raise ValueError(f"unsupported Euler order {order!r}")
    i, j, k = ("XYZ".index(a) for a in order)
    # sign of the permutation (i, j, k)
    sign = 1.0 if (i, j, k) in ((0, 1, 2), (1, 2, 0), (2, 0, 1)) else -1.0
    # R = R_i(a) R_j(b) R_k(c): R[i,k] = sign * sin(b)
    sb = (sign * R[..., i, k]).clamp(-1.0, 1.0)
    b = torch.asin(sb)
    a = torch.atan2(-sign * R[..., j, k], R[..., k, k])
    c = torch.atan2(-sign * R[..., i, j], R[..., i, i])
    # gimbal lock (|cos b| ~ 0): put everything in a, c = 0
    lock = (1.0 - sb.abs()) < 1e-9
    a_lock = torch.atan2(sign * R[..., k, j], R[..., j, j])
    a = torch.where(lock, a_lock, a)
    c = torch.where(lock, torch.zeros_like(c), c)
    return torch.stack([a, b, c], -1)
