"""The performance model (dissertation chapter 5, Appendix A) and the requirements check of chapter 2."""

import csv
import sys
from pathlib import Path

import numpy as np
import pytest

from movitd import cli, config
from movitd.calibration import CameraCalibration, nominal_ov5647
from movitd.camera.base import Frame
from movitd.pipeline import Tracker
from movitd.predict import bracelets, requirements
from movitd.predict.camera import ModelCamera, c920_table_4_1
from movitd.predict.closedform import per_pixel
from movitd.predict.kinematics import MOTIONS, displacement_mm
from movitd.predict.montecarlo import NoiseModel, simulate, simulate_relative
from movitd.predict.usecases import (FACING_CAMERA, axis_sizes, limiting_exposure_ms, look_at, placed_on_plane,
                                     workspace_map)
from movitd.sim.render import Renderer
from movitd.vision.detect import Detection
from movitd.vision.geometry import Pose, marker_set, single_model
from movitd.vision.pose import PoseSolver

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "config" / "demo.yaml"


@pytest.mark.parametrize("motion", MOTIONS, ids=lambda m: m.name)
def test_table_2_3_displacements_come_out_of_the_kinematics(motion):
    assert displacement_mm(motion, "3-5") == pytest.approx(motion.dissertation_mm, abs=0.5)


def test_eq_3_8_example_26_7_mm_at_500_mm_s():
    assert limiting_exposure_ms(26.7, 500.0, gamma=1.0) == pytest.approx(6.67, abs=0.01)


def test_a_53_mm_marker_at_500_mm_errs_as_much_as_the_dissertation_reports():
    # Table 4.1's C920 and the ~0.5 px corner error of the dissertation's OpenCV 3.1 (Appendix A.5).
    # It measured 1-3 % at 500 mm (Fig. 4.9a) and found its model 1.5x optimistic (eq 5.9); this
    # model gives 0.56 %: the same order, on the optimistic side as the dissertation's did.
    (row,) = axis_sizes(ModelCamera(c920_table_4_1()), NoiseModel(0.5, 1), (53.3,), (500.0,), n=1000)
    assert 0.2 < 100 * row.stats.rms_mm / 500.0 < 3.0
    assert row.stats.lost == 0


@pytest.mark.parametrize("z", [300.0, 500.0, 1000.0])
def test_solver_matches_appendix_a_when_the_marker_looks_a_pixel_larger_all_round(z):
    # Appendix A's case: on the optical axis, facing the camera, no distortion; its "analogy for a
    # marker with four corners is that the marker appears larger by one pixel on all sides"
    c920 = c920_table_4_1()
    cam = CameraCalibration(c920.camera_matrix, np.zeros((1, 5)), c920.size)
    model = single_model("m", "single", 0, 40.0)
    uv = ModelCamera(cam).project(Pose(FACING_CAMERA, np.array([0.0, 0.0, z])).apply(model.faces[0].corners))
    d = 0.01
    grown = uv + np.sign(uv - uv.mean(axis=0)) * d
    found = PoseSolver(cam.camera_matrix).solve(model, [Detection(0, grown, grown)], 0)
    closed = per_pixel(40.0, 0.0, 0.0, z, 0.0, cam.fx, cam.camera_matrix[1, 1], cam.camera_matrix[0, 2])
    assert (found.pose.t[2] - z) / d == pytest.approx(closed.dt3_du, rel=0.005)


def test_monte_carlo_spread_is_appendix_a_carried_to_independent_noise():
    # First order, independent noise on 8 coordinates: sigma_z = |A.19| sigma / sqrt(8). The daemon's
    # IPPE_SQUARE on a flat marker is not the least-squares optimum: its spread is 1.18-1.20x that
    # (measured; an LM refinement reaches 1.02x), so the bar is 1.0-1.3x.
    rows = axis_sizes(ModelCamera(c920_table_4_1()), NoiseModel(0.05, 2), (53.3, 80.0), (300.0, 700.0), n=1000)
    for r in rows:
        assert 1.0 <= r.std_z_mm / (r.per_px_mm * 0.05 / np.sqrt(8)) <= 1.3


