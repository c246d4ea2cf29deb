"""Our SMPL-22 BVH in Blender's own importer: every joint lands where our FK puts it.

Runs only where a `blender` executable is on the PATH (Debian: `apt-get install blender`)."""
import json
import shutil
import subprocess

import numpy as np
import pytest

from scenemi.core import retarget as rt
from scenemi.core.skeleton import JOINT_NAMES

BLENDER = shutil.which("blender")

SCRIPT = r'''
import builtins, json, sys
import addon_utils, bpy
bvh, out = sys.argv[sys.argv.index("--") + 1:]
bpy.ops.wm.read_factory_settings(use_empty=True)
addon_utils.enable("io_anim_bvh")
import io_anim_bvh.import_bvh as ib  # Blender 3.4's importer opens with mode 'rU', gone in Python 3.11
ib.open = lambda p, m="r", *a, **k: builtins.open(p, m.replace("U", ""), *a, **k)
bpy.ops.import_anim.bvh(filepath=bvh, global_scale=1.0, frame_start=1, use_fps_scale=False, rotate_mode="NATIVE")
arm = [o for o in bpy.context.scene.objects if o.type == "ARMATURE"][0]
res = {}
for f in (1, 20, 40):
    bpy.context.scene.frame_set(f)
    bpy.context.view_layer.update()
    res[f] = {b.name: list(arm.matrix_world @ b.head) for b in arm.pose.bones}
json.dump(res, open(out, "w"))
'''


@pytest.mark.skipif(BLENDER is None, reason="no blender on the PATH")
def test_blender_imports_our_bvh_at_our_joint_positions(fixtures, tmp_path):
    m = rt.import_motion(fixtures / "mocap" / "bandai_walk_excerpt.bvh")
    rt.export_motion(tmp_path / "m.bvh", m)
    (tmp_path / "s.py").write_text(SCRIPT)
    subprocess.run([BLENDER, "-b", "--factory-startup", "--python", str(tmp_path / "s.py"), "--",
                    str(tmp_path / "m.bvh"), str(tmp_path / "out.json")], check=True, capture_output=True, timeout=120)
    res = json.loads((tmp_path / "out.json").read_text())
    for f, bones in res.items():
        P = np.array([bones[n] for n in JOINT_NAMES])  # Blender's world is z up, like ours
        assert np.abs(P - m.joints[int(f) - 1]).max() < 1e-4
