"""Ray-cast D435i: intrinsics, optical-frame convention, noise, exclusion, colour, rate."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from sim.vision.camera import (
    R_MJ_TO_OPTICAL,
    CameraConfig,
    CameraIntrinsics,
    DepthCamera,
    organized_cloud,
    point_cloud,
    temporal_mean,
)

NOISELESS = CameraConfig().noiseless

# Camera 1 m above the floor looking straight down; MuJoCo camera axes: x = world +x (right),
# y = world +y (image up), so the view (−z_cam) is world −z.
DOWN_XML = """
<mujoco>
  <asset><material name="blue" rgba="0.1 0.2 0.9 1"/></asset>
  <worldbody>
    <geom name="floor" type="plane" size="3 3 0.1" rgba="0.6 0.6 0.6 1"/>
    <geom name="east" type="box" size="0.05 0.05 0.05" pos="0.3 0 0.05" rgba="0.9 0.1 0.1 1"/>
    <geom name="north" type="box" size="0.05 0.05 0.05" pos="0 0.2 0.05" material="blue"/>
    <body name="robot" pos="0 0 0.6">
      <geom name="robot_link" type="sphere" size="0.05" group="3" rgba="1 1 0 1"/>
    </body>
    <body name="tool" pos="-0.3 0 0.5">
      <geom name="tool_geom" type="sphere" size="0.05" rgba="1 0 1 1"/>
    </body>
    <camera name="d435i" pos="0 0 1" xyaxes="1 0 0 0 1 0"/>
  </worldbody>
</mujoco>
"""


def _load(xml: str) -> tuple[mujoco.MjModel, mujoco.MjData]:
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


def _gid(model: mujoco.MjModel, name: str) -> int:
    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)


def test_intrinsics_from_the_d435i_field_of_view() -> None:
    K = CameraIntrinsics.from_fov(848, 480)
    assert K.fx == pytest.approx(424 / math.tan(math.radians(43.5)))
    assert K.fy == pytest.approx(240 / math.tan(math.radians(29.0)))
    assert (K.cx, K.cy) == (423.5, 239.5)
    rays = K.rays()
    # the outermost pixel centres sit half a pixel inside the ±FOV/2 edges
    hfov = 2 * math.degrees(math.atan(rays[0, -1, 0] + 0.5 / K.fx))
    assert hfov == pytest.approx(87.0, abs=1e-9)
    pts = np.array([[0.1, -0.05, 0.8], [-0.3, 0.2, 1.7]])
    uv = K.project(pts)
    depth = np.zeros((K.height, K.width))
    # deprojecting a pixel at its depth gives back the point (project ∘ deproject)
    u, v = np.rint(uv[0]).astype(int)
    depth[v, u] = 0.8
    back = K.deproject(depth)[v, u]
    assert np.allclose(K.project(back[None])[0], [u, v])
    crop = K.crop(100, 50, 64, 32)
    assert crop.project(pts)[0] == pytest.approx(uv[0] - [100, 50])
    assert np.allclose(crop.rays(), rays[50:82, 100:164])


def test_rays_are_computed_once_per_intrinsics_and_read_only() -> None:
    """Every camera and frame of one image size shares one (H, W, 3) ray array (and the norms):
    it cannot be written through, so no user of it changes another's."""
    K = CameraIntrinsics.from_fov(64, 48)
    rays = K.rays()
    assert rays is CameraIntrinsics.from_fov(64, 48).rays()  # equal intrinsics: one array
    assert rays is not K.crop(1, 1, 62, 46).rays()
    np.testing.assert_array_equal(rays[47, 63], [(63 - K.cx) / K.fx, (47 - K.cy) / K.fy, 1.0])
    np.testing.assert_array_equal(K.ray_norms(), np.linalg.norm(rays.reshape(-1, 3), axis=1))
    for a in (rays, K.ray_norms()):
        with pytest.raises(ValueError, match="read-only"):
            a[0] = 0.0


def test_an_explicit_geom_colour_wins_over_its_material() -> None:
    """As MuJoCo draws it: the material's colour only where the geom keeps the default rgba."""
    xml = DOWN_XML.replace('material="blue"/>', 'material="blue" rgba="0.1 0.9 0.1 1"/>')
    model, data = _load(xml)
    frame = DepthCamera(model, "d435i", NOISELESS).capture(data)
    north = frame.rgb[frame.geom_id == _gid(model, "north")].astype(float)
    assert north.size and np.all(north[:, 1] > 3 * north[:, 2])  # green rgba, not blue


