"""Map a mocap skeleton's joints onto the SMPL-22 joints by their names and the hierarchy.

How a name is read (:func:`parse_name`)
---------------------------------------
1. Namespaces go: ``Armature|mixamorig:LeftArm`` -> ``LeftArm``.
2. Known rig prefixes go (:data:`PREFIXES`): ``mixamorig``, ``Bip01``/``Bip001``, ``CC_Base_``,
   ``DEF-``, ``J_Bip_`` ...
3. The rest is split into words at separators (`` _-.|``) and camelCase; a ``left``/``l`` or
   ``right``/``r`` word at either end is the side (``LeftUpLeg``, ``L_Hip``, ``thigh_l``,
   ``Bip01 L Thigh``, ``hand.R``); the other words, lower case and joined, are the *key*
   (``upleg``, ``hip``, ``thigh``, ``spine1``; leading zeros dropped: ``spine_01`` -> ``spine1``).

A joint is a candidate only if its whole key is in a table below (so ``LeftHandIndex1`` or
``HeadTop_End`` are never taken for the hand or the head); the structure never invents a joint
for an unrecognised name, with one exception: the joints on the path from the pelvis to the neck
are the spine, whatever their names.

Ambiguous names are settled by the order along the limb chain (:func:`_assign_chain`): in
Biovision files ``LeftShoulder`` follows ``LeftCollar`` and is the upper arm; in Mixamo/CMU
it precedes ``LeftArm`` and is the clavicle; ``LeftLeg`` after ``LeftUpLeg`` is the shin;
``L_Foot`` after ``L_Ankle`` is the toe base, ``LeftFoot`` before ``LeftToeBase`` the ankle.

Joints the source lacks are filled where that is safe (:func:`match_joints` says how in
``JointMatch.how``): spine1-3 (and a missing neck) are interpolated along the source spine at
the SMPL proportions; a missing collar is a blend of the chest and the upper arm; a missing
toe or head is the End Site of the ankle or neck. The caller may synthesize what is still
missing of ``l_foot``/``r_foot``/``head`` (see :mod:`scenemi.core.retarget`).
"""
from __future__ import annotations

import itertools
import json
import os
import re
from dataclasses import dataclass, field

import numpy as np

from scenemi.errors import InputError

__all__ = ["parse_name", "match_joints", "JointMatch", "load_joint_map", "REQUIRED", "PREFIXES",
           "UNSIDED_KEYS", "LEG_KEYS", "ARM_KEYS", "END_SUFFIX"]

SMPL22 = ("pelvis", "l_hip", "r_hip", "spine1", "l_knee", "r_knee", "spine2", "l_ankle", "r_ankle",
          "spine3", "l_foot", "r_foot", "neck", "l_collar", "r_collar", "head", "l_shoulder",
          "r_shoulder", "l_elbow", "r_elbow", "l_wrist", "r_wrist")  # = skeleton.JOINT_NAMES

# rig prefixes, matched case-insensitively at the start of the (namespace-free) name
PREFIXES = (r"mixamorig\d*", r"bip0*\d+", r"biped\d*", r"cc_base", r"[mf]_avg", r"def", r"j_bip", r"jnt")

LEFT_WORDS = {"l", "left", "lft"}
RIGHT_WORDS = {"r", "right", "rt", "rgt"}

# keys of joints without a side -> role (spine joints need no names: they are the joints on the
# path from the pelvis to the neck)
UNSIDED_KEYS = {
    "pelvis": {"hips", "hip", "pelvis"},
    "neck": {"neck", "neck0", "neck1", "neck2", "neck3", "lowerneck", "upperneck"},
    "head": {"head"},
}
# keys of sided joints, per limb role in chain order; a key listed under two roles is ambiguous
LEG_KEYS = {
    "hip": {"upleg", "upperleg", "thigh", "femur", "legupper", "hip", "leg"},
    "knee": {"leg", "lowerleg", "knee", "calf", "shin", "tibia", "leglower"},
    "ankle": {"foot", "ankle"},
    "foot": {"foot", "toebase", "toe", "toes", "toe0", "toes0", "ball"},
}
ARM_KEYS = {
    "collar": {"collar", "clavicle", "collarbone", "shoulder"},
    "shoulder": {"shoulder", "upperarm", "arm", "humerus", "armupper", "uparm"},
    "elbow": {"forearm", "lowerarm", "elbow", "radius", "armlower"},
    "wrist": {"hand", "wrist"},
}
# what a role weighs when two readings of a chain compete: losing a collar or a toe is cheap
# (they are filled in), losing a main limb joint is not
_WEIGHT = {"hip": 3, "knee": 3, "ankle": 3, "foot": 1, "collar": 1, "shoulder": 3, "elbow": 3, "wrist": 3}
# the primary reading of an ambiguous key (ties between readings go to it)
_PRIMARY = {"leg": "knee", "foot": "ankle", "shoulder": "collar"}

