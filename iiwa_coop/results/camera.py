"""The cameras of the video and the environments' frames: a MuJoCo free camera's axes,
the pinhole projection of world points, the free camera framed on a set of points at the
``auto`` angles (``output.camera: auto``), and the scene's named cameras."""

from __future__ import annotations

import mujoco
import numpy as np

from iiwa_coop.errors import ConfigError

AUTO_CAMERA = "auto"
AUTO_AZIMUTH_DEG = 60.0  #: seen from the front right of the ring (x right, y away)
AUTO_ELEVATION_DEG = -50.0  #: high enough to see the back arms over the front ones
FRAME_MARGIN = 0.95  # share of the half-frame the framed points may fill
FRAME_BALL_M = 0.1  # each framed point stands for a ball this big (the links' thickness)


def camera_axes(azimuth_deg: float, elevation_deg: float) -> tuple[np.ndarray, ...]:
    """(forward, right, up) of a MuJoCo free camera at this azimuth and elevation."""
    az, el = np.deg2rad(azimuth_deg), np.deg2rad(elevation_deg)
    forward = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    return forward, right, np.cross(right, forward)


def project(
    points: np.ndarray,
    eye: np.ndarray,
    forward: np.ndarray,
    up: np.ndarray,
    fovy_deg: float,
    width: int,
    height: int,
) -> np.ndarray:
    """(P, 2) pixel (column, row) of world points seen by a pinhole camera, row 0 on top."""
    right = np.cross(forward, up)
    rel = np.asarray(points, float) - eye
    depth = rel @ forward
    focal_px = 0.5 * height / np.tan(np.deg2rad(fovy_deg) / 2.0)
    return np.stack(
        [
            0.5 * width + focal_px * (rel @ right) / depth,
            0.5 * height - focal_px * (rel @ up) / depth,
        ],
        axis=1,
    )


def frame_points(
    points: np.ndarray,
    azimuth_deg: float,
    elevation_deg: float,
    fovy_deg: float,
    aspect: float,
    margin: float = FRAME_MARGIN,
    radius_m: float = 0.0,
) -> tuple[np.ndarray, float]:
    """(lookat, distance) of the free camera at this azimuth and elevation that sees every
    point (a ball of ``radius_m`` about it), the nearest such distance: a point q (from
    lookat) at depth D + q.f must have ``|q.r| + rho <= m tan(fovx/2) (D + q.f)`` and
    ``|q.u| + rho <= m tan(fovy/2) (D + q.f)``. The lookat is then moved so that the points'
    image is centred in the frame."""
    forward, right, up = camera_axes(azimuth_deg, elevation_deg)
    tan_y = margin * np.tan(np.deg2rad(fovy_deg) / 2.0)
    tan_x = tan_y * aspect
    lookat = 0.5 * (points.min(axis=0) + points.max(axis=0))
    for _ in range(3):
        rel = points - lookat
        along = rel @ forward
        distance = float(
            max(
                ((np.abs(rel @ right) + radius_m) / tan_x - along).max(),
                ((np.abs(rel @ up) + radius_m) / tan_y - along).max(),
            )
        )
        depth = distance + along
        x, y = (rel @ right) / depth / tan_x, (rel @ up) / depth / tan_y  # in [-1, 1]
        shift = 0.5 * (x.max() + x.min()), 0.5 * (y.max() + y.min())
        lookat = lookat + distance * (shift[0] * tan_x * right + shift[1] * tan_y * up)
    return lookat, distance


def framed_camera(points: np.ndarray, fovy_deg: float, aspect: float) -> mujoco.MjvCamera:
    """A free camera at the ``auto`` angles (:data:`AUTO_AZIMUTH_DEG`,
    :data:`AUTO_ELEVATION_DEG`) that frames ``points`` (:func:`frame_points`)."""
    lookat, distance = frame_points(
        points, AUTO_AZIMUTH_DEG, AUTO_ELEVATION_DEG, fovy_deg, aspect, radius_m=FRAME_BALL_M
    )
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.lookat[:] = lookat
    camera.distance = distance
    camera.azimuth, camera.elevation = AUTO_AZIMUTH_DEG, AUTO_ELEVATION_DEG
    return camera


def named_camera(model: mujoco.MjModel, name: str) -> mujoco.MjvCamera:
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
    camera.fixedcamid = camera_id(model, name)
    return camera


def camera_id(model: mujoco.MjModel, name: str) -> int:
    camera = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)
    if camera < 0:
        valid = [AUTO_CAMERA, *(model.camera(i).name for i in range(model.ncam))]
        raise ConfigError("output.camera", name, f"expected one of {', '.join(valid)}")
    return camera
