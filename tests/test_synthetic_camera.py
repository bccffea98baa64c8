"""The simulated camera renders what its truth says: real cv2.aruco detections land on the true corners."""

from __future__ import annotations

import dataclasses
import time

import cv2
import numpy as np
import pytest

from movitd import config
from movitd.calibration import nominal_ov5647
from movitd.camera import CameraError, make_camera
from movitd.camera.synthetic import FrameCache, SyntheticCamera
from movitd.sim.render import (INK_BLACK, PAPER_WHITE, MarkerTextures, Optics, Renderer, Sensor, draw_face,
                               face_outline, render_single_marker)
from movitd.sim.scenarios import resolve
from movitd.sim.scene import DESIGN_SPEED_MM_S, Scene, rot_x, rot_y
from movitd.vision.geometry import Face, Pose, in_reference_frame, marker_set, square_corners

DEMO = """
camera:
  backend: synthetic
  synthetic: {realtime: false, background: clean}
markers:
  dictionary: DICT_4X4_50
  reference: {id: 0, size_mm: 60}
"""


def with_synthetic(cfg: config.Config, **changes) -> config.Config:
    sc = dataclasses.replace(cfg.camera.synthetic, **changes)
    return dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, synthetic=sc))


@pytest.fixture(scope="module")
def cfg() -> config.Config:
    return config.parse(DEMO)


@pytest.fixture(scope="module")
def calibration():
    return nominal_ov5647((1296, 972))


@pytest.fixture(scope="module")
def renderer(cfg, calibration) -> Renderer:
    return Renderer(cfg, calibration)


@pytest.fixture(scope="module")
def optics(calibration) -> Optics:
    return Optics(calibration)


def detector(refine: bool = True) -> cv2.aruco.ArucoDetector:
    params = cv2.aruco.DetectorParameters()
    if refine:
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    return cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), params)


def detect(image: np.ndarray) -> dict[int, np.ndarray]:
    corners, ids, _ = detector().detectMarkers(image)
    return {} if ids is None else {int(i): c.reshape(4, 2) for i, c in zip(ids.ravel(), corners)}


def projected_true_corners(cfg: config.Config, calibration, truth) -> dict[int, tuple[np.ndarray, float]]:
    """Every face's corners projected from the truth poses by cv2.projectPoints, with its view angle."""
    out = {}
    for obj in marker_set(cfg.markers).objects:
        pose = truth.reference if obj.kind == "reference" else truth.objects[obj.name]
        rvec, _ = cv2.Rodrigues(pose.R)
        for f in obj.faces:
            uv, _ = cv2.projectPoints(f.corners, rvec, pose.t, calibration.camera_matrix, calibration.dist_coeffs)
            out[f.id] = (uv.reshape(4, 2), truth.face_view_deg[obj.name][f.id])
    return out


def inside(uv: np.ndarray, size, margin: float = 4.0) -> bool:
    return bool(uv.min() > margin and uv[:, 0].max() < size[0] - margin and uv[:, 1].max() < size[1] - margin)


def test_rendered_reference_and_bracelet_faces_are_detected_at_the_projected_true_corners(cfg, calibration, renderer):
    configured = set(marker_set(cfg.markers).owner())
    facing = 0
    for t in (0.0, 0.45, 0.9, 1.35, 1.8):
        image, truth = renderer.render(t, 4000, 2.0)
        assert image.dtype == np.uint8 and image.shape == (972, 1296)
        found = detect(image)
        assert set(found) <= configured, f"t={t}: spurious ids {set(found) - configured}"
        assert 0 in found, f"t={t}: reference not detected"
        for marker_id, (true_uv, view_deg) in projected_true_corners(cfg, calibration, truth).items():
            if view_deg < 55 and inside(true_uv, calibration.size):
                facing += 1
                assert marker_id in found, f"t={t}: face {marker_id} at {view_deg:.0f}° not detected"
                err = np.abs(found[marker_id] - true_uv).max()
                assert err < 1.0, f"t={t}: face {marker_id} corners {err:.2f} px from the truth"
    assert facing >= 5 * 5, "too few faces turned to the camera for the test to mean anything"


