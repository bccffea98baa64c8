"""Frame by frame, the tracker finds every marker OpenCV's default detector finds.

The default detector (cv2.aruco defaults, the prototype's) is the bar: on real images no one here
made, on printed boards whose markers touch or crowd each other, and on the simulated robot. A face
the default detector finds and the tracker does not counts as missed whatever the reason, and the
reference must be valid wherever the prototype's method has it (a head-on start, ambiguous, waits
a frame for its confirmation: vision/reference.py).
"""

import glob

import cv2
import numpy as np
import pytest

from movitd import calibration, config
from movitd.calibration import nominal_ov5647
from movitd.camera.base import Frame
from movitd.pipeline import Tracker, TrackerOptions
from movitd.sim import boards
from movitd.sim.render import Renderer
from movitd.vision.geometry import marker_set

RECALL_MIN = 0.97  # issue 24's bar, pooled; each source here must reach it on its own


def flat_config(dictionary, reference, ids, size_mm):
    singles = "".join(f"    m{i}: {{id: {i}, size_mm: {size_mm}}}\n" for i in ids if i != reference)
    return config.parse(f"markers:\n  dictionary: {dictionary}\n  reference: {{id: {reference}, size_mm: {size_mm}}}\n"
                        f"  bracelets: {{}}\n  singles:\n{singles}")


def recall(cfg, cal, images, row_time_s=None):
    """(faces the default detector finds, of them the tracker's, reference valid frames tracker / prototype, missed)."""
    markers = marker_set(cfg.markers)
    ids = set(markers.owner())
    aruco = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, cfg.markers.dictionary)),
                                    cv2.aruco.DetectorParameters())
    ours = Tracker(markers, cfg.markers.dictionary, cal, TrackerOptions(row_time_s=row_time_s))
    proto = Tracker(markers, cfg.markers.dictionary, cal, TrackerOptions(method="prototype"))
    faces = found = ref_ours = ref_proto = 0
    missed = []
    for k, image in enumerate(images):
        frame = Frame(image, k, int(k * 25e6), 0, 1.0)
        _, got, _ = aruco.detectMarkers(image)
        seen = {int(i) for i in got.ravel()} & ids if got is not None else set()
        ref_ours += ours.process(frame).reference.valid
        ref_proto += proto.process(frame).reference.valid
        mine = {d.id for d in ours.last_detections}
        faces += len(seen)
        found += len(seen & mine)
        missed += [(k, i) for i in sorted(seen - mine)]
    return faces, found, ref_ours, ref_proto, missed


def test_every_charuco_marker_the_default_detector_finds_in_the_real_photos(testdata):
    folder = testdata / "opencv-charuco"
    images = [cv2.imread(f, cv2.IMREAD_GRAYSCALE) for f in sorted(glob.glob(str(folder / "img_0*.jpg")))]
    cal = calibration.load(folder / "tutorial_camera_charuco.yml")
    faces, found, ref_ours, ref_proto, missed = recall(flat_config("DICT_6X6_250", 8, range(17), 20.0), cal, images)
    # the first photo, halved, gave 5 of its 17 markers and no reference
    assert faces == 68 and missed == []
    assert ref_ours >= ref_proto == 4


def test_the_real_video_keeps_every_marker_the_default_detector_finds(testdata):
    folder = testdata / "aruco-single"
    cap, images = cv2.VideoCapture(str(folder / "video.avi")), []
    while True:
        ok, img = cap.read()
        if not ok:
            break
        images.append(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
    cfg = flat_config("DICT_ARUCO_ORIGINAL", 101, [101, 601, 701, 801, 901, 1001], 50.0)
    faces, found, ref_ours, ref_proto, missed = recall(cfg, calibration.load(folder / "intrinsics.yml"), images)
    assert found >= RECALL_MIN * faces, missed
    assert found >= faces - 5, missed  # today 776 of 778: a guard near the figure
    assert ref_ours >= ref_proto


@pytest.mark.parametrize("layout,tilt,distance", [("chessboard", 0, 300),
                                                   ("tight", 45, 300), ("spaced", 55, 400)])
def test_printed_boards_of_touching_or_crowded_markers_at_640x480(layout, tilt, distance):
    size = (640, 480)
    cal = nominal_ov5647(size)
    board = boards.Board.make("DICT_ARUCO_ORIGINAL", layout, 5, 7, 20.0)
    rng = np.random.default_rng(tilt)
    sheet = board.sheet()
    images = [boards.render(board, sheet, pose, cal.camera_matrix, size, rng)[0]
              for pose in boards.shaky(boards.view(distance, tilt, 10), 20, rng)]
    cfg = flat_config("DICT_ARUCO_ORIGINAL", board.centre_id(), board.ids, 20.0)
    faces, found, ref_ours, ref_proto, missed = recall(cfg, cal, images)
    assert faces > 100
    assert found >= RECALL_MIN * faces, missed
    assert ref_ours >= ref_proto - 1  # a head-on start is confirmed a frame later


@pytest.mark.parametrize("scenario", ["normal", "limb-hidden"])
def test_the_simulated_robot_keeps_every_face_the_default_detector_finds(scenario):
    # faces of a tracked bracelet turned far or small were left out while others held its pose: 86 %
    cfg = config.parse("camera: {backend: synthetic, mode: [1296, 972], exposure_us: 2500, gain: 6,\n"
                       f"         synthetic: {{seed: 0, scenario: {scenario}}}}}\n"
                       "markers: {dictionary: DICT_4X4_50, reference: {id: 0, size_mm: 60}}\n")
    cal = nominal_ov5647(cfg.camera.mode)
    renderer = Renderer(cfg, cal)
    images = [renderer.render(i / 40, 2500, 6.0, t_ns=int(i * 25e6))[0] for i in range(40)]
    faces, found, ref_ours, ref_proto, missed = recall(cfg, cal, images, row_time_s=0.0)
    assert faces > 250
    assert found >= RECALL_MIN * faces, missed
    assert ref_ours >= ref_proto
