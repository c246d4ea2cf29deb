"""stages.detect.structure: a moving camera tells a patch of the floor and the foot of a wall
from something standing on the floor (plane + parallax; the SfM cloud's surface above)."""
import numpy as np
import pytest

from scenemi.data import render
from stages.detect import regions as R
from stages.detect import structure as S
from stages.geometry import project_points

W, H = 320, 180
T = 46


def _cams():
    """A tracking shot: the camera slides 1.5 m along x, 4 m in front of the wall's plane."""
    out = []
    for t in range(T):
        x = -0.75 + 1.5 * t / (T - 1)
        out.append(render.look_at(np.array([x, -4.0, 1.4]), np.array([x, 0.0, 0.4])))
    return np.stack(out)


@pytest.fixture(scope="module")
def shot():
    K = render.intrinsics(W, H, 60.0)
    cams = _cams()
    room = render.Room(wall_y=2.5, texture="checker+noise", seed=3)
    box = render.PlacedItem(render.box_item((0.5, 0.4, 0.45)), 20.0, (-0.6, 0.2), (0.75, 0.55, 0.35), "box", "box")
    cache, empty = {}, {}

    def frame(t, furniture=True):
        c = cache if furniture else empty
        if t not in c:
            img = render.render_clip(None, cams[t], K, W, H, room=room, ss=1,
                                     furniture=[box] if furniture else None)[0]
            c[t] = img.astype(np.float32).mean(-1)
        return c[t]

    fdepth = R.floor_depth(K, cams[0], W, H)
    rays = R.pixel_rays(K, W, H)
    box_mask = np.abs(frame(0) - frame(0, furniture=False)) > 1.0
    # a patch of floor right of the box, 1 x 0.6 m, as a region would cut it
    corners = np.array([[0.4, -0.2, 0.0], [1.4, -0.2, 0.0], [1.4, 0.4, 0.0], [0.4, 0.4, 0.0]])
    uv, _ = project_points(corners, K, cams[0])
    import cv2

    patch = np.zeros((H, W), np.uint8)
    cv2.fillPoly(patch, [np.round(uv).astype(np.int32)], 1)
    return dict(K=K, cams=cams, frame=frame, fdepth=fdepth, rays=rays, box=box_mask, patch=patch.astype(bool))


def test_a_box_stands_and_a_floor_patch_lies(shot):
    assert shot["box"].sum() > 500 and shot["patch"].sum() > 500
    box = S.floor_parallax(shot["box"], shot["fdepth"], shot["rays"], shot["K"], shot["cams"], shot["frame"])
    flat = S.floor_parallax(shot["patch"], shot["fdepth"], shot["rays"], shot["K"], shot["cams"], shot["frame"])
    assert box["verdict"] == "standing", box
    assert box["ncc_upright"] > box["ncc_floor"]
    assert flat["verdict"] == "floor", flat
    assert flat["ncc_floor"] > 0.8 and flat["ncc_floor"] > flat["ncc_upright"] + 0.2
    assert S.MIN_PARALLAX_PX <= flat["parallax_px"] <= S.MAX_PARALLAX_PX


def test_a_camera_that_only_turns_decides_nothing(shot):
    still = np.repeat(shot["cams"][:1], T, axis=0)
    r = S.floor_parallax(shot["patch"], shot["fdepth"], shot["rays"], shot["K"], still, shot["frame"])
    assert r["verdict"] == "undecided" and "parallax" in r["why"]


def test_the_person_hiding_the_region_decides_nothing(shot):
    everywhere = np.ones((H, W), bool)
    r = S.floor_parallax(shot["patch"], shot["fdepth"], shot["rays"], shot["K"], shot["cams"], shot["frame"],
                         lambda t: everywhere)
    assert r["verdict"] == "undecided" and "person" in r["why"]