def test_every_bracelet_shows_a_face_within_70_degrees_most_of_the_time(cfg):
    scene = Scene(cfg.camera.synthetic, marker_set(cfg.markers))
    names = list(cfg.markers.bracelets)
    seen = {n: 0 for n in names}
    times = np.arange(0.0, 8.0, 0.1)
    for t in times:
        truth = scene.truth(t, 0)
        for n in names:
            seen[n] += min(truth.face_view_deg[n].values()) < 70
    assert all(v / len(times) > 0.9 for v in seen.values()), seen


def test_bracelets_turn_about_the_limb_so_different_faces_face_the_camera(cfg):
    scene = Scene(cfg.camera.synthetic, marker_set(cfg.markers))
    best = {n: set() for n in cfg.markers.bracelets}
    for t in np.arange(0.0, 12.0, 0.2):
        truth = scene.truth(t, 0)
        for n in best:
            views = truth.face_view_deg[n]
            best[n].add(min(views, key=views.get))
    assert all(len(ids) >= 2 for ids in best.values()), best


def test_truth_positions_are_the_poses_seen_in_the_reference_frame(cfg):
    scene = Scene(cfg.camera.synthetic, marker_set(cfg.markers))
    truth = scene.truth(0.7, 123)
    assert truth.t_ns == 123
    assert set(truth.objects) == set(cfg.markers.bracelets)
    for name, pos in truth.limbs_ref_mm.items():
        np.testing.assert_allclose(pos, in_reference_frame(truth.reference, truth.objects[name].t))
    # wrists are forward of the lower back, ankles behind it; all on the infant's scale
    for name, pos in truth.limbs_ref_mm.items():
        assert (pos[1] > 150) if "wrist" in name else (pos[1] < 50), (name, pos)
        assert 80 < np.linalg.norm(pos) < 600
    for name, d in truth.distance_mm.items():
        assert 300 < d < 700, (name, d)
    assert abs(truth.distance_mm["reference"] - resolve(cfg.camera.synthetic).distance_mm) < 15


def test_singles_ride_on_the_back(calibration):
    cfg = config.parse(DEMO + "  singles:\n    head: {id: 30, size_mm: 30}\n")
    renderer = Renderer(cfg, calibration)
    image, truth = renderer.render(0.3, 3000, 2.0)
    assert set(truth.singles_ref_mm) == {"head"}
    np.testing.assert_allclose(truth.singles_ref_mm["head"][2], 0.0, atol=1e-9)  # flat on the back
    found = detect(image)
    uv = projected_true_corners(cfg, calibration, truth)[30][0]
    assert np.abs(found[30] - uv).max() < 1.0


def speeds(scene: Scene, seconds: float) -> np.ndarray:
    return np.array([list(scene.truth(t, 0).speed_mm_s.values()) for t in np.arange(0.0, seconds, 0.02)])


def test_limb_speeds_stay_within_the_design_speed_by_default(cfg):
    for seed in (0, 1, 2):
        scene = Scene(with_synthetic(cfg, seed=seed).camera.synthetic, marker_set(cfg.markers))
        v = speeds(scene, 6.4)
        p95 = np.percentile(v, 95, axis=0)
        assert p95.max() <= DESIGN_SPEED_MM_S * 1.05, p95
        assert p95.max() > 40.0, "the limbs should actually move"


def test_speed_setting_pushes_the_fastest_limb_to_the_asked_95th_percentile(cfg):
    scene = Scene(with_synthetic(cfg, speed_mm_s=1300.0).camera.synthetic, marker_set(cfg.markers))
    p95 = np.percentile(speeds(scene, 1.6), 95, axis=0)
    assert 1300 * 0.9 < p95.max() < 1300 * 1.1, p95


