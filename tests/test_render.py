"""Software renderer: exact depth, feature truth with occlusion, true flow, determinism,
back-face culling, the posed boom and the viewpoints of thesis 2.3."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import aircraft
from sitl.boom import BoomParameters, boom_axis
from sitl.mesh import Mesh, MeshError, cylinder_x, load_obj, plate, sphere, write_obj
from sitl.render import (
    SKY,
    TERRAIN,
    Renderer,
    RenderOptions,
    SceneObject,
    _mesh_geometry,
    _mesh_polygons,
)
from sitl.viewpoints import (
    NOMINAL_TRAIL_THETA4,
    ViewpointError,
    boom_object,
    boom_operator_view,
    boom_pose_t,
    chase_view,
    uav_camera_view,
)
from vision.camera import PinholeCamera, camera_mount
from vision.feature_model import project_features
from vision.geometry import invert_transform, make_transform, transform_from_pose, transform_points

CAM = PinholeCamera(f=300.0, width=320, height=240)


def wall(distance: float) -> SceneObject:
    """A 40 m square facing the camera (which looks along +x of E) at ``distance``."""
    quad = plate(
        [[0, -20, -20], [0, 20, -20], [0, 20, 20], [0, -20, 20]], 0.01, (50, 200, 50), axis=0
    )
    return SceneObject("wall", quad, transform_from_pose([distance, 0, 0], 0, 0, 0))


def test_depth_of_a_wall_is_exact_and_sky_elsewhere() -> None:
    frame = Renderer(CAM).render(np.eye(4), [wall(30.0)])
    inside = frame.label == 0
    assert inside.mean() > 0.9  # the wall fills the view
    np.testing.assert_allclose(frame.depth[inside], 30.0 - 0.005, atol=1e-3)
    far = Renderer(CAM).render(np.eye(4), [wall(3000.0)])
    assert (far.label == SKY).mean() > 0.9
    assert np.isinf(far.depth[far.label == SKY]).all()


def test_terrain_depth_matches_ray_plane_intersection() -> None:
    E_T_C = transform_from_pose([0.0, 0.0, -800.0], 0.0, np.radians(-15), 0.0)
    r = Renderer(CAM, RenderOptions(terrain_altitude_m=700.0))
    frame = r.render(invert_transform(E_T_C), [])
    ground = frame.label == TERRAIN
    assert 0.3 < ground.mean() < 1.0
    assert (frame.label[0] == SKY).all()  # the horizon is in view
    # The centre pixel looks 15 deg down from 100 m: range = depth along x = 100/sin 15.
    assert frame.label[120, 160] == TERRAIN
    assert frame.depth[120, 160] == pytest.approx(100.0 / np.sin(np.radians(15)), rel=1e-3)


def tanker_scene() -> tuple[SceneObject, np.ndarray]:
    model = aircraft.load_tanker_features()
    mesh = load_obj(aircraft.data_path("KC135", "mesh.obj"))
    tanker = SceneObject(
        "tanker", mesh, transform_from_pose([0, 0, -6000], 0, 0, 0), model.points_t, model.hue
    )
    C_T_U = camera_mount([5.0, 0.0, -0.5], 0.0, np.radians(12), 0.0)
    C_T_E = C_T_U @ invert_transform(transform_from_pose([-50, 0, -5990], 0, 0, 0))
    return tanker, C_T_E


def test_feature_truth_projects_and_detects_occlusion() -> None:
    cam = PinholeCamera.from_hfov(np.radians(70), 640, 480)
    tanker, C_T_E = tanker_scene()
    r = Renderer(cam)
    px, vis = r.feature_truth(C_T_E, [tanker], 0)
    assert tanker.features_b is not None
    expected = cam.project(transform_points(C_T_E @ tanker.E_T_B, tanker.features_b))
    np.testing.assert_allclose(px, expected)
    assert vis.sum() >= 10
    # A wall between the camera and the tanker hides every feature.
    blocker = SceneObject(
        "wall", wall(0.0).mesh, invert_transform(C_T_E) @ transform_from_pose([10.0, 0, 0], 0, 0, 0)
    )
    _, vis2 = r.feature_truth(C_T_E, [tanker, blocker], 0)
    assert not vis2.any()


def test_markers_paint_the_visible_features() -> None:
    cam = PinholeCamera.from_hfov(np.radians(70), 640, 480)
    tanker, C_T_E = tanker_scene()
    plain = Renderer(cam).render(C_T_E, [tanker]).image
    marked = Renderer(cam, RenderOptions(markers=True)).render(C_T_E, [tanker]).image
    px, vis = Renderer(cam).feature_truth(C_T_E, [tanker], 0)
    changed = np.any(plain != marked, axis=2)
    for c, r_ in np.round(px[vis]).astype(int):
        assert changed[r_, c]


def test_true_flow_for_camera_translation_over_terrain() -> None:
    """Camera moving 5 m forward: flow of each terrain pixel equals reprojection of its
    ground point, and the flow diverges from the focus of expansion."""
    E_T_C0 = transform_from_pose([0.0, 0.0, -800.0], 0.0, np.radians(-30), 0.0)
    E_T_C1 = transform_from_pose([5.0, 0.0, -800.0], 0.0, np.radians(-30), 0.0)
    r = Renderer(CAM, RenderOptions(terrain_altitude_m=700.0))
    f0 = r.render(invert_transform(E_T_C0), [])
    flow = r.true_flow(f0, invert_transform(E_T_C1), [])
    # Centre pixel: ground point at 200 m range, 173.2 m ahead, 100 m below.
    p_e = np.array([200 * np.cos(np.radians(30)), 0.0, -700.0])
    p_c1 = transform_points(invert_transform(E_T_C1), p_e)
    expected = CAM.project(p_c1)[0] - [160.0, 120.0]
    np.testing.assert_allclose(flow[120, 160], expected, atol=1e-6)
    assert flow[200, 160, 1] > 0  # below centre: moves down (away from the FOE)
    assert np.isnan(flow[f0.label == SKY]).all()


def test_noise_is_seeded() -> None:
    opts = RenderOptions(noise_sigma=5.0, blur_sigma_px=1.0)
    a = Renderer(CAM, opts, seed=3).render(np.eye(4), [wall(30.0)]).image
    b = Renderer(CAM, opts, seed=3).render(np.eye(4), [wall(30.0)]).image
    c = Renderer(CAM, opts, seed=4).render(np.eye(4), [wall(30.0)]).image
    np.testing.assert_array_equal(a, b)
    assert np.any(a != c)


def test_obj_round_trip_and_bad_file(tmp_path: Path) -> None:
    mesh = wall(1.0).mesh
    write_obj(mesh, tmp_path / "m.obj")
    back = load_obj(tmp_path / "m.obj")
    np.testing.assert_allclose(back.vertices, mesh.vertices, atol=1e-4)
    np.testing.assert_array_equal(back.colors, mesh.colors)
    (tmp_path / "bad.obj").write_text("v 1 2 x\n")
    with pytest.raises(MeshError, match="bad.obj:1"):
        load_obj(tmp_path / "bad.obj")
    with pytest.raises(MeshError, match="out of range"):
        Mesh(np.zeros((3, 3)), np.array([[0, 1, 5]]), np.zeros((1, 3), dtype=np.uint8))


def test_back_faces_of_closed_parts_are_culled_and_normals_point_out() -> None:
    # A tapered cylinder built from +x to -x (reversed winding) and a sphere: both closed.
    tube = cylinder_x(2.0, -2.0, 1.0, 0.5, (90, 90, 90))
    tri, normal, cullable = _mesh_geometry(tube)
    assert cullable.all()
    outward = np.einsum("ij,ij->i", normal, tri.mean(axis=1) - tube.vertices.mean(axis=0))
    assert (outward > 0).all()
    # A plate whose caps are wound against its sides is not treated as closed.
    assert not _mesh_geometry(wall(0.0).mesh)[2].all()
    # Only the near half of a sphere is drawn: the centre pixel is 5 m short of its centre.
    ball = SceneObject("ball", sphere(5.0, (200, 80, 80), 16, 32), np.eye(4))
    ball.E_T_B = transform_from_pose([30.0, 0, 0], 0, 0, 0)
    frame = Renderer(CAM).render(np.eye(4), [ball])
    assert frame.depth[120, 160] == pytest.approx(25.0, abs=0.05)
    core = (slice(90, 151), slice(130, 191))  # well inside the 50 px silhouette
    assert (frame.label[core] == 0).all()
    assert np.all(frame.depth[core] < 27.0)


def contact_scene() -> tuple[list[SceneObject], np.ndarray, np.ndarray, np.ndarray]:
    """Tanker, boom at nominal trail and the ICE-101 with its receptacle (3, 0, -0.8) m in U
    at the boom tip (d6 = 3 m): the contact position."""
    E_T_T = transform_from_pose([100.0, 20.0, -6000.0], np.radians(20), 0.0, 0.0)
    tanker = SceneObject("tanker", load_obj(aircraft.data_path("KC135", "mesh.obj")), E_T_T)
    boom = boom_object(E_T_T)
    p = BoomParameters()
    tip_t = np.asarray(p.pivot_t) + (p.L1 + 3.0) * boom_axis(NOMINAL_TRAIL_THETA4, 0.0)
    receptacle_u = np.array([3.0, 0.0, -0.8])
    E_T_U = E_T_T @ make_transform(np.eye(3), tip_t - receptacle_u)
    uav = SceneObject("uav", load_obj(aircraft.data_path("ICE101", "mesh.obj")), E_T_U)
    return [tanker, boom, uav], E_T_T, E_T_U, transform_points(E_T_T, tip_t)[0]


def test_boom_pose_follows_the_boom_axis() -> None:
    p = BoomParameters()
    for th4, th5 in ((0.0, 0.0), (np.radians(30), 0.0), (np.radians(25), np.radians(-10))):
        T = boom_pose_t(th4, th5)
        np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-12)
        tip = transform_points(T, [-p.L1, 0.0, 0.0])[0]
        np.testing.assert_allclose(tip, np.asarray(p.pivot_t) + p.L1 * boom_axis(th4, th5))
    with pytest.raises(ViewpointError, match="nan"):
        boom_pose_t(float("nan"), 0.0)
    with pytest.raises(ViewpointError, match="theta4"):
        boom_object(np.eye(4), [0.1])
    with pytest.raises(ViewpointError, match="E_T_T"):
        boom_object(np.eye(3))


def test_boom_operator_view_sees_the_boom_and_the_receiver_at_contact() -> None:
    objects, E_T_T, _, tip_e = contact_scene()
    cam = PinholeCamera.from_hfov(np.radians(60), 320, 240)
    C_T_E = boom_operator_view(E_T_T)
    np.testing.assert_allclose(C_T_E[:3, :3] @ C_T_E[:3, :3].T, np.eye(3), atol=1e-12)
    frame = Renderer(cam).render(C_T_E, objects)
    assert (frame.label == 1).mean() > 0.005  # the boom
    assert (frame.label == 2).mean() > 0.02  # the receiver
    tip_px = cam.project(transform_points(C_T_E, tip_e))
    assert cam.in_image(tip_px, margin=10).all()
    with pytest.raises(ViewpointError, match="depression"):
        boom_operator_view(E_T_T, depression=2.0)


def test_uav_camera_and_chase_views() -> None:
    objects, _, E_T_U, _ = contact_scene()
    C_T_U = camera_mount([5.0, 0.0, -0.5], 0.0, np.radians(12), 0.0)
    C_T_E = uav_camera_view(E_T_U, C_T_U)
    # A point 100 m along the camera's optical axis projects to the principal point.
    ahead_e = transform_points(invert_transform(C_T_E), [100.0, 0.0, 0.0])
    ahead_u = transform_points(invert_transform(E_T_U), ahead_e)[0]
    np.testing.assert_allclose(transform_points(C_T_U, ahead_u)[0], [100.0, 0.0, 0.0], atol=1e-9)
    frame = Renderer(CAM).render(C_T_E, objects)
    assert (frame.label == 0).mean() > 0.05  # the tanker ahead and above
    chase = Renderer(CAM).render(chase_view(E_T_U), objects)
    assert (chase.label == 2).mean() > 0.02  # the UAV in front of the chase camera
    with pytest.raises(ViewpointError, match="C_T_U"):
        uav_camera_view(E_T_U, np.full((4, 4), np.nan))
    with pytest.raises(ViewpointError, match="pitch"):
        chase_view(E_T_U, pitch=2.0)


def test_coplanar_face_pairs_are_drawn_as_quads() -> None:
    mesh = load_obj(aircraft.data_path("KC135", "mesh.obj"))
    poly_v, poly_f = _mesh_polygons(mesh)
    # Every face is drawn exactly once, and each quad is the union of its two faces.
    assert np.array_equal(np.sort(np.unique(poly_f)), np.arange(len(mesh.faces)))
    quads = poly_f[:, 0] != poly_f[:, 1]
    assert len(np.unique(poly_f)) == len(poly_f) + quads.sum()
    assert quads.sum() > 100
    for v, (f, g) in zip(poly_v[quads], poly_f[quads], strict=True):
        assert set(v.tolist()) == set(mesh.faces[f].tolist()) | set(mesh.faces[g].tolist())
    # Quads are planar: every vertex on the plane of the first three.
    for v in poly_v[quads]:
        p = mesh.vertices[v]
        n = np.cross(p[1] - p[0], p[2] - p[0])
        np.testing.assert_allclose((p - p[0]) @ n / np.linalg.norm(n), 0.0, atol=1e-6)


def test_markers_facing_away_are_neither_drawn_nor_visible() -> None:
    cam = PinholeCamera.from_hfov(np.radians(70), 640, 480)
    model = aircraft.load_tanker_features()
    mesh = load_obj(aircraft.data_path("KC135", "mesh.obj"))
    E_T_T = transform_from_pose([0, 0, -6000], 0, 0, 0)
    C_T_U = camera_mount([5.0, 0.0, -0.5], 0.0, np.radians(25), 0.0)
    C_T_E = C_T_U @ invert_transform(transform_from_pose([-50, 0, -5990], 0, 0, 0))
    plain = SceneObject("tanker", mesh, E_T_T, model.points_t, model.hue)
    faced = SceneObject(
        "tanker", mesh, E_T_T, model.points_t, model.hue, model.normals_t, model.view_cos
    )
    r = Renderer(cam, RenderOptions(markers=True))
    _, vis_plain = r.feature_truth(C_T_E, [plain], 0)
    _, vis = r.feature_truth(C_T_E, [faced], 0)
    assert vis.sum() >= 12
    assert not (vis & ~vis_plain).any()  # facing only ever hides
    # every point the model's normals hide from this camera is hidden in the render too
    _, facing = project_features(
        model.points_t, C_T_E @ E_T_T, cam, 0.0, model.normals_t, model.view_cos
    )
    assert not (vis & ~facing).any()
    # a marker is drawn only where it is visible: flip every normal and none is drawn
    flipped = SceneObject(
        "tanker", mesh, E_T_T, model.points_t, model.hue, -model.normals_t, model.view_cos
    )
    no_normal = ~np.any(model.normals_t != 0, axis=1)
    _, vis_flipped = r.feature_truth(C_T_E, [flipped], 0)
    assert not (vis_flipped & ~no_normal).any()
    img_faced = r.render(C_T_E, [faced], truth=False).image
    img_flipped = r.render(C_T_E, [flipped], truth=False).image
    px = cam.project(transform_points(C_T_E @ E_T_T, model.points_t))
    for k in np.flatnonzero(vis & ~no_normal):
        u, v = np.round(px[k]).astype(int)
        patch = (slice(v - 2, v + 3), slice(u - 2, u + 3))
        assert np.abs(img_faced[patch].astype(int) - img_flipped[patch].astype(int)).max() > 60
