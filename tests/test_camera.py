"""Pinhole camera (eq 58) and the OpenCV axis mapping."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import aircraft
from vision.camera import PinholeCamera, R_cv_c, camera_mount, pose_from_cv, pose_to_cv
from vision.feature_model import FeatureModelError, parse_feature_model, project_features
from vision.geometry import make_transform, rotation_from_euler, transform_points

CAM = PinholeCamera(f=289.7, width=320, height=240)


def test_eq58_closed_form() -> None:
    # A point 10 m ahead, 1 m right, 0.5 m down: u = f*y/x, v = f*z/x.
    uv = CAM.project_uv([[10.0, 1.0, 0.5]])
    np.testing.assert_allclose(uv, [[28.97, 14.485]])
    np.testing.assert_allclose(CAM.project([[10.0, 1.0, 0.5]]), [[188.97, 134.485]])
    assert CAM.cx == 160.0 and CAM.cy == 120.0


def test_behind_camera_is_nan_and_not_in_image() -> None:
    px = CAM.project([[-1.0, 0.0, 0.0], [0.0, 1.0, 1.0]])
    assert np.isnan(px).all()
    assert not CAM.in_image(px).any()


def test_invalid_camera_raises() -> None:
    with pytest.raises(ValueError, match="focal"):
        PinholeCamera(f=-1.0, width=320, height=240)
    with pytest.raises(ValueError, match="size"):
        PinholeCamera(f=100.0, width=0, height=240)
    with pytest.raises(ValueError, match="hfov"):
        PinholeCamera.from_hfov(4.0, 320, 240)


@settings(max_examples=40)
@given(
    st.floats(-0.5, 0.5),
    st.floats(-0.5, 0.5),
    st.floats(-0.5, 0.5),
    st.floats(-5, 5),
    st.floats(-5, 5),
    st.floats(20, 60),
)
def test_matches_opencv_projectpoints(
    psi: float, th: float, ph: float, y: float, z: float, x: float
) -> None:
    """Our projection of T points equals cv2.projectPoints through pose_to_cv."""
    R_c_t = rotation_from_euler(psi, th, ph)
    t_c = np.array([x, y, z])
    pts_t = np.random.default_rng(0).uniform(-10, 10, (8, 3))
    ours = CAM.project(transform_points(make_transform(R_c_t, t_c), pts_t))
    rvec, tvec = pose_to_cv(R_c_t, t_c)
    cv, _ = cv2.projectPoints(pts_t, rvec, tvec, CAM.K, None)
    np.testing.assert_allclose(ours, cv.reshape(-1, 2), atol=1e-6)
    R2, t2 = pose_from_cv(rvec, tvec)
    np.testing.assert_allclose(R2, R_c_t, atol=1e-9)
    np.testing.assert_allclose(t2, t_c, atol=1e-9)


def test_rays_reproject() -> None:
    px = np.array([[0.0, 0.0], [160.0, 120.0], [319.0, 239.0]])
    rays = CAM.rays(px)
    np.testing.assert_allclose(np.linalg.norm(rays, axis=1), 1.0)
    np.testing.assert_allclose(CAM.project(rays * 7.0), px, atol=1e-9)
    np.testing.assert_allclose(R_cv_c() @ [1, 0, 0], [0, 0, 1])


def test_camera_mount_round_trip() -> None:
    C_T_U = camera_mount([4.0, 0.2, -0.5], 0.05, np.radians(12), 0.0)
    # The camera origin, expressed in U, maps to the C origin.
    np.testing.assert_allclose(transform_points(C_T_U, [4.0, 0.2, -0.5]), [[0, 0, 0]], atol=1e-12)


def test_tanker_feature_model_loads_and_projects() -> None:
    model = aircraft.load_tanker_features()
    assert len(model) >= 12
    assert model.points_t.shape == (len(model), 3)
    assert np.all((0 <= model.hue) & (model.hue < 1))
    # Camera 50 m behind and 10 m below the tanker, looking forward and 11 deg up.
    R_t_c = rotation_from_euler(0.0, np.arctan2(10, 50), 0.0)
    C_T_T = np.linalg.inv(make_transform(R_t_c, [-50.0, 0.0, 10.0]))
    cam = PinholeCamera.from_hfov(np.radians(60), 640, 480)
    px, vis = project_features(model.points_t, C_T_T, cam)
    assert vis.sum() >= 10


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("[[feature]]\nname='a'\n", "at least 4"),
        ("x = 1", "unknown key"),
        ("not toml ===", "not valid TOML"),
    ],
)
def test_bad_feature_model(text: str, needle: str) -> None:
    with pytest.raises(FeatureModelError, match=needle):
        parse_feature_model(text)


def test_bad_feature_value_names_key() -> None:
    good = aircraft.data_path("KC135", "features.toml").read_text()
    bad = good.replace("area = 12", "area = 99", 1)
    with pytest.raises(FeatureModelError, match=r"feature\[0\]\.area.*99"):
        parse_feature_model(bad)


def test_feature_normals_hide_what_faces_away_or_is_seen_edge_on() -> None:
    model = aircraft.load_tanker_features()
    i = model.names.index("exhaust_inboard_left")  # on the nacelle's aft face
    j = model.names.index("inlet_inboard_left")  # on its forward face
    cam = PinholeCamera.from_hfov(np.radians(70), 640, 480)
    behind = np.linalg.inv(make_transform(np.eye(3), [-50.0, 0.0, 3.0]))
    ahead = np.linalg.inv(make_transform(rotation_from_euler(np.pi, 0.0, 0.0), [60.0, 0.0, 3.0]))
    for C_T_T, seen, hidden in ((behind, i, j), (ahead, j, i)):
        _, in_view = project_features(model.points_t, C_T_T, cam)
        _, vis = project_features(model.points_t, C_T_T, cam, 0.0, model.normals_t, model.view_cos)
        assert in_view[seen] and in_view[hidden]
        assert vis[seen] and not vis[hidden]
    # Seen at 80 deg from its normal, past the 75 deg default, a belly marker is hidden;
    # at 60 deg it is seen. Features without a normal are seen from anywhere.
    text = """
