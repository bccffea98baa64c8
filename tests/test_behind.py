"""The acquisition's sweep on a thread of its own (vision/behind.py): found where it looks, never waited for."""

import threading
import time

import numpy as np

from movitd.calibration import nominal_ov5647
from movitd.camera.base import Frame
from movitd.pipeline import Tracker, TrackerOptions
from movitd.sim.render import render_single_marker
from movitd.vision import behind
from movitd.vision.detect import MarkerDetector
from movitd.vision.geometry import Pose
from movitd.vision.search import Search
from streaming_helpers import wait_for

CAL = nominal_ov5647((1296, 972))


def marker_frame(x_mm=60.0, y_mm=-40.0):
    """One 20 mm MoViT face (id 3) 400 mm away, off the frame's middle."""
    facing = np.diag([1.0, -1.0, -1.0])  # its z out of the marker, towards the camera
    img = render_single_marker(CAL, "DICT_4X4_50", 3, 20.0, Pose(facing, np.array([x_mm, y_mm, 400.0])))
    return img.image, img.corners_px


def test_what_the_sweep_behind_finds_is_looked_for_again_in_the_current_frame():
    gray, corners = marker_frame()
    search = Search(MarkerDetector("DICT_4X4_50", {3}, CAL), CAL.size, behind=True)
    search.smallest_face_px = 40.0
    found = []
    assert wait_for(lambda: found.extend(search.find(gray, [], acquire=True)) or found)
    assert [d.id for d in found] == [3]
    assert np.abs(found[0].image - corners).max() < 0.5  # measured in this frame, at full resolution


def test_the_tracking_loop_never_waits_for_the_sweep():
    gray, _ = marker_frame()
    detector = MarkerDetector("DICT_4X4_50", {3}, CAL)
    search = Search(detector, CAL.size, behind=True)
    search.smallest_face_px = 40.0
    release = threading.Event()
    slow = search.behind._detector
    quads = slow.quads
    slow.quads = lambda *a, **k: release.wait(10.0) and quads(*a, **k)  # the worker stuck in ArUco
    for _ in range(5):
        assert search.find(gray, [], acquire=True) == []  # returns while the worker is still busy
    assert search.behind.busy and search.behind.jobs == 0
    release.set()
    assert wait_for(lambda: search.behind.jobs >= 1)


def test_the_worker_thread_ends_when_idle_and_comes_back_on_demand(monkeypatch):
    monkeypatch.setattr(behind, "IDLE_EXIT_S", 0.2)
    gray, _ = marker_frame()
    search = Search(MarkerDetector("DICT_4X4_50", {3}, CAL), CAL.size, behind=True)
    search.smallest_face_px = 40.0
    workers = lambda: [t for t in threading.enumerate() if t.name == "movitd-acquire"]
    search.find(gray, [], acquire=True)
    assert workers()
    assert wait_for(lambda: not search.behind.busy and not workers())
    search.find(gray, [], acquire=True)
    assert workers()


def test_a_wrist_back_from_under_the_body_is_found_at_once_with_the_sweep_behind():
    # the limb-hidden scene: the left wrist's bracelet under the body 0.25-2.25 s; at the camera's pace
    from movitd import config
    from movitd.sim.render import Renderer
    from movitd.vision.geometry import marker_set
    cfg = config.parse("camera: {backend: synthetic, mode: [1296, 972], exposure_us: 2500, gain: 6,\n"
                       "         synthetic: {seed: 0, scenario: limb-hidden}}\n"
                       "markers: {dictionary: DICT_4X4_50, reference: {id: 0, size_mm: 60}}\n")
    renderer = Renderer(cfg, CAL)
    frames = [Frame(*renderer.render(i / 40, 2500, 6.0, t_ns=i * 25_000_000)[:1], i, i * 25_000_000, 2500, 6.0)
              for i in range(96)]
    tracker = Tracker(marker_set(cfg.markers), "DICT_4X4_50", CAL, TrackerOptions(acquire_behind=True))
    valid = []
    for frame in frames:
        start = time.monotonic()
        valid.append(tracker.process(frame).limbs["left_wrist"].valid)
        time.sleep(max(0.0, 0.025 - (time.monotonic() - start)))
    assert valid[5] and not any(valid[20:88])  # tracked, then hidden
    assert tracker.planner.search.behind.jobs > 0  # swept for it behind while it hid
    assert any(valid[90:93])  # back in view from frame 90 (2.25 s): valid within 3 frames
