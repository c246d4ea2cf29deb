"""Acclaim ASF (skeleton) / AMC (motion) reading and forward kinematics (CMU, HDM05).

Conventions
-----------
* ``ASF.names`` are the bones of ``:bonedata`` in file order (the root is *not* among them);
  ``ASF.parents[i]`` indexes ``names``, ``-1`` meaning "attached to the root".
* Lengths in :class:`ASF` / :class:`AMC` are raw file values; :func:`asf_amc_global` returns
  metres: ``metres = value / units['length'] * 0.0254`` (``:units length 0.45`` -> 1 unit =
  0.056444 m, as in CMU and HDM05). Axes are the ASF's own (CMU/HDM05: y up).
* Rotations act on column vectors. An Acclaim order such as ``XYZ`` (an ``axis`` order, the
  root ``order``, or a ``dof rx ry rz`` line) means "rotate about X first, then Y, then Z" in
  fixed axes, i.e. ``R = Rz @ Ry @ Rx`` (the row-vector ``Mx My Mz`` of the Acclaim spec, and
  ``euler2mat`` with ``sxyz`` in the well-known ``amc_parser.py``).
* Kinematics: for each bone ``C = R(axis)``, ``M = R(dof values)``, ``L = C M C^-1``,
  ``G = G_parent @ L``; the bone *ends* at ``start + G @ (direction * length)``. The root:
  ``G_root = C_root M_root C_root^-1`` with ``C_root`` from ``orientation`` (in the ``axis``
  order) and ``M_root`` from the AMC root rotation (in the ``order`` order); its position is
  the AMC root translation (taken as absolute, as in CMU/HDM05 whose ASF ``position`` is 0).
"""
from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from scenemi.errors import InputError
from scenemi.core.io import read_text
from scenemi.core.rotations import euler_to_matrix

__all__ = ["ASF", "AMC", "read_asf", "read_amc", "asf_amc_global", "INCH"]

INCH = 0.0254
_ROT_DOFS = ("rx", "ry", "rz")
_ALL_DOFS = ("rx", "ry", "rz", "tx", "ty", "tz", "l")
_LIMIT_RE = re.compile(r"\(\s*([^\s()]+)\s+([^\s()]+)\s*\)")


@dataclass
class ASF:
    names: list[str]
    parents: list[int]  # index into names; -1 = child of the root
    direction: np.ndarray  # (N, 3) unit vectors in the ASF's global axes
    length: np.ndarray  # (N,) file length units
    axis: np.ndarray  # (N, 3) degrees (or radians when units['angle'] == 'rad')
    axis_order: list[str]  # e.g. 'XYZ' per bone
    dof: list[list[str]]  # e.g. ['rx', 'ry', 'rz'] per bone, possibly empty
    limits: list[list[tuple[float, float]] | None]
    units: dict = field(default_factory=lambda: {"mass": 1.0, "length": 1.0, "angle": "deg"})
    root_order: list[str] = field(default_factory=lambda: ["TX", "TY", "TZ", "RX", "RY", "RZ"])
    root_axis: str = "XYZ"
    root_position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    root_orientation: np.ndarray = field(default_factory=lambda: np.zeros(3))
    name: str = ""
    path: str | None = field(default=None, repr=False)

    def index(self, bone: str) -> int:
        return self.names.index(bone)

    @property
    def metres_per_unit(self) -> float:
        return INCH / float(self.units["length"])

    @property
    def angle_scale(self) -> float:
        """Multiply file angles by this to get radians."""
        return 1.0 if self.units["angle"] == "rad" else math.pi / 180.0


@dataclass
class AMC:
    frames: np.ndarray  # (T,) frame numbers as written
    root: np.ndarray  # (T, len(asf.root_order)) values in the ASF root order (raw units)
    bones: dict[str, np.ndarray]  # bone -> (T, ndof) in the bone's dof order (raw units)
    header: list[str] = field(default_factory=list)  # e.g. [':FULLY-SPECIFIED', ':DEGREES']
    path: str | None = field(default=None, repr=False)

    @property
    def num_frames(self) -> int:
        return int(self.root.shape[0])


# ---------------------------------------------------------------- helpers


def _read_lines(path: Path) -> list[str]:
    # latin-1 comments (HDM05 has 'für' in a comment); names are ASCII
    return read_text(path).splitlines()


