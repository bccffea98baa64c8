"""A finite source never repeats: a frame that cannot be read is skipped and said, its number left out;
a reopen goes on where the source was; a frame is never sent twice under new numbers."""

import cv2
import numpy as np
import pytest

from service_helpers import DaemonProcess, UdpCollector, wait_for

from movitd.camera.base import EndOfStream
from movitd.camera.images import ImageFolderCamera, UnreadableFrame, read_gray
from movitd.config import CameraConfig


def folder_of_frames(folder, n=10, bad=None, size=(640, 480)):
    """n distinct grey frames (frame i has brightness 10 + 20 i); `bad`: {index: bytes} written instead."""
    folder.mkdir()
    for i in range(n):
        path = folder / f"f{i:03d}.png"
        if bad and i in bad:
            path.write_bytes(bad[i])
        else:
            cv2.imwrite(str(path), np.full((size[1], size[0]), 10 + 20 * i, np.uint8))
    return folder


def test_a_daemon_on_a_folder_with_a_corrupt_frame_sends_each_frame_once_and_says_which_was_skipped(tmp_path):
    frames = folder_of_frames(tmp_path / "frames", bad={5: b"\x89PNG\r\n\x1a\nnot really"})
    rx = UdpCollector()
    cfg = tmp_path / "m.yaml"
    cfg.write_text(f"camera: {{backend: images, path: {frames}, loop: false, mode: [640, 480], fps: 20}}\n"
                   "markers:\n  reference: {id: 0, size_mm: 60}\n"
                   f"outputs:\n  - {{type: udp, host: 127.0.0.1, port: {rx.port}}}\n"
                   "health: {enabled: false}\n")
    d = DaemonProcess("run", "--config", cfg, "--lock-dir", tmp_path / "run")
    try:
        assert d.p.wait(60) == 0, d.stderr()
        assert wait_for(lambda: any(m["class"] == "STATUS" and m["state"] == "stopped" for m in rx.messages), 5)
    finally:
        d.stop()
        rx.close()
    seqs = [m["seq"] for m in rx.frames()]
    times = [m["t_capture_ns"] for m in rx.frames()]
    assert seqs == [0, 1, 2, 3, 4, 6, 7, 8, 9], seqs  # 5 left out, nothing replayed
    assert times == sorted(set(times))
    assert "frame 5 skipped" in d.stderr() and "f005.png" in d.stderr()
    assert "reopening" not in d.stderr()
    assert any(m["class"] == "STATUS" and m["state"] == "source-ended" for m in rx.messages)


def test_a_reopen_goes_on_where_the_folder_was(tmp_path):
    cam = ImageFolderCamera(CameraConfig(backend="images", path=folder_of_frames(tmp_path / "f", 6)), realtime=False)
    cam.open()
    first = [cam.read() for _ in range(3)]
    cam.close()  # as the capture thread does after a failure
    cam.open()
    rest = []
    with pytest.raises(EndOfStream):
        while True:
            rest.append(cam.read())
    assert [f.seq for f in first + rest] == [0, 1, 2, 3, 4, 5]
    assert [int(f.image[0, 0]) for f in first + rest] == [10, 30, 50, 70, 90, 110]
    assert len({f.t_capture_ns for f in first + rest}) == 6


def test_a_looping_folder_of_nothing_readable_ends_instead_of_spinning(tmp_path):
    frames = folder_of_frames(tmp_path / "f", 3, bad={0: b"x", 1: b"y", 2: b"z"})
    cam = ImageFolderCamera(CameraConfig(backend="images", path=frames, loop=True), realtime=False)
    cam.open()
    with pytest.raises(EndOfStream, match="no frame can be read"):
        cam.read()
    assert len(cam.skipped) == 3


def test_a_truncated_jpeg_is_called_truncated(tmp_path):
    path = tmp_path / "x.jpg"
    ok, jpg = cv2.imencode(".jpg", np.random.default_rng(0).integers(0, 255, (120, 160), np.uint8))
    path.write_bytes(jpg.tobytes()[: len(jpg) // 2])
    with pytest.raises(UnreadableFrame, match="truncated JPEG"):
        read_gray(path)
    path.write_bytes(jpg.tobytes())
    assert read_gray(path).shape == (120, 160)