def bright_and_dark(image: np.ndarray, m) -> tuple[float, float]:
    """Mean grey inside the white border ring and inside the black border ring of a rendered face."""
    c = m.corners_px.mean(axis=0)
    scale = np.linalg.norm(m.corners_px[0] - c)
    ring = (m.corners_px - c)
    white = np.array([c + 7.0 / 6.0 * r for r in ring]).astype(np.int32)
    black = np.array([c + 5.0 / 6.0 * r for r in ring]).astype(np.int32)
    assert scale > 10
    return float(np.mean([image[p[1], p[0]] for p in white])), float(np.mean([image[p[1], p[0]] for p in black]))


def facing_pose(z: float, x: float = 0.0, y: float = 0.0) -> Pose:
    return Pose(rot_x(np.pi), np.array([x, y, z]))  # marker z towards the camera


def test_brightness_rises_with_exposure_and_gain_and_clips_at_255(calibration, optics):
    whites = []
    for exposure, gain in [(200, 1.0), (1000, 1.0), (1000, 2.0), (4000, 2.0), (6000, 2.0)]:
        m = render_single_marker(calibration, "DICT_4X4_50", 7, 40.0, facing_pose(400.0), exposure_us=exposure,
                                 gain=gain, noise=0.0, optics=optics)
        whites.append(bright_and_dark(m.image, m)[0])
    assert all(a < b for a, b in zip(whites, whites[1:])), whites
    assert whites[0] < 30, "short exposure at low gain is dark"
    m = render_single_marker(calibration, "DICT_4X4_50", 7, 40.0, facing_pose(400.0), exposure_us=20000,
                             gain=8.0, noise=1.0, optics=optics)
    white, black = bright_and_dark(m.image, m)
    assert white == 255.0 and m.image.max() == 255, "overexposure clips at full scale"


def test_sensor_noise_grows_with_signal_and_with_the_noise_setting(calibration):
    flat = np.full((972, 1296), 0.2, np.float32)
    sd = {}
    for level, noise in [(0.2, 1.0), (0.8, 1.0), (0.8, 3.0)]:
        sensor = Sensor((1296, 972), seed=1, noise=noise)
        img = sensor.expose(np.full_like(flat, level), 1.0, 4000, 2.0)
        sd[(level, noise)] = float(img[100:400, 100:400].std())
    assert sd[(0.2, 1.0)] < sd[(0.8, 1.0)] < sd[(0.8, 3.0)], sd
    quiet = Sensor((1296, 972), seed=1, noise=0.0).expose(flat, 1.0, 4000, 2.0)
    assert quiet.std() == 0.0


def test_single_marker_corners_are_found_where_the_lens_model_puts_them(calibration, optics):
    # near the image corner the distortion moves the marker by several pixels: the true corners
    # must include it, and the rendered image must agree with them
    pose = Pose(rot_x(np.pi) @ rot_y(0.3), np.array([-180.0, -130.0, 420.0]))
    m = render_single_marker(calibration, "DICT_4X4_50", 12, 26.0, pose, optics=optics, seed=3)
    pinhole = optics.pinhole(pose.apply(np.array([[-13.0, 13.0, 0.0]])))[0] - optics.offset
    assert np.linalg.norm(pinhole - m.corners_px[0]) > 3.0, "pick a pose where distortion matters"
    found = detect(m.image)
    assert set(found) == {12}
    assert np.abs(found[12] - m.corners_px).max() < 0.6


@pytest.mark.parametrize("size_px, tolerance_px", [(25, 1.3), (40, 0.6), (60, 0.5)])
def test_small_markers_are_detected_near_their_true_corners(calibration, optics, size_px, tolerance_px):
    # cv2.aruco's own corner error grows as the grid pitch shrinks towards 4 px (25 px markers)
    errs = []
    rng = np.random.default_rng(size_px)
    for k in range(6):
        z = 500.0
        size_mm = size_px * z / calibration.fx
        pose = Pose(rot_x(np.pi + rng.uniform(-0.4, 0.4)) @ rot_y(rng.uniform(-0.4, 0.4)),
                    np.array([rng.uniform(-120, 120), rng.uniform(-90, 90), z]))
        m = render_single_marker(calibration, "DICT_4X4_50", k, size_mm, pose, optics=optics, seed=k)
        found = detect(m.image)
        assert k in found, f"{size_px} px marker not detected"
        errs.append(np.abs(found[k] - m.corners_px).max())
    assert max(errs) < tolerance_px, errs


