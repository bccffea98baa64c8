"""A prone infant crawling on the robot, seen by the robot's camera: every pose at any instant.

Frames (all mm):
- body frame B: origin at the reference marker's centre on the lower back, x to the infant's
  right, y towards the head, z up out of the back. The reference marker's own frame is B (flat on
  the back, printed +y towards the head), so "in the reference frame" means in B.
- limb root frames (dissertation 5.3.2): at the shoulder or hip, axes parallel to B. A limb is the
  2-link chain of eq 5.1, P_root = R1 R2 R3 (T1 + R4 (T2 + P_end)), neutral pose straight down;
  the bracelet sits on the distal link (eq 5.2: R5 = roll about the limb, T3 = along it).
- camera frame: OpenCV (x right, y down, z forward). The camera rides on the robot, so it is
  fixed to the platform; the body sways a little on it.

Joint angles are smooth periodic crawl cycles (diagonal gait: left arm with right leg), each
seed varying amplitudes and phases. The whole timeline is rescaled so the 95th-percentile
bracelet speed relative to the camera is at most 304 mm/s (the dissertation's design speed,
section 2.4.5), or exactly `speed_mm_s` when that is set.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..config import SyntheticConfig
from ..vision.geometry import MarkerSet, Pose, RigidModel, in_reference_frame, square_corners
from .scenarios import HIDDEN_PERIOD_S, SCENARIOS, resolve

DESIGN_SPEED_MM_S = 304.0  # 95th-percentile wrist speed of infants on the SIPPC robot (section 2.4)

# Table 5.2 (limbs) and the means of Table 2.1 (trunk), mm.
INFANT_SIZES: dict[str, dict[str, float]] = {
    "3-5": dict(upper_arm=123, forearm=92, thigh=101, lower_leg=103, wrist=32, ankle=37,
                shoulder_rump=247, shoulder_breadth=187, hip_width=143, head_breadth=114),
    "6-8": dict(upper_arm=131, forearm=100, thigh=111, lower_leg=117, wrist=33, ankle=39,
                shoulder_rump=267, shoulder_breadth=201, hip_width=159, head_breadth=118),
    "9-11": dict(upper_arm=145, forearm=107, thigh=124, lower_leg=134, wrist=34, ankle=41,
                 shoulder_rump=274, shoulder_breadth=211, hip_width=166, head_breadth=122),
}

LIMBS = ("left_wrist", "right_wrist", "left_ankle", "right_ankle")


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


_FLIP_X = np.diag([1.0, -1.0, -1.0])  # bracelet z (distal) = link -z (links hang down in the neutral pose)


@dataclass(frozen=True)
class Harmonic:
    """One joint angle over the crawl phase: mean + a1 sin(φ + p1) + a2 sin(2φ + p2), radians."""

    mean: float
    a1: float
    p1: float
    a2: float
    p2: float

    def __call__(self, phi: float) -> float:
        return self.mean + self.a1 * math.sin(phi + self.p1) + self.a2 * math.sin(2.0 * phi + self.p2)


@dataclass(frozen=True)
class Roll:
    """θ5 over time: bracelets slip round the limb slowly, so other faces come into view."""

    mean: float  # radians
    amplitude: float  # radians
    phase: float
    per_cycle: float  # roll oscillations per crawl cycle (< 1: slower than the crawl)

    def __call__(self, crawl_phase: float) -> float:
        return self.mean + self.amplitude * math.sin(self.per_cycle * crawl_phase + self.phase)


@dataclass(frozen=True)
class Limb:
    """One arm or leg: where it hangs from, its link lengths, its joints and what it wears."""

    slot: str  # one of LIMBS
    kind: str  # "arm" | "leg"
    side: float  # +1 right, -1 left (mirrors abduction and rotation)
    root: np.ndarray  # shoulder / hip joint in B
    l1: float  # upper arm / thigh
    l2: float  # forearm / lower leg
    diameter: float  # wrist / ankle (Table 5.2)
    phase: float  # crawl phase offset, radians
    joints: tuple[Harmonic, Harmonic, Harmonic, Harmonic]  # θ1 flexion, θ2 abduction, θ3 rotation, θ4 elbow/knee
    roll: Roll  # θ5: the bracelet turning about the limb
    bracelets: tuple[tuple[str, float], ...]  # (bracelet name, distance of its origin from the joint at l1)


@dataclass(frozen=True)
class LimbState:
    """A limb at one instant, in the camera frame: joint centres for drawing, bracelet poses."""

    slot: str
    points: np.ndarray  # (4, 3): shoulder/hip, elbow/knee, wrist/ankle, hand/foot tip
    radii: np.ndarray  # (4,) limb radius at those points
    bracelets: dict[str, Pose]


@dataclass(frozen=True)
class SceneState:
    """Everything the renderer needs at one instant (camera frame)."""

    t_s: float
    body: Pose  # B -> camera
    reference: Pose
    singles: dict[str, Pose]
    limbs: tuple[LimbState, ...]

    def objects(self) -> dict[str, Pose]:
        out = {name: pose for limb in self.limbs for name, pose in limb.bracelets.items()}
        out.update(self.singles)
        return out


@dataclass(frozen=True)
class Patch:
    """A flat convex shape lying on a face of the reference (scenarios.py): a strap, a block, a hand.

    `local` is (N, 2) mm in that face's marker frame (x right, y up, origin at its centre).
    """

    face: int  # index of the reference face it lies on
    local: np.ndarray
    value: float  # reflectance


def _disc(centre, r: float, n: int = 24) -> np.ndarray:
    a = np.linspace(0, 2 * math.pi, n, endpoint=False)
    return np.stack([centre[0] + r * np.cos(a), centre[1] + r * np.sin(a)], axis=1)


def _rect(x0: float, x1: float, y0: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float)


OCCLUSION_PERIOD_S = 3.0
# (start, end) within each period, what covers the reference's first face
OCCLUSION_PHASES = (("corner", 1.2, 1.6), ("all", 1.6, 2.0), ("side", 2.0, 2.4))


@dataclass
class SceneTruth:
    """What the simulated camera really saw, at mid-exposure, for scoring the pipeline."""

    t_ns: int  # the frame's t_capture_ns
    t_s: float  # seconds since the camera opened (simulated clock)
    reference: Pose  # reference marker -> camera
    objects: dict[str, Pose]  # bracelet / single name -> camera (object frame of geometry.py)
    limbs_ref_mm: dict[str, np.ndarray]  # bracelet origin in the reference frame
    singles_ref_mm: dict[str, np.ndarray]  # single marker centre in the reference frame
    face_view_deg: dict[str, dict[int, float]]  # object -> marker id -> angle(face normal, face->camera)
    speed_mm_s: dict[str, float]  # bracelet / single speed relative to the camera
    distance_mm: dict[str, float]  # camera to bracelet origin / marker centre (reference included)
    markers_drawn: bool = True  # False when rendered with markers hidden
    hidden_ids: frozenset[int] = frozenset()  # markers not in the image at all: not drawn, or wholly covered
    covered: dict[int, float] = field(default_factory=dict)  # marker id -> share of its 8q outline covered (> 0 only)


def _normalised(points_cam: np.ndarray) -> np.ndarray:
    """Camera-frame points on the image plane z = 1 (float32 (N, 2), for cv2's polygon routines)."""
    return (points_cam[:, :2] / points_cam[:, 2:3]).astype(np.float32)


def _limb_slot(name: str, index: int) -> str:
    n = name.lower()
    side = "left" if "left" in n or n.startswith("l_") else "right" if "right" in n or n.startswith("r_") else None
    kind = ("wrist" if any(k in n for k in ("wrist", "arm", "hand")) else
            "ankle" if any(k in n for k in ("ankle", "leg", "foot")) else None)
    if side and kind:
        return f"{side}_{kind}"
    return LIMBS[index % len(LIMBS)]


class Scene:
    """The crawling infant. Pure function of time: `state(t)` and `truth(t, t_ns)` recompute poses."""

    def __init__(self, sc: SyntheticConfig, markers: MarkerSet):
        self.sc = sc = resolve(sc)
        self.markers = markers
        self.sizes = INFANT_SIZES[sc.age_group]
        rng = np.random.default_rng(sc.seed)
        self.body_outline_mm = self._body_outline()
        self.limbs = self._make_limbs(rng)
        self.single_centres = self._single_layout()
        self.sway = [(rng.uniform(0.5, 1.0) * a, rng.uniform(0, 2 * math.pi)) for a in (3.0, 4.0, 2.0, 0.03, 0.03, 0.02)]
        self.camera_from_body = self._camera_mount(sc.distance_mm)
        self.scenario = SCENARIOS[sc.scenario]
        self.skin_hint = 0.5  # grey of a hand covering a marker
        self.time_scale = 1.0  # scene seconds per wall second
        self.time_scale = self._speed_time_scale()

    # --- construction ---------------------------------------------------------------------

    def _single_layout(self) -> dict[str, np.ndarray]:
        """Singles lie flat across the upper back spaced out along x, in rows of up to 7 towards the head.

        Many singles (a bench counting markers in view: 6, 21) make a grid over the back.
        """
        singles = self.markers.singles
        if not singles:
            return {}
        rows = max(1, math.ceil(len(singles) / 7))
        cols = math.ceil(len(singles) / rows)
        pitch = 1.3 * max(m.faces[0].size for m in singles) * 8 / 6
        y0 = 0.55 * self.sizes["shoulder_rump"] - (rows - 1) * pitch / 2
        out = {}
        for i, m in enumerate(singles):
            r, c = divmod(i, cols)
            n_row = min(cols, len(singles) - r * cols)
            out[m.name] = np.array([(c - (n_row - 1) / 2.0) * pitch, y0 + r * pitch, 0.0])
        return out

    def _reference_half(self, face: int = 0) -> float:
        """Half the side of a reference face's 8q outline (white border included), mm."""
        return self.markers.reference.faces[face].size * 8.0 / 6.0 / 2.0

    def props(self) -> tuple[Patch, ...]:
        """clutter-touching: dark things against the reference's white border, drawn under it."""
        if not self.scenario.touching:
            return ()
        h = self._reference_half()
        q = h / 4.0
        return (Patch(0, _rect(h - 0.3, h + 20.0, -1.6 * h, 1.6 * h), 0.06),  # a strap along the right side
                Patch(0, _rect(-h - 16.0, -h + 1.5 * q, -h - 16.0, -h + 0.3), 0.08),  # a block at a corner
                Patch(0, _rect(-2.0 * h, 1.6 * h, h + 1.0, h + 3.0), 0.05))  # a cable 1 mm off the top side

    def occluders(self, t_s: float) -> tuple[Patch, ...]:
        """reference-occluded: what covers the reference at `t_s`, drawn over it."""
        if not self.scenario.occluding:
            return ()
        h = self._reference_half()
        q = h / 4.0
        phase = t_s % OCCLUSION_PERIOD_S
        for kind, start, end in OCCLUSION_PHASES:
            if start <= phase < end:
                if kind == "corner":  # a hand over the top-left corner: white and black border, a code cell
                    return (Patch(0, _disc((-h, h), 2.0 * q), self.skin_hint),)
                if kind == "all":  # a fold of the blanket over the whole marker
                    return (Patch(0, _rect(-h - 15.0, h + 15.0, -h - 15.0, h + 15.0), 0.35),)
                # a strap over the right side's white border and half its black border
                return (Patch(0, _rect(h - 1.5 * q, h + 12.0, -1.5 * h, 1.5 * h), 0.1),)
        return ()

    def markers_hidden(self, t_s: float) -> bool:
        """Inside camera.synthetic.hide_markers_s: every marker covered (re-acquisition benches)."""
        w = self.sc.hide_markers_s
        return w is not None and w[0] <= t_s < w[1]

    def limb_hidden(self, slot: str, t_s: float) -> bool:
        """limb-hidden: whether the bracelet on limb `slot` is tucked under the body at `t_s`."""
        phase = t_s % HIDDEN_PERIOD_S
        return any(s == slot and start <= phase < end for s, start, end in self.scenario.hidden_limbs)

    def patch_points(self, patch: Patch, lift_mm: float = 0.0) -> np.ndarray:
        """A patch's outline in B (lifted `lift_mm` towards the camera, out of the face)."""
        f = self.markers.reference.faces[patch.face]
        local = np.hstack([patch.local, np.full((len(patch.local), 1), lift_mm)])
        return f.centre + local @ f.rotation.T

    def _covered(self, t_s: float, body: Pose, poses: dict[str, Pose]) -> dict[int, float]:
        """Marker id -> share of its 8q outline, as the camera sees it, under this instant's occluders.

        The occluders are drawn over everything in the image (the renderer's last layer), so a
        strap laid over the reference's first face also covers whatever it crosses beyond that
        face: the other faces of a reference body, a single or a bracelet under it. Shares are
        taken in the image: the ratio of areas on the normalised image plane (x/z, y/z) equals
        the ratio in pixels, as the camera matrix is affine there.
        """
        covers = [_normalised(body.apply(self.patch_points(p, 1.0))) for p in self.occluders(t_s)]
        if not covers:
            return {}
        out: dict[int, float] = {}
        models = {m.name: m for m in self.markers.objects}
        for name, pose in poses.items():
            for f in models[name].faces:
                outline = _normalised(pose.apply(f.centre + square_corners(f.size * 8.0 / 6.0) @ f.rotation.T))
                whole = abs(float(cv2.contourArea(outline)))
                if whole <= 0.0:
                    continue
                share = 0.0
                for cover in covers:
                    area, _ = cv2.intersectConvexConvex(outline, cover)
                    share += max(float(area), 0.0) / whole
                share = round(min(share, 1.0), 6)  # float area sums: a wholly covered face reads 1.0
                if share > 0.0:
                    out[f.id] = share
        return out

    def _body_outline(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Trunk and head as (centre in B, half-axes x/y) ellipses a little below the back's surface."""
        s = self.sizes
        trunk_len = s["shoulder_rump"] + 80.0
        return {
            "trunk": (np.array([0.0, s["shoulder_rump"] / 2.0 - 10.0, -15.0]),
                      np.array([s["shoulder_breadth"] / 2.0 + 5.0, trunk_len / 2.0])),
            "head": (np.array([0.0, s["shoulder_rump"] + 40.0 + s["head_breadth"] / 2.0, 10.0]),
                     np.array([s["head_breadth"] / 2.0, s["head_breadth"] / 2.0 * 1.15])),
        }

    def _make_limbs(self, rng: np.random.Generator) -> tuple[Limb, ...]:
        s = self.sizes
        d = math.radians
        worn: dict[str, list[str]] = {slot: [] for slot in LIMBS}
        for i, b in enumerate(self.markers.bracelets):
            worn[_limb_slot(b.name, i)].append(b.name)
        diam = {b.name: b.diameter_mm for b in self.markers.bracelets}

        def jitter(x: float, rel: float = 0.2) -> float:
            return x * (1.0 + rng.uniform(-rel, rel))

        def h(mean: float, a1: float, a2: float = 0.0) -> Harmonic:
            return Harmonic(d(mean + rng.uniform(-4, 4)), d(jitter(a1)), rng.uniform(-0.3, 0.3),
                            d(jitter(a2)), rng.uniform(0, 2 * math.pi))

        limbs = []
        for slot in LIMBS:
            side = 1.0 if slot.startswith("right") else -1.0
            arm = slot.endswith("wrist")
            diag = (slot in ("left_wrist", "right_ankle"))
            phase = (0.0 if diag else math.pi) + (0.35 if not arm else 0.0) + rng.uniform(-0.2, 0.2)
            if arm:
                root = np.array([side * 0.42 * s["shoulder_breadth"], s["shoulder_rump"], -35.0])
                l1, l2, dia = s["upper_arm"], s["forearm"], s["wrist"]
                # hands on the support beside the face, elbows out: the reach is a shoulder swing
                joints = (h(90, 14, 3), h(side * -55, 8), h(side * -30, 6), h(-142, 12, 3))
            else:
                root = np.array([side * 0.40 * s["hip_width"], -5.0, -40.0])
                l1, l2, dia = s["thigh"], s["lower_leg"], s["ankle"]
                # frog-legged: thighs out to the sides, knees bent so the feet come back in
                joints = (h(62, 14, 3), h(side * -70, 6), h(side * 30, 6), h(-138, 12, 3))
            names = worn[slot]
            dia = diam[names[0]] if names else dia
            # the first bracelet just before the wrist/ankle, any further ones up the forearm/shin
            offsets = tuple((n, l2 - 0.9 * dia - k * 1.2 * dia) for k, n in enumerate(names))
            roll = Roll(rng.uniform(0, 2 * math.pi), d(rng.uniform(70, 100)), rng.uniform(0, 2 * math.pi),
                        1.0 / rng.uniform(2.5, 4.0))
            limbs.append(Limb(slot, "arm" if arm else "leg", side, root, l1, l2, dia, phase, joints, roll, offsets))
        return tuple(limbs)

    @staticmethod
    def _camera_mount(distance: float) -> Pose:
        """Camera above the infant looking down at the back, image x towards the head (B -> camera).

        An OV5647 sees about 0.5 x 0.38 of its distance either side of the axis, so at 450 mm
        one prone 9-11 month infant's hands and feet only just fit: aim between them.
        """
        tilt = math.radians(0.0)  # from straight down; > 0 leans back towards the feet
        target = np.array([0.0, 135.0, -90.0])  # between the hands and the feet on the support
        direction = np.array([0.0, -math.sin(tilt), math.cos(tilt)])
        # the camera sits on the ray target + k·direction where the reference is `distance` away
        b = 2.0 * target @ direction
        c = target @ target - distance ** 2
        k = (-b + math.sqrt(max(b * b - 4.0 * c, 0.0))) / 2.0
        centre = target + k * direction
        z = -direction
        x = np.array([0.0, 1.0, 0.0]) - z[1] * z
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        r = np.vstack([x, y, z])
        return Pose(r, -r @ centre)

    def _speed_time_scale(self) -> float:
        """Scene time per wall time such that the 95th-percentile bracelet speed is what is asked."""
        n = 400
        period = self.sc.cycle_s * 4.0
        ts = np.linspace(0.0, period, n, endpoint=False)
        dt = period / n
        names = [b.name for b in self.markers.bracelets]
        if not names:
            return 1.0
        pos = np.array([self._bracelet_origins(t, names) for t in ts])
        speed = np.linalg.norm(np.diff(pos, axis=0), axis=2) / dt
        v95 = float(np.max(np.percentile(speed, 95, axis=0)))
        target = self.sc.speed_mm_s if self.sc.speed_mm_s is not None else min(v95, DESIGN_SPEED_MM_S)
        return target / v95 if v95 > 0 else 1.0

    # --- kinematics --------------------------------------------------------------------------

    def body_pose(self, t: float) -> Pose:
        """B -> camera at scene time t: the mount plus a slow sway of the body at the crawl rhythm."""
        w = 2.0 * math.pi * t / self.sc.cycle_s
        (ax, px), (ay, py), (az, pz), (rr, pr), (rp, pp), (ry, py2) = self.sway
        shift = np.array([ax * math.sin(w + px), ay * math.sin(w + py), az * math.sin(2 * w + pz)])
        rot = rot_z(ry * math.sin(w + py2)) @ rot_y(rr * math.sin(w + pr)) @ rot_x(rp * math.sin(2 * w + pp))
        m = self.camera_from_body
        return Pose(m.R @ rot, m.R @ shift + m.t)

    def _limb_chain(self, limb: Limb, t: float) -> tuple[np.ndarray, list[np.ndarray], list[np.ndarray], float]:
        """(R1R2R3, [R_distal], [root, elbow, wrist] in B, roll θ5) at scene time t."""
        phi = 2.0 * math.pi * t / self.sc.cycle_s + limb.phase
        t1, t2, t3, t4 = (j(phi) for j in limb.joints)
        r123 = rot_x(t1) @ rot_y(t2) @ rot_z(t3)
        r_distal = r123 @ rot_x(t4)
        elbow = limb.root + r123 @ np.array([0.0, 0.0, -limb.l1])
        wrist = elbow + r_distal @ np.array([0.0, 0.0, -limb.l2])
        theta5 = limb.roll(2.0 * math.pi * t / self.sc.cycle_s)
        return r123, r_distal, np.array([limb.root, elbow, wrist]), theta5

    def _limb_bracelets_B(self, limb: Limb, t: float) -> tuple[np.ndarray, dict[str, Pose]]:
        r123, r_distal, pts, theta5 = self._limb_chain(limb, t)
        rb = r_distal @ _FLIP_X @ rot_z(theta5)
        poses = {name: Pose(rb, pts[1] + r_distal @ np.array([0.0, 0.0, -off])) for name, off in limb.bracelets}
        return pts, poses

    def _bracelet_origins(self, t: float, names: list[str]) -> list[np.ndarray]:
        """The named bracelets' origins in the camera frame at scene time t (one body pose, one chain per limb)."""
        body = self.body_pose(t)
        found: dict[str, np.ndarray] = {}
        for limb in self.limbs:
            if limb.bracelets:
                for bname, pose in self._limb_bracelets_B(limb, t)[1].items():
                    found[bname] = body.apply(pose.t)
        return [found[n] for n in names]

    def state(self, t_s: float) -> SceneState:
        """The scene `t_s` seconds after the camera opened (the crawl itself runs `time_scale` times that)."""
        t = t_s * self.time_scale
        body = self.body_pose(t)
        limbs = []
        for limb in self.limbs:
            pts, poses_b = self._limb_bracelets_B(limb, t)
            r_distal = self._limb_chain(limb, t)[1]
            tip = pts[2] + r_distal @ np.array([0.0, 0.0, -0.45 * limb.l2])
            points = body.apply(np.vstack([pts, tip]))
            r = limb.diameter / 2.0
            radii = np.array([1.45 * r, 1.2 * r, 0.95 * r, 0.8 * r])
            poses = {n: Pose(body.R @ p.R, body.apply(p.t)) for n, p in poses_b.items()}
            limbs.append(LimbState(limb.slot, points, radii, poses))
        singles = {n: Pose(body.R, body.apply(c)) for n, c in self.single_centres.items()}
        return SceneState(t_s, body, body, singles, tuple(limbs))

    def truth(self, t_s: float, t_ns: int, markers_drawn: bool = True) -> SceneTruth:
        """The true poses at `t_s` (see `state`), stamped `t_ns` like the frame that shows them."""
        st = self.state(t_s)
        objects = st.objects()
        eps = 1e-3
        before, after = self.state(t_s - eps).objects(), self.state(t_s + eps).objects()
        speed = {n: float(np.linalg.norm(after[n].t - before[n].t) / (2 * eps)) for n in objects}
        models: dict[str, RigidModel] = {m.name: m for m in self.markers.objects}
        face_view: dict[str, dict[int, float]] = {}
        for name, pose in {"reference": st.reference, **objects}.items():
            views = {}
            for f in models[name].faces:
                normal = pose.R @ f.normal
                centre = pose.apply(f.centre)
                to_cam = -centre / np.linalg.norm(centre)
                views[f.id] = math.degrees(math.acos(float(np.clip(normal @ to_cam, -1.0, 1.0))))
            face_view[name] = views
        single_names = set(st.singles)
        covered = self._covered(t_s, st.body, {"reference": st.reference, **objects}) if markers_drawn else {}
        if markers_drawn:
            hidden = frozenset(i for i, share in covered.items() if share >= 0.999)
            if self.scenario.hidden_limbs:
                hidden |= {f.id for limb in st.limbs if self.limb_hidden(limb.slot, t_s)
                           for name in limb.bracelets for f in models[name].faces}
        else:
            hidden = frozenset(f.id for m in self.markers.objects for f in m.faces)
        return SceneTruth(
            t_ns=t_ns, t_s=t_s, reference=st.reference, objects=objects,
            limbs_ref_mm={n: in_reference_frame(st.reference, p.t) for n, p in objects.items() if n not in single_names},
            singles_ref_mm={n: in_reference_frame(st.reference, p.t) for n, p in objects.items() if n in single_names},
            face_view_deg=face_view, speed_mm_s=speed,
            distance_mm={"reference": float(np.linalg.norm(st.reference.t)),
                         **{n: float(np.linalg.norm(p.t)) for n, p in objects.items()}},
            markers_drawn=markers_drawn, hidden_ids=hidden, covered=covered)