def test_without_noise_every_use_case_solves_exactly():
    cfg = config.load(DEMO)
    ms = marker_set(cfg.markers)
    cam = ModelCamera(nominal_ov5647())
    wrist = ms.bracelets[0]
    rows = workspace_map(wrist, look_at(np.array([0.0, 0.0, 400.0]), np.zeros(3)), cam, NoiseModel(0.0),
                         np.array([-100.0, 0.0, 100.0]), np.array([0.0]), n=3)
    assert all(r.faces >= 1 and r.stats.rms_mm < 1e-6 for r in rows)
    p = placed_on_plane(wrist, 0.0, 0.0)
    assert np.linalg.det(p.R) == pytest.approx(1.0)
    rep = requirements.check(cfg, ms, cam, NoiseModel(0.0), n=4)
    assert rep.stats.rms_mm < 1e-6


def test_limb_in_reference_error_includes_the_references_turn():
    # the reference's rotation error swings the 150 mm lever to the hand: more than either alone
    cfg = config.load(DEMO)
    ms = marker_set(cfg.markers)
    cam = ModelCamera(nominal_ov5647())
    ref_pose = Pose(FACING_CAMERA, np.array([0.0, 0.0, 450.0]))
    hand = Pose(FACING_CAMERA, np.array([150.0, 0.0, 450.0]))
    single = single_model("s", "single", 30, 17.44)
    rel, _ = simulate_relative(ms.reference, ref_pose, single, hand, cam, NoiseModel(0.1, 3), 400)
    alone, _ = simulate(single, hand, cam, NoiseModel(0.1, 3), 400)
    ref_alone, _ = simulate(ms.reference, ref_pose, cam, NoiseModel(0.1, 4), 400)
    assert rel.rms_mm > max(alone.rms_mm, ref_alone.rms_mm)


SCENE = """\
camera: {{backend: synthetic, mode: [1296, 972], fps: 40, exposure_us: 4000,
          synthetic: {{seed: {seed}, speed_mm_s: 304}}}}
markers:
  reference: {{id: 0, size_mm: 60}}
"""


def test_model_predicts_the_error_tracking_measures_on_a_rendered_sequence():
    # Rendered crawling (blur, defocus, sensor noise, distortion), tracked by the daemon's Tracker.
    # The model gets each fix's true poses, the faces the tracker used and the corner noise measured
    # on the same frames on those faces (RMS of detected - true corners of the faces the positions
    # were taken from: a face seen edge-on in one frame, which no fit used, read 0.9 px off and alone
    # doubled the figure), and predicts the RMS limb error. Measured on seed 0: 0.98x the prediction
    # (0.91x before the tracker also fitted faces turned past 60 degrees, whose noise is left out of the
    # model's sigma below). Bar: within a factor of 2 (the dissertation's eq 5.9: 1.5x).
    cal = nominal_ov5647((1296, 972))
    cfg = config.parse(SCENE.format(seed=0))
    ms = marker_set(cfg.markers)
    models = {m.name: m for m in ms.objects}
    renderer, tracker, cam = Renderer(cfg, cal), Tracker(ms, cfg.markers.dictionary, cal), ModelCamera(cal)
    fixes, corner_errors = [], []
    for i in range(16):
        t_ns = int(i / 40 * 1e9)
        image, truth = renderer.render(i / 40, 4000, 2.0, t_ns=t_ns)
        errors = {}
        for det in tracker.detector.detect(image):
            obj = next(m for m in ms.objects if det.id in m.ids)
            pose = truth.reference if obj.kind == "reference" else truth.objects[obj.name]
            errors[det.id] = det.image - cam.project(pose.apply(obj.face(det.id).corners))
        record = tracker.process(Frame(image, i, t_ns, 4000, 2.0))
        used = set(tracker.reference.last.faces) if record.reference.valid else set()
        for name, limb in record.limbs.items():
            if limb.valid:
                fixes.append((truth, name, limb))
                used |= set(limb.faces)
        # faces turned past 60 degrees, which the tracker now also finds and fits beside square ones,
        # read up to ~1 px off in detect(): their noise is the fit's weak part, not the corner noise
        # the model's single sigma stands for (with them sigma doubled while the measured error stayed)
        view = {i: d for faces in truth.face_view_deg.values() for i, d in faces.items()}
        corner_errors += [errors[f] for f in used if f in errors and view[f] < 60.0]
    sigma = float(np.sqrt(np.mean(np.concatenate(corner_errors) ** 2)))
    measured = np.array([np.linalg.norm(np.array(lb.pos_mm) - t.limbs_ref_mm[n]) for t, n, lb in fixes])
    predicted = np.array([simulate_relative(ms.reference, t.reference, models[n], t.objects[n], cam,
                                            NoiseModel(sigma, k), 40, ids=(None, tuple(lb.faces)))[0].rms_mm
                          for k, (t, n, lb) in enumerate(fixes)])
    assert len(fixes) >= 30
    ratio = np.sqrt(np.mean(measured ** 2)) / np.sqrt(np.mean(predicted ** 2))
    assert 0.5 <= ratio <= 2.0