def test_faces_are_anti_aliased_like_an_8x_supersampled_render():
    # the reference draws the same face at 8x the resolution and averages each 8x8 block, i.e.
    # true pixel-area sampling; both on the pinhole canvas, in a region around the face only
    textures = MarkerTextures(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    f, s = 1285.7, 8
    rng = np.random.default_rng(4)
    for marker_id in range(4):
        pose = Pose(rot_x(np.pi + rng.uniform(-0.6, 0.6)) @ rot_y(rng.uniform(-0.6, 0.6)),
                    np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), 500.0]))
        face = Face(marker_id, 0, np.eye(3), np.zeros(3), 20.0, square_corners(20.0))
        p = pose.apply(face_outline(face))
        uv = p[:, :2] / p[:, 2:] * f + 100.0  # a 200 x 200 px region with the face in the middle
        small = np.full((200, 200), 0.5, np.float32)
        draw_face(small, (0, 0), textures, marker_id, uv)
        large = np.full((200 * s, 200 * s), 0.5, np.float32)
        draw_face(large, (0, 0), textures, marker_id, (uv + 0.5) * s - 0.5)
        ref = cv2.resize(large, (200, 200), interpolation=cv2.INTER_AREA)
        diff = np.abs(small - ref)
        assert diff.max() < 0.06 * (PAPER_WHITE - INK_BLACK), (marker_id, diff.max())
        assert diff.mean() < 0.001, (marker_id, diff.mean())


def test_hidden_markers_give_no_detections(renderer):
    image, truth = renderer.render(0.5, 4000, 2.0, draw_markers=False)
    assert not truth.markers_drawn
    assert detect(image) == {}
    assert image.std() > 10, "the infant and the platform are still there"


def image_travel_in_q(renderer: Renderer, name: str, t: float, exposure_us: float) -> float:
    """How many grid pitches a bracelet's image moves during an exposure centred on t."""
    half = exposure_us * 0.5e-6
    a, b = (renderer.scene.state(t + d).objects()[name].t for d in (-half, half))
    uv = renderer.optics.pinhole(np.vstack([a, b]))
    model = next(m for m in renderer.markers.bracelets if m.name == name)
    q_px = model.q_mm * renderer.optics.fx / a[2]
    return float(np.linalg.norm(uv[1] - uv[0]) / q_px)


def test_motion_blur_beyond_two_grid_pitches_hides_a_bracelet_that_a_short_exposure_shows(cfg, calibration):
    fast = Renderer(with_synthetic(cfg, speed_mm_s=1300.0, noise=0.5), calibration)
    owner = {i: name for name, b in cfg.markers.bracelets.items() for i in b.ids}
    smeared = seen_short = seen_long = 0
    for t in np.arange(0.0, 0.4, 0.025):
        blurred = {n for n in cfg.markers.bracelets if image_travel_in_q(fast, n, t, 12000) > 2.0}
        if not blurred:
            continue
        short = {owner[i] for i in detect(fast.render(t, 300, 16.0)[0]) if i in owner}
        long = {owner[i] for i in detect(fast.render(t, 12000, 0.5)[0]) if i in owner}
        smeared += len(blurred)
        seen_short += len(blurred & short)
        seen_long += len(blurred & long)
    assert smeared >= 10, "the fast scene should smear bracelets at 12 ms"
    assert seen_short >= 0.8 * smeared, (seen_short, smeared)
    assert seen_long <= 0.1 * smeared, (seen_long, smeared)


def read_frames(camera, n: int):
    camera.open()
    try:
        return [camera.read() for _ in range(n)]
    finally:
        camera.close()


