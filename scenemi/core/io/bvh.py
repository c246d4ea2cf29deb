"""BVH reading, forward kinematics and writing, at the raw file level (no retargeting).

Conventions
-----------
* Everything is in the file's own units and axes (Bandai Namco: centimetres, y up;
  the CMU cgspeed conversion: Acclaim units of 1/0.45 inch ~ 5.64 cm, y up).
* Joints are listed depth first, in the order they appear in the file; ``parents[j] < j``
  and the root has parent ``-1``.
* Rotations act on column vectors. A joint's rotation channels are *intrinsic* in the listed
  order: ``Zrotation Xrotation Yrotation`` gives ``R = Rz @ Rx @ Ry``. Angles are degrees in
  the file, radians nowhere outside :mod:`scenemi.core.rotations`.
* The local transform of a joint is a translation then its rotation. The translation is the
  joint's ``OFFSET``, except that position channels, where a joint has them, *replace* the
  matching offset component (this is how the Bandai Namco files use position channels on
  every joint; for a root with a zero offset it is the same as adding).
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from scenemi.errors import InputError
from scenemi.core.io import read_text
from scenemi.core.io.atomic import write_text
from scenemi.core.rotations import euler_to_matrix, matrix_to_euler

__all__ = ["BVH", "read_bvh", "bvh_global", "end_site_positions", "write_bvh", "CHANNEL_NAMES"]

CHANNEL_NAMES = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
_CANON = {c.lower(): c for c in CHANNEL_NAMES}


@dataclass
class BVH:
    """A parsed BVH file. ``motion`` columns follow the joints, each joint's channels in order."""

    names: list[str]
    parents: list[int]
    offsets: np.ndarray  # (J, 3) file units
    channels: list[list[str]]
    end_sites: dict[int, np.ndarray]
    frame_time: float
    motion: np.ndarray  # (T, C) float64
    path: str | None = field(default=None, repr=False)

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    @property
    def num_frames(self) -> int:
        return int(self.motion.shape[0])

    @property
    def num_joints(self) -> int:
        return len(self.names)

    def channel_slices(self) -> list[slice]:
        """Column range of each joint in ``motion``."""
        out, start = [], 0
        for ch in self.channels:
            out.append(slice(start, start + len(ch)))
            start += len(ch)
        return out


# ---------------------------------------------------------------- reading


def _parse_float(path, tok: str, lineno: int, what: str) -> float:
    try:
        v = float(tok)
    except ValueError:
        raise InputError(path, f"line {lineno}: {what}: cannot parse number {tok!r}") from None
    if not math.isfinite(v):
        raise InputError(path, f"line {lineno}: {what}: value {tok!r} is not finite")
    return v