def test_optical_frame_convention_and_z_depth() -> None:
    model, data = _load(DOWN_XML)
    cam = DepthCamera(model, "d435i", NOISELESS)
    X = cam.pose(data)
    R_mj = data.cam_xmat[cam.camera_id].reshape(3, 3)
    assert np.allclose(X.R, R_mj @ R_MJ_TO_OPTICAL)
    assert np.allclose(X.R[:, 2], [0, 0, -1])  # optical z = viewing direction
    assert np.allclose(X.R[:, 1], [0, -1, 0])  # optical y = image down = world −y here
    frame = cam.capture(data)
    K = frame.intrinsics
    floor = frame.geom_id == _gid(model, "floor")
    # z-depth (not ray length): the whole floor is at 1 m, also at the image corners
    assert np.allclose(frame.depth[floor], 1.0, atol=1e-9)
    assert floor[0, 0] and floor[-1, -1]
    # world +x appears on the right, world +y (MuJoCo camera up) at the top of the image
    vs, us = np.nonzero(frame.geom_id == _gid(model, "east"))
    assert us.mean() > K.cx + 50 and abs(vs.mean() - K.cy) < 2
    vs, us = np.nonzero(frame.geom_id == _gid(model, "north"))
    assert vs.mean() < K.cy - 30 and abs(us.mean() - K.cx) < 2
    # the cloud lands on the true surfaces in X_B
    cloud = organized_cloud(frame)
    assert np.allclose(cloud[floor][:, 2], 0.0, atol=1e-9)
    east = cloud[frame.geom_id == _gid(model, "east")]  # its top and its inner side face
    assert np.all(np.abs(east[:, 0] - 0.3) <= 0.05 + 1e-9) and np.all(east[:, 2] <= 0.1 + 1e-9)
    assert np.mean(np.isclose(east[:, 2], 0.1)) > 0.8
    assert point_cloud(frame).shape == (np.count_nonzero(frame.depth > 0), 3)


def test_robot_geom_group_and_excluded_body_are_invisible() -> None:
    model, data = _load(DOWN_XML)
    seen = DepthCamera(model, "d435i", NOISELESS.model_copy(update={"geom_groups": (0, 3)}))
    assert np.any(seen.capture(data).geom_id == _gid(model, "robot_link"))
    default = DepthCamera(model, "d435i", NOISELESS)
    assert not np.any(default.capture(data).geom_id == _gid(model, "robot_link"))
    assert np.any(default.capture(data).geom_id == _gid(model, "tool_geom"))
    no_tool = DepthCamera(model, "d435i", NOISELESS, exclude_body="tool")
    assert not np.any(no_tool.capture(data).geom_id == _gid(model, "tool_geom"))
    with pytest.raises(ValueError):
        DepthCamera(model, "nope")


def test_colour_is_the_geom_colour_with_lambert_shading() -> None:
    model, data = _load(DOWN_XML)
    frame = DepthCamera(model, "d435i", NOISELESS).capture(data)
    east = frame.rgb[frame.geom_id == _gid(model, "east")].astype(float)
    north = frame.rgb[frame.geom_id == _gid(model, "north")].astype(float)
    assert np.all(east[:, 0] > 3 * east[:, 2])  # red geom rgba
    assert np.all(north[:, 2] > 3 * north[:, 0])  # blue from its material
    # the box top faces the camera: brighter than its sides seen at grazing angles
    top = frame.rgb[(frame.geom_id == _gid(model, "east")) & (frame.depth < 0.91)]
    side = frame.rgb[(frame.geom_id == _gid(model, "east")) & (frame.depth > 0.91)]
    assert top[:, 0].mean() > side[:, 0].mean() + 20


def test_depth_noise_grows_quadratically_and_stays_under_the_spec() -> None:
    xml = """<mujoco><worldbody>
      <geom type="plane" size="5 5 0.1"/>
      <camera name="near" pos="0 0 1" xyaxes="1 0 0 0 1 0"/>
      <camera name="far" pos="0 0 2" xyaxes="1 0 0 0 1 0"/>
    </worldbody></mujoco>"""
    model, data = _load(xml)
    cfg = CameraConfig(dropout_rate=0.0, depth_unit=0.0)
    for name, z in (("near", 1.0), ("far", 2.0)):
        f = DepthCamera(model, name, cfg).capture(data)
        err = f.depth[f.depth > 0] - z
        assert np.std(err) == pytest.approx(cfg.noise_coeff * z**2, rel=0.05)
        assert abs(np.mean(err)) < 1e-4
        if z == 2.0:
            assert np.sqrt(np.mean(err**2)) < 0.02 * z  # D435i: < 2 % at 2 m
    with pytest.raises(ValueError):
        CameraConfig(noise_coeff=0.02)  # would be 8 % at 2 m