def test_camera_frames_are_stamped_sequenced_and_carry_the_truth(cfg, calibration):
    camera = make_camera(cfg, calibration, 2500)
    assert isinstance(camera, SyntheticCamera)
    with pytest.raises(CameraError):
        camera.read()
    camera.open()
    try:
        f0, f1 = camera.read(), camera.read()
        camera.set_exposure(1_000_000, 100.0)  # beyond what the sensor can do
        f2 = camera.read()
    finally:
        camera.close()
    assert [f.seq for f in (f0, f1, f2)] == [0, 1, 2]
    assert f1.t_capture_ns - f0.t_capture_ns == round(1e9 / cfg.camera.fps)
    assert abs(f0.t_capture_ns - time.monotonic_ns()) < 60e9
    assert (f0.exposure_us, f0.gain) == (2500, cfg.camera.gain)
    from movitd.exposure import limits_for
    limits = limits_for(cfg.camera)  # the OV5647's, as the exposure planner sees them
    assert f2.exposure_us == int(limits.max_us) < 1e6 / cfg.camera.fps and f2.gain == limits.max_gain
    assert f2.image.mean() > f0.image.mean()
    assert f0.truth.t_ns == f0.t_capture_ns and f0.truth.t_s == 0.0
    assert f0.image.shape == (cfg.camera.mode[1], cfg.camera.mode[0])


def test_camera_scales_the_calibration_to_the_configured_mode(calibration):
    cfg = config.parse(DEMO.replace("backend: synthetic", "backend: synthetic\n  mode: [640, 480]"))
    (frame,) = read_frames(SyntheticCamera(cfg, calibration, 3000), 1)
    assert frame.image.shape == (480, 640)
    assert 0 in detect(frame.image)


def test_realtime_camera_paces_frames_at_the_frame_rate(cfg, calibration):
    rt = dataclasses.replace(with_synthetic(cfg, realtime=True, blur_samples=1),
                             camera=dataclasses.replace(with_synthetic(cfg, realtime=True, blur_samples=1).camera, fps=20.0))
    camera = SyntheticCamera(rt, calibration, 2000)
    camera.open()
    try:
        start = time.monotonic()
        frames = [camera.read() for _ in range(4)]
        elapsed = time.monotonic() - start
    finally:
        camera.close()
    assert elapsed >= 3 * 0.05 * 0.95
    assert all(b.t_capture_ns > a.t_capture_ns for a, b in zip(frames, frames[1:]))
    assert frames[-1].t_capture_ns <= time.monotonic_ns()


def test_same_seed_gives_the_same_frames_and_another_seed_does_not(cfg, calibration):
    a = read_frames(SyntheticCamera(cfg, calibration, 3000), 2)
    b = read_frames(SyntheticCamera(cfg, calibration, 3000), 2)
    c = read_frames(SyntheticCamera(with_synthetic(cfg, seed=5), calibration, 3000), 2)
    for x, y in zip(a, b):
        assert np.array_equal(x.image, y.image)
    assert not np.array_equal(a[1].image, c[1].image)
    assert not np.allclose(a[1].truth.limbs_ref_mm["left_wrist"], c[1].truth.limbs_ref_mm["left_wrist"])


CLUTTERED = DEMO.replace("background: clean", "background: cluttered")


def test_the_cluttered_background_is_the_default():
    assert config.parse(DEMO.replace(", background: clean", "")).camera.synthetic.background == "cluttered"


def test_the_cluttered_background_is_fixed_by_the_seed(calibration):
    a = Renderer(config.parse(CLUTTERED), calibration).background
    b = Renderer(config.parse(CLUTTERED), calibration).background
    c = Renderer(with_synthetic(config.parse(CLUTTERED), seed=9), calibration).background
    assert np.array_equal(a.base, b.base) and np.array_equal(a.shading, b.shading)
    assert len(a.overlays) == len(b.overlays) and all(
        np.array_equal(x.alpha, y.alpha) and (x.x0, x.y0) == (y.x0, y.y0) for x, y in zip(a.overlays, b.overlays))
    assert not np.array_equal(a.base, c.base)