# --- the command -----------------------------------------------------------------------------

def test_sizes_prints_monte_carlo_next_to_appendix_a_and_writes_csv(tmp_path, capsys):
    out = tmp_path / "sizes.csv"
    assert cli.main(["predict", "sizes", "--camera", "c920", "--noise-px", "0.5", "--n", "200",
                     "--distances-mm", "200:400:100", "--csv", str(out)]) == 0
    text = capsys.readouterr().out
    assert "A17_19_mm_per_px" in text and "rms_mm" in text
    lines = out.read_text().splitlines()
    assert len(lines) == 1 + 3 * 3 and lines[0].startswith("marker_8q_mm,black_mm,distance_mm")


def test_requirements_pass_for_the_demo_set_up(capsys):
    assert cli.main(["predict", "requirements", "--config", str(DEMO), "--n", "200"]) == 0
    out = capsys.readouterr().out
    assert "wrist (forward propulsion)       74.6 mm" in out
    assert out.count("[meets]") == 4 and "the set-up meets chapter 2's requirements" in out


def test_requirements_fail_with_the_margin_when_the_exposure_is_too_long(tmp_path, capsys):
    cfg = tmp_path / "slow.yaml"
    cfg.write_text(DEMO.read_text().replace("fps: 30", "fps: 30\n  exposure_us: 20000"))
    assert cli.main(["predict", "requirements", "--config", str(cfg), "--n", "100"]) == 1
    out = capsys.readouterr().out
    assert "[FAILS] blur at 304 mm/s" in out and "margin x0.24" in out
    assert "does NOT meet" in out


def test_trajectory_reports_speed_and_the_exposure_limit_per_instant(tmp_path, capsys):
    joints = tmp_path / "arm.csv"
    t = np.arange(0.0, 0.5, 0.01)
    rows = ["t_s,theta1_deg,theta4_deg"] + [f"{x:.2f},{20 * np.sin(2 * np.pi * x):.4f},-10" for x in t]
    joints.write_text("\n".join(rows) + "\n")
    out = tmp_path / "traj.csv"
    assert cli.main(["predict", "trajectory", str(joints), "--n", "20", "--csv", str(out), "--age-group", "9-11"]) == 0
    got = list(csv.DictReader(out.open()))
    assert len(got) == len(t)
    # eq 3.8 per row: gamma q / v with q of a 34 mm (9-11 month) wrist bracelet
    q = 0.75 * 34 * np.tan(np.pi / 5) / 6
    for r in got:
        if float(r["speed_mm_s"]) > 1.0:  # still at the turning points: no limit
            assert float(r["t_exp_max_ms"]) == pytest.approx(0.5 * q / float(r["speed_mm_s"]) * 1e3, rel=1e-3)
    # the peak speed: the 9-11 month arm (145 + 107 mm, elbow 10 deg) swinging 20 deg at 1 Hz
    reach = np.hypot(145 + 107 * np.cos(np.radians(10)), 107 * np.sin(np.radians(10)))
    assert max(float(r["speed_mm_s"]) for r in got) == pytest.approx(reach * np.radians(20) * 2 * np.pi, rel=0.02)


