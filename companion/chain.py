"""The refueling vision chain, per frame: corners -> matching -> pose (thesis 2.4-2.6, 2.10).

For each camera frame (BGR, stamped in autopilot time) and a predicted ``C_T_T`` (from the
previous estimate or the EKF prediction):

1. corners: :func:`vision.corners.detect_corners` (Harris eq 7 or Noble eq 8) with the
   thesis 2.5.1 area and hue descriptors, in a region of interest: the bounding box of the
   model projected with each starting pose the frame will be matched from (the
   prediction, and the last estimate when it is recent) grown by ``roi_margin_fraction``
   of the image size on each side (wider than the matchers' gates, so no corner a matcher
   could take is lost); the whole frame when no model point is in view or when the
   previous frame gave no estimate (a lost track is searched for everywhere);
2. the tanker feature model ``T_P(j)`` projected with the predicted pose
   (:func:`vision.feature_model.project_features`, eq 58), points out of view set to NaN;
3. matching: MNP (:func:`vision.matching.mutual_nearest_point`, 2.5.1) or MCD
   (:func:`vision.matching_mcd.maximum_clique_matching`, 2.5.2), chosen by config;
4. pose: LHM (:func:`vision.pose_lhm.lhm_pose`, eq 19-22) or GLSDC
   (:func:`vision.pose_glsdc.glsdc_pose`, eq 11-18), warm-started from the prediction.

The result carries the per-stage timings (ms), the corner and match counts (the EKF inflates
the MV covariance below 6 matches, 2.12.2.2), the pose and a validity flag. Nothing raises
per frame: a corrupt or empty frame, no corners, too few matches, a NaN prediction or an
estimator failure gives a flagged result (``valid`` False, ``reason`` saying why) holding
the previous estimate marked ``updated=False`` (thesis 2.10.4), and a rate-limited log line.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from companion.config import CompanionConfig
from companion.telemetry import RateLimitedLog
from vision.camera import PinholeCamera
from vision.corners import CornerMethod, detect_corners
from vision.corners import load_kernels as load_corner_kernels
from vision.feature_model import FeatureModel, project_features
from vision.geometry import FloatArray
from vision.matching import MatchResult, mutual_nearest_point
from vision.matching import load_kernels as load_matching_kernels
from vision.matching_mcd import maximum_clique_matching
from vision.pose_glsdc import GLSDC_MIN_POINTS, glsdc_pose
from vision.pose_lhm import lhm_pose
from vision.pose_lhm import load_kernels as load_lhm_kernels
from vision.pose_result import PoseResult

__all__ = ["ChainError", "ChainOptions", "ChainPlan", "ChainResult", "RefuelChain"]

log = logging.getLogger(__name__)

LHM_MIN_POINTS = 5  # vision.pose_lhm's minimum
_MATCHERS = ("mnp", "mcd")
_POSES = ("lhm", "glsdc")
_STAGES = ("corners", "project", "match", "pose", "total")


class ChainError(ValueError):
    """Bad chain configuration; the message carries the value."""


@dataclass(frozen=True)
class ChainOptions:
    """Tuning of the chain (pixels unless stated).

    Attributes
    ----------
    corner_method : {"harris", "noble"}
    max_corners : int
        Strongest corners kept per frame.
    gate_fraction : float
        MNP hypercube half-width in u and v as a fraction of the image width and height
        (thesis 2.10.2: 0.05).
    gate_area, gate_hue : float
        MNP area and hue gates (thesis 2.10.2: 5 and 0.1); ``inf`` turns one off. The area
        gate is off by default: the model's nominal areas (features.toml) are not what the
        detector measures on the rendered markers (14-20 against 8-10).
    mcd_T_P_fraction : float
        MCD proximity threshold as a fraction of the image diagonal (thesis 2.10.2: 0.05).
    mcd_T_R_px : float
        MCD rigidity threshold (pixels; see ``maximum_clique_matching``).
    max_residual_px : float
        A pose whose RMS reprojection residual exceeds this is not valid.
    outlier_px : float
        A matched corner whose reprojection is farther than this from it after the pose
        estimate is dropped (the worst first, one at a time, keeping the estimator's
        minimum number of points) and the pose estimated again.
    rematch : int
        Extra passes: the model is projected again with the new pose, matched again and the
        pose re-estimated from there, until the correspondences stop changing. A wrong
        match made under a poor prediction is undone once the pose is better.
    min_distance_px : int
        Corner non-maximum suppression radius (Chebyshev, pixels): one corner per marker
        at mid range, where the rim corners of a marker lie a few pixels from its centre.
    previous_max_age_s : float, s
        The last estimate, if at most this old, is tried as a second starting point.
    second_start_px : float
        The last estimate is not tried when it projects the model points within this (RMS,
        pixels) of the prediction: it would find the same matches and the same pose.
    complete_residual_px : float
        An estimate matching every model point in view with an RMS residual within this,
        or any with half of it, ends the frame's search (no rematch pass, no second
        start).
    lhm_restart_px : float
        LHM restarts from seven other rotations when its solution's RMS residual is above
        this (``vision.pose_lhm.lhm_pose``'s ``restart_px``; a solution behind the camera
        or not converged restarts regardless). Warm-started from the prediction, a large
        residual here means a mismatched corner, which the outlier loop removes, not a
        wrong minimum; the restarts made the slowest frames (8 LHM minimisations per
        call). Default: off.
    roi_margin_fraction : float or None
        Margin of the corner region of interest around the predicted projection, as a
        fraction of the image width (columns) and height (rows), in (0, 1]; it must exceed
        ``gate_fraction`` (MNP) and ``mcd_T_P_fraction`` (MCD) so that every corner a
        matcher could take from the prediction is inside. None: the whole frame.
    """

    corner_method: CornerMethod = "harris"
    max_corners: int = 200
    gate_fraction: float = 0.05
    gate_area: float = math.inf
    gate_hue: float = 0.1
    mcd_T_P_fraction: float = 0.05
    mcd_T_R_px: float = 3.0
    max_residual_px: float = 5.0
    rematch: int = 2
    outlier_px: float = 3.0
    min_distance_px: int = 6
    previous_max_age_s: float = 0.5
    second_start_px: float = 1.0
    complete_residual_px: float = 1.0
    lhm_restart_px: float = math.inf
    roi_margin_fraction: float | None = 0.07

    def __post_init__(self) -> None:
        if self.corner_method not in ("harris", "noble"):
            raise ChainError(
                f"corner_method must be 'harris' or 'noble'; got {self.corner_method!r}"
            )
        if not (isinstance(self.max_corners, int) and self.max_corners >= 1):
            raise ChainError(f"max_corners must be an int >= 1; got {self.max_corners!r}")
        for name in ("gate_fraction", "mcd_T_P_fraction"):
            v = getattr(self, name)
            if not 0.0 < v <= 1.0:
                raise ChainError(f"{name} must be in (0, 1]; got {v!r}")
        if not (isinstance(self.min_distance_px, int) and self.min_distance_px >= 1):
            raise ChainError(f"min_distance_px must be an int >= 1; got {self.min_distance_px!r}")
        m = self.roi_margin_fraction
        if m is not None and not (
            0.0 < m <= 1.0 and m > self.gate_fraction and m > self.mcd_T_P_fraction
        ):
            raise ChainError(
                f"roi_margin_fraction must be None or in (0, 1] and above gate_fraction "
                f"({self.gate_fraction}) and mcd_T_P_fraction ({self.mcd_T_P_fraction}); "
                f"got {m!r}"
            )
        if not (isinstance(self.rematch, int) and 0 <= self.rematch <= 10):
            raise ChainError(f"rematch must be an int in 0..10; got {self.rematch!r}")
        for name in (
            "gate_area",
            "gate_hue",
            "mcd_T_R_px",
            "max_residual_px",
            "outlier_px",
            "previous_max_age_s",
            "second_start_px",
            "complete_residual_px",
            "lhm_restart_px",
        ):
            v = getattr(self, name)
            if not v > 0.0:  # NaN fails too
                raise ChainError(f"{name} must be > 0; got {v!r}")


@dataclass(frozen=True)
class ChainResult:
    """One frame through the chain.

    Attributes
    ----------
    t_s : float, s
        Autopilot time stamp of the frame.
    valid : bool
        True when ``pose`` is a new, converged estimate from this frame.
    reason : str
        Empty when valid; else what went wrong, e.g. ``"too few matches: 3 < 5"``.
    pose : PoseResult or None
        The new estimate, or (flagged) the previous one with ``updated=False``; None when
        there has never been one and the prediction was unusable.
    n_corners, n_matched : int
        Corners detected; model points matched.
    index : ndarray, shape (n_model,), int
        For each model point, the row of its corner in ``corners_px``, or -1.
    corners_px : ndarray, shape (n_corners, 2), pixels (col, row)
    timings_ms : dict
        ``corners``, ``project``, ``match``, ``pose`` and ``total``, milliseconds.
    roi : (col0, row0, col1, row1) or None, pixels
        The corner region of interest used (half-open bounds), None for the whole frame.
    solves : int
        Pose estimator calls this frame (passes, outlier drops and starts together).
    """

    t_s: float
    valid: bool
    reason: str
    pose: PoseResult | None
    n_corners: int = 0
    n_matched: int = 0
    index: NDArray[np.intp] = field(default_factory=lambda: np.zeros(0, dtype=np.intp))
    corners_px: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))
    timings_ms: dict[str, float] = field(default_factory=dict)
    roi: tuple[int, int, int, int] | None = None
    solves: int = 0


@dataclass(frozen=True)
class ChainPlan:
    """The part of a frame's work that needs its time and prediction but not its pixels
    (:meth:`RefuelChain.prepare`): it can run while the frame's JPEG decodes.

    Attributes
    ----------
    t_s : float, s
        The frame's autopilot time stamp.
    prior : (R_c_t, t_c)
        The prediction as a pose.
    starts : list of (R_c_t, t_c)
        The poses the frame is matched from: the prior, then the last estimate when it is
        recent and projects the model apart from the prior (``second_start_px``).
    roi : (col0, row0, col1, row1) or None
        The corner region of interest (see the module docstring).
    project_ms : float
        Time spent projecting the model for it.
    """

    t_s: float
    prior: tuple[FloatArray, FloatArray]
    starts: list[tuple[FloatArray, FloatArray]]
    roi: tuple[int, int, int, int] | None
    project_ms: float
    _generation: int  # the chain's frame count when planned: a later frame voids the plan
    _projections: dict[bytes, tuple[FloatArray, NDArray[np.bool_]]]


def _score(outcome: tuple[MatchResult, PoseResult]) -> tuple[int, float]:
    """Ordering of two estimates of one frame: more matches, then smaller residual."""
    return outcome[0].n_matched, -outcome[1].residual


def _prediction(C_T_T: Any) -> tuple[FloatArray, FloatArray] | None:
    """``(R_c_t, t_c)`` from a 4x4 prediction, or None if it is not a finite rigid motion."""
    try:
        T = np.asarray(C_T_T, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return None
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0 or T[:3, 3][0] <= 0:
        return None
    return R.copy(), T[:3, 3].copy()


class RefuelChain:
    """The per-frame refueling chain (see the module docstring).

    Parameters
    ----------
    camera : PinholeCamera
    model : FeatureModel
        Tanker feature model (``aircraft.load_tanker_features()``).
    matcher : {"mnp", "mcd"}
    pose : {"lhm", "glsdc"}
    options : ChainOptions
    """

    def __init__(
        self,
        camera: PinholeCamera,
        model: FeatureModel,
        matcher: str = "mnp",
        pose: str = "lhm",
        options: ChainOptions | None = None,
    ) -> None:
        if matcher not in _MATCHERS:
            raise ChainError(f"matcher must be one of {_MATCHERS}; got {matcher!r}")
        if pose not in _POSES:
            raise ChainError(f"pose must be one of {_POSES}; got {pose!r}")
        self.camera = camera
        self.model = model
        self.matcher = matcher
        self.pose_method = pose
        self.options = options or ChainOptions()
        self.min_points = LHM_MIN_POINTS if pose == "lhm" else GLSDC_MIN_POINTS
        self.previous: PoseResult | None = None
        self._previous_t: float | None = None
        self._tracking = True  # the last frame gave an estimate (else: whole-frame corners)
        self._projections: dict[bytes, tuple[FloatArray, NDArray[np.bool_]]] = {}
        self._model_rows = np.column_stack([model.area, model.hue])
        self._rlog = RateLimitedLog(log)
        self._solves = 0  # pose estimator calls in the current frame
        self._generation = 0  # frames processed (a plan is for the next one only)
        # this frame's estimates by their correspondences (MatchResult.index bytes)
        self._outcomes: dict[bytes, tuple[MatchResult, PoseResult] | str] = {}
        # not in the first frame, which they would answer 0.3 s (cached) to 10 s late
        load_corner_kernels()
        if matcher == "mnp":
            load_matching_kernels()
        if pose == "lhm":
            load_lhm_kernels()

    @classmethod
    def from_config(
        cls, cfg: CompanionConfig, model: FeatureModel, options: ChainOptions | None = None
    ) -> RefuelChain:
        """Chain with the config's camera intrinsics and ``[refuel]`` matcher and pose."""
        c = cfg.camera
        camera = PinholeCamera(c.focal_px, c.width, c.height, c.cx, c.cy)
        return cls(camera, model, cfg.refuel.matcher, cfg.refuel.pose, options)

    # -- stages ----------------------------------------------------------------------------
    def _match(self, detected: FloatArray, projected: FloatArray) -> MatchResult:
        o, cam = self.options, self.camera
        if self.matcher == "mnp":
            ranges = (o.gate_fraction * cam.width, o.gate_fraction * cam.height)
            return mutual_nearest_point(
                detected, projected, ranges=(*ranges, o.gate_area, o.gate_hue)
            )
        t_p = o.mcd_T_P_fraction * math.hypot(cam.width, cam.height)
        return maximum_clique_matching(detected, projected, T_P=t_p, T_R=o.mcd_T_R_px)

    def _fallback(self, prior: tuple[FloatArray, FloatArray] | None) -> PoseResult | None:
        if self.previous is not None:
            return self.previous.stale()
        if prior is not None:
            return PoseResult(prior[0], prior[1], 0, math.nan, updated=False, converged=False)
        return None

    def _flag(
        self,
        t_s: float,
        kind: str,
        reason: str,
        prior: tuple[FloatArray, FloatArray] | None,
        t0: float,
        timings: dict[str, float],
        **counts: Any,
    ) -> ChainResult:
        self._tracking = False
        self._rlog.warning(
            kind,
            "refuel chain: frame at t=%.3f s not used: %s; keeping the previous estimate",
            t_s,
            reason,
        )
        timings["total"] = (time.perf_counter() - t0) * 1e3
        fallback = self._fallback(prior)
        return ChainResult(
            t_s, False, reason, fallback, timings_ms=timings, solves=self._solves, **counts
        )

    def _estimate(self, pixels: FloatArray, prior: tuple[FloatArray, FloatArray]) -> PoseResult:
        self._solves += 1
        if self.pose_method == "lhm":
            return lhm_pose(
                self.model.points_t,
                pixels,
                self.camera,
                prior,
                restart_px=self.options.lhm_restart_px,
            )
        return glsdc_pose(self.model.points_t, pixels, self.camera, prior)

    def _project(
        self, pose: tuple[FloatArray, FloatArray], timings: dict[str, float]
    ) -> tuple[FloatArray, NDArray[np.bool_]]:
        """Model pixels (n_model, 2) and in-view flags with ``pose`` = ``(R_c_t, t_c)``
        (read-only; each pose is projected once per frame: the region of interest's
        projections are the first matching passes')."""
        key = pose[0].tobytes() + pose[1].tobytes()
        hit = self._projections.get(key)
        if hit is not None:
            return hit
        t = time.perf_counter()
        C_T_T = np.eye(4)
        C_T_T[:3, :3], C_T_T[:3, 3] = pose
        mdl = self.model
        px, visible = project_features(
            mdl.points_t, C_T_T, self.camera, 0.0, mdl.normals_t, mdl.view_cos
        )
        timings["project"] += (time.perf_counter() - t) * 1e3
        self._projections[key] = (px, visible)
        return px, visible

    def _roi(
        self, poses: list[tuple[FloatArray, FloatArray]], timings: dict[str, float]
    ) -> tuple[int, int, int, int] | None:
        """Corner region of interest around the model projected with each of ``poses``
        (see :class:`ChainOptions`), None for the whole frame."""
        frac = self.options.roi_margin_fraction
        if frac is None or not self._tracking:
            return None
        seen = []
        for pose in poses:
            px, visible = self._project(pose, timings)
            seen.append(px[visible])
        pts = np.concatenate(seen)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if len(pts) == 0:
            return None
        w, h = self.camera.width, self.camera.height
        margin = frac * np.array([w, h], dtype=np.float64)
        lo = np.floor(pts.min(axis=0) - margin)
        hi = np.ceil(pts.max(axis=0) + margin) + 1.0
        c0, r0 = int(max(lo[0], 0.0)), int(max(lo[1], 0.0))
        c1, r1 = int(min(hi[0], w)), int(min(hi[1], h))
        if c0 >= c1 or r0 >= r1 or (c0, r0, c1, r1) == (0, 0, w, h):
            return None
        return c0, r0, c1, r1

    def _solve(
        self,
        detected: FloatArray,
        prior: tuple[FloatArray, FloatArray],
        timings: dict[str, float],
    ) -> tuple[MatchResult, PoseResult] | str:
        """Project with ``prior``, match, estimate; the pose, or why not (a message).

        Correspondences already estimated from this frame (another pass or start matched
        the same corners to the same model points) give that estimate again: the same
        points give the same pose, and a rematch pass that finds the matches unchanged
        costs no estimate (nor its outlier drops)."""
        px, visible = self._project(prior, timings)
        projected = np.column_stack([px, self._model_rows])
        projected[~visible] = np.nan

        t = time.perf_counter()
        try:
            m = self._match(detected, projected)
        except ValueError as exc:
            return f"matching failed: {exc}"
        finally:
            timings["match"] += (time.perf_counter() - t) * 1e3
        key = m.index.tobytes()
        done = self._outcomes.get(key)
        if done is None:
            done = self._estimate_matched(detected, m, visible, prior, timings)
            self._outcomes[key] = done
        return done

    def _estimate_matched(
        self,
        detected: FloatArray,
        m: MatchResult,
        visible: NDArray[np.bool_],
        prior: tuple[FloatArray, FloatArray],
        timings: dict[str, float],
    ) -> tuple[MatchResult, PoseResult] | str:
        """The pose from the matches ``m`` (outliers dropped), or why not (a message)."""
        if m.n_matched < self.min_points:
            return (
                f"too few matches: {m.n_matched} < {self.min_points} ({int(visible.sum())} "
                f"model points in view, {len(detected)} corners)"
            )

        t = time.perf_counter()
        try:
            pose = self._estimate(m.G_PM, prior)
            # Outliers: while a matched corner reprojects more than outlier_px away, drop
            # the worst one and estimate again (as long as enough points remain).
            while m.n_matched > self.min_points:
                # the matched points' reprojection errors (a point behind the camera: NaN)
                k = np.flatnonzero(m.index >= 0)
                uv = self.camera.project(self.model.points_t[k] @ pose.R_c_t.T + pose.t_c)
                err = np.linalg.norm(uv - m.G_PM[k], axis=1)
                j = int(np.argmax(err))  # the first NaN if any: then the worst finite one
                if np.isnan(err[j]):
                    j = int(np.nanargmax(err))  # ValueError when every one is NaN
                worst = int(k[j])
                if not err[j] > self.options.outlier_px:
                    break
                index = m.index.copy()
                index[worst] = -1
                m = MatchResult.from_index(index, detected)
                pose = self._estimate(m.G_PM, (pose.R_c_t, pose.t_c))  # from the last
        except (ValueError, cv2.error) as exc:
            return f"pose estimation failed: {exc}"
        finally:
            timings["pose"] += (time.perf_counter() - t) * 1e3
        finite = bool(np.all(np.isfinite(pose.R_c_t)) and np.all(np.isfinite(pose.t_c)))
        if not (pose.updated and pose.converged and finite):
            return f"{self.pose_method} did not converge (residual {pose.residual:.2f} px)"
        if not pose.residual <= self.options.max_residual_px:
            return (
                f"reprojection residual {pose.residual:.2f} px > "
                f"{self.options.max_residual_px} px (likely mismatches)"
            )
        return m, pose

    # -- the frame -------------------------------------------------------------------------
    def prepare(self, t_s: float, C_T_T_pred: Any) -> ChainPlan | None:
        """The frame-independent start of :meth:`process` for the next frame, stamped
        ``t_s`` with the prediction ``C_T_T_pred``: its starting poses and corner ROI.

        Pass the plan to that frame's :meth:`process` (with the same ``t_s``); a plan made
        before another frame was processed is ignored there. None when the prediction is
        not a usable pose (``process`` flags it)."""
        timings = dict.fromkeys(_STAGES, 0.0)
        return self._plan(t_s, C_T_T_pred, timings)

    def _plan(self, t_s: float, C_T_T_pred: Any, timings: dict[str, float]) -> ChainPlan | None:
        self._projections = {}  # the plan's projections, reused by its frame
        prior = _prediction(C_T_T_pred)
        if prior is None:
            return None
        starts = [prior]
        last, last_t = self.previous, self._previous_t
        if last is not None and last_t is not None:
            if 0.0 <= t_s - last_t <= self.options.previous_max_age_s:  # tried below as well
                if self._distinct(prior, (last.R_c_t, last.t_c), timings):
                    starts.append((last.R_c_t, last.t_c))
        roi = self._roi(starts, timings)
        return ChainPlan(
            t_s, prior, starts, roi, timings["project"], self._generation, self._projections
        )

    def process(
        self, image: Any, t_s: float, C_T_T_pred: Any, plan: ChainPlan | None = None
    ) -> ChainResult:
        """Run one frame (BGR uint8 (H, W, 3) or grey) stamped ``t_s`` (autopilot s) with
        the predicted ``C_T_T`` (4, 4); never raises for bad data (see the module doc).

        ``plan``: this frame's :meth:`prepare` (made from the same ``C_T_T_pred``), which
        saves its work here; ignored unless it was made for ``t_s`` since the last frame."""
        t0 = time.perf_counter()
        timings = dict.fromkeys(_STAGES, 0.0)
        self._outcomes.clear()
        self._solves = 0
        if plan is not None and plan.t_s == t_s and plan._generation == self._generation:
            self._projections = plan._projections
            timings["project"] = plan.project_ms
        else:
            plan = self._plan(t_s, C_T_T_pred, timings)
        self._generation += 1
        if plan is None:
            return self._flag(
                t_s,
                "prediction",
                f"prediction C_T_T is not a finite pose in front of the "
                f"camera: {np.asarray(C_T_T_pred).tolist()!r}",
                None,
                t0,
                timings,
            )
        prior, starts, roi = plan.prior, plan.starts, plan.roi
        img = image if isinstance(image, np.ndarray) else None
        if img is None or img.size == 0 or img.ndim not in (2, 3):
            shape = getattr(image, "shape", type(image).__name__)
            return self._flag(t_s, "frame", f"corrupt or empty frame ({shape})", prior, t0, timings)
        if img.shape[1] != self.camera.width or img.shape[0] != self.camera.height:
            why = f"frame is {img.shape[1]}x{img.shape[0]}, camera is "
            why += f"{self.camera.width}x{self.camera.height}"
            return self._flag(t_s, "frame", why, prior, t0, timings)

        t = time.perf_counter()
        try:
            c = detect_corners(
                img,
                method=self.options.corner_method,
                max_corners=self.options.max_corners,
                min_distance=self.options.min_distance_px,
                roi=roi,
            )
        except (ValueError, cv2.error) as exc:
            return self._flag(t_s, "frame", f"corner detection failed: {exc}", prior, t0, timings)
        timings["corners"] = (time.perf_counter() - t) * 1e3
        counts: dict[str, Any] = {"n_corners": len(c), "corners_px": c.points, "roi": roi}
        if len(c) == 0:
            return self._flag(
                t_s, "corners", "no corners in the frame", prior, t0, timings, **counts
            )

        detected = np.column_stack([c.points, c.area, c.hue])
        outcome = self._track(detected, prior, timings)
        # Second hypothesis: the last estimate, when recent. Up close a prediction off by a
        # marker's radius converges on the marker's rim corners instead of its centre (a
        # consistent but wrong pose); of the two, the one explaining more corners, then
        # with the smaller residual, is kept. Not needed when the first already matched
        # every model point in view with a small residual, nor when the two starts project
        # the model within ``second_start_px`` of each other (the same matches, the same
        # pose: the EKF prediction follows the last estimate closely in steady tracking).
        if len(starts) > 1 and not self._complete(outcome, timings):
            other = self._track(detected, starts[1], timings)
            if not isinstance(other, str) and (
                isinstance(outcome, str) or _score(other) > _score(outcome)
            ):
                outcome = other
        if isinstance(outcome, str):
            return self._flag(
                t_s,
                "matches" if "few" in outcome else "pose",
                outcome,
                prior,
                t0,
                timings,
                **counts,
            )
        m, pose = outcome
        counts.update(n_matched=m.n_matched, index=m.index)
        self.previous, self._previous_t = pose, t_s
        self._tracking = True
        timings["total"] = (time.perf_counter() - t0) * 1e3
        return ChainResult(t_s, True, "", pose, timings_ms=timings, solves=self._solves, **counts)

    def _distinct(
        self,
        a: tuple[FloatArray, FloatArray],
        b: tuple[FloatArray, FloatArray],
        timings: dict[str, float],
    ) -> bool:
        """Whether poses ``a`` and ``b`` project the model points in view of both more than
        ``second_start_px`` (RMS) apart; True when no point is in view of both."""
        pa, va = self._project(a, timings)
        pb, vb = self._project(b, timings)
        both = va & vb
        if not both.any():
            return True
        d2 = np.sum(np.square(pa[both] - pb[both]), axis=1)
        return not float(np.sqrt(d2.mean())) <= self.options.second_start_px

    def _complete(
        self, outcome: tuple[MatchResult, PoseResult] | str, timings: dict[str, float]
    ) -> bool:
        """Nothing left to gain from another pass or start: a residual within half of
        ``complete_residual_px``, or every model point in view from the estimate matched
        with a residual within it. (A pose on the rim corners of near markers leaves
        some in view unmatched with a residual of about a pixel; a model point hidden by
        the boom stays in view unmatched, hence the first rule.)"""
        if isinstance(outcome, str):
            return False
        m, pose = outcome
        if pose.residual <= 0.5 * self.options.complete_residual_px:
            return True
        if not pose.residual <= self.options.complete_residual_px:
            return False
        _, visible = self._project((pose.R_c_t, pose.t_c), timings)
        return m.n_matched >= int(visible.sum())

    def _track(
        self,
        detected: FloatArray,
        start: tuple[FloatArray, FloatArray],
        timings: dict[str, float],
    ) -> tuple[MatchResult, PoseResult] | str:
        """Match and estimate from ``start``, then re-project and re-match with each new
        pose (``rematch`` passes) until the correspondences settle; or why not."""
        best: tuple[MatchResult, PoseResult] | None = None
        for _ in range(1 + self.options.rematch):
            outcome = self._solve(detected, start, timings)
            if isinstance(outcome, str):  # this pass failed
                return outcome if best is None else best  # keep the previous pass's pose
            if best is not None and np.array_equal(best[0].index, outcome[0].index):
                return outcome  # the correspondences are settled
            if self._complete(outcome, timings):
                return outcome  # nothing left to gain from another pass
            best = outcome
            start = (outcome[1].R_c_t, outcome[1].t_c)
        assert best is not None  # the loop runs at least once
        return best