@pytest.mark.parametrize("seed", [0, 3])
def test_clutter_gives_the_detector_many_candidates_and_no_marker(calibration, seed):
    clean = Renderer(with_synthetic(config.parse(DEMO), seed=seed), calibration)
    busy = Renderer(with_synthetic(config.parse(CLUTTERED), seed=seed), calibration)
    candidates = {}
    for name, r in (("clean", clean), ("cluttered", busy)):
        found = 0
        for t in (0.2, 0.9):
            image, truth = r.render(t, 4000, 6.0, draw_markers=False)
            corners, ids, rejected = detector(refine=False).detectMarkers(image)
            assert ids is None or len(ids) == 0, f"{name}: the scene without markers shows ids {ids.ravel().tolist()}"
            found += len(rejected)
        candidates[name] = found
    assert candidates["cluttered"] > 3 * max(candidates["clean"], 2), candidates


def test_dim_frames_at_high_gain_are_noisy_like_the_sensor(calibration):
    # the same brightness from a quarter of the light at four times the gain: shot noise doubles
    flat = np.full((972, 1296), PAPER_WHITE, np.float32)
    sensor = Sensor((1296, 972), seed=2, noise=1.0)
    bright = sensor.expose(flat, 1.0, 4000, 2.0).astype(float)
    dim = sensor.expose(flat, 0.25, 4000, 8.0).astype(float)
    assert abs(bright.mean() - dim.mean()) < 1.0
    assert 1.8 < dim.std() / bright.std() < 2.2
    assert dim.std() > 6.0, "gain 8 at paper white: several DN of noise"


def scenario_cfg(name: str, extra: str = "") -> config.Config:
    return config.parse(DEMO.replace("background: clean}", f"scenario: {name}{extra}}}"))


def test_unset_scene_keys_take_the_scenario_and_set_keys_win():
    sc = resolve(scenario_cfg("dim-fast-small").camera.synthetic)
    assert (sc.distance_mm, sc.illumination, sc.speed_mm_s) == (1000.0, 0.35, 400.0)
    sc = resolve(scenario_cfg("dim-fast-small", ", distance_mm: 800").camera.synthetic)
    assert sc.distance_mm == 800.0
    assert resolve(config.parse(DEMO).camera.synthetic).distance_mm == 450.0
    from movitd.sim.scenarios import camera_settings
    cam = camera_settings(scenario_cfg("dim-fast-small")).camera
    assert (cam.exposure_us, cam.gain) == (2500, 8.0)


def test_dim_fast_small_faces_are_18_to_26_px_and_fast(calibration):
    cfg = scenario_cfg("dim-fast-small")
    r = Renderer(cfg, calibration)
    sides, fastest = [], 0.0
    for t in np.arange(0.0, 3.2, 0.2):
        truth = r.scene.truth(t, 0)
        fastest = max(fastest, max(truth.speed_mm_s.values()))
        for name in cfg.markers.bracelets:
            views = truth.face_view_deg[name]
            best = min(views, key=views.get)
            if views[best] < 30:
                uv = r.true_corners(truth)[best]
                sides.append(max(np.linalg.norm(uv - np.roll(uv, 1, axis=0), axis=1)))
    assert len(sides) > 10 and 17 < np.median(sides) < 27 and max(sides) < 30, sides
    assert fastest > 380, fastest


def test_clutter_touches_the_reference_border_and_the_truth_stays_whole(calibration):
    cfg = scenario_cfg("clutter-touching")
    r = Renderer(cfg, calibration)
    image, truth = r.render(0.3, 4000, 2.0)
    assert truth.covered == {} and truth.hidden_ids == frozenset()
    assert set(detect(image)) <= set(marker_set(cfg.markers).owner()), "the props must not read as markers"
    # just outside the reference's outline the grey drops to the strap's on at least one side
    corners = r.true_corners(truth)[0]
    c = corners.mean(axis=0)
    outline = c + (corners - c) * (8.0 / 6.0) * 1.04  # 4 % beyond the white border
    dark_sides = 0
    for i in range(4):
        mid = (outline[i] + outline[(i + 1) % 4]) / 2
        dark_sides += image[int(mid[1]), int(mid[0])] < 40
    assert dark_sides >= 1
    assert 0 in detect(image)


