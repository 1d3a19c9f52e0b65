"""The tanker feature model: known 3-D corners T_P(j) with nominal area and hue (thesis 2.5).

The model is stored as TOML under ``aircraft/KC135/features.toml`` (read by
``aircraft.load_tanker_features``); this module only parses text, so ``vision`` stays free
of I/O.

Each feature may carry the outward ``normal`` of the surface it lies on and the largest
``view_deg`` between that normal and the line of sight at which it can be seen: a corner on
the aft face of a nacelle cannot be seen from ahead, and one on the belly cannot be told
apart at grazing incidence. :func:`project_features` uses them to leave out the points the
camera cannot see, so the matcher is not handed model points whose only nearby corners
belong to something else (an occlusion test against the airframe itself needs the mesh and
lives in the renderer). A feature without a normal is visible from every direction.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from typing import Any

import numpy as np

from vision.camera import PinholeCamera
from vision.geometry import FloatArray, transform_points

__all__ = ["FeatureModel", "FeatureModelError", "parse_feature_model", "project_features"]

DEFAULT_VIEW_DEG = 75.0  # largest incidence a marked feature is seen at, deg


class FeatureModelError(ValueError):
    """A feature-model file is malformed; the message names the key and the value."""


@dataclass(frozen=True)
class FeatureModel:
    """Known tanker corners.

    Attributes
    ----------
    names : tuple of str, length N
    points_t : ndarray, shape (N, 3), metres, TRF
    area : ndarray, shape (N,)
        Nominal corner "area" (count of ones in the binarized 5x5 window, 0..25).
    hue : ndarray, shape (N,)
        Nominal mean hue in [0, 1) (circular).
    window_center_t : ndarray, shape (3,), metres, TRF
        Centre B of the 3-D refueling window.
    window_half_size : ndarray, shape (3,), metres
        Half-widths of the refueling window along the T axes.
    normals_t : ndarray, shape (N, 3), TRF
        Unit outward normal of each feature's surface; zeros for "seen from anywhere".
    view_cos : ndarray, shape (N,)
        Cosine of the largest angle between the normal and the line of sight to the camera
        at which the feature is seen (-1 where there is no normal).
    """

    names: tuple[str, ...]
    points_t: FloatArray
    area: FloatArray
    hue: FloatArray
    window_center_t: FloatArray
    window_half_size: FloatArray
    normals_t: FloatArray
    view_cos: FloatArray

    def __len__(self) -> int:
        return len(self.names)


def _vec3(value: Any, key: str) -> FloatArray:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise FeatureModelError(f"{key} must be 3 numbers; got {value!r}") from exc
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise FeatureModelError(f"{key} must be 3 finite numbers; got {value!r}")
    return a


def _number(value: Any, key: str, lo: float, hi: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise FeatureModelError(f"{key} must be a number; got {value!r}")
    if not (lo <= float(value) <= hi):
        raise FeatureModelError(f"{key} must be in [{lo}, {hi}]; got {value!r}")
    return float(value)


def parse_feature_model(text: str, source: str = "<string>") -> FeatureModel:
    """Parse a feature model from TOML text; errors name the file, the key and the value."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise FeatureModelError(f"{source}: not valid TOML: {exc}") from exc
    unknown = set(doc) - {"feature", "refueling_window"}
    if unknown:
        raise FeatureModelError(f"{source}: unknown key(s) {sorted(unknown)}")
    features = doc.get("feature")
    if not isinstance(features, list) or len(features) < 4:
        raise FeatureModelError(f"{source}: need at least 4 [[feature]] entries; got {features!r}")
    names: list[str] = []
    points, areas, hues, normals, cosines = [], [], [], [], []
    for i, feat in enumerate(features):
        where = f"{source}: feature[{i}]"
        extra = set(feat) - {"name", "t", "area", "hue", "normal", "view_deg"}
        if extra:
            raise FeatureModelError(f"{where}: unknown key(s) {sorted(extra)}")
        name = feat.get("name")
        if not isinstance(name, str) or not name or name in names:
            raise FeatureModelError(f"{where}.name must be a new non-empty string; got {name!r}")
        names.append(name)
        points.append(_vec3(feat.get("t"), f"{where}.t"))
        areas.append(_number(feat.get("area"), f"{where}.area", 0, 25))
        hues.append(_number(feat.get("hue"), f"{where}.hue", 0, 1))
        if "normal" in feat:
            nrm = _vec3(feat["normal"], f"{where}.normal")
            size = float(np.linalg.norm(nrm))
            if size < 1e-9:
                raise FeatureModelError(f"{where}.normal must not be zero; got {feat['normal']!r}")
            view = _number(feat.get("view_deg", DEFAULT_VIEW_DEG), f"{where}.view_deg", 1, 180)
            normals.append(nrm / size)
            cosines.append(float(np.cos(np.radians(view))))
        elif "view_deg" in feat:
            raise FeatureModelError(f"{where}.view_deg needs a normal; got {feat['view_deg']!r}")
        else:
            normals.append(np.zeros(3))
            cosines.append(-1.0)
    win = doc.get("refueling_window")
    if not isinstance(win, dict):
        raise FeatureModelError(f"{source}: missing [refueling_window] table")
    extra = set(win) - {"center_t", "half_size"}
    if extra:
        raise FeatureModelError(f"{source}: refueling_window: unknown key(s) {sorted(extra)}")
    center = _vec3(win.get("center_t"), f"{source}: refueling_window.center_t")
    half = _vec3(win.get("half_size"), f"{source}: refueling_window.half_size")
    if np.any(half <= 0):
        raise FeatureModelError(f"{source}: refueling_window.half_size must be > 0; got {half}")
    pts = np.array(points)
    if np.linalg.matrix_rank(pts - pts.mean(axis=0), tol=1e-6) < 3:
        raise FeatureModelError(f"{source}: feature points are coplanar; pose is ill-posed")
    return FeatureModel(
        names=tuple(names),
        points_t=pts,
        area=np.array(areas),
        hue=np.array(hues) % 1.0,
        window_center_t=center,
        window_half_size=half,
        normals_t=np.array(normals),
        view_cos=np.array(cosines),
    )


