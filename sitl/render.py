"""Software renderer for the SITL camera (thesis 2.3 and 3.1), on OpenCV and numpy.

No GPU and no display: the sky is a gradient over the ray elevation (on a coarse grid,
resized up), the terrain is a projective texture of the flat ground plane (a homography per
band of mip levels, ``cv2.warpPerspective``, with aerial-perspective haze; far terrain is
drawn, and composited with the sky, at half or quarter resolution), and meshes are
flat/Lambert shaded polygons drawn far to near (painter's algorithm) with anti-aliased
``cv2.fillConvexPoly``. Back faces of closed mesh parts are culled and coplanar triangle
pairs are drawn as one quad. Feature markers are checkers drawn with exact pixel coverage;
noise is a window of a seeded noise bank. A triangle-index buffer drawn alongside (with
``truth``) gives each pixel's exact depth (ray against its triangle's plane), which yields
the ground truth:

* ``C_T_T`` of every object (the caller's poses),
* every feature point's projection and visibility (inside the frame, in front, and not
  occluded: a ray cast from the camera against every triangle),
* the true optical flow to the next frame: each pixel's 3-D point moved with its own
  body's rigid motion between the two frames' poses and re-projected (the finite-step form
  of thesis eq 59).

Frames: poses are ``E_T_B`` (body to earth, NED) and the camera is ``C_T_E``; the camera
axes are the thesis' (x along the optical axis), see :mod:`vision.camera`.
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from sitl.mesh import Mesh
from vision.camera import PinholeCamera
from vision.geometry import FloatArray, invert_transform, transform_points

__all__ = ["Frame", "RenderOptions", "Renderer", "SceneObject", "procedural_terrain"]

SKY = -1
TERRAIN = -2


@dataclass(frozen=True)
class RenderOptions:
    """Appearance options. Colours are BGR uint8; lengths metres."""

    sky_zenith_bgr: tuple[int, int, int] = (200, 140, 90)
    sky_horizon_bgr: tuple[int, int, int] = (235, 215, 200)
    sun_e: tuple[float, float, float] = (0.4, 0.3, -0.87)  # direction toward the sun, NED
    ambient: float = 0.35
    terrain_altitude_m: float | None = None  # ground plane at z_e = -altitude (NED)
    terrain_m_per_px: float = 2.0
    visibility_m: float = 30_000.0  # haze e-folding distance
    markers: bool = False
    marker_radius_m: float = 0.35
    noise_sigma: float = 0.0  # grey levels
    blur_sigma_px: float = 0.0
    near_m: float = 0.3


@dataclass
class SceneObject:
    """A mesh posed in the world: ``E_T_B`` takes body coordinates to earth (NED)."""

    name: str
    mesh: Mesh
    E_T_B: FloatArray
    features_b: FloatArray | None = None  # (N, 3) feature points in the body frame
    feature_hue: FloatArray | None = None  # (N,) marker hue in [0, 1)
    # (N, 3) unit surface normals in the body frame (zero: seen from anywhere) and (N,)
    # cosines of the largest view angle (vision.feature_model.FeatureModel): a marker seen
    # beyond it, or from behind its surface, is neither drawn nor counted visible.
    feature_normals_b: FloatArray | None = None
    feature_view_cos: FloatArray | None = None

    def facing(self, C_T_B: FloatArray, pts_c: FloatArray) -> NDArray[np.bool_]:
        """Which feature points (camera-frame ``pts_c``, (N, 3)) face the camera."""
        if self.feature_normals_b is None:
            return np.ones(len(pts_c), dtype=bool)
        n_c = self.feature_normals_b @ C_T_B[:3, :3].T
        limit = (
            np.full(len(pts_c), -1.0) if self.feature_view_cos is None else self.feature_view_cos
        )
        with np.errstate(invalid="ignore", divide="ignore"):
            cos = -np.einsum("ij,ij->i", n_c, pts_c) / np.linalg.norm(pts_c, axis=1)
        return ~np.any(self.feature_normals_b != 0.0, axis=1) | (cos > limit)


@dataclass
class Frame:
    """A rendered frame.

    Attributes
    ----------
    image : (H, W, 3) uint8 BGR
    depth : (H, W) float32, metres along the optical axis (inf where sky)
    label : (H, W) int32: object index, ``SKY`` (-1) or ``TERRAIN`` (-2)
    """

    image: NDArray[np.uint8]
    depth: NDArray[np.float32]
    label: NDArray[np.int32]
    C_T_E: FloatArray
    poses: list[FloatArray] = field(default_factory=list)


def procedural_terrain(size: int = 1024, seed: int = 0) -> NDArray[np.uint8]:
    """A seeded, tileable aerial-like ground texture: fields of different crops (quantized
    low-frequency noise), texture inside each field and hedges/trees (high-frequency noise
    and speckle), and roads. Detail down to a few texels, so optical flow has something to
    track at low altitude."""
    rng = np.random.default_rng(seed)

    def octave_noise(octaves: range) -> NDArray[np.float32]:
        img = np.zeros((size, size), dtype=np.float32)
        for octave in octaves:
            n = 2**octave
            coarse = rng.standard_normal((n, n)).astype(np.float32)
            up = cv2.resize(
                np.tile(coarse, (3, 3)), (3 * size, 3 * size), interpolation=cv2.INTER_CUBIC
            )
            img += np.asarray(up[size : 2 * size, size : 2 * size], np.float32) / (
                1.0 + 0.5 * octave
            )
        return (img - img.min()) / (np.ptp(img) + 1e-9)

    base = octave_noise(range(1, 6))
    detail = octave_noise(range(6, 9))
    fields = np.floor(base * 7) / 7
    crop = rng.uniform(0.0, 1.0, 8).astype(np.float32)[np.minimum((fields * 7).astype(int), 7)]
    speckle = (rng.random((size, size)) < 0.01).astype(np.float32)
    speckle = cv2.GaussianBlur(speckle, (0, 0), 1.2) * 6.0
    lum = 0.35 + 0.35 * crop + 0.25 * (detail - 0.5) - 0.3 * np.clip(speckle, 0, 1)
    bgr = np.stack([0.55 * lum + 0.05, 0.85 * lum + 0.1 * crop, 0.6 * lum + 0.2 * crop], axis=-1)
    out = (np.clip(bgr, 0, 1) * 255).astype(np.uint8)
    for _ in range(6):  # roads
        a, b = rng.integers(0, size, 2), rng.integers(0, size, 2)
        cv2.line(out, (int(a[0]), 0), (int(b[0]), size - 1), (150, 160, 165), 3, cv2.LINE_AA)
        cv2.line(out, (0, int(a[1])), (size - 1, int(b[1])), (150, 160, 165), 3, cv2.LINE_AA)
    return out


class Renderer:
    """Renders scenes for one camera. Reuse one instance per camera (rays are cached)."""

    def __init__(
        self,
        camera: PinholeCamera,
        options: RenderOptions | None = None,
        terrain_texture: NDArray[np.uint8] | None = None,
        seed: int = 0,
    ) -> None:
        self.camera = camera
        self.options = options or RenderOptions()
        w, h = camera.width, camera.height
        cols, rows = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        px = np.stack([cols.ravel(), rows.ravel()], axis=1)
        self._rays_c = camera.rays(px)  # (H*W, 3) unit rays in C
        self._rng = np.random.default_rng(seed)
        tex = terrain_texture if terrain_texture is not None else procedural_terrain(seed=seed)
        self._mips: list[NDArray[np.uint8]] = [np.ascontiguousarray(tex, dtype=np.uint8)]
        while min(self._mips[-1].shape[:2]) > 8 and len(self._mips) < 9:
            self._mips.append(np.asarray(cv2.pyrDown(self._mips[-1]), dtype=np.uint8))
        corners = np.array([[0.0, 0.0], [w - 1.0, 0.0], [0.0, h - 1.0], [w - 1.0, h - 1.0]])
        self._corners_uv = (corners - [camera.cx, camera.cy]).T  # (2, 4)
        self._hor = np.array(self.options.sky_horizon_bgr, np.float32)
        self._zen_minus_hor = np.array(self.options.sky_zenith_bgr, np.float32) - self._hor
        self._fog = np.empty((h, w, 3), np.uint8)
        self._fog[:] = np.array(self.options.sky_horizon_bgr, np.uint8)
        # A bank of seeded noise larger than the frame; each frame adds a window of it at a
        # random offset (cheap, and no two consecutive frames share a pattern in practice).
        # Stored as its positive and negative parts (uint8): adding one and subtracting the
        # other with saturation equals the saturated signed sum, at uint8 speed.
        self._noise_bank: tuple[NDArray[np.uint8], NDArray[np.uint8]] | None = None
        if self.options.noise_sigma > 0:
            bank = self._rng.normal(0.0, self.options.noise_sigma, (4, h + 64, w + 64, 3))
            bank = np.round(bank)
            self._noise_bank = (
                np.clip(bank, 0, 255).astype(np.uint8),
                np.clip(-bank, 0, 255).astype(np.uint8),
            )
        sun = np.asarray(self.options.sun_e, dtype=np.float64)
        self._sun = sun / np.linalg.norm(sun)

    # -- background -------------------------------------------------------------------
    def _ray_components(self, R_e_c: FloatArray, step: int = 1) -> list[NDArray[np.float32]]:
        """The three NED components of ``R_e_c @ [f, u, v]`` for every ``step``-th pixel:
        the (unnormalised) earth-frame ray direction, affine in the pixel coordinates."""
        cam = self.camera
        u = (np.arange(0, cam.width, step, dtype=np.float32) - np.float32(cam.cx))[None, :]
        v = (np.arange(0, cam.height, step, dtype=np.float32) - np.float32(cam.cy))[:, None]
        R = R_e_c.astype(np.float32)
        return [R[k, 0] * np.float32(cam.f) + R[k, 1] * u + R[k, 2] * v for k in range(3)]

    def _background(self, C_T_E: FloatArray) -> NDArray[np.uint8]:
        """Sky gradient and, below the horizon, the hazy projective terrain texture.

        Where the terrain is drawn at reduced resolution (far ground, see below) the sky is
        composited at that resolution too and the whole background upsampled once: at the
        horizon both sides have the haze colour (``sky_horizon_bgr``), so the upsampled
        horizon is indistinguishable from a per-pixel one and saves full-size passes.
        """
        o = self.options
        cam = self.camera
        h, w = cam.height, cam.width
        E_T_C = invert_transform(C_T_E)
        R_e_c = E_T_C[:3, :3]
        # Smooth fields (sky colour, haze, mip level) on a coarse grid, resized up.
        step = 8
        a, b, c = self._ray_components(R_e_c, step)
        norm = np.sqrt(a * a + b * b + c * c)
        elev = np.clip(np.float32(-3.0) * c / norm, 0.0, 1.0)[..., None]
        sky = (self._hor + self._zen_minus_hor * elev).astype(np.uint8)
        origin = E_T_C[:3, 3]
        dz = 0.0 if o.terrain_altitude_m is None else -o.terrain_altitude_m - origin[2]
        # The ray's NED z component is affine in (u, v): its maximum is at a frame corner.
        c_corner = R_e_c[2, 0] * cam.f + R_e_c[2, 1:] @ self._corners_uv
        if dz <= 0 or not np.any(c_corner > 0) or not np.any(c > 0):
            return np.asarray(cv2.resize(sky, (w, h), interpolation=cv2.INTER_LINEAR), np.uint8)
        with np.errstate(divide="ignore", invalid="ignore"):
            dist = np.where(c > 0, dz * norm / c, np.inf)  # range to the ground, m
            foot = np.where(c > 0, dz * norm * norm / (cam.f * c * c), np.inf)
        haze = np.exp(-dist / o.visibility_m).astype(np.float32)
        # Mip level from the pixel footprint, in steps of two octaves (at most five warps,
        # each over the bounding box of its band of pixels).
        top = len(self._mips) - 1
        level = np.log2(np.maximum(foot / o.terrain_m_per_px, 1.0))
        level = np.where(np.isfinite(level), level, top)
        level = np.minimum(2 * np.round(level / 2.0), top)
        # Where even the nearest ground is coarser than 4 (16) texture pixels per image
        # pixel, the terrain carries no detail at full resolution: draw it at half (a
        # quarter) resolution, one mip level (two) up, and upsample.
        lmin = int(level[c > 0].min())
        k = 4 if lmin >= 4 else 2 if lmin >= 2 else 1
        ws, hs = -(-w // k), -(-h // k)
        level_small = cv2.resize(
            np.minimum(level + np.log2(k), top).astype(np.uint8),
            (ws, hs),
            interpolation=cv2.INTER_NEAREST,
        )
        # Exact horizon at the (small-image) pixel centres: the ray's NED z component > 0;
        # a small-image pixel (x, y) is the full-image pixel (k x + (k - 1) / 2, ...).
        half = (k - 1) / 2.0
        u_s = (np.arange(ws, dtype=np.float32) * k + np.float32(half - cam.cx))[None, :]
        v_s = (np.arange(hs, dtype=np.float32) * k + np.float32(half - cam.cy))[:, None]
        R32 = R_e_c.astype(np.float32)
        c_small = (R32[2, 0] * np.float32(cam.f) + R32[2, 2] * v_s) + R32[2, 1] * u_s
        down_small = (c_small > 0).astype(np.uint8)
        # Image pixel -> ground texture pixel is a homography (ray-plane intersection).
        P = np.array([[0.0, 0.0, cam.f], [1.0, 0.0, -cam.cx], [0.0, 1.0, -cam.cy]])
        G = np.array([[dz, 0.0, origin[0]], [0.0, dz, origin[1]], [0.0, 0.0, 1.0]])
        up = np.array([[k, 0.0, half], [0.0, k, half], [0.0, 0.0, 1.0]])
        terrain = np.zeros((hs, ws, 3), np.uint8)
        for lv in np.unique(level_small[down_small > 0]):
            band = cv2.bitwise_and(
                cv2.compare(level_small, np.full_like(level_small, lv), cv2.CMP_EQ), down_small
            )
            x0, y0, bw, bh = cv2.boundingRect(band)
            if bw == 0 or bh == 0:
                continue
            scale = o.terrain_m_per_px * 2.0 ** int(lv)
            shift = np.array([[1.0, 0.0, x0], [0.0, 1.0, y0], [0.0, 0.0, 1.0]])
            H = np.diag([1.0 / scale, 1.0 / scale, 1.0]) @ G @ R_e_c @ P @ up @ shift
            warped = cv2.warpPerspective(
                self._mips[int(lv)],
                H,
                (bw, bh),
                flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                borderMode=cv2.BORDER_WRAP,
            )
            roi = terrain[y0 : y0 + bh, x0 : x0 + bw]
            cv2.copyTo(warped, band[y0 : y0 + bh, x0 : x0 + bw], roi)
        haze_small = cv2.resize(haze, (ws, hs), interpolation=cv2.INTER_LINEAR)
        hazy = cv2.blendLinear(terrain, self._fog[:hs, :ws], haze_small, 1.0 - haze_small)
        image = np.asarray(cv2.resize(sky, (ws, hs), interpolation=cv2.INTER_LINEAR), np.uint8)
        cv2.copyTo(hazy, down_small, image)
        if k > 1:
            image = np.asarray(cv2.resize(image, (w, h), interpolation=cv2.INTER_LINEAR), np.uint8)
        return image

    def _background_truth(self, C_T_E: FloatArray) -> tuple[FloatArray, NDArray[np.int32]]:
        """Exact depth (along the optical axis) and label of the background pixels."""
        o = self.options
        h, w = self.camera.height, self.camera.width
        depth = np.full((h, w), np.inf)
        label = np.full((h, w), SKY, dtype=np.int32)
        if o.terrain_altitude_m is None:
            return depth, label
        E_T_C = invert_transform(C_T_E)
        dz = -o.terrain_altitude_m - E_T_C[2, 3]
        c = self._ray_components(E_T_C[:3, :3])[2].astype(np.float64)
        ground = (c > 0) & (dz > 0)
        depth[ground] = dz * self.camera.f / c[ground]
        label[ground] = TERRAIN
        return depth, label

    # -- meshes -----------------------------------------------------------------------
    def render(self, C_T_E: ArrayLike, objects: list[SceneObject], *, truth: bool = True) -> Frame:
        """Render ``objects`` seen by the camera at ``C_T_E``.

        With ``truth`` (the default) the frame also carries the exact per-pixel depth and
        label that :meth:`true_flow` needs; without it those are left empty (faster).
        """
        C_T_E_ = np.asarray(C_T_E, dtype=np.float64)
        o = self.options
        cam = self.camera
        h, w = cam.height, cam.width
        image = self._background(C_T_E_)
        if truth:
            depth, label = self._background_truth(C_T_E_)
            tri_id = np.full((h, w), -1, dtype=np.int32)
        else:
            depth = np.zeros((0, 0))
            label = np.zeros((0, 0), dtype=np.int32)
        all_tri_c, all_obj, all_poly, all_col, all_key = [], [], [], [], []
        for k, obj in enumerate(objects):
            C_T_B = C_T_E_ @ obj.E_T_B
            _, normal_b, cullable = _mesh_geometry(obj.mesh)
            verts_c = obj.mesh.vertices @ C_T_B[:3, :3].T + C_T_B[:3, 3]
            tri_c = verts_c[obj.mesh.faces]
            front = np.all(tri_c[:, :, 0] > o.near_m, axis=1)
            # Back faces of closed parts (normal away from the camera) are hidden.
            facing = np.einsum("ij,ij->i", normal_b @ C_T_B[:3, :3].T, tri_c[:, 0]) < 0
            front &= facing | ~cullable
            if not front.any():
                continue
            # Drawn as polygons: coplanar pairs as one quad, a lone front face alone.
            poly_v, poly_f = _mesh_polygons(obj.mesh)
            both = front[poly_f[:, 0]] & front[poly_f[:, 1]]
            lone = front.copy()
            lone[poly_f[both].ravel()] = False
            lone_f = np.flatnonzero(lone)
            poly_v = np.concatenate([poly_v[both], obj.mesh.faces[lone_f][:, [0, 1, 2, 2]]])
            face = np.concatenate([poly_f[both, 0], lone_f])
            xs = verts_c[poly_v, 0]
            quad = poly_v[:, 3] != poly_v[:, 2]
            all_key.append((xs.sum(axis=1) - np.where(quad, 0.0, xs[:, 3])) / (3.0 + quad))
            normal_e = normal_b[face] @ obj.E_T_B[:3, :3].T
            shade = o.ambient + (1.0 - o.ambient) * np.abs(normal_e @ self._sun)
            all_col.append(obj.mesh.colors[face] * shade[:, None])
            all_poly.append(verts_c[poly_v])
            all_tri_c.append(tri_c[front])
            all_obj.append(np.full(int(front.sum()), k))
        tri_obj = np.zeros(0, dtype=int)
        tri_c_all = np.zeros((0, 3, 3))
        if all_tri_c:
            tri_c_all = np.concatenate(all_tri_c)
            tri_obj = np.concatenate(all_obj)
            order = np.argsort(-np.concatenate(all_key))
            cols = np.clip(np.concatenate(all_col), 0, 255)[order].tolist()
            px = cam.project(np.concatenate(all_poly)[order].reshape(-1, 3)).reshape(-1, 4, 2)
            fixed = np.round(px * 16).astype(np.int32)  # 4 fractional bits for cv2 shift=4
            for poly, col in zip(fixed, cols, strict=True):
                cv2.fillConvexPoly(image, poly, col, cv2.LINE_AA, 4)
            if truth:
                tri_order = np.argsort(-tri_c_all[:, :, 0].sum(axis=1))
                px_t = cam.project(tri_c_all[tri_order].reshape(-1, 3)).reshape(-1, 3, 2)
                fixed_t = np.round(px_t * 16).astype(np.int32)
                for poly, i in zip(fixed_t, tri_order.tolist(), strict=True):
                    cv2.fillConvexPoly(tri_id, poly, i, cv2.LINE_8, 4)
                self._mesh_truth(tri_id, tri_c_all, tri_obj, depth, label)
        if o.markers:
            self._draw_markers(image, C_T_E_, objects, tri_c_all)
        if o.blur_sigma_px > 0:
            # Kernel cut at 2 sigma (OpenCV's default for uint8 is 3 sigma; the tail weights
            # are below 1/100 of the centre's and leave the uint8 image practically unchanged).
            ks = 2 * int(np.ceil(2.0 * o.blur_sigma_px)) + 1
            image = np.asarray(cv2.GaussianBlur(image, (ks, ks), o.blur_sigma_px), np.uint8)
        if self._noise_bank is not None:
            k, dy, dx = self._rng.integers((4, 64, 64))
            pos, neg = (bank[k, dy : dy + h, dx : dx + w] for bank in self._noise_bank)
            image = np.asarray(cv2.subtract(cv2.add(image, pos), neg), dtype=np.uint8)
        return Frame(image, depth.astype(np.float32), label, C_T_E_, [ob.E_T_B for ob in objects])

    def _mesh_truth(
        self,
        tri_id: NDArray[np.int32],
        tri_c: FloatArray,
        tri_obj: NDArray[np.int_],
        depth: FloatArray,
        label: NDArray[np.int32],
    ) -> None:
        """Exact depth of mesh pixels: each pixel's ray against its triangle's plane."""
        hit = tri_id >= 0
        if not hit.any():
            return
        h, w = self.camera.height, self.camera.width
        ids = tri_id[hit]
        t0 = tri_c[ids, 0]
        n = np.cross(tri_c[ids, 1] - t0, tri_c[ids, 2] - t0)
        rays = self._rays_c.reshape(h, w, 3)[hit]
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.einsum("ij,ij->i", n, t0) / np.einsum("ij,ij->i", n, rays)
        x = s * rays[:, 0]
        depth[hit] = np.where(np.isfinite(x) & (x > 0), x, t0[:, 0])
        label[hit] = tri_obj[ids]

    def _draw_markers(
        self,
        image: NDArray[np.uint8],
        C_T_E: FloatArray,
        objects: list[SceneObject],
        tri_c: FloatArray,
    ) -> None:
        centers, halves, colors = [], [], []
        for obj in objects:
            if obj.features_b is None:
                continue
            C_T_B = C_T_E @ obj.E_T_B
            pts_c = transform_points(C_T_B, obj.features_b)
            px, vis = self._visible(pts_c, tri_c)
            vis &= obj.facing(C_T_B, pts_c)
            hues = obj.feature_hue if obj.feature_hue is not None else np.zeros(len(px))
            for hue in hues[vis]:
                r, g, b = colorsys.hsv_to_rgb(float(hue), 1.0, 1.0)
                colors.append((b * 255, g * 255, r * 255))
            centers.append(px[vis])
            halves.append(
                np.maximum(3.0, self.camera.f * self.options.marker_radius_m / pts_c[vis, 0])
            )
        if colors:
            _draw_checkers(image, np.concatenate(centers), np.concatenate(halves), np.array(colors))

    # -- ground truth -----------------------------------------------------------------
    def _visible(
        self, pts_c: FloatArray, tri_c: FloatArray, margin_m: float = 0.5
    ) -> tuple[FloatArray, NDArray[np.bool_]]:
        px = self.camera.project(pts_c)
        vis = np.isfinite(px).all(axis=1) & self.camera.in_image(px)
        if len(tri_c) and vis.any():
            vis &= ~_occluded(pts_c, tri_c, margin_m)
        return px, vis

    def feature_truth(
        self, C_T_E: ArrayLike, objects: list[SceneObject], index: int
    ) -> tuple[FloatArray, NDArray[np.bool_]]:
        """Pixels (N, 2) and visibility (N,) of object ``index``'s feature points: inside
        the frame, in front of the camera, facing it (:meth:`SceneObject.facing`) and not
        hidden by any triangle of the scene."""
        C_T_E_ = np.asarray(C_T_E, dtype=np.float64)
        obj = objects[index]
        if obj.features_b is None:
            raise ValueError(f"object {obj.name!r} has no feature points")
        tris = [
            ob.mesh.triangles() @ (C_T_E_ @ ob.E_T_B)[:3, :3].T + (C_T_E_ @ ob.E_T_B)[:3, 3]
            for ob in objects
        ]
        C_T_B = C_T_E_ @ obj.E_T_B
        pts_c = transform_points(C_T_B, obj.features_b)
        px, vis = self._visible(pts_c, np.concatenate(tris))
        return px, vis & obj.facing(C_T_B, pts_c)

    def true_flow(
        self, frame: Frame, C_T_E_next: ArrayLike, poses_next: list[FloatArray]
    ) -> NDArray[np.float64]:
        """Exact flow (H, W, 2) px from ``frame`` to the next frame (NaN where sky)."""
        h, w = self.camera.height, self.camera.width
        rays = self._rays_c.reshape(h, w, 3)
        with np.errstate(invalid="ignore"):
            pts_c0 = rays * (frame.depth / rays[..., 0])[..., None]
        E_T_C0 = invert_transform(frame.C_T_E)
        C1_T_E = np.asarray(C_T_E_next, dtype=np.float64)
        flow = np.full((h, w, 2), np.nan)
        cols, rows = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        labels = [TERRAIN, *range(len(frame.poses))]
        for lab in labels:
            sel = frame.label == lab
            if not sel.any():
                continue
            if lab == TERRAIN:
                M = C1_T_E @ E_T_C0
            else:
                M = C1_T_E @ poses_next[lab] @ invert_transform(frame.poses[lab]) @ E_T_C0
            px1 = self.camera.project(transform_points(M, pts_c0[sel]))
            flow[sel, 0] = px1[:, 0] - cols[sel]
            flow[sel, 1] = px1[:, 1] - rows[sel]
        return flow


def _draw_checkers(
    image: NDArray[np.uint8], centers: FloatArray, halves: FloatArray, colors: FloatArray
) -> None:
    """Quadrant-disk markers (the photogrammetric target: a 2x2 checker cut to its inscribed
    circle), centres (M, 2) px, radii (M,) px, colours (M, 3) BGR: the colour on one
    diagonal and, on the other, black or white, whichever contrasts more with the colour's
    luminance (so the grey image a corner detector sees has a strong X-junction exactly at
    the centre, and no outer corners that a matcher could take for it up close).

    Drawn with exact pixel coverage (OpenCV's anti-aliased polygons shift edges by a
    fraction of a pixel, which would bias the junction): the checker is axis-aligned, so
    each quadrant's coverage of a pixel is the product of its 1-D overlaps in x and y. All
    markers are composited at once over windows of a common size; where two markers cover
    the same pixel the later one wins."""
    h, w = image.shape[:2]
    n = int(np.ceil(2.0 * halves.max())) + 4
    steps = np.arange(n)

    def overlaps(c: FloatArray, size: int) -> tuple[NDArray[np.intp], FloatArray]:
        # Window pixels (M, n) (clipped to the frame) and the lengths (M, 2, n) of
        # [c - half, c] and [c, c + half] inside each pixel [i - 0.5, i + 0.5].
        idx = np.clip(np.floor(c - halves).astype(np.intp)[:, None] - 1 + steps, 0, size - 1)
        lo = np.stack([c - halves, c], axis=1)[:, :, None]
        hi = np.stack([c, c + halves], axis=1)[:, :, None]
        i = idx[:, None, :].astype(np.float64)
        return idx, np.clip(np.minimum(hi, i + 0.5) - np.maximum(lo, i - 0.5), 0.0, 1.0)

    xs, ox = overlaps(centers[:, 0], w)
    ys, oy = overlaps(centers[:, 1], h)
    # The disk inscribed in the checker (coverage from the distance of the pixel centre to
    # the circle, 1 px wide ramp): no outer corners, only the X-junction and where the two
    # diameters meet the rim.
    dx = xs - centers[:, :1]
    dy = ys - centers[:, 1:]
    rim = halves[:, None, None] - np.sqrt(dy[:, :, None] ** 2 + dx[:, None, :] ** 2)
    disk = np.clip(rim + 0.5, 0.0, 1.0)
    on_diag = np.einsum("mky,mkx->myx", oy, ox) * disk  # top-left + bottom-right
    off_diag = np.einsum("mky,mkx->myx", oy, ox[:, ::-1]) * disk  # top-right + bottom-left
    luma = colors @ np.array([0.114, 0.587, 0.299])
    other = np.where(luma > 127.5, 0.0, 255.0)
    alpha = on_diag + off_diag
    paint = on_diag[..., None] * colors[:, None, None, :]
    paint += (off_diag * other[:, None, None])[..., None]
    rows, cols = ys[:, :, None], xs[:, None, :]
    patch = image[rows, cols]
    out = np.clip(patch * (1.0 - alpha[..., None]) + paint + 0.5, 0, 255).astype(np.uint8)
    covered = alpha > 0
    image[
        np.broadcast_to(rows, covered.shape)[covered], np.broadcast_to(cols, covered.shape)[covered]
    ] = out[covered]


_GEOMETRY_CACHE: dict[int, tuple[Mesh, FloatArray, FloatArray, NDArray[np.bool_]]] = {}


def _mesh_geometry(mesh: Mesh) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """Triangles (F, 3, 3), unit face normals (F, 3) in the body frame and a cullable flag
    (F,), cached per mesh.

    A face is cullable when its connected part of the mesh is closed and consistently wound
    (every directed edge once, and its reverse once); the normals of such a part are made
    to point outward (positive enclosed volume), so a face whose normal points away from
    the camera is hidden by the part's own front faces and need not be drawn (back-face
    culling). Faces of open parts keep their normals and are always drawn."""
    hit = _GEOMETRY_CACHE.get(id(mesh))
    if hit is not None and hit[0] is mesh:
        return hit[1], hit[2], hit[3]
    tri = mesh.triangles()
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True) + 1e-12
    faces = mesh.faces
    nv, nf = len(mesh.vertices), len(faces)
    # Connected parts: faces linked through shared vertices.
    graph = coo_matrix(
        (np.ones(3 * nf), (np.repeat(np.arange(nf), 3), faces.ravel())), shape=(nf, nv)
    ).tocsr()
    _, part = connected_components(graph @ graph.T, directed=False)
    # Closed, consistently wound parts: each directed edge once and its reverse once.
    a, b = faces.ravel(), faces[:, [1, 2, 0]].ravel()
    fwd, rev = a * nv + b, b * nv + a
    uniq, counts = np.unique(fwd, return_counts=True)
    once = counts[np.searchsorted(uniq, fwd)] == 1
    edge_ok = once & np.isin(rev, uniq)
    face_ok = edge_ok.reshape(nf, 3).all(axis=1)
    closed = np.bincount(part, weights=~face_ok) == 0
    volume = np.bincount(
        part, weights=np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2]))
    )
    normal *= np.where(volume[part] < 0, -1.0, 1.0)[:, None]
    cullable = np.asarray(closed[part], dtype=np.bool_)
    _GEOMETRY_CACHE[id(mesh)] = (mesh, tri, normal, cullable)
    return tri, normal, cullable


_POLYGON_CACHE: dict[int, tuple[Mesh, NDArray[np.intp], NDArray[np.intp]]] = {}


def _mesh_polygons(mesh: Mesh) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Convex polygons to draw, cached per mesh: vertex indices (P, 4) and the faces (P, 2)
    each covers. Two faces sharing an edge, coplanar, of one colour and forming a convex
    quad become one quad (one fill call instead of two); any other face is a triangle with
    its last vertex repeated."""
    hit = _POLYGON_CACHE.get(id(mesh))
    if hit is not None and hit[0] is mesh:
        return hit[1], hit[2]
    _, normal, _ = _mesh_geometry(mesh)
    faces, verts = mesh.faces, mesh.vertices
    by_edge: dict[tuple[int, int], list[int]] = {}
    for f, face in enumerate(faces.tolist()):
        for e in range(3):
            i, j = face[e], face[(e + 1) % 3]
            by_edge.setdefault((min(i, j), max(i, j)), []).append(f)
    used = np.zeros(len(faces), dtype=bool)
    polys: list[list[int]] = []
    covers: list[list[int]] = []
    for f, face in enumerate(faces.tolist()):
        if used[f]:
            continue
        used[f] = True
        best: tuple[list[int], int] | None = None
        for e in range(3):  # the shared edge (face[e], face[e + 1]) in f's winding
            i, j = face[e], face[(e + 1) % 3]
            for g in by_edge[(min(i, j), max(i, j))]:
                if used[g] or not np.array_equal(mesh.colors[f], mesh.colors[g]):
                    continue
                if abs(float(normal[f] @ normal[g])) < 1.0 - 1e-9:
                    continue
                extra = [v for v in faces[g].tolist() if v not in face]
                if len(extra) != 1:
                    continue
                quad = face[: e + 1] + extra + face[e + 1 :]
                p = verts[quad]
                turns = np.cross(np.roll(p, -1, axis=0) - p, np.roll(p, -2, axis=0) - p) @ normal[f]
                if np.all(turns > 1e-12) or np.all(turns < -1e-12):
                    best = (quad, g)
                    break
            if best is not None:
                break
        if best is None:
            polys.append([*face, face[2]])
            covers.append([f, f])
        else:
            used[best[1]] = True
            polys.append(best[0])
            covers.append([f, best[1]])
    out = (np.array(polys, dtype=np.intp), np.array(covers, dtype=np.intp))
    _POLYGON_CACHE[id(mesh)] = (mesh, *out)
    return out


def _occluded(pts_c: FloatArray, tri_c: FloatArray, margin_m: float) -> NDArray[np.bool_]:
    """Moller-Trumbore: does the segment camera->point (stopping ``margin_m`` short of the
    point) hit any triangle? Vectorized over points x triangles."""
    v0, v1, v2 = tri_c[:, 0], tri_c[:, 1], tri_c[:, 2]
    e1, e2 = v1 - v0, v2 - v0
    dist = np.linalg.norm(pts_c, axis=1)
    d = pts_c / dist[:, None]  # (P, 3)
    pvec = np.cross(d[:, None, :], e2[None, :, :])  # (P, F, 3)
    det = np.einsum("pfk,fk->pf", pvec, e1)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        tvec = -v0  # origin at the camera
        u = np.einsum("pfk,fk->pf", pvec, tvec) * inv
        qvec = np.cross(tvec, e1)  # (F, 3)
        v = np.einsum("pk,fk->pf", d, qvec) * inv
        t = np.einsum("fk,fk->f", e2, qvec)[None, :] * inv
        hit = (np.abs(det) > 1e-12) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
        hit &= t < (dist - margin_m)[:, None]
    return np.asarray(hit.any(axis=1))