def _floats(path, toks, lineno: int, what: str, n: int | None = None) -> list[float]:
    if n is not None and len(toks) != n:
        raise InputError(path, f"line {lineno}: {what} needs {n} values, found {len(toks)}")
    out = []
    for t in toks:
        try:
            v = float(t)
        except ValueError:
            raise InputError(path, f"line {lineno}: {what}: cannot parse number {t!r}") from None
        if math.isnan(v):
            raise InputError(path, f"line {lineno}: {what}: NaN not allowed")
        out.append(v)
    return out


def _acclaim_rotation(angles_rad: np.ndarray, order: str) -> np.ndarray:
    """Rotation for Acclaim order (first letter applied first): ``XYZ`` -> Rz @ Ry @ Rx."""
    return euler_to_matrix(np.ascontiguousarray(angles_rad[..., ::-1]), order[::-1])


# ---------------------------------------------------------------- ASF


def read_asf(path: str | os.PathLike) -> ASF:
    path = Path(path)
    lines = _read_lines(path)
    # split into sections: keyword -> list of (lineno, tokens)
    sections: dict[str, list[tuple[int, list[str], str]]] = {}
    current = None
    for k, raw in enumerate(lines, 1):
        s = raw.split("#", 1)[0].strip()
        if not s:
            continue
        if s.startswith(":"):
            toks = s.split()
            current = toks[0][1:].lower()
            if current in sections and current not in ("documentation",):
                raise InputError(path, f"line {k}: section :{current} appears twice")
            sections[current] = []
            if len(toks) > 1:
                sections[current].append((k, toks[1:], s))
            continue
        if current is None:
            raise InputError(path, f"line {k}: text before the first ':' section (not an ASF file?)")
        sections[current].append((k, s.split(), s))
    if not sections:
        raise InputError(path, "empty file")
    if "bonedata" not in sections or "hierarchy" not in sections:
        missing = [s for s in ("bonedata", "hierarchy") if s not in sections]
        raise InputError(path, f"not an ASF file (no :{' or :'.join(missing)} section)")

    units = {"mass": 1.0, "length": 1.0, "angle": "deg"}
    for k, toks, _ in sections.get("units", []):
        key = toks[0].lower()
        if len(toks) != 2:
            raise InputError(path, f"line {k}: ':units {key}' needs one value")
        if key == "angle":
            a = toks[1].lower()
            if a not in ("deg", "rad"):
                raise InputError(path, f"line {k}: angle unit must be deg or rad, found {toks[1]!r}")
            units["angle"] = a
        else:
            (v,) = _floats(path, toks[1:], k, f"units {key}", 1)
            if key == "length" and not (math.isfinite(v) and v > 0):
                raise InputError(path, f"line {k}: units length must be > 0, found {toks[1]!r}")
            units[key] = v

    root_order = ["TX", "TY", "TZ", "RX", "RY", "RZ"]
    root_axis = "XYZ"
    root_pos = np.zeros(3)
    root_ori = np.zeros(3)
    for k, toks, _ in sections.get("root", []):
        key = toks[0].lower()
        if key == "order":
            root_order = [t.upper() for t in toks[1:]]
            bad = [t for t in root_order if t not in ("TX", "TY", "TZ", "RX", "RY", "RZ")]
            if bad or len(set(root_order)) != len(root_order):
                raise InputError(path, f"line {k}: bad root order {' '.join(toks[1:])!r}")
        elif key == "axis":
            if len(toks) != 2 or sorted(toks[1].upper()) != ["X", "Y", "Z"]:
                raise InputError(path, f"line {k}: bad root axis {' '.join(toks[1:])!r}")
            root_axis = toks[1].upper()
        elif key == "position":
            root_pos = np.array(_floats(path, toks[1:], k, "root position", 3))
        elif key == "orientation":
            root_ori = np.array(_floats(path, toks[1:], k, "root orientation", 3))

    bones: list[dict] = []
    cur: dict | None = None
    in_limits = False
    for k, toks, s in sections["bonedata"]:
        key = toks[0].lower()
        if key == "begin":
            if cur is not None:
                raise InputError(path, f"line {k}: 'begin' inside a bone (missing 'end')")
            cur = {"line": k, "dof": [], "limits": None, "axis": None}
            in_limits = False
            continue
        if cur is None:
            raise InputError(path, f"line {k}: {toks[0]!r} outside a begin/end bone block")
        if key == "end":
            for req in ("name", "direction", "length"):
                if req not in cur:
                    raise InputError(path, f"line {k}: bone ending here has no {req}")
            if cur["limits"] is not None and len(cur["limits"]) != len(cur["dof"]):
                raise InputError(path, f"line {k}: bone {cur['name']!r} has {len(cur['dof'])} dof "
                                       f"but {len(cur['limits'])} limits")
            bones.append(cur)
            cur = None
            continue
        if in_limits and s.startswith("("):
            cur["limits"] += _parse_limits(path, s, k)
            continue
        in_limits = False
        if key == "id":
            pass
        elif key == "name":
            if len(toks) != 2:
                raise InputError(path, f"line {k}: bad bone name {s[4:].strip()!r}")
            cur["name"] = toks[1]
        elif key == "direction":
            cur["direction"] = _floats(path, toks[1:], k, "direction", 3)
        elif key == "length":
            (v,) = _floats(path, toks[1:], k, "length", 1)
            if not (math.isfinite(v) and v >= 0):
                raise InputError(path, f"line {k}: bone length must be >= 0, found {toks[1]!r}")
            cur["length"] = v
        elif key == "axis":
            if len(toks) != 5 or sorted(toks[4].upper()) != ["X", "Y", "Z"]:
                raise InputError(path, f"line {k}: axis needs 3 angles and an order like XYZ")
            cur["axis"] = (_floats(path, toks[1:4], k, "axis"), toks[4].upper())
        elif key == "dof":
            d = [t.lower() for t in toks[1:]]
            bad = [t for t in d if t not in _ALL_DOFS]
            if bad or len(set(d)) != len(d):
                raise InputError(path, f"line {k}: bad dof {' '.join(toks[1:])!r}")
            cur["dof"] = d
        elif key == "limits":
            cur["limits"] = _parse_limits(path, s[len(toks[0]):], k)
            in_limits = True
        # bodymass, cofmass and other extras are ignored
    if cur is not None:
        raise InputError(path, f"line {cur['line']}: bone block not closed with 'end' (truncated file?)")

    names = [b["name"] for b in bones]
    seen = set()
    for b in bones:
        if b["name"] == "root" or b["name"] in seen:
            raise InputError(path, f"line {b['line']}: duplicate bone name {b['name']!r}")
        seen.add(b["name"])
    parent_name: dict[str, str] = {}
    in_block = False
    for k, toks, _ in sections["hierarchy"]:
        key = toks[0].lower()
        if key == "begin":
            in_block = True
            continue
        if key == "end":
            in_block = False
            continue
        if not in_block:
            raise InputError(path, f"line {k}: hierarchy line outside begin/end")
        par = toks[0]
        if par != "root" and par not in seen:
            raise InputError(path, f"line {k}: unknown bone {par!r} in the hierarchy")
        for c in toks[1:]:
            if c not in seen:
                raise InputError(path, f"line {k}: unknown bone {c!r} in the hierarchy")
            if c in parent_name:
                raise InputError(path, f"line {k}: bone {c!r} has two parents")
            parent_name[c] = par
    orphans = [n for n in names if n not in parent_name]
    if orphans:
        raise InputError(path, f"bone(s) {', '.join(orphans)} not in the :hierarchy")
    parents = [-1 if parent_name[n] == "root" else names.index(parent_name[n]) for n in names]
    # cycles: every chain must reach the root
    for i in range(len(names)):
        j, steps = i, 0
        while j >= 0:
            j = parents[j]
            steps += 1
            if steps > len(names):
                raise InputError(path, f"the :hierarchy has a cycle through bone {names[i]!r}")

    return ASF(
        names=names, parents=parents,
        direction=np.array([b["direction"] for b in bones], dtype=np.float64).reshape(-1, 3),
        length=np.array([b["length"] for b in bones], dtype=np.float64),
        axis=np.array([b["axis"][0] if b["axis"] else [0.0, 0.0, 0.0] for b in bones],
                      dtype=np.float64).reshape(-1, 3),
        axis_order=[b["axis"][1] if b["axis"] else "XYZ" for b in bones],
        dof=[b["dof"] for b in bones], limits=[b["limits"] for b in bones], units=units,
        root_order=root_order, root_axis=root_axis, root_position=root_pos, root_orientation=root_ori,
        name=" ".join(t for _, toks, _ in sections.get("name", []) for t in toks), path=os.fspath(path),
    )


