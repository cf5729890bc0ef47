"""Tests of the ray-cast cameras against independent references: MuJoCo's own C ray caster
(mujoco.mj_ray: depth, geom and normal per pixel), a NumPy pinhole projection of known world
points, and physical expectations (stereo disparity f b / z, darker images with the lights off).

One batch of two envs, rendered by one jitted vmap (plus one single-camera jit), serves every test:
  env 0: arms upright, block 0 (blue) on the table centre, the other blocks at their parking spots;
  env 1: the right gripper pointing down with open fingers (red) around block 0 (blue) on the table.
"""
import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from ptejax.sim import render, scene

H, W = 144, 192  # per eye: a 6 cm block spans ~6 px from the head camera
RCFG = render.RenderConfig(height=H, width=W, depth=True)
BLUE = np.array(scene.COLORS["blue"][:3])
RED = np.array([0.9, 0.1, 0.1])
BLOCK_HALF = scene.TWO_STUD.half
BLOCK0_XYZ = np.array([0.05, 0.0, BLOCK_HALF[2]])
GRIP_OPEN = 0.03  # finger slide (m): pads 2 * 0.03 - 0.008 = 5.2 cm apart, the block is 3 cm wide


@dataclasses.dataclass
class Scene:
    """The test envs and their renders, shared by the session."""

    model: mujoco.MjModel
    index: scene.Index
    datas: list  # one mujoco.MjData per env, after mj_forward
    rgba: np.ndarray  # (ngeom, 4) shared by both envs
    images: np.ndarray  # (2, 3, H, 2W, 3) uint8, lights on
    depths: np.ndarray  # (2, 3, H, 2W)
    dark: np.ndarray  # (2, 3, H, 2W, 3) uint8, lights off
    render: object  # jitted (datas, rgba, lights_off) -> (images, depths) for the batch


def _down_ik(y, z):
    """Planar IK of one arm (j1 = 0): j2, j3, j5 putting the TCP at (y, z) from the base, gripper down."""
    wy, wz = y, z + 0.16  # the wrist joint is 0.06 + 0.10 above the TCP
    dy, dz = wy, wz - 0.12  # shoulder at 0.12 above the base
    l1, l2 = 0.32, 0.28
    q3 = -np.arccos(np.clip((dy * dy + dz * dz - l1 * l1 - l2 * l2) / (2 * l1 * l2), -1, 1))
    q2 = np.arctan2(-dy, dz) - np.arctan2(l2 * np.sin(q3), l1 + l2 * np.cos(q3))
    return q2, q3, -np.pi - (q2 + q3)  # a rotation of phi about x points z at (-sin phi, cos phi)


def _place_block(model, data, index, i, xyz, mat):
    """Put block i at world position xyz with rotation matrix mat."""
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.asarray(mat, float).reshape(9))
    a = index.block_qpos[i]
    data.qpos[a:a + 3], data.qpos[a + 3:a + 7] = xyz, quat