# SMPL joints that must come from the source: the rest can be filled in
REQUIRED = ("pelvis", "l_hip", "r_hip", "l_knee", "r_knee", "l_ankle", "r_ankle", "l_shoulder", "r_shoulder",
            "l_elbow", "r_elbow", "l_wrist", "r_wrist")
# a source key naming the End Site of joint NAME is NAME + END_SUFFIX
END_SUFFIX = "@end"

# SMPL rest proportions (skeleton._DEFAULT_REST, y up): where spine1-3 and the neck sit along the
# pelvis -> neck and pelvis -> head spine, as fractions of the path length
_SPINE_REST = np.array([[0.0, 0.0, 0.0], [0.0, 0.11, -0.02], [0.0, 0.245, 0.0], [0.0, 0.30, 0.0],
                        [0.0, 0.51, -0.02], [0.0, 0.605, 0.03]])  # pelvis spine1 spine2 spine3 neck head

_WORD = re.compile(r"[A-Z]+(?=[A-Z][a-z])|[A-Z]?[a-z]+|[A-Z]+|\d+")


def _fractions(upto: int) -> np.ndarray:
    seg = np.linalg.norm(np.diff(_SPINE_REST[: upto + 1], axis=0), axis=1)
    c = np.cumsum(seg)
    return c[:-1] / c[-1]


def parse_name(name: str) -> tuple[str | None, str]:
    """``(side, key)`` of a joint name: side ``'l'``, ``'r'`` or ``None``; key as in the module doc."""
    base = re.split(r"[:|]", name)[-1].strip()
    for p in PREFIXES:
        m = re.match(p, base, re.IGNORECASE)
        # a prefix ends at a separator or a capital ("DEF-thigh", "mixamorigHips", not "Default"),
        # and leaves a name behind
        if m and m.end() < len(base) and (base[m.end()] in " _-." or base[m.end()].isupper()):
            base = base[m.end():].lstrip(" _-.")
            break
    words = _WORD.findall(base)
    low = [w.lower() for w in words]
    side = None
    if len(low) > 1:
        for k in (0, -1):
            if low[k] in LEFT_WORDS or low[k] in RIGHT_WORDS:
                side = "l" if low[k] in LEFT_WORDS else "r"
                del low[k]
                break
    key = "".join(str(int(w)) if w.isdigit() else w for w in low)
    if side is None:
        # glued lower-case sides: "lefthip", "rknee"
        for word, s in (("left", "l"), ("right", "r"), ("l", "l"), ("r", "r")):
            rest = key[len(word):]
            if key.startswith(word) and any(rest in keys for keys in (*LEG_KEYS.values(), *ARM_KEYS.values())):
                side, key = s, rest
                break
    return side, key


@dataclass
class JointMatch:
    """Which source joints stand for each SMPL joint.

    ``joint_map[smpl] = {source: weight}`` (weights sum to 1; a source is a joint name or
    ``NAME@end`` for that joint's End Site); ``how[smpl]`` says how it was found: ``name``,
    ``chain`` (an ambiguous name read by its place along the limb), ``spine path`` (a joint on
    the pelvis-neck path), ``mapping`` (the user's file), ``interpolated``, ``blend`` (collar
    between chest and upper arm) or ``end site``. ``missing`` lists the SMPL joints not found.
    """

    joint_map: dict[str, dict[str, float]] = field(default_factory=dict)
    how: dict[str, str] = field(default_factory=dict)
    missing: list[str] = field(default_factory=list)
    style: str = "generic"

    def summary(self) -> str:
        """'matched: pelvis=Hips, ...; missing: ...' for error messages."""
        def fmt(spec):
            return "+".join(f"{w:.2g}*{s}" if abs(w - 1) > 1e-9 else s for s, w in spec.items())
        got = ", ".join(f"{n}={fmt(self.joint_map[n])}" for n in SMPL22 if n in self.joint_map)
        return f"matched: {got or 'none'}; missing: {', '.join(self.missing) or 'none'}"


def _ancestors(j: int, parents) -> list[int]:
    out = []
    while parents[j] >= 0:
        j = parents[j]
        out.append(j)
    return out


def _chain(cands: list[int], parents) -> list[int]:
    """The longest subset of the candidates (in file order) where each is a descendant of the one
    before: a limb is one line down the tree; stray look-alikes (twist bones) fall out."""
    best: list[int] = []
    for start in range(len(cands)):
        line = [cands[start]]
        for c in cands[start + 1:]:
            if line[-1] in _ancestors(c, parents):
                line.append(c)
        if len(line) > len(best):
            best = line
    return best


