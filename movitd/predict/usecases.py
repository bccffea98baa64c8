"""The model's use cases (dissertation 5.4): an error map over a plane, marker sizes along the optical
axis, and a bracelet on a moving limb. Each returns plain rows for the command to print.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..sim.scene import rot_y, rot_z
from ..vision.geometry import Pose, RigidModel, single_model
from .camera import ModelCamera
from .closedform import per_pixel
from .kinematics import JointSample, LimbSizes, marker_pose
from .montecarlo import ErrorStats, NoiseModel, Observation, simulate

FACING_CAMERA = np.diag([1.0, -1.0, -1.0])  # marker frame -> camera frame: marker +z towards the camera, +y up
FLIP_X = np.diag([1.0, -1.0, -1.0])  # bracelet z (distal) = the end-effector frame's -z (links hang down)
# the outer marker sizes (8q, white border included) of Figs 4.6-4.7 and 5.5
DISSERTATION_SIZES_8Q_MM = (26.7, 53.3, 80.0)


def black_of_outer(outer_mm: float) -> float:
    """The black square (6q, what the config calls size_mm) of a marker quoted with its white border (8q)."""
    return outer_mm * 6.0 / 8.0


def look_at(camera_at: np.ndarray, target: np.ndarray, up: np.ndarray = np.array([0.0, 1.0, 0.0])) -> Pose:
    """World -> camera (OpenCV axes: z along the view, y down) for a camera at `camera_at` aimed at `target`.
    The image's up is as near `up` (world) as the view allows."""
    z = np.asarray(target, float) - np.asarray(camera_at, float)
    z /= np.linalg.norm(z)
    up = np.asarray(up, float)
    if abs(float(up @ z)) > 0.99:
        up = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.99 else np.array([1.0, 0.0, 0.0])
    y = -(up - (up @ z) * z)
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    R = np.vstack([x, y, z])
    return Pose(R, -R @ np.asarray(camera_at, float))


@dataclass(frozen=True)
class SizeRow:
    outer_mm: float  # 8q
    black_mm: float  # 6q
    distance_mm: float
    stats: ErrorStats
    per_px_mm: float  # Appendix A, |error| for a 1 px corner error (the marker a pixel larger all round)
    iid_mm: float  # Appendix A carried to independent noise of the same sigma (first order)
    std_z_mm: float  # the Monte Carlo's spread in depth, to compare with the first-order figure


def axis_sizes(camera: ModelCamera, noise: NoiseModel, outer_sizes_mm: tuple[float, ...],
               distances_mm: tuple[float, ...], n: int = 1000) -> list[SizeRow]:
    """Fig. 5.5: flat markers facing the camera on its optical axis (through the principal point)."""
    k = camera.k
    rows = []
    for outer in outer_sizes_mm:
        black = black_of_outer(outer)
        model = single_model(f"{outer:g}mm", "single", 0, black)
        for z in distances_mm:
            # on the ray through the principal point: Appendix A's t1 = t2 = 0
            centre = np.array([0.0, 0.0, float(z)])
            stats, e = simulate(model, Pose(FACING_CAMERA, centre), camera, noise, n)
            pp = per_pixel(black, 0.0, 0.0, float(z), 0.0, float(k[0, 0]), float(k[1, 1]), float(k[0, 2]))
            std_z = float(np.std(e[:, 2])) if len(e) else float("nan")
            rows.append(SizeRow(outer, black, float(z), stats, abs(pp.norm), pp.iid_rms_mm(noise.sigma_px), std_z))
    return rows


@dataclass(frozen=True)
class MapRow:
    x_mm: float
    y_mm: float
    distance_mm: float
    faces: int
    stats: ErrorStats


# a bracelet lying along +y with face 0 up: bracelet x (face 0's normal) -> z, y -> x, z (distal) -> y
BRACELET_ALONG_Y = np.column_stack([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def placed_on_plane(model: RigidModel, x: float, y: float, roll_deg: float = 0.0) -> Pose:
    """The object lying on the workspace plane z = 0 at (x, y), facing up (+z): a flat marker flat on
    it, a bracelet with its axis along +y, face 0 up, then turned `roll_deg` about its axis."""
    if len(model.faces) == 1:
        return Pose(np.eye(3), np.array([x, y, 0.0]))
    return Pose(BRACELET_ALONG_Y @ rot_z(math.radians(roll_deg)), np.array([x, y, 0.0]))


def workspace_map(model: RigidModel, world_to_camera: Pose, camera: ModelCamera, noise: NoiseModel,
                  xs: np.ndarray, ys: np.ndarray, n: int = 1000) -> list[MapRow]:
    """Fig. 5.4 generalised: the object at every grid point of the plane z = 0, the camera where it is."""
    rows = []
    for y in ys:
        for x in xs:
            p = placed_on_plane(model, float(x), float(y))
            pose = Pose(world_to_camera.R @ p.R, world_to_camera.apply(p.t))
            stats, _ = simulate(model, pose, camera, noise, n)
            rows.append(MapRow(float(x), float(y), float(np.linalg.norm(pose.t)),
                               len(Observation.of(model, pose, camera).ids), stats))
    return rows


def limb_to_camera(root_at_mm: np.ndarray, yaw_deg: float) -> Pose:
    """The limb's root frame in the camera: flexion plane (root y-z) parallel to the image plane at
    yaw 0 (root up = image up, root front = image right), turned by `yaw_deg` about the camera's y."""
    m = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])  # columns: root x, y, z in camera
    return Pose(rot_y(math.radians(yaw_deg)) @ m, np.asarray(root_at_mm, float))


@dataclass(frozen=True)
class TrajectoryRow:
    t_s: float
    position_mm: tuple[float, float, float]  # bracelet origin, camera frame
    speed_mm_s: float  # relative to the camera
    t_exp_max_ms: float  # eq 3.8 at this speed (inf when still)
    faces: int
    stats: ErrorStats


def trajectory(model: RigidModel, sizes: LimbSizes, samples: list[JointSample], root: Pose, camera: ModelCamera,
               noise: NoiseModel, gamma: float, n: int = 1000, offset_mm: float = 0.0) -> list[TrajectoryRow]:
    """Section 5.4.3: the bracelet on the distal link (`offset_mm` up from the wrist/ankle), through
    the joint-angle samples; speed by central differences, limiting exposure by eq 3.8 with q the
    bracelet's smallest face / 6."""
    poses = []
    for s in samples:
        p = marker_pose(sizes, s.angles, (0.0, offset_mm))
        poses.append(Pose(root.R @ p.R @ FLIP_X, root.apply(p.t)))
    pos = np.array([p.t for p in poses])
    t = np.array([s.t_s for s in samples])
    vel = np.gradient(pos, t, axis=0)
    q = model.q_mm
    rows = []
    for s, pose, v in zip(samples, poses, np.linalg.norm(vel, axis=1)):
        stats, _ = simulate(model, pose, camera, noise, n)
        t_exp = gamma * q / v * 1e3 if v > 0 else math.inf
        rows.append(TrajectoryRow(s.t_s, tuple(float(x) for x in pose.t), float(v), t_exp,
                                  len(Observation.of(model, pose, camera).ids), stats))
    return rows


def limiting_exposure_ms(outer_mm: float, speed_mm_s: float, gamma: float) -> float:
    """Eq 3.8: t_exp <= gamma s / (8 v), s the marker's outer size (8q)."""
    return gamma * outer_mm / (8.0 * speed_mm_s) * 1e3