def test_reference_occlusion_is_in_the_truth_and_in_the_image(calibration):
    r = Renderer(scenario_cfg("reference-occluded"), calibration)
    shares = {}
    for t in (0.5, 1.4, 1.8, 2.2):
        image, truth = r.render(t, 4000, 2.0)
        shares[t] = truth.covered.get(0, 0.0)
        seen = 0 in detect(image)
        if 0 in truth.hidden_ids:
            assert not seen, f"t={t}: a wholly covered reference was detected"
        if t == 0.5:
            assert seen and shares[t] == 0.0
    assert shares[1.8] == 1.0 and 0 < shares[1.4] < 0.2 and 0.1 < shares[2.2] < 0.3, shares


def test_an_occluder_covers_every_face_it_crosses_in_the_image(calibration):
    """The strap over a tent's first face runs over the ridge onto the second: both are in the truth."""
    cfg = config.parse(DEMO.replace("background: clean}", "scenario: reference-occluded}").replace(
        "reference: {id: 0, size_mm: 60}", "reference: {ids: [0, 21], size_mm: 40, layout: tent, fold_deg: 110}"))
    r = Renderer(cfg, calibration)
    image, truth = r.render(0.5, 4000, 2.0)
    assert truth.covered == {} and {0, 21} <= set(detect(image))
    for t in (1.8, 2.2):  # the blanket over the whole body, the strap along the ridge
        image, truth = r.render(t, 4000, 2.0)
        assert truth.covered.get(21, 0.0) > 0.1, (t, truth.covered)
        assert 21 not in detect(image), f"t={t}: face 21 read though its border is covered"
    # nothing else in the scene lies under the strap: no single or bracelet face is listed
    assert set(truth.covered) == {0, 21}


def test_markers_vanish_inside_the_hide_window(calibration):
    cfg = config.parse(DEMO.replace("background: clean}", "background: clean, hide_markers_s: [1.0, 2.0]}"))
    r = Renderer(cfg, calibration)
    inside_img, inside = r.render(1.5, 4000, 2.0)
    outside_img, outside = r.render(2.1, 4000, 2.0)
    assert not inside.markers_drawn and 0 in inside.hidden_ids and 17 in inside.hidden_ids
    assert detect(inside_img) == {}
    assert outside.markers_drawn and not outside.hidden_ids and 0 in detect(outside_img)


@pytest.mark.parametrize("n", [1, 6, 21])
def test_many_singles_lie_in_view_on_the_back(calibration, n):
    singles = "".join(f"    s{i}: {{id: {21 + i}, size_mm: 25}}\n" for i in range(n))
    cfg = config.parse(DEMO + "  singles:\n" + singles)
    r = Renderer(cfg, calibration)
    image, truth = r.render(0.4, 4000, 2.0)
    found = detect(image)
    assert set(range(21, 21 + n)) <= set(found), sorted(set(range(21, 21 + n)) - set(found))
    assert 0 in found


def realtime_cfg(fps: float = 20.0, cache_mb: float = 0.0, mode=(640, 480)) -> config.Config:
    cfg = with_synthetic(config.parse(DEMO), realtime=True, blur_samples=1, cache_mb=cache_mb)
    return dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, fps=fps, mode=mode))


def test_seq_counts_sensor_frames_so_a_slow_reader_sees_a_gap(calibration):
    camera = SyntheticCamera(realtime_cfg(fps=20.0), calibration, 2000)
    camera.open()
    try:
        first = camera.read()
        time.sleep(4 * 0.05)  # the reader falls four frame periods behind
        late = camera.read()
        after = camera.read()
    finally:
        camera.close()
    assert late.seq >= first.seq + 4, (first.seq, late.seq)
    assert after.seq == late.seq + 1
    for f in (first, late, after):
        assert f.t_capture_ns - camera._t_open_ns == f.seq * round(1e9 / 20.0)
        assert f.truth.t_s == pytest.approx(f.seq / 20.0)