def test_dropouts_random_and_at_depth_edges_seeded() -> None:
    model, data = _load(DOWN_XML)
    cfg = CameraConfig(dropout_rate=0.05, edge_dropout=1.0, seed=3)
    f = DepthCamera(model, "d435i", cfg).capture(data)
    clean = DepthCamera(model, "d435i", NOISELESS).capture(data)
    invalid = (f.depth == 0) & (clean.depth > 0)
    assert np.mean(invalid) == pytest.approx(0.05, abs=0.01)
    # all pixels along the 10 cm step at the box's far edge (top → floor behind) are dropped
    east = clean.geom_id == _gid(model, "east")
    edge = east & ~np.roll(east, -1, axis=1)  # right edge of the box, on the box
    assert np.all(f.depth[edge] == 0)
    again = DepthCamera(model, "d435i", cfg).capture(data)
    other = DepthCamera(model, "d435i", cfg.model_copy(update={"seed": 4})).capture(data)
    assert np.array_equal(f.depth, again.depth)
    assert not np.array_equal(f.depth, other.depth)


def test_window_capture_matches_the_full_frame_and_temporal_mean_averages() -> None:
    model, data = _load(DOWN_XML)
    cam = DepthCamera(model, "d435i", NOISELESS)
    full = cam.capture(data)
    win = cam.window_around(data, np.array([0.3, 0.0, 0.1]), 0.06)
    assert win is not None
    u0, v0, w, h = win
    part = cam.capture(data, window=win)
    assert np.array_equal(part.depth, full.depth[v0 : v0 + h, u0 : u0 + w])
    assert np.allclose(organized_cloud(part), organized_cloud(full)[v0 : v0 + h, u0 : u0 + w])
    assert cam.window_around(data, np.array([0.0, 0.0, 2.0]), 0.05) is None  # behind
    noisy = DepthCamera(model, "d435i", CameraConfig(dropout_rate=0.0, edge_dropout=0.0))
    frames = [noisy.capture(data, window=win) for _ in range(16)]
    floor = part.geom_id == _gid(model, "floor")
    one = np.std(frames[0].depth[floor] - part.depth[floor])
    mean = np.std(temporal_mean(frames).depth[floor] - part.depth[floor])
    assert mean == pytest.approx(one / 4, rel=0.25)


def test_a_burst_is_the_frames_one_capture_at_a_time_gives_from_one_ray_cast(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """capture_burst(n): the n frames n captures give (the same noise draws, in order: every
    noise stage on), with one mj_multiRay call instead of n."""
    model, data = _load(DOWN_XML)
    cfg = CameraConfig(dropout_rate=0.05, edge_dropout=0.5, seed=7)
    win = DepthCamera(model, "d435i", cfg).window_around(data, np.array([0.3, 0.0, 0.1]), 0.1)
    one_by_one = DepthCamera(model, "d435i", cfg)
    singles = [one_by_one.capture(data, window=win, colour=False) for _ in range(4)]
    calls = []
    real = mujoco.mj_multiRay
    monkeypatch.setattr(mujoco, "mj_multiRay", lambda *a: calls.append(1) or real(*a))
    burst = DepthCamera(model, "d435i", cfg).capture_burst(data, 4, window=win, colour=False)
    assert len(calls) == 1 and len(burst) == 4
    for a, b in zip(singles, burst, strict=True):
        assert np.array_equal(a.depth, b.depth) and np.array_equal(a.geom_id, b.geom_id)
    assert not np.array_equal(burst[0].depth, burst[1].depth)  # each its own noise
    with pytest.raises(ValueError, match="n must be"):
        DepthCamera(model, "d435i", cfg).capture_burst(data, 0)


def test_frame_rate_helper() -> None:
    model, _ = _load(DOWN_XML)
    cam = DepthCamera(model, "d435i", CameraConfig(fps=15))
    ticks = [k * 0.001 for k in range(2000)]
    due = [t for t in ticks if cam.due(t)]
    assert len(due) == 30
    assert np.allclose(np.diff(due), 1 / 15, atol=0.0011)


def test_default_frame_is_a_ninth_of_full_resolution() -> None:
    """The default frame is 424x240 (a ninth of 1280x720's pixels, one ray per pixel); its
    cost is a benchmark figure, not a test."""
    model, data = _load(DOWN_XML)
    cam = DepthCamera(model, "d435i")
    assert (cam.intrinsics.width, cam.intrinsics.height) == (424, 240)
    frame = cam.capture(data)
    assert frame.depth.shape == (240, 424)
