"""``python -m sitl.bench render --json PATH``: renderer speed and ground-truth accuracy.

Measured on the refuel scenario's tanker view (the KC-135 with its boom at the nominal
30 deg trail, UAV at pre-contact, camera mount and options from
``sitl/scenarios/refuel.toml``) at 320x240 and 640x480:

* ``render.<WxH>.median_ms``: image only (what the SITL sends every frame);
  ``render.<WxH>.truth_median_ms``: with the depth/label buffers used for true flow.
* ``features.max_error_px``: rendered marker centres against the feature model projected
  under the true pose (markers are drawn at those projections; this checks the pipeline
  end to end by locating each marker's colour blob in the image).
* ``flow.max_error_px``: true flow field against finite differences of projections of the
  same 3-D points (terrain, tanker and boom) between two poses 0.1 s apart.
* ``render.boom_operator_640x480.median_ms``: the boom operator's view of the boom and the
  receiver (ICE-101) at the contact position.
"""

from __future__ import annotations

import time
from typing import Any

import cv2
import numpy as np

import aircraft
from sitl.boom import BoomParameters, boom_axis
from sitl.mesh import load_obj
from sitl.render import Renderer, RenderOptions, SceneObject
from sitl.scenario import load_scenario
from sitl.viewpoints import NOMINAL_TRAIL_THETA4, boom_object, boom_operator_view, uav_camera_view
from vision.bench.common import parser, table, write_json
from vision.camera import PinholeCamera, camera_mount
from vision.geometry import invert_transform, make_transform, transform_from_pose, transform_points


def _scene(t: float) -> tuple[np.ndarray, list[SceneObject]]:
    """Camera pose and [tanker, boom] at time ``t`` (s): the UAV closing at 1 m/s and
    1 deg/s yaw."""
    sc = load_scenario("refuel")
    model = aircraft.load_tanker_features()
    mesh = load_obj(aircraft.data_path("KC135", "mesh.obj"))
    alt = sc.world.altitude_m
    tanker = SceneObject(
        "tanker",
        mesh,
        transform_from_pose([205.0 * t, 0, -alt], 0, 0, 0),
        model.points_t,
        model.hue,
    )
    off = np.array(sc.world.uav_offset_p_m) + [1.0 * t, 0.0, 0.0]
    E_T_U = transform_from_pose(
        [205.0 * t + off[0], off[1], -alt + off[2]], np.radians(1.0) * t, 0, 0
    )
    psi, th, ph = np.radians(sc.camera.mount_euler_deg)
    C_T_U = camera_mount(sc.camera.mount_position_u_m, psi, th, ph)
    return uav_camera_view(E_T_U, C_T_U), [tanker, boom_object(tanker.E_T_B)]


def _mesh_in_c(objects: list[SceneObject], C_T_E: np.ndarray) -> np.ndarray:
    tris = []
    for obj in objects:
        M = C_T_E @ obj.E_T_B
        tris.append(obj.mesh.triangles() @ M[:3, :3].T + M[:3, 3])
    return np.concatenate(tris)


def _contact_scene() -> tuple[np.ndarray, list[SceneObject]]:
    """The boom operator's view and [tanker, boom, receiver] with the receiver's
    receptacle (3, 0, -0.8) m in U at the boom tip (nominal trail, d6 = 3 m)."""
    E_T_T = transform_from_pose([0.0, 0.0, -6000.0], 0.0, 0.0, 0.0)
    tanker = SceneObject("tanker", load_obj(aircraft.data_path("KC135", "mesh.obj")), E_T_T)
    p = BoomParameters()
    tip_t = np.asarray(p.pivot_t) + (p.L1 + 3.0) * boom_axis(NOMINAL_TRAIL_THETA4, 0.0)
    E_T_U = E_T_T @ make_transform(np.eye(3), tip_t - [3.0, 0.0, -0.8])
    uav = SceneObject("uav", load_obj(aircraft.data_path("ICE101", "mesh.obj")), E_T_U)
    return boom_operator_view(E_T_T), [tanker, boom_object(E_T_T), uav]