def test_wall_continuation_from_sfm_points():
    K = render.intrinsics(W, H, 60.0)
    cam = render.look_at(np.array([0.0, -4.0, 1.4]), np.array([0.0, 0.0, 0.4]))
    rng = np.random.default_rng(0)
    # a wall at y = 2.5 from z = 0 to 2.5, and a 0.9 m deep sofa in front of it (front face y = 1.5)
    wall = np.stack([rng.uniform(-1.5, 1.5, 3000), np.full(3000, 2.5), rng.uniform(0.0, 2.5, 3000)], 1)
    sofa = np.stack([rng.uniform(-0.8, 0.8, 400), np.full(400, 1.5), rng.uniform(0.0, 0.8, 400)], 1)

    def region(x0, x1, y, z1):
        uv, _ = project_points(np.array([[x0, y, 0.0], [x1, y, 0.0], [x1, y, z1], [x0, y, z1]]), K, cam)
        import cv2

        m = np.zeros((H, W), np.uint8)
        cv2.fillPoly(m, [np.round(uv).astype(np.int32)], 1)
        return m.astype(bool)

    # the wall's lowest 40 cm, cut out as a region: its points lie on the surface above it
    from stages.depth import column_depth

    fdepth, rays = R.floor_depth(K, cam, W, H), R.pixel_rays(K, W, H)
    up = lambda m: column_depth(m, fdepth, rays, cam)           # noqa: E731
    foot_region = region(-0.6, 0.6, 2.5, 0.4)
    foot = S.wall_continuation(foot_region, 0.4, wall, K, cam, up(foot_region))
    assert foot["verdict"] == "wall" and foot["on_surface"] > 0.9
    # the sofa's front: the wall's points above it are 1 m behind
    sofa_region = region(-0.8, 0.8, 1.5, 0.8)
    front = S.wall_continuation(sofa_region, 0.8, np.concatenate([wall, sofa]), K, cam, up(sofa_region))
    assert front["verdict"] == "standing" and front["on_surface"] < 0.2
    # without the depth test the wall's points behind the sofa (seen past it) would make it a wall
    past = S.wall_continuation(sofa_region, 0.8, np.concatenate([wall, sofa]), K, cam)
    assert past["on_surface"] > front["on_surface"] + 0.2
    # no cloud above: no verdict
    none = S.wall_continuation(region(-0.8, 0.8, 1.5, 0.8), 0.8, sofa, K, cam)
    assert none["verdict"] == "undecided"


def test_detect_leaves_a_floor_patch_out_on_a_moving_camera(tmp_path):
    """The detect stage on a sliding camera: the dark floor patch is a region standing on the
    floor to the region test, and the plane + parallax test leaves it out; both boxes stay."""
    from scene_fixture import moving_room

    from stages.detect import stage as detect

    r = moving_room(tmp_path)
    rec = detect.run(r["segment"], r["camera_json"], r["motion_npz"], tmp_path / "detect", {"detectors": []},
                     frames_dir=r["frames"])
    assert "floor" in [x["verdict"] for x in rec["structure"]], rec["structure"]
    K, M = r["K"], r["cams"][0]

    def column(p):
        return project_points(np.array([p]), K, M)[0][0]

    # every box is kept (an object's box holds the box's foot), the patch is not
    for bx, by, sx, sy, *_ in r["boxes"]:
        u, v = column([bx, by - sy / 2, 0.05])
        assert any(o["box"][0] <= u <= o["box"][2] and o["box"][1] <= v <= o["box"][3] for o in rec["objects"])
    x0, y0, x1, y1 = r["patch"]
    u, v = column([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
    assert not any(o["box"][0] <= u <= o["box"][2] and o["box"][1] <= v <= o["box"][3] for o in rec["objects"])
    floor_rec = [x for x in rec["structure"] if x["verdict"] == "floor"][0]
    assert floor_rec["parallax"]["ncc_floor"] > floor_rec["parallax"]["ncc_upright"] + S.NCC_MARGIN