def _parse_hierarchy(path, lines: list[str], end: int):
    """Parse lines[0:end] (everything before MOTION). Returns names, parents, offsets,
    channels, end_sites."""
    toks: list[tuple[str, int]] = []  # (token, 1-based line number)
    for i in range(end):
        for t in lines[i].split():
            toks.append((t, i + 1))
    if not toks or toks[0][0].upper() != "HIERARCHY":
        raise InputError(path, "not a BVH file (it does not start with HIERARCHY)")

    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[list[str]] = []
    end_sites: dict[int, np.ndarray] = {}
    seen: set[str] = set()
    stack: list[int] = []  # open blocks: joint index, or -2 for an End Site
    pending: int | None = None  # joint/end site declared, waiting for its '{'
    n = len(toks)
    i = 1
    roots = 0

    def need(k: int, what: str, line: int):
        if i + k > n:
            raise InputError(path, f"line {line}: file ends inside {what} (truncated hierarchy?)")

    while i < n:
        tok, line = toks[i]
        key = tok.upper()
        if key in ("ROOT", "JOINT"):
            if pending is not None:
                raise InputError(path, f"line {line}: expected '{{' before {tok}")
            if key == "ROOT":
                if stack:
                    raise InputError(path, f"line {line}: ROOT inside another joint (unbalanced braces?)")
                roots += 1
                if roots > 1:
                    raise InputError(path, f"line {line}: more than one ROOT is not supported")
            elif not stack or stack[-1] < 0:
                raise InputError(path, f"line {line}: JOINT outside a joint block (unbalanced braces?)")
            # the name is the rest of the line (minus a trailing '{')
            j = i + 1
            parts = []
            while j < n and toks[j][1] == line and toks[j][0] != "{":
                parts.append(toks[j][0])
                j += 1
            name = " ".join(parts)
            if not name:
                raise InputError(path, f"line {line}: {tok} without a name")
            if any(c in name for c in "{}") or name.upper() in ("OFFSET", "CHANNELS", "JOINT", "END"):
                raise InputError(path, f"line {line}: bad joint name {name!r}")
            if name in seen:
                raise InputError(path, f"line {line}: duplicate joint name {name!r}")
            seen.add(name)
            names.append(name)
            parents.append(stack[-1] if stack else -1)
            offsets.append([math.nan] * 3)
            channels.append([])
            pending = len(names) - 1
            i = j
        elif key == "END":
            if i + 1 >= n or toks[i + 1][0].upper() != "SITE":
                raise InputError(path, f"line {line}: expected 'End Site'")
            if pending is not None or not stack or stack[-1] < 0:
                raise InputError(path, f"line {line}: End Site outside a joint block (unbalanced braces?)")
            pending = -2
            i += 2
        elif tok == "{":
            if pending is None:
                raise InputError(path, f"line {line}: unexpected '{{' (unbalanced braces?)")
            stack.append(pending)
            pending = None
            i += 1
        elif tok == "}":
            if pending is not None:
                raise InputError(path, f"line {line}: '}}' before the block was opened")
            if not stack:
                raise InputError(path, f"line {line}: unbalanced braces: '}}' without a matching '{{'")
            top = stack.pop()
            if top >= 0 and any(math.isnan(v) for v in offsets[top]):
                raise InputError(path, f"line {line}: joint {names[top]!r} has no OFFSET")
            i += 1
        elif key == "OFFSET":
            if not stack or pending is not None:
                raise InputError(path, f"line {line}: OFFSET outside a joint block")
            need(3, "an OFFSET", line)
            vals = []
            for k in range(1, 4):
                t, ln = toks[i + k]
                if ln != line:
                    raise InputError(path, f"line {line}: OFFSET needs 3 values")
                vals.append(_parse_float(path, t, ln, "OFFSET"))
            if stack[-1] == -2:
                end_sites[_enclosing_joint(stack)] = np.array(vals, dtype=np.float64)
            else:
                offsets[stack[-1]] = vals
            i += 4
        elif key == "CHANNELS":
            if not stack or stack[-1] < 0 or pending is not None:
                raise InputError(path, f"line {line}: CHANNELS outside a joint block")
            need(1, "a CHANNELS line", line)
            t, ln = toks[i + 1]
            try:
                count = int(t)
            except ValueError:
                raise InputError(path, f"line {line}: CHANNELS count {t!r} is not an integer") from None
            if not 0 <= count <= 6:
                raise InputError(path, f"line {line}: CHANNELS count {count} (must be 0..6)")
            need(1 + count, "a CHANNELS line", line)
            chans = []
            for k in range(count):
                c, ln = toks[i + 2 + k]
                canon = _CANON.get(c.lower())
                if canon is None:
                    raise InputError(path, f"line {ln}: unknown channel {c!r} "
                                           f"(expected {count} of {', '.join(CHANNEL_NAMES)})")
                if canon in chans:
                    raise InputError(path, f"line {ln}: channel {canon} listed twice")
                chans.append(canon)
            j = stack[-1]
            if channels[j]:
                raise InputError(path, f"line {line}: joint {names[j]!r} has two CHANNELS lines")
            channels[j] = chans
            i += 2 + count
        else:
            raise InputError(path, f"line {line}: unexpected {tok!r} in the hierarchy")

    last_line = toks[-1][1]
    if pending is not None or stack:
        raise InputError(path, f"line {last_line}: unbalanced braces: {len(stack) + (pending is not None)} "
                               "block(s) not closed before MOTION")
    if not names:
        raise InputError(path, "no ROOT joint in the hierarchy")
    return names, parents, np.array(offsets, dtype=np.float64), channels, end_sites


