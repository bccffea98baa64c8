"""Recorded frames as cameras: ImageFolderCamera (folders, video files) and VideoCaptureCamera on a file."""

from __future__ import annotations

import logging
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from movitd.camera.base import CameraError, EndOfStream
from movitd.camera.images import ImageFolderCamera
from movitd.camera.video import VideoCaptureCamera
from movitd.config import CameraConfig

SHARED = Path(__file__).resolve().parents[2] / "shared" / "testdata"
VIDEO = SHARED / "aruco-single" / "video.avi"


def needs_video():
    if not VIDEO.is_file():
        pytest.skip(f"../shared/testdata absent: {VIDEO} not found")


def folder_of_frames(tmp_path: Path, names: list[str]) -> Path:
    for i, name in enumerate(names):
        img = np.full((48, 64, 3), 10 * (i + 1), np.uint8)
        cv2.imwrite(str(tmp_path / name), img)
    (tmp_path / "notes.txt").write_text("not a frame")
    return tmp_path


def drain(cam) -> list:
    frames = []
    with pytest.raises(EndOfStream):
        while True:
            frames.append(cam.read())
    return frames


def test_folder_is_replayed_in_name_order_as_grayscale(tmp_path):
    folder = folder_of_frames(tmp_path, ["b.png", "a.jpg", "c.bmp"])  # written b, a, c
    cam = ImageFolderCamera(CameraConfig(backend="images", path=folder, fps=20.0), 4000, realtime=False)
    cam.open()
    frames = drain(cam)
    assert [f.seq for f in frames] == [0, 1, 2]
    assert [int(f.image[0, 0]) for f in frames] == [20, 10, 30]  # a (2nd written), b, c
    assert all(f.image.ndim == 2 and f.image.dtype == np.uint8 for f in frames)
    assert [f.t_capture_ns - frames[0].t_capture_ns for f in frames] == [0, 50_000_000, 100_000_000]
    assert frames[0].exposure_us == 4000 and frames[0].gain == 1.0
    assert "3 frames" in cam.description
    cam.close()


def test_loop_starts_over_at_the_end(tmp_path):
    folder = folder_of_frames(tmp_path, ["0.png", "1.png"])
    cam = ImageFolderCamera(CameraConfig(backend="images", path=folder, loop=True), 0, realtime=False)
    cam.open()
    values = [int(cam.read().image[0, 0]) for _ in range(5)]
    assert values == [10, 20, 10, 20, 10]


def test_realtime_replay_is_paced_at_the_configured_fps(tmp_path):
    folder = folder_of_frames(tmp_path, ["0.png", "1.png", "2.png"])
    cam = ImageFolderCamera(CameraConfig(backend="images", path=folder, fps=25.0), 0, realtime=True)
    cam.open()
    start = time.monotonic()
    drain(cam)
    assert time.monotonic() - start >= 2 / 25.0 * 0.95  # three frames span two periods


def test_video_file_is_replayed_to_the_end(tmp_path):
    needs_video()
    cam = ImageFolderCamera(CameraConfig(backend="images", path=VIDEO), 0, realtime=False)
    cam.open()
    frames = drain(cam)
    assert len(frames) == 145
    assert frames[0].image.shape == (480, 640)
    cap = cv2.VideoCapture(str(VIDEO))
    ok, bgr = cap.read()
    np.testing.assert_array_equal(frames[0].image, cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY))


def test_missing_or_empty_sources_are_camera_errors(tmp_path):
    with pytest.raises(CameraError, match="no such folder or file"):
        ImageFolderCamera(CameraConfig(backend="images", path=tmp_path / "nope"), 0).open()
    with pytest.raises(CameraError, match="no images"):
        ImageFolderCamera(CameraConfig(backend="images", path=tmp_path), 0).open()
    (tmp_path / "x.txt").write_text("text")
    with pytest.raises(CameraError, match="not a video"):
        ImageFolderCamera(CameraConfig(backend="images", path=tmp_path / "x.txt"), 0).open()


def test_an_unreadable_image_is_skipped_and_a_folder_of_nothing_else_ends_naming_it(tmp_path):
    (tmp_path / "broken.png").write_bytes(b"not a png")
    cam = ImageFolderCamera(CameraConfig(backend="images", path=tmp_path), 0, realtime=False)
    cam.open()
    with pytest.raises(EndOfStream, match="broken.png"):
        cam.read()


def test_videocapture_says_plainly_when_manual_exposure_does_not_stick(caplog):
    needs_video()
    cam = VideoCaptureCamera(CameraConfig(backend="opencv", device=str(VIDEO), mode=(640, 480)), 5000)
    with caplog.at_level(logging.WARNING, logger="movitd.camera.video"):
        cam.open()
    assert "does not accept manual exposure" in caplog.text
    frame = cam.read()
    assert frame.exposure_us == 0  # nothing read back: the record says unknown, not the request
    cap = cv2.VideoCapture(str(VIDEO))
    np.testing.assert_array_equal(frame.image, cv2.cvtColor(cap.read()[1], cv2.COLOR_BGR2GRAY))
    buffer = frame.image
    frame.release()
    frame.release()
    second = cam.read()
    assert second.image is buffer  # the released buffer is reused: no allocation per frame
    third = cam.read()
    assert third.image is not buffer  # never handed out twice
    cam.close()
    with pytest.raises(CameraError, match="not open"):
        cam.read()


def test_videocapture_end_of_a_file_is_a_camera_error():
    needs_video()
    cam = VideoCaptureCamera(CameraConfig(backend="opencv", device=str(VIDEO)), 5000)
    cam.open()
    with pytest.raises(CameraError, match="stopped delivering"):
        for _ in range(200):
            cam.read().release()


def test_videocapture_missing_device_is_a_camera_error(tmp_path):
    with pytest.raises(CameraError, match="cannot open"):
        VideoCaptureCamera(CameraConfig(backend="opencv", device=str(tmp_path / "none.avi")), 5000).open()