def project_features(
    points_t: FloatArray,
    C_T_T: FloatArray,
    camera: PinholeCamera,
    margin: float = 0.0,
    normals_t: FloatArray | None = None,
    view_cos: FloatArray | None = None,
) -> tuple[FloatArray, np.ndarray]:
    """Project model points into the image (eq 58): pixels ``(N, 2)`` and a visibility mask.

    Parameters
    ----------
    points_t : ndarray, shape (N, 3), metres, TRF
    C_T_T : ndarray, shape (4, 4)
        Tanker-to-camera transform.
    camera : PinholeCamera
    margin : float, pixels
        Points closer than this to the frame's edge count as out of view.
    normals_t, view_cos : ndarray, shape (N, 3) and (N,), optional
        The model's surface normals and view-angle cosines (:class:`FeatureModel`): a point
        is then also hidden when the camera sees its surface at more than its view angle
        (or from behind). Zero normals mean no such limit.

    Returns
    -------
    px : ndarray, shape (N, 2), pixels
    visible : ndarray, shape (N,), bool
        In front of the camera, inside the frame and, with normals, facing the camera.
    """
    pts_c = transform_points(C_T_T, points_t)
    px = camera.project(pts_c)
    visible = np.isfinite(px).all(axis=1) & camera.in_image(px, margin)
    if normals_t is not None:
        T = np.asarray(C_T_T, dtype=np.float64)
        camera_t = -T[:3, :3].T @ T[:3, 3]  # camera centre in TRF
        sight = camera_t - np.asarray(points_t, dtype=np.float64)
        dist = np.linalg.norm(sight, axis=1)
        n = np.asarray(normals_t, dtype=np.float64)
        limit = np.full(len(n), -1.0) if view_cos is None else np.asarray(view_cos)
        with np.errstate(invalid="ignore", divide="ignore"):
            cos = np.einsum("ij,ij->i", n, sight) / dist
        faces = ~np.any(n != 0.0, axis=1) | (cos > limit)
        visible &= faces
    return px, visible