def _enclosing_joint(stack: list[int]) -> int:
    for s in reversed(stack):
        if s >= 0:
            return s
    raise AssertionError("End Site without a joint")  # prevented by the parser


def _header_value(path, lines, idx: int, label: str) -> str:
    if idx >= len(lines):
        raise InputError(path, f"file ends before the '{label}' line (truncated?)")
    line = lines[idx].strip()
    if not line.lower().startswith(label.lower()):
        raise InputError(path, f"line {idx + 1}: expected '{label}', found {line[:40]!r}")
    return line[len(label):].strip()


def read_bvh(path: str | os.PathLike) -> BVH:
    """Parse a BVH file; every problem raises :class:`InputError` naming the file."""
    path = Path(path)
    text = read_text(path)
    lines = text.splitlines()
    motion_idx = None
    for k, ln in enumerate(lines):
        if ln.strip().upper() == "MOTION":
            motion_idx = k
            break
    if motion_idx is None:
        if not any(ln.strip() for ln in lines):
            raise InputError(path, "empty file")
        first = next(ln.strip() for ln in lines if ln.strip())
        if first.upper() != "HIERARCHY":
            raise InputError(path, "not a BVH file (it does not start with HIERARCHY)")
        raise InputError(path, "no MOTION section (truncated file?)")
    names, parents, offsets, channels, end_sites = _parse_hierarchy(path, lines, motion_idx)

    v = _header_value(path, lines, motion_idx + 1, "Frames:")
    try:
        n_frames = int(v)
    except ValueError:
        raise InputError(path, f"line {motion_idx + 2}: bad frame count {v!r}") from None
    if n_frames <= 0:
        raise InputError(path, f"line {motion_idx + 2}: the file has zero frames" if n_frames == 0
                         else f"line {motion_idx + 2}: negative frame count {n_frames}")
    v = _header_value(path, lines, motion_idx + 2, "Frame Time:")
    try:
        frame_time = float(v)
    except ValueError:
        raise InputError(path, f"line {motion_idx + 3}: bad Frame Time {v!r}") from None
    if not math.isfinite(frame_time) or frame_time <= 0:
        raise InputError(path, f"line {motion_idx + 3}: Frame Time must be > 0, found {v!r}")

    first = motion_idx + 3  # 0-based index of the first frame line
    body = lines[first:]
    while body and not body[-1].strip():
        body.pop()
    n_chan = sum(len(c) for c in channels)
    if len(body) < n_frames:
        raise InputError(path, f"truncated file: 'Frames: {n_frames}' but only {len(body)} frame lines")
    if len(body) > n_frames:
        raise InputError(path, f"line {first + n_frames + 1}: 'Frames: {n_frames}' but the file has "
                               f"{len(body)} frame lines")
    split = [ln.split() for ln in body]
    counts = np.fromiter((len(s) for s in split), dtype=np.int64, count=len(split))
    bad = np.flatnonzero(counts != n_chan)
    if bad.size:
        b = int(bad[0])
        hint = " (file cut short?)" if b == len(body) - 1 and counts[b] < n_chan else ""
        raise InputError(path, f"line {first + b + 1}: expected {n_chan} values, found {int(counts[b])}{hint}")
    if n_chan == 0:
        motion = np.zeros((n_frames, 0))
    else:
        flat = [t for s in split for t in s]
        try:
            motion = np.array(flat, dtype=np.float64).reshape(n_frames, n_chan)
        except ValueError:
            for r, s in enumerate(split):
                for c, t in enumerate(s):
                    try:
                        float(t)
                    except ValueError:
                        raise InputError(path, f"line {first + r + 1}: value {c + 1}: cannot parse "
                                               f"number {t!r}") from None
            raise InputError(path, "cannot parse the motion block") from None  # pragma: no cover
    finite = np.isfinite(motion)
    if not finite.all():
        r, c = np.argwhere(~finite)[0]
        raise InputError(path, f"line {first + int(r) + 1}: value {int(c) + 1} is {split[r][c]!r} "
                               "(NaN/inf not allowed)")
    return BVH(names=names, parents=parents, offsets=offsets, channels=channels, end_sites=end_sites,
               frame_time=frame_time, motion=motion, path=os.fspath(path))