def test_trajectory_without_a_csv_runs_the_shipped_sample_on_the_default_bracelets_age(tmp_path, capsys):
    """The shipped sample is the dissertation's forward arm propulsion: 74.6 mm of wrist on a 3-5-month arm,
    the age the default 32 mm wrist bracelets fit (Table 5.2)."""
    out = tmp_path / "traj.csv"
    assert cli.main(["predict", "trajectory", "--n", "10", "--csv", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "joints-arm-forward-propulsion.csv; age group 3-5 months (from the default left_wrist bracelet, 32 mm)" \
        in printed
    got = list(csv.DictReader(out.open()))
    ends = [np.array([float(r[k]) for k in ("x_mm", "y_mm", "z_mm")]) for r in (got[0], got[-1])]
    assert np.linalg.norm(ends[1] - ends[0]) == pytest.approx(74.6, abs=0.1)  # Table 2.3
    assert max(float(r["speed_mm_s"]) for r in got) < 304  # below the speed budget (section 2.4.3)


def test_trajectory_takes_the_age_from_the_configs_wrist_bracelet(tmp_path, capsys):
    cfg = tmp_path / "m.yaml"
    cfg.write_text("markers:\n  reference: {id: 0, size_mm: 60}\n  bracelets:\n"
                   "    left_wrist: {ids: [1, 2, 3, 4, 5], diameter_mm: 34}\n")
    assert cli.main(["predict", "trajectory", "--config", str(cfg), "--n", "5"]) == 0
    assert "age group 9-11 months (from the config's left_wrist bracelet, 34 mm)" in capsys.readouterr().out


def test_bad_input_is_one_message_and_exit_2(tmp_path, capsys):
    joints = tmp_path / "j.csv"
    joints.write_text("t_s,theta1_deg\n0,1\n0.1,2\n")
    assert cli.main(["predict", "trajectory", str(joints)]) == 2
    assert "missing column theta4_deg" in capsys.readouterr().err
    joints.write_text("t_s,theta1_deg,theta4_deg\n0,1,0\n0.1,2,0\n")
    assert cli.main(["predict", "trajectory", str(joints), "--age-group", "12-14"]) == 2
    assert "unknown age group '12-14'" in capsys.readouterr().err
    broken = tmp_path / "camera.yml"
    broken.write_text("%YAML:1.0\n---\ncamera_matrix: [1, 2\n")
    assert cli.main(["predict", "sizes", "--camera", str(broken)]) == 2
    err = capsys.readouterr().err
    assert str(broken) in err and err.count("\n") == 1


def test_plot_without_matplotlib_says_how_to_install_it(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    assert cli.main(["predict", "sizes", "--plot", "x.png", "--n", "5"]) == 2
    assert "pip install 'movitd[plot]'" in capsys.readouterr().err


def test_hw_bracelets_document_carries_the_generated_table():
    doc = (ROOT / "hw" / "bracelets.md").read_text()
    assert bracelets.markdown() in doc and bracelets.band_markdown() in doc
    assert all(abs(g.bulkiness - 0.236) < 0.0005 for g in bracelets.table())


@pytest.mark.parametrize("case", [
    ["sizes", "--sizes-mm", "53.3", "--distances-mm", "300,500"],
    ["map", "--config", str(DEMO), "--x=-50:50:50", "--y=0:50:50"],
    ["trajectory", "JOINTS"],
])
def test_plots_are_written_when_matplotlib_is_there(case, tmp_path):
    pytest.importorskip("matplotlib")
    joints = tmp_path / "j.csv"
    joints.write_text("t_s,theta1_deg,theta4_deg\n0,0,-10\n0.05,5,-10\n0.1,10,-10\n")
    png = tmp_path / "plot.png"
    args = [str(joints) if a == "JOINTS" else a for a in case]
    assert cli.main(["predict", *args, "--n", "10", "--plot", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