def _yaw(a):
    """Rotation about world z."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _env_datas(model, index):
    """The two test envs (see the module docstring)."""
    d0 = mujoco.MjData(model)
    _place_block(model, d0, index, 0, BLOCK0_XYZ, _yaw(0.3))
    mujoco.mj_forward(model, d0)
    d1 = mujoco.MjData(model)
    arm = index.arm_qpos[0]
    d1.qpos[[arm[1], arm[2], arm[4]]] = _down_ik(0.27, BLOCK_HALF[2])
    d1.qpos[list(index.finger_qpos[0])] = GRIP_OPEN
    mujoco.mj_forward(model, d1)
    x_link = d1.xmat[index.tcp_body[0]].reshape(3, 3)[:, 0]  # the block's long axis across the fingers' gap
    upright = np.stack([x_link, np.cross([0, 0, 1.0], x_link), [0, 0, 1.0]], axis=1)
    _place_block(model, d1, index, 0, d1.site_xpos[index.tcp_site[0]], upright)
    mujoco.mj_forward(model, d1)
    return [d0, d1]


def _test_rgba(model, index):
    """Default colours, block 0 blue, the right fingers red."""
    rgba = render.default_rgba(model).copy()
    rgba[list(index.block_parts[0]), :3] = BLUE
    rgba[[model.geom("r_finger_a").id, model.geom("r_finger_b").id], :3] = RED
    return rgba


@pytest.fixture(scope="session")
def sc():
    model = scene.build(4)
    index = scene.index(model)
    mx = mjx.put_model(model)
    datas = _env_datas(model, index)
    rgba = _test_rgba(model, index)
    one = lambda d, rgba, lights_off: render.render_pairs(RCFG, mx, d, rgba, lights_off, index.cameras)
    batch = jax.jit(jax.vmap(one, in_axes=(0, None, 0)))
    dx = jax.tree.map(lambda *x: jnp.stack(x), *[mjx.put_data(model, d) for d in datas])
    images, depths = batch(dx, rgba, jnp.zeros(2))
    dark, _ = batch(dx, rgba, jnp.ones(2))
    return Scene(model, index, datas, rgba, np.asarray(images), np.asarray(depths), np.asarray(dark),
                 lambda rgba, lights_off: batch(dx, rgba, lights_off))


def _project(model, data, cam, p):
    """NumPy pinhole: (row, column) in pixels (continuous, pixel centres at +0.5) and depth of point p."""
    rot = data.cam_xmat[cam].reshape(3, 3)
    x, y, z = rot.T @ (np.asarray(p) - data.cam_xpos[cam])
    f = (H / 2) / np.tan(np.deg2rad(model.cam_fovy[cam]) / 2)
    return H / 2 - f * y / -z, W / 2 + f * x / -z, -z


def _eye(images, pair, side):
    """Left (side 0) or right (side 1) image of a pair from (3, H, 2W, ...) arrays."""
    return images[pair][:, side * W:(side + 1) * W]


def _like(pixel, colour, cos=0.99):
    """Whether a uint8 pixel is a shade of colour (same direction in RGB)."""
    p = np.asarray(pixel, float)
    return p @ colour / (np.linalg.norm(p) * np.linalg.norm(colour) + 1e-9) > cos


def _mask(img, colour, cos=0.99):
    """Pixels of img (H, W, 3) that are shades of colour."""
    p = img.astype(float)
    c = p @ colour / (np.linalg.norm(p, axis=-1) * np.linalg.norm(colour) + 1e-9)
    return (c > cos) & (p.sum(-1) > 30)


def test_default_rgba_follows_mujoco_material_rule():
    model = scene.build(1)
    rgba = render.default_rgba(model)
    assert rgba.shape == (model.ngeom, 4) and rgba.dtype == np.float32
    np.testing.assert_allclose(rgba[model.geom("table").id], model.mat_rgba[model.material("mat_table").id])
    np.testing.assert_allclose(rgba[model.geom("block0").id], scene.COLORS["yellow"], rtol=1e-6)  # own rgba wins


@pytest.mark.slow
def test_shapes_and_dtypes(sc):
    assert sc.images.shape == (2, 3, H, 2 * W, 3) and sc.images.dtype == np.uint8
    assert sc.depths.shape == (2, 3, H, 2 * W) and sc.depths.dtype == np.float32


def test_matches_mujoco_ray_caster(sc):
    """Depth, geom (via colour) and normal (via shading) of every 4th pixel agree with mujoco.mj_ray."""
    geomid = np.zeros(1, np.int32)
    normal = np.zeros(3)
    stride = 4
    for env, data in enumerate(sc.datas):
        for pair, cams in enumerate(sc.index.cameras):
            for side, cam in enumerate(cams):
                rot, pos = data.cam_xmat[cam].reshape(3, 3), data.cam_xpos[cam]
                f = (H / 2) / np.tan(np.deg2rad(sc.model.cam_fovy[cam]) / 2)
                depth = _eye(sc.depths[env], pair, side)
                img = _eye(sc.images[env], pair, side)
                n_px = n_bad = 0
                for i in range(0, H, stride):
                    for j in range(0, W, stride):
                        ray = rot @ np.array([(j + 0.5 - W / 2) / f, (H / 2 - i - 0.5) / f, -1.0])
                        x = mujoco.mj_ray(sc.model, data, pos, ray, None, 1, -1, geomid, normal)
                        n_px += 1
                        if x < 0:
                            n_bad += depth[i, j] != render.DEPTH_FAR
                            continue
                        ok = abs(depth[i, j] - x) < 1e-3 * max(1.0, x)
                        cos = max(normal @ render.LIGHT_DIR, 0.0)
                        shade = render.AMBIENT[0] + render.DIFFUSE[0] * cos
                        want = np.clip(np.round(255 * np.clip(sc.rgba[geomid[0], :3] * shade, 0, 1)), 0, 255)
                        ok &= np.abs(img[i, j].astype(float) - want).max() <= 3
                        n_bad += not ok
                # edges and the coincident capsule spheres of the arm links may differ in a few pixels
                assert n_bad <= 0.01 * n_px, (env, pair, side, n_bad, n_px)


def test_block_appears_where_the_head_camera_projects_it(sc):
    top = BLOCK0_XYZ + [0, 0, BLOCK_HALF[2]]
    for side, cam in enumerate(sc.index.cameras[0]):
        row, col, z = _project(sc.model, sc.datas[0], cam, top)
        assert 0 < row < H and 0 < col < W
        img, depth = _eye(sc.images[0], 0, side), _eye(sc.depths[0], 0, side)
        assert _like(img[int(row), int(col)], BLUE), img[int(row), int(col)]
        assert abs(depth[int(row), int(col)] - z) < 0.01  # the top face or a stud


def test_stereo_disparity_has_the_pinhole_sign_and_size(sc):
    cams = sc.index.cameras[0]
    cols = [np.argwhere(_mask(_eye(sc.images[0], 0, side), BLUE))[:, 1].mean() for side in (0, 1)]
    want = [_project(sc.model, sc.datas[0], cam, BLOCK0_XYZ)[1] for cam in cams]
    disparity = cols[0] - cols[1]
    assert want[0] - want[1] > 2  # left eye at -x sees the block further right
    assert disparity > 0 and abs(disparity - (want[0] - want[1])) < 1.0, (disparity, want)


def test_lights_off_is_darker_but_not_black(sc):
    on, off = sc.images.astype(float).mean(), sc.dark.astype(float).mean()
    assert off < 0.45 * on
    assert off > 12
    # a lit block stays recognisable: still a shade of blue
    row, col, _ = _project(sc.model, sc.datas[0], sc.index.cameras[0][0], BLOCK0_XYZ + [0, 0, BLOCK_HALF[2]])
    assert _like(_eye(sc.dark[0], 0, 0)[int(row), int(col)], BLUE, cos=0.97)


def test_envs_in_one_batch_render_their_own_blocks(sc):
    assert (sc.images[0] != sc.images[1]).mean() > 0.05
    cam = sc.index.cameras[0][0]
    row, col, _ = _project(sc.model, sc.datas[0], cam, BLOCK0_XYZ + [0, 0, BLOCK_HALF[2]])
    assert _like(_eye(sc.images[0], 0, 0)[int(row), int(col)], BLUE)
    assert not _like(_eye(sc.images[1], 0, 0)[int(row), int(col)], BLUE)  # env 1's block is elsewhere


def test_alpha_zero_hides_a_geom(sc):
    rgba = sc.rgba.copy()
    rgba[list(sc.index.block_parts[0]), 3] = 0.0
    images, depths = sc.render(rgba, jnp.zeros(2))
    cam = sc.index.cameras[0][0]
    row, col, z = _project(sc.model, sc.datas[0], cam, BLOCK0_XYZ + [0, 0, BLOCK_HALF[2]])
    assert not _mask(_eye(np.asarray(images[0]), 0, 0), BLUE).any()
    assert _eye(np.asarray(depths[0]), 0, 0)[int(row), int(col)] > z + 0.02  # the table behind it


def test_wrist_camera_sees_the_block_between_its_fingers(sc):
    data, pair = sc.datas[1], 1  # the right wrist pair
    block_top = data.xpos[sc.model.body("block0").id] + [0, 0, BLOCK_HALF[2]]
    fingers = [data.geom_xpos[sc.model.geom(n).id] for n in ("r_finger_a", "r_finger_b")]
    for side, cam in enumerate(sc.index.cameras[pair]):
        img = _eye(sc.images[1], pair, side)
        row, col, _ = _project(sc.model, data, cam, block_top)
        assert _like(img[int(row), int(col)], BLUE), img[int(row), int(col)]
        finger_cols = []
        for p in fingers:
            r, c, _ = _project(sc.model, data, cam, p)
            assert _like(img[int(r), int(c)], RED), img[int(r), int(c)]
            finger_cols.append(c)
        assert min(finger_cols) < col < max(finger_cols)
        blue_cols = np.flatnonzero(_mask(img[int(row)], BLUE))  # the block along its row: all between the pads
        assert min(finger_cols) < blue_cols.min() and blue_cols.max() < max(finger_cols)


def test_render_camera_is_the_left_eye_of_its_pair(sc):
    mx = mjx.put_model(sc.model)
    cam = sc.index.cameras[0][0]
    one = jax.jit(lambda d: render.render_camera(RCFG, mx, d, sc.rgba, 0.0, cam))
    img, depth = one(mjx.put_data(sc.model, sc.datas[0]))
    np.testing.assert_array_equal(np.asarray(img), _eye(sc.images[0], 0, 0))
    np.testing.assert_allclose(np.asarray(depth), _eye(sc.depths[0], 0, 0), rtol=1e-6)


def test_unsupported_geom_types_are_rejected():
    model = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><geom type="cylinder" size="0.1 0.1"/></worldbody></mujoco>')
    with pytest.raises(NotImplementedError, match="cylinder"):
        render._geom_kinds(model)


@pytest.mark.slow  # one more render compile
def test_supersampling_averages_the_rays_of_each_pixel(sc):
    """supersample=3 at H/3 x W/3: each pixel the mean of its 3 x 3 sub-pixels of the full-size render
    (NumPy block means of the fixture's images; the nearest depth), the pixel's area integrated."""
    s, h, w = 3, H // 3, W // 3
    rcfg = render.RenderConfig(height=h, width=w, depth=True, supersample=s)
    mx = mjx.put_model(sc.model)
    dx = jax.tree.map(lambda *x: jnp.stack(x), *[mjx.put_data(sc.model, d) for d in sc.datas])
    images, depths = jax.jit(jax.vmap(lambda d: render.render_pairs(rcfg, mx, d, sc.rgba, 0.0, sc.index.cameras)))(dx)
    assert images.shape == (2, 3, h, 2 * w, 3) and images.dtype == jnp.uint8
    fine = sc.images.astype(float).reshape(2, 3, h, s, 2 * w, s, 3).mean((3, 5))  # (B, P, h, 2w, 3)
    np.testing.assert_allclose(np.asarray(images, float), fine, atol=1.0)  # the fine images were rounded first
    np.testing.assert_array_equal(np.asarray(depths), sc.depths.reshape(2, 3, h, s, 2 * w, s).min((3, 5)))
    assert (fine % 1 != 0).any()  # blended pixels exist: partial coverage shows
    with pytest.raises(ValueError, match=r"supersample=0: allowed an int in \[1, 8\]"):
        render.RenderConfig(supersample=0)