[[feature]]
name = "belly"
t = [0.0, 0.0, 0.0]
area = 12
hue = 0.5
normal = [0.0, 0.0, 1.0]
[[feature]]
name = "a"
t = [1.0, 0.0, 0.0]
area = 12
hue = 0.1
[[feature]]
name = "b"
t = [0.0, 1.0, 0.0]
area = 12
hue = 0.2
[[feature]]
name = "c"
t = [0.0, 0.0, -1.0]
area = 12
hue = 0.3
[refueling_window]
center_t = [-27.0, 0.0, 8.0]
half_size = [0.5, 0.5, 0.5]
"""
    m = parse_feature_model(text)
    for angle_deg, expect in ((80.0, False), (60.0, True)):
        a = np.radians(angle_deg)
        cam_t = 40.0 * np.array([-np.sin(a), 0.0, np.cos(a)])  # aft and below
        R_t_c = rotation_from_euler(0.0, np.pi / 2 - a, 0.0)  # looking up at the origin
        C_T_T = np.linalg.inv(make_transform(R_t_c, cam_t))
        _, vis = project_features(m.points_t, C_T_T, cam, 0.0, m.normals_t, m.view_cos)
        assert vis[0] == expect, angle_deg
        assert vis[1:].all()


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        ("normal = [0.0, 0.0, 0.0]", r"normal must not be zero.*0\.0"),
        ("view_deg = 40.0", r"view_deg needs a normal.*40"),
        ("normal = [0.0, 0.0, 1.0]\nview_deg = 0.0", r"view_deg must be in.*0\.0"),
        ("normal = [0.0, 1.0]", r"normal must be 3 finite numbers"),
    ],
)
def test_bad_feature_normal_names_it(edit: str, needle: str) -> None:
    good = aircraft.data_path("KC135", "features.toml").read_text()
    # feature[0] gets the edit after its hue line (its own normal removed first)
    lines = good.split("\n")
    start = lines.index("[[feature]]")
    end = lines.index("[[feature]]", start + 1)
    block = [ln for ln in lines[start:end] if not ln.startswith(("normal", "view_deg"))]
    block.insert(block.index(next(ln for ln in block if ln.startswith("hue"))) + 1, edit)
    bad = "\n".join(lines[:start] + block + lines[end:])
    with pytest.raises(FeatureModelError, match=needle):
        parse_feature_model(bad)