def _parse_limits(path, s: str, lineno: int) -> list[tuple[float, float]]:
    pairs = _LIMIT_RE.findall(s)
    if not pairs and s.strip():
        raise InputError(path, f"line {lineno}: cannot parse limits {s.strip()!r}")
    out = []
    for a, b in pairs:
        lo, hi = _floats(path, [a, b], lineno, "limits", 2)
        out.append((lo, hi))
    return out


# ---------------------------------------------------------------- AMC


def read_amc(path: str | os.PathLike, asf: ASF) -> AMC:
    path = Path(path)
    lines = _read_lines(path)
    ndof = {n: len(d) for n, d in zip(asf.names, asf.dof)}
    ndof["root"] = len(asf.root_order)
    header: list[str] = []
    frame_nums: list[int] = []
    frame_lines: list[int] = []
    tokens: list[str] = []
    # per bone: list of (frame index, start into tokens, line)
    where: dict[str, list[tuple[int, int, int]]] = {}
    in_frame: set[str] = set()
    for k, raw in enumerate(lines, 1):
        s = raw.strip()
        if not s or s.startswith("#"):
            continue
        if s.startswith(":"):
            if frame_nums:
                raise InputError(path, f"line {k}: header {s!r} after the first frame")
            header.append(s.split()[0].upper())
            continue
        toks = s.split()
        if len(toks) == 1 and toks[0].lstrip("-").isdigit():
            f = int(toks[0])
            if frame_nums and f != frame_nums[-1] + 1:
                raise InputError(path, f"line {k}: frame {f} follows frame {frame_nums[-1]} "
                                       f"(missing frame{'s' if f > frame_nums[-1] + 2 else ''})")
            frame_nums.append(f)
            frame_lines.append(k)
            in_frame = set()
            continue
        bone = toks[0]
        if not frame_nums:
            raise InputError(path, f"line {k}: bone line {bone!r} before the first frame number")
        if bone not in ndof:
            raise InputError(path, f"line {k}: unknown bone {bone!r} (not in the ASF)")
        n = len(toks) - 1
        if n != ndof[bone]:
            dofs = " ".join(asf.root_order if bone == "root" else asf.dof[asf.names.index(bone)])
            raise InputError(path, f"line {k}: bone {bone!r} expects {ndof[bone]} values ({dofs}), found {n}")
        if bone in in_frame:
            raise InputError(path, f"line {k}: bone {bone!r} appears twice in frame {frame_nums[-1]}")
        in_frame.add(bone)
        where.setdefault(bone, []).append((len(frame_nums) - 1, len(tokens), k))
        tokens.extend(toks[1:])
    if not frame_nums:
        raise InputError(path, "empty file: no frames" if not tokens else "no frames")
    T = len(frame_nums)
    try:
        flat = np.array(tokens, dtype=np.float64)
    except ValueError:
        for bone, w in where.items():
            for fi, start, k in w:
                for t in tokens[start:start + ndof[bone]]:
                    try:
                        float(t)
                    except ValueError:
                        raise InputError(path, f"line {k}: bone {bone!r}: cannot parse number {t!r}") from None
        raise InputError(path, "cannot parse the values") from None  # pragma: no cover
    if not np.isfinite(flat).all():
        bad = int(np.flatnonzero(~np.isfinite(flat))[0])
        for bone, w in where.items():
            for fi, start, k in w:
                if start <= bad < start + ndof[bone]:
                    raise InputError(path, f"line {k}: bone {bone!r}: value {tokens[bad]!r} is not finite")
    if "root" not in where:
        raise InputError(path, f"line {frame_lines[0]}: no root line in the frames")
    out: dict[str, np.ndarray] = {}
    for bone, w in where.items():
        if len(w) != T:
            have = np.zeros(T, bool)
            have[[fi for fi, _, _ in w]] = True
            miss = int(np.flatnonzero(~have)[0])
            raise InputError(path, f"line {frame_lines[miss]}: frame {frame_nums[miss]} has no line for "
                                   f"bone {bone!r}")
        starts = np.array([st for _, st, _ in w])
        n = ndof[bone]
        out[bone] = flat[starts[:, None] + np.arange(n)] if n else np.zeros((T, 0))
    root = out.pop("root")
    # bones with dofs that never appear keep zeros
    for name, n in zip(asf.names, asf.dof):
        if name not in out:
            out[name] = np.zeros((T, len(n)))
    return AMC(frames=np.array(frame_nums), root=root, bones=out, header=header, path=os.fspath(path))


