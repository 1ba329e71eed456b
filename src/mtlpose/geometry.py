"""Camera, pose and error conventions shared by the renderer and the trainer.

Convention:
    * Camera frame: OpenCV, x right, y down, z forward, metres.
    * Quaternions: scalar first, Hamilton, ``(w, x, y, z)`` (kornia's order).
    * A pose ``(q, t)`` maps body points into the camera frame: ``p_cam = R(q) @ p_body + t``.
      This is the meaning of the SPEED/SPEED+ keys ``q_vbs2tango_true`` and ``r_Vo2To_vbs_true``
      (their utilities write it as ``quat2dcm(q).T @ p + r``, where ``quat2dcm`` is the transpose
      of the Hamilton matrix).
    * Pixels: continuous image coordinates. Pixel ``(col j, row i)`` covers ``[j, j+1) x [i, i+1)``
      and its centre is ``(j + 0.5, i + 0.5)``; the principal point of a centred camera is
      ``(W/2, H/2)``. With this convention rescaling an image by ``s`` maps ``u -> s * u`` and
      ``K -> diag(s, s, 1) @ K`` exactly, and Mitsuba's pinhole agrees to 0.015 px.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from kornia.geometry.calibration import distort_points
from kornia.geometry.camera import project_points
from kornia.geometry.conversions import quaternion_to_rotation_matrix, rotation_matrix_to_quaternion

__all__ = [
    "Camera",
    "project_body_points",
    "quaternion_to_rotation_matrix",
    "rotation_matrix_to_quaternion",
    "rotation_error",
    "speed_score",
    "thresholded_speed",
    "translation_error",
]

# SPEC2021 (SPEED+) scores the hardware-in-the-loop domains with thresholds that model the
# testbed's calibration precision: an error below its threshold counts as 0.
THRESHOLD_ROT_RAD = math.radians(0.169)
THRESHOLD_TRANS_REL = 2.173e-3


@dataclass(frozen=True)
class Camera:
    """A distortion-free pinhole camera defined by resolution and field of view.

    Args:
        width: image width in pixels.
        height: image height in pixels.
        fov_deg: horizontal field of view in degrees. The vertical one follows from square pixels.

    Example:
        >>> cam = Camera(1024, 1024, 35.0)
        >>> round(cam.fx, 1)
        1623.8
        >>> round(cam.scaled(512, 512).fx, 2)
        811.92
    """

    width: int
    height: int
    fov_deg: float

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"camera resolution must be positive, got {self.width} x {self.height}")
        if not 0.0 < self.fov_deg < 180.0:
            raise ValueError(f"camera fov_deg must lie in (0, 180), got {self.fov_deg}")

    @property
    def fx(self) -> float:
        """Focal length in pixels, from the horizontal FOV."""
        return (self.width / 2.0) / math.tan(math.radians(self.fov_deg) / 2.0)

    @property
    def fy(self) -> float:
        """Equal to ``fx``: pixels are square."""
        return self.fx

    @property
    def K(self) -> np.ndarray:  # noqa: N802 - the name used by every paper and by OpenCV
        """(3, 3) intrinsics in the continuous-pixel convention (principal point at W/2, H/2)."""
        return np.array(
            [[self.fx, 0.0, self.width / 2.0], [0.0, self.fy, self.height / 2.0], [0.0, 0.0, 1.0]]
        )

    def scaled(self, width: int, height: int) -> Camera:
        """The same optics seen at another resolution (same FOV, same aspect ratio)."""
        if abs(width * self.height - height * self.width) > 0:
            raise ValueError(
                f"rescaling {self.width}x{self.height} to {width}x{height} changes the aspect ratio"
            )
        return Camera(width, height, self.fov_deg)

    @staticmethod
    def check_focal(fov_deg: float, width: int, focal_mm: float, pixel_pitch_um: float) -> None:
        """Reject a focal length and pixel pitch that disagree with the FOV.

        The paper states 35 deg over 1024 px and also 39.47 mm at 5.86 um/px; the latter gives
        6735.5 px, i.e. 8.7 deg. The system is defined by FOV + resolution, so a config that also
        gives focal length and pitch must agree with them to 1 %.
        """
        f_px_fov = (width / 2.0) / math.tan(math.radians(fov_deg) / 2.0)
        f_px_lens = focal_mm * 1e3 / pixel_pitch_um
        if abs(f_px_lens - f_px_fov) > 0.01 * f_px_fov:
            fov_lens = math.degrees(2.0 * math.atan((width / 2.0) / f_px_lens))
            raise ValueError(
                f"focal_mm={focal_mm} at pixel_pitch_um={pixel_pitch_um} gives f={f_px_lens:.1f} px "
                f"(FOV {fov_lens:.2f} deg over {width} px), but fov_deg={fov_deg} over {width} px needs "
                f"f={f_px_fov:.1f} px ({f_px_fov * pixel_pitch_um * 1e-3:.2f} mm at that pitch). "
                "Give only fov_deg, or a focal length and pitch that agree with it."
            )


def _as_tensor(x, dtype=torch.float64) -> torch.Tensor:
    return x if isinstance(x, torch.Tensor) else torch.as_tensor(np.asarray(x), dtype=dtype)


def project_body_points(points_body, q, t, K, dist=None) -> torch.Tensor:
    """Project body-frame points with a pose, through a lens with OpenCV's distortion model.

    Args:
        points_body: (N, 3) or (B, N, 3) points in the body frame, metres.
        q: (4,) or (B, 4) quaternion (w, x, y, z), body to camera.
        t: (3,) or (B, 3) body origin in the camera frame, metres.
        K: (3, 3) or (B, 3, 3) intrinsics, continuous-pixel convention.
        dist: None, or (n,) / (B, n) OpenCV coefficients (k1, k2, p1, p2[, k3, ...]) of
            ``camera.json``'s ``distCoeffs``; they act on normalised coordinates, so they hold at any
            image scale. All-zero coefficients are a pinhole.

    Returns:
        (N, 2) or (B, N, 2) pixel coordinates (u, v), as ``cv2.projectPoints`` gives them.
    """
    pts, q, t, K = (_as_tensor(a) for a in (points_body, q, t, K))
    d = None if dist is None else _as_tensor(dist)
    d = None if d is None or not bool(d.ne(0).any()) else d
    batched = q.dim() == 2
    if not batched:
        pts, q, t, K = pts[None], q[None], t[None], K[None]
    if pts.dim() == 2:
        pts = pts.expand(q.shape[0], -1, -1)
    R = quaternion_to_rotation_matrix(q)
    p_cam = torch.einsum("bij,bnj->bni", R, pts) + t[:, None, :]
    uv = project_points(p_cam, K[:, None].expand(-1, p_cam.shape[1], -1, -1))
    if d is not None:
        d = d.to(uv.dtype).expand(uv.shape[0], -1) if d.dim() == 1 else d.to(uv.dtype)
        uv = distort_points(uv, K.to(uv.dtype), d)
    return uv if batched else uv[0]


def rotation_error(R_pred: torch.Tensor, R_true: torch.Tensor, eps: float = 0.0) -> torch.Tensor:
    """Geodesic angle ``arccos((tr(R_pred R_true^T) - 1) / 2)`` in radians.

    Args:
        R_pred, R_true: (..., 3, 3) rotation matrices.
        eps: the cosine is clamped to ``[-1 + eps, 1 - eps]``. 0 for the metric (exact at 0 and pi);
            a loss needs eps > 0, since arccos has an infinite slope at +-1 (an exact prediction
            would give a NaN gradient).

    Returns:
        (...) angles in [0, pi]. Equal to Kelvins' ``2 arccos|<q_pred, q_true>|``.
    """
    tr = torch.einsum("...ij,...ij->...", R_pred, R_true)
    cos = ((tr - 1.0) / 2.0).clamp(-1.0 + eps, 1.0 - eps)
    return torch.arccos(cos)


def translation_error(t_pred: torch.Tensor, t_true: torch.Tensor) -> torch.Tensor:
    """Euclidean distance ``||t_pred - t_true||`` in metres. Shapes (..., 3) -> (...)."""
    return torch.linalg.vector_norm(t_pred - t_true, dim=-1)


def speed_score(R_pred, t_pred, R_true, t_true, eps: float = 0.0) -> dict[str, torch.Tensor]:
    """Per-image SPEED errors (the paper's and the Kelvins challenge's, without thresholds).

    Args:
        eps: 0 for the metric; > 0 for a loss: the rotation's cosine clamped as in
            :func:`rotation_error` and ``||t_true||`` to at least ``eps``, so gradients stay finite.

    Returns:
        dict of (...) tensors: ``rot_rad``, ``rot_deg``, ``trans_m``, ``trans_rel`` (E_T / ||t||)
        and ``speed`` (rot_rad + trans_rel).
    """
    rot = rotation_error(R_pred, R_true, eps)
    trans = translation_error(t_pred, t_true)
    rel = trans / torch.linalg.vector_norm(t_true, dim=-1).clamp(min=eps)
    return {
        "rot_rad": rot,
        "rot_deg": torch.rad2deg(rot),
        "trans_m": trans,
        "trans_rel": rel,
        "speed": rot + rel,
    }


def thresholded_speed(rot_rad: torch.Tensor, trans_rel: torch.Tensor) -> torch.Tensor:
    """SPEC2021's per-image score: ``rot_rad`` and ``trans_rel`` (of :func:`speed_score`) each set to
    0 below :data:`THRESHOLD_ROT_RAD` (0.169 deg) / :data:`THRESHOLD_TRANS_REL` (2.173 mm per m),
    then summed. The challenge ranks the mean over a domain's images."""
    rot = torch.where(rot_rad < THRESHOLD_ROT_RAD, torch.zeros_like(rot_rad), rot_rad)
    rel = torch.where(trans_rel < THRESHOLD_TRANS_REL, torch.zeros_like(trans_rel), trans_rel)
    return rot + rel