# ---------------------------------------------------------------- kinematics


def local_transforms(bvh: BVH) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame local translations (T,J,3) and rotations (T,J,3,3) of every joint."""
    T, J = bvh.motion.shape[0], len(bvh.names)
    trans = np.broadcast_to(bvh.offsets, (T, J, 3)).copy()
    rot = np.broadcast_to(np.eye(3), (T, J, 3, 3)).copy()
    groups: dict[str, tuple[list[int], list[list[int]]]] = {}
    for j, (chans, sl) in enumerate(zip(bvh.channels, bvh.channel_slices())):
        rcols, order = [], ""
        for k, c in enumerate(chans):
            col = sl.start + k
            if c.endswith("position"):
                trans[:, j, "XYZ".index(c[0])] = bvh.motion[:, col]
            else:
                rcols.append(col)
                order += c[0]
        if order:
            g = groups.setdefault(order, ([], []))
            g[0].append(j)
            g[1].append(rcols)
    for order, (joints, cols) in groups.items():
        ang = np.deg2rad(bvh.motion[:, np.array(cols)])  # (T, n, len(order))
        rot[:, joints] = euler_to_matrix(ang, order)
    return trans, rot


def bvh_global(bvh: BVH) -> tuple[np.ndarray, np.ndarray]:
    """Global joint positions (T,J,3) in file units and axes, and global rotations (T,J,3,3)."""
    trans, rot = local_transforms(bvh)
    T, J = trans.shape[:2]
    pos = np.empty((T, J, 3))
    glob = np.empty((T, J, 3, 3))
    for j, p in enumerate(bvh.parents):
        if p < 0:
            pos[:, j] = trans[:, j]
            glob[:, j] = rot[:, j]
        else:
            pos[:, j] = pos[:, p] + np.einsum("tab,tb->ta", glob[:, p], trans[:, j])
            glob[:, j] = glob[:, p] @ rot[:, j]
    return pos, glob


def end_site_positions(bvh: BVH, positions: np.ndarray, rotations: np.ndarray) -> dict[int, np.ndarray]:
    """Global position (T,3) of each End Site, keyed by the joint that carries it."""
    return {j: positions[:, j] + rotations[:, j] @ off for j, off in bvh.end_sites.items()}


# ---------------------------------------------------------------- writing


def _depth_first(parents: list[int], path) -> list[int]:
    J = len(parents)
    children: list[list[int]] = [[] for _ in range(J)]
    roots = []
    for j, p in enumerate(parents):
        if p == -1:
            roots.append(j)
        elif 0 <= p < J and p != j:
            children[p].append(j)
        else:
            raise InputError(path, f"joint {j}: bad parent index {p}")
    if len(roots) != 1:
        raise InputError(path, f"need exactly one root joint (parent -1), found {len(roots)}")
    order, stack = [], [roots[0]]
    while stack:
        j = stack.pop()
        order.append(j)
        stack.extend(reversed(children[j]))
    if len(order) != J:
        raise InputError(path, "the parents contain a cycle or joints not connected to the root")
    return order


def write_bvh(path: str | os.PathLike, names, parents, offsets, root_positions, local_rotmats,
              frame_time: float, order: str = "ZXY", end_sites: dict | None = None,
              precision: int = 6) -> None:
    """Write a standard BVH: 6 channels on the root, 3 rotation channels on every other joint.

    ``offsets`` (J,3) and ``root_positions`` (T,3) are in file units; ``local_rotmats`` (T,J,3,3)
    are local rotations (column-vector convention); ``order`` is the intrinsic Euler order of
    the rotation channels. Each leaf gets an End Site (``end_sites[j]``, or 25 % of its own
    offset, along the last bone). Joints are written depth first (children in index order);
    when the input order already is depth first it is kept. All inputs are checked before
    anything is written, and the file is written atomically.
    """
    names = list(names)
    parents = [int(p) for p in parents]
    J = len(names)
    offsets = np.asarray(offsets, dtype=np.float64)
    root_positions = np.asarray(root_positions, dtype=np.float64)
    local_rotmats = np.asarray(local_rotmats, dtype=np.float64)
    order = order.upper()
    if sorted(order) != ["X", "Y", "Z"]:
        raise InputError(path, f"unsupported Euler order {order!r}")
    if len(parents) != J or len(set(names)) != J or any(not n or any(c.isspace() or c in "{}" for c in n)
                                                        for n in names):
        raise InputError(path, "names must be unique, non-empty, without spaces or braces, one per parent")
    if offsets.shape != (J, 3):
        raise InputError(path, f"offsets must have shape ({J}, 3), got {offsets.shape}")
    if local_rotmats.ndim != 4 or local_rotmats.shape[1:] != (J, 3, 3) or local_rotmats.shape[0] < 1:
        raise InputError(path, f"local_rotmats must have shape (T, {J}, 3, 3), got {local_rotmats.shape}")
    T = local_rotmats.shape[0]
    if root_positions.shape != (T, 3):
        raise InputError(path, f"root_positions must have shape ({T}, 3), got {root_positions.shape}")
    if not (math.isfinite(frame_time) and frame_time > 0):
        raise InputError(path, f"frame_time must be > 0, got {frame_time}")
    end_sites = {} if end_sites is None else {int(k): np.asarray(v, dtype=np.float64) for k, v in end_sites.items()}
    for name, arr in (("offsets", offsets), ("root_positions", root_positions),
                      ("local_rotmats", local_rotmats), *((f"end_sites[{k}]", v) for k, v in end_sites.items())):
        if not np.isfinite(arr).all():
            raise InputError(path, f"{name} contains NaN or inf")
    err = np.abs(np.swapaxes(local_rotmats, -1, -2) @ local_rotmats - np.eye(3)).max()
    if err > 1e-4 or (np.linalg.det(local_rotmats) <= 0).any():
        raise InputError(path, f"local_rotmats are not rotation matrices (|R^T R - I| = {err:.2g})")
    dfs = _depth_first(parents, path)

    angles = np.rad2deg(matrix_to_euler(local_rotmats[:, dfs], order))  # (T, J, 3)
    cols = [root_positions, angles.reshape(T, -1)]
    motion = np.concatenate(cols, axis=1)

    fmt = f"{{:.{precision}f}}"

    def vec(v) -> str:
        return " ".join(fmt.format(x) for x in v)

    has_child = {p for p in parents if p >= 0}
    rot_ch = " ".join(f"{a}rotation" for a in order)
    out = ["HIERARCHY"]
    open_: list[int] = []  # joints whose block is open, outermost first

    def close_top():
        j = open_.pop()
        ind = "\t" * len(open_)
        if j not in has_child:
            es = end_sites.get(j, 0.25 * offsets[j])
            out.extend([f"{ind}\tEnd Site", f"{ind}\t{{", f"{ind}\t\tOFFSET {vec(es)}", f"{ind}\t}}"])
        out.append(f"{ind}}}")

    for j in dfs:
        while open_ and open_[-1] != parents[j]:
            close_top()
        ind = "\t" * len(open_)
        out.append(f"{ind}{'ROOT' if parents[j] < 0 else 'JOINT'} {names[j]}")
        out.append(f"{ind}{{")
        out.append(f"{ind}\tOFFSET {vec(offsets[j])}")
        if parents[j] < 0:
            out.append(f"{ind}\tCHANNELS 6 Xposition Yposition Zposition {rot_ch}")
        else:
            out.append(f"{ind}\tCHANNELS 3 {rot_ch}")
        open_.append(j)
    while open_:
        close_top()
    out += ["MOTION", f"Frames: {T}", f"Frame Time: {frame_time:.10g}"]
    row_fmt = " ".join([f"%.{precision}f"] * motion.shape[1])
    body = "\n".join(row_fmt % tuple(r) for r in motion.tolist())
    write_text(path, "\n".join(out) + "\n" + body + "\n")