# ---------------------------------------------------------------- kinematics


def _topological(asf: ASF) -> list[int]:
    placed = [False] * len(asf.names)
    order: list[int] = []
    while len(order) < len(asf.names):
        before = len(order)
        for i, p in enumerate(asf.parents):
            if not placed[i] and (p < 0 or placed[p]):
                placed[i] = True
                order.append(i)
        if len(order) == before:  # pragma: no cover - read_asf rejects cycles
            raise InputError(asf.path, "the :hierarchy has a cycle")
    return order


def asf_amc_global(asf: ASF, amc: AMC) -> tuple[list[str], list[int], np.ndarray]:
    """Global positions (T, 1+N, 3) in metres, in the ASF's axes.

    Returns ``names`` (``'root'`` first, then every bone, parents before children, in ASF
    order where that allows), ``parents`` (indices into ``names``, root ``-1``) and the
    positions; a bone's position is its *end*, where its children attach.
    """
    T = amc.num_frames
    ang = asf.angle_scale
    scale = asf.metres_per_unit
    col = {c: i for i, c in enumerate(asf.root_order)}
    root_t = np.zeros((T, 3))
    rorder = ""
    for c, i in col.items():
        if c[0] == "T":
            root_t[:, "XYZ".index(c[1])] = amc.root[:, i]
        else:
            rorder += c[1]
    rvals = np.stack([amc.root[:, col["R" + a]] for a in rorder], -1) if rorder else np.zeros((T, 0))
    M_root = _acclaim_rotation(rvals * ang, rorder) if rorder else np.broadcast_to(np.eye(3), (T, 3, 3))
    C_root = _acclaim_rotation(asf.root_orientation * ang, asf.root_axis)
    G_root = C_root @ M_root @ C_root.T

    N = len(asf.names)
    # local rotation L = C M C^-1 for every bone, batched by dof order
    L = np.broadcast_to(np.eye(3), (T, N, 3, 3)).copy()
    groups: dict[str, list[int]] = {}
    full: dict[int, np.ndarray] = {}
    for i, (name, dofs) in enumerate(zip(asf.names, asf.dof)):
        if any(d not in _ROT_DOFS for d in dofs):
            raise InputError(asf.path, f"bone {name!r}: translation/length dofs "
                                       f"({' '.join(d for d in dofs if d not in _ROT_DOFS)}) are not supported")
        rot = [d for d in dofs if d in _ROT_DOFS]
        if not rot:
            continue
        o = "".join(d[1].upper() for d in rot)
        o += "".join(a for a in "XYZ" if a not in o)  # missing axes have angle 0
        vals = np.zeros((T, 3))
        vals[:, : len(rot)] = amc.bones[name] * ang
        full[i] = vals
        groups.setdefault(o, []).append(i)
    for o, idx in groups.items():
        L[:, idx] = _acclaim_rotation(np.stack([full[i] for i in idx], 1), o)
    C = np.stack([_acclaim_rotation(asf.axis[i] * ang, asf.axis_order[i]) for i in range(N)]) if N else np.zeros((0, 3, 3))
    L = C @ L @ np.swapaxes(C, -1, -2)

    order = _topological(asf)
    out_idx = {b: k + 1 for k, b in enumerate(order)}
    names = ["root"] + [asf.names[b] for b in order]
    parents = [-1] + [0 if asf.parents[b] < 0 else out_idx[asf.parents[b]] for b in order]
    pos = np.empty((T, N + 1, 3))
    G = np.empty((T, N + 1, 3, 3))
    pos[:, 0] = root_t * scale
    G[:, 0] = G_root
    bone_vec = asf.direction * (asf.length * scale)[:, None]  # (N, 3) metres
    for b in order:
        k, p = out_idx[b], parents[out_idx[b]]
        G[:, k] = G[:, p] @ L[:, b]
        pos[:, k] = pos[:, p] + G[:, k] @ bone_vec[b]
    return names, parents, pos