def test_the_frame_cache_is_bounded_by_cache_mb(calibration):
    frame = 640 * 480
    for mb, slots in ((1.2, int(1.2 * 2 ** 20 // frame)), (0.5, 0)):  # 0.5 MB holds one frame: no loop
        camera = SyntheticCamera(realtime_cfg(cache_mb=mb), calibration, 2000)
        camera.open()
        try:
            cache = camera.cache
            assert (cache.slots if cache else 0) == slots
            if cache:
                assert cache.nbytes == slots * frame <= mb * 2 ** 20
        finally:
            camera.close()
    assert FrameCache(5, (640, 480)).nbytes == 5 * frame
    # events in time would never come round in a loop over the first cycle: such a scene renders live
    for extra in ({"hide_markers_s": (1.0, 2.0)}, {"scenario": "reference-occluded"}):
        cfg = realtime_cfg(cache_mb=1.2)
        camera = SyntheticCamera(with_synthetic(cfg, **extra), calibration, 2000)
        camera.open()
        try:
            assert camera.cache is None, extra
        finally:
            camera.close()


def test_the_loop_goes_forward_and_back_through_the_cached_cycle():
    cache = FrameCache(4, (8, 6))
    assert [cache.slot(i) for i in range(10)] == [0, 1, 2, 3, 2, 1, 0, 1, 2, 3]


def test_looped_frames_replay_the_cache_with_their_own_truth(cfg, calibration):
    camera = SyntheticCamera(realtime_cfg(cache_mb=1.2), calibration, 2000)
    camera.open()
    try:
        frames = [camera.read() for _ in range(14)]
        cache = camera.cache
        n = cache.slots
        assert n == 4 and cache.filled == n
        by_slot = {}
        for f in frames:
            j = cache.slot(f.seq)
            assert f.truth.t_s == pytest.approx(j / 20.0) and f.truth.t_ns == f.t_capture_ns
            assert np.array_equal(f.image, cache.images[j]) and not f.image.flags.writeable
            by_slot.setdefault(j, []).append(f)
        repeated = [fs for fs in by_slot.values() if len(fs) > 1]
        assert repeated, "14 frames over a 6-frame loop must show a slot twice"
        for fs in repeated:
            assert all(np.array_equal(fs[0].image, g.image) for g in fs[1:])
            for name, pos in fs[0].truth.limbs_ref_mm.items():
                np.testing.assert_allclose(pos, fs[-1].truth.limbs_ref_mm[name])
        # the replayed image shows what its truth says: the reference where its pose projects
        f = frames[-1]
        uv = projected_true_corners(cfg, camera.calibration, f.truth)[0][0]
        assert np.abs(detect(f.image)[0] - uv).max() < 1.0
    finally:
        camera.close()


def test_an_exposure_change_renders_the_cycle_again_at_the_new_setting(calibration):
    camera = SyntheticCamera(realtime_cfg(cache_mb=1.2), calibration, 2000)
    camera.open()
    try:
        before = camera.read()
        old_images = camera.cache.images
        camera.set_exposure(6000, 4.0)
        after = camera.read()
        assert (after.exposure_us, after.gain) == (6000, 4.0) and camera.cache.setting == (6000, 4.0)
        assert after.image.mean() > before.image.mean() + 20
        assert camera.cache.images is not old_images, "frames handed out keep their pixels"
        assert before.image.mean() == pytest.approx(old_images[camera.cache.slot(before.seq)].mean())
    finally:
        camera.close()


def test_an_exposure_change_while_a_frame_is_being_rendered_ahead_never_hands_out_a_blank_frame(calibration, monkeypatch):
    # the cache filler renders slot 0 (slowly here) when the reader asks for frame 0 at a new setting:
    # the cache must not be swapped under the render, which would mark the new slot filled and leave it black
    render = Renderer.render

    def slow(self, *args, **kwargs):
        out = render(self, *args, **kwargs)
        time.sleep(0.2)
        return out

    monkeypatch.setattr(Renderer, "render", slow)
    camera = SyntheticCamera(realtime_cfg(cache_mb=1.2), calibration, 2000)
    camera.open()  # the filler starts on slot 0
    try:
        time.sleep(0.05)
        camera.set_exposure(6000, 4.0)
        frame = camera.read()
        assert frame.image.mean() > 20, "a blank frame"
        assert camera.cache.truths[camera.cache.slot(frame.seq)] is not None
    finally:
        camera.close()