def _assign_chain(keys: list[str], table: dict[str, set[str]], taken: set[str]) -> list[str | None]:
    """Roles for the joints of one limb chain (top down): roles strictly increase along the
    chain; among those readings, the one that keeps the heaviest roles wins, then the one with
    the most primary readings of ambiguous keys. ``taken`` roles (pinned by the user) are skipped."""
    roles = list(table)
    options = [[r for r in roles if k in table[r] and r not in taken] + [None] for k in keys]
    best, best_score = [None] * len(keys), (-1, -1)
    for combo in itertools.product(*options):
        seq = [roles.index(r) for r in combo if r is not None]
        if any(b <= a for a, b in zip(seq, seq[1:])):
            continue
        score = (sum(_WEIGHT[r] for r in combo if r),
                 sum(1 for k, r in zip(keys, combo) if r and _PRIMARY.get(k, r) == r))
        if score > best_score:
            best, best_score = list(combo), score
    return best


def _style(names: list[str]) -> str:
    low = [n.lower() for n in names]
    if any("mixamorig" in n for n in low):
        return "mixamo"
    if any(re.match(r"bip0*\d+", re.split(r"[:|]", n)[-1]) for n in low):
        return "3dsmax-biped"
    if any(re.fullmatch(r"(thigh|upperarm|calf)_[lr]", re.split(r"[:|]", n)[-1]) for n in names):
        return "unreal"
    if any(re.match(r"[lr]_(hip|knee|ankle)$", re.split(r"[:|]", n)[-1]) for n in low):
        return "smpl-names"
    if any(re.split(r"[:|]", n)[-1] in ("leftcollar", "chest") for n in low):
        return "biovision"
    if any(re.split(r"[:|]", n)[-1] in ("leftupleg", "leftforearm") for n in low):
        return "motionbuilder"
    return "generic"


def match_joints(names: list[str], parents: list[int], rest: np.ndarray | None = None,
                 end_sites=(), pins: dict[str, str] | None = None) -> JointMatch:
    """Match a skeleton (joint ``names``, ``parents`` with ``parents[j] < j``, rest-pose global
    positions ``rest`` (J,3) in any unit, the indices of joints with an End Site) to SMPL-22.

    ``pins`` ({source joint: smpl joint}, from the user's mapping file) are taken as given and
    take those joints and roles out of the guessing. Nothing is raised: see ``missing``.
    """
    pins = dict(pins or {})
    idx = {n: i for i, n in enumerate(names)}
    has_end = set(int(j) for j in end_sites)
    m = JointMatch(style=_style(names))
    for src, smpl in pins.items():
        m.joint_map[smpl] = {src: 1.0}
        m.how[smpl] = "mapping"
    pinned_src = set(pins)

    parsed = [(None, "") if n in pinned_src else parse_name(n) for n in names]

    def put(smpl, j, how):
        if smpl not in m.joint_map:
            m.joint_map[smpl] = {names[j]: 1.0}
            m.how[smpl] = how

    # trunk joints by name: the topmost candidate (a "Hips" above a "Pelvis" helper, a CMU "Neck"
    # above "Neck1")
    trunk: dict[str, list[int]] = {r: [] for r in UNSIDED_KEYS}
    for j, (side, key) in enumerate(parsed):
        for role, keys in UNSIDED_KEYS.items():
            if side is None and key in keys:
                trunk[role].append(j)
    for role in ("pelvis", "neck", "head"):
        if trunk[role]:
            put(role, trunk[role][0], "name")

    # limbs: one chain per side and limb, roles by position along it
    for side in ("l", "r"):
        for table in (LEG_KEYS, ARM_KEYS):
            all_keys = set().union(*table.values())
            cands = [j for j, (s, k) in enumerate(parsed) if s == side and k in all_keys]
            line = _chain(cands, parents)
            taken = {r for r in table if f"{side}_{r}" in m.how}
            roles = _assign_chain([parsed[j][1] for j in line], table, taken)
            for j, r in zip(line, roles):
                if r:
                    unique = sum(parsed[j][1] in ks for ks in table.values()) == 1
                    put(f"{side}_{r}", j, "name" if unique else "chain")

    _fill_spine(m, names, parents, rest, idx)

    # a missing collar: between the joint the arm hangs from and the upper arm (as in SOURCE_MAPS)
    for side in ("l", "r"):
        c, s = f"{side}_collar", f"{side}_shoulder"
        if c not in m.joint_map and s in m.joint_map and len(m.joint_map[s]) == 1:
            up = idx[next(iter(m.joint_map[s]))]
            if parents[up] >= 0:
                m.joint_map[c] = {names[parents[up]]: 0.55, names[up]: 0.45}
                m.how[c] = "blend"
    # a missing toe or head: the End Site of the ankle or neck
    for smpl, base in (("l_foot", "l_ankle"), ("r_foot", "r_ankle"), ("head", "neck")):
        if smpl not in m.joint_map and base in m.joint_map and len(m.joint_map[base]) == 1:
            j = idx[next(iter(m.joint_map[base]))]
            if j in has_end:
                m.joint_map[smpl] = {names[j] + END_SUFFIX: 1.0}
                m.how[smpl] = "end site"
    m.missing = [n for n in SMPL22 if n not in m.joint_map]
    return m