def _ray_mesh(rays: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Range along unit ``rays`` (R, 3) from the origin to the nearest triangle (inf: none)."""
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    pvec = np.cross(rays[:, None, :], e2[None])
    det = np.einsum("rfk,fk->rf", pvec, e1)
    tvec = -tri[:, 0]
    qvec = np.cross(tvec, e1)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.einsum("rfk,fk->rf", pvec, tvec) / det
        v = np.einsum("rk,fk->rf", rays, qvec) / det
        t = np.einsum("fk,fk->f", e2, qvec)[None, :] / det
        ok = (np.abs(det) > 1e-12) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    return np.asarray(np.where(ok, t, np.inf).min(axis=1))


def main(argv: list[str]) -> int:
    args = parser("render", __doc__.splitlines()[0] if __doc__ else "").parse_args(argv)
    sc = load_scenario("refuel")
    C_T_E, scene = _scene(0.0)
    tanker = scene[0]
    out: dict[str, Any] = {"render": {}}
    rows = []
    for w, h in ((320, 240), (640, 480)):
        cam = PinholeCamera.from_hfov(np.radians(70.0), w, h)
        opts = RenderOptions(
            terrain_altitude_m=0.0,
            markers=True,
            noise_sigma=sc.camera.noise_sigma,
            blur_sigma_px=sc.camera.blur_sigma_px,
        )
        r = Renderer(cam, opts, seed=args.seed)
        res = {}
        for truth in (False, True):
            r.render(C_T_E, scene, truth=truth)
            times = []
            for _ in range(40):
                t0 = time.perf_counter()
                r.render(C_T_E, scene, truth=truth)
                times.append(time.perf_counter() - t0)
            res["truth_median_ms" if truth else "median_ms"] = float(np.median(times) * 1e3)
        out["render"][f"{w}x{h}"] = res
        rows.append([f"{w}x{h}", res["median_ms"], res["truth_median_ms"]])
        if (w, h) == (640, 480):
            C_T_E_op, contact = _contact_scene()
            r.render(C_T_E_op, contact, truth=False)
            times = []
            for _ in range(20):
                t0 = time.perf_counter()
                r.render(C_T_E_op, contact, truth=False)
                times.append(time.perf_counter() - t0)
            op_ms = float(np.median(times) * 1e3)
            out["render"]["boom_operator_640x480"] = {"median_ms": op_ms}
            rows.append(["640x480 boom operator", op_ms, None])
    print(table(["size", "image ms", "with truth ms"], rows, "Renderer (refuel tanker view)"))

    # Marker centres against the projected feature model (no noise, no blur).
    cam = PinholeCamera.from_hfov(np.radians(70.0), 640, 480)
    r = Renderer(cam, RenderOptions(markers=True), seed=args.seed)
    frame = r.render(C_T_E, scene)
    px, vis = r.feature_truth(C_T_E, scene, 0)
    # Each marker is a 2x2 checker whose X-junction should sit at the projection: find the
    # junction in the image with cv2.cornerSubPix, started from the rounded projection.
    grey = cv2.cvtColor(frame.image, cv2.COLOR_BGR2GRAY).astype(np.float32)
    starts = np.round(px[vis]).astype(np.float32).reshape(-1, 1, 2)
    found = cv2.cornerSubPix(
        grey,
        starts.copy(),
        (2, 2),  # 5x5: the junction, not the mesh edges next to some markers
        (-1, -1),
        (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4),
    ).reshape(-1, 2)
    errors = [float(e) for e in np.linalg.norm(found - px[vis], axis=1)]
    out["features"] = {
        "visible": int(vis.sum()),
        "located": len(errors),
        "max_error_px": max(errors) if errors else None,
    }

    # True flow against finite differences of projections.
    r = Renderer(cam, RenderOptions(terrain_altitude_m=5900.0), seed=args.seed)
    C_T_E1, scene1 = _scene(0.1)
    tanker1 = scene1[0]
    f0 = r.render(C_T_E, scene)
    flow = r.true_flow(f0, C_T_E1, [ob.E_T_B for ob in scene1])
    rng = np.random.default_rng(args.seed)
    ok = np.flatnonzero(np.isfinite(flow[..., 0]).ravel())
    pick = rng.choice(ok, size=min(2000, len(ok)), replace=False)
    rows_, cols_ = np.unravel_index(pick, flow.shape[:2])
    # Independent 3-D points: each pixel's ray cast against the ground plane and the mesh.
    rays = cam.rays(np.column_stack([cols_, rows_]).astype(float))
    hit_t = _ray_mesh(rays, _mesh_in_c(scene, C_T_E))
    E_T_C = invert_transform(C_T_E)
    d_e = rays @ E_T_C[:3, :3].T
    with np.errstate(divide="ignore", invalid="ignore"):
        hit_g = (-5900.0 - E_T_C[2, 3]) / d_e[:, 2]
    hit_g = np.where(hit_g > 0, hit_g, np.inf)
    rng_ = np.minimum(hit_t, hit_g)
    on_tanker = hit_t < hit_g
    # Pixels on a silhouette edge can be labelled by the rasterizer and missed by the exact
    # ray at the pixel centre (or the reverse), or, where one part of the tanker hides
    # another (a nacelle before the wing), rasterized onto the part behind; they are
    # counted and left out.
    depth_ray = rng_ * rays[:, 0]
    same_surface = np.abs(f0.depth[rows_, cols_] - depth_ray) <= 1e-3 * depth_ray
    agree = np.isfinite(rng_) & (on_tanker == (f0.label[rows_, cols_] >= 0)) & same_surface
    rows_, cols_, rays, rng_, on_tanker = (a[agree] for a in (rows_, cols_, rays, rng_, on_tanker))
    pts_e = transform_points(E_T_C, rays * rng_[:, None])
    moved = pts_e.copy()
    moved[on_tanker] = transform_points(
        tanker1.E_T_B @ invert_transform(tanker.E_T_B), pts_e[on_tanker]
    )
    fd = cam.project(transform_points(C_T_E1, moved)) - np.column_stack([cols_, rows_])
    err = np.linalg.norm(fd - flow[rows_, cols_], axis=1)
    out["flow"] = {
        "samples": len(pick),
        "edge_disagreements": int((~agree).sum()),
        "tanker_samples": int(on_tanker.sum()),
        "max_error_px": float(err.max()),
        "median_error_px": float(np.median(err)),
    }
    out["criteria"] = {
        "render_640x480_le_5ms": out["render"]["640x480"]["median_ms"] <= 5.0,
        "features_within_0_5px": errors != [] and max(errors) <= 0.5,
        "flow_within_0_05px": float(err.max()) <= 0.05,
    }
    print(
        table(
            ["check", "value"],
            [
                ["features located / visible", f"{len(errors)} / {int(vis.sum())}"],
                ["feature max error px", out["features"]["max_error_px"]],
                ["flow max error px", out["flow"]["max_error_px"]],
            ],
            "Ground truth",
        )
    )
    write_json(args.json, out)
    return 0