def _fill_spine(m: JointMatch, names, parents, rest, idx) -> None:
    """spine1-3 (and the neck when only the head is known) from the joints on the pelvis -> top
    path: three joints map one to one; otherwise each SMPL joint is interpolated at its SMPL
    fraction of the path length (rest pose)."""
    if "pelvis" not in m.joint_map or len(m.joint_map["pelvis"]) != 1:
        return
    top_name = "neck" if "neck" in m.joint_map else "head" if "head" in m.joint_map else None
    if top_name is None or len(m.joint_map[top_name]) != 1:
        return
    pelvis, top = idx[next(iter(m.joint_map["pelvis"]))], idx[next(iter(m.joint_map[top_name]))]
    anc = _ancestors(top, parents)
    # the neck not under the pelvis (a rig whose legs and spine are siblings): a straight line
    path = [pelvis] + list(reversed(anc[: anc.index(pelvis)])) + [top] if pelvis in anc else [pelvis, top]
    targets = ["spine1", "spine2", "spine3"] + (["neck"] if top_name == "head" else [])
    mids = path[1:-1]
    if len(mids) == len(targets):
        for t, j in zip(targets, mids):
            if t not in m.joint_map:
                m.joint_map[t], m.how[t] = {names[j]: 1.0}, "spine path"
        return
    if rest is None:
        return
    pts = np.asarray(rest, dtype=np.float64)[path]
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    if seg.sum() <= 0:
        return
    cum = np.r_[0.0, np.cumsum(seg)] / seg.sum()
    for t, f in zip(targets, _fractions(len(targets) + 1 if top_name == "head" else 4)):
        if t in m.joint_map:
            continue
        k = int(np.clip(np.searchsorted(cum, f, side="right") - 1, 0, len(path) - 2))
        w = (f - cum[k]) / max(cum[k + 1] - cum[k], 1e-12)
        spec = {names[path[k]]: 1.0 - w, names[path[k + 1]]: w}
        m.joint_map[t] = {s: round(float(v), 4) for s, v in spec.items() if v > 1e-4}
        m.how[t] = "interpolated"


def load_joint_map(mapping, names: list[str], bvh_path=None) -> tuple[dict[str, str], str | None, float | None]:
    """A user mapping (a JSON file path or a dict ``{"their_joint": "smpl_joint", ...,
    "up": "y"|"z", "unit_m": 0.01}``) -> ``(pins, up, unit_m)``, checked against the file's joint
    ``names``. SMPL names are ours (``l_hip``, any case); a value ``null`` drops the entry."""
    src = None
    if isinstance(mapping, (str, os.PathLike)):
        src = os.fspath(mapping)
        try:
            with open(src, encoding="utf-8") as f:
                mapping = json.load(f)
        except OSError as e:
            raise InputError(src, f"cannot read the joint mapping ({e.strerror or e})") from e
        except json.JSONDecodeError as e:
            raise InputError(src, f"the joint mapping is not valid JSON ({e})") from e
    if not isinstance(mapping, dict):
        raise InputError(src, "a joint mapping must be a JSON object {\"their_joint\": \"smpl_joint\", ...}")
    up, unit = mapping.get("up"), mapping.get("unit_m")
    if up is not None and str(up).lower() not in ("y", "z"):
        raise InputError(src, f"mapping 'up' must be \"y\" or \"z\", got {up!r}")
    if unit is not None and (not isinstance(unit, (int, float)) or isinstance(unit, bool) or not unit > 0):
        raise InputError(src, f"mapping 'unit_m' must be a positive number (metres per file unit), got {unit!r}")
    smpl_lower = {n.lower(): n for n in SMPL22}
    pins: dict[str, str] = {}
    have = set(names)
    for k, v in mapping.items():
        if k in ("up", "unit_m") or v is None:
            continue
        if not isinstance(v, str) or v.lower() not in smpl_lower:
            raise InputError(src, f"mapping {k!r}: {v!r} is not an SMPL joint (one of {', '.join(SMPL22)})")
        if k not in have:
            raise InputError(bvh_path, f"the joint mapping names {k!r}, which is not a joint of this file "
                                       f"(joints: {', '.join(names)})")
        smpl = smpl_lower[v.lower()]
        if smpl in pins.values():
            raise InputError(src, f"mapping: two joints map to {smpl}")
        pins[k] = smpl
    return pins, (None if up is None else str(up).lower()), (None if unit is None else float(unit))
