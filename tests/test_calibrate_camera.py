"""calibrate-camera on OpenCV's own ChArUco tutorial photos, against OpenCV's calibration of them."""

from __future__ import annotations

from pathlib import Path

import cv2
import pytest

from movitd import calibration, cli
from movitd.calibrate_camera import BoardSpecError, TooFewViews, calibrate, parse_board

DATA = Path(__file__).resolve().parents[2] / "shared" / "testdata" / "opencv-charuco"
BOARD = "charuco:5x7:40:20:DICT_6X6_250"


@pytest.fixture
def photos() -> list[Path]:
    if not DATA.is_dir():
        pytest.skip(f"../shared/testdata absent: {DATA} not found")
    return sorted(DATA.glob("img_0*.jpg"))


def test_calibrates_the_tutorial_photos_like_opencv_did(photos, tmp_path, capsys):
    out = tmp_path / "camera.yml"
    assert cli.main(["calibrate-camera", *map(str, photos), "--board", BOARD, "--output", str(out)]) == 0
    ours = calibration.load(out)
    theirs = calibration.load(DATA / "tutorial_camera_charuco.yml")
    assert ours.size == theirs.size == (640, 480)
    assert ours.rms_px == pytest.approx(theirs.rms_px, abs=0.02)  # 0.188 vs 0.182
    k, ref = ours.camera_matrix, theirs.camera_matrix
    assert k[0, 0] == pytest.approx(ref[0, 0], rel=0.02)  # fx 457.3 vs 452.5
    assert k[1, 1] == pytest.approx(ref[1, 1], rel=0.02)  # fy 461.3 vs 456.8
    assert k[0, 2] == pytest.approx(ref[0, 2], abs=3)  # cx 317.2 vs 317.7
    assert k[1, 2] == pytest.approx(ref[1, 2], abs=4)  # cy 275.6 vs 277.8
    printed = capsys.readouterr()
    assert "4 views" in printed.out and "RMS 0.18" in printed.out
    assert "warning: only 4 views; hw/README.md asks for 10-20" in printed.err


def test_view_without_the_board_is_rejected_by_name(photos, tmp_path):
    blank = tmp_path / "blank.jpg"
    cv2.imwrite(str(blank), cv2.imread(str(photos[0])) * 0 + 128)
    cal, views = calibrate([*photos, blank], parse_board(BOARD))
    assert [v.used for v in views] == [True] * 4 + [False]
    assert views[-1].path == blank and "only 0 board corners" in views[-1].reason
    assert cal.rms_px < 0.25


def test_too_few_views_fails_and_lists_each(photos, tmp_path, capsys):
    out = tmp_path / "camera.yml"
    code = cli.main(["calibrate-camera", str(photos[0]), str(photos[1]), "--board", BOARD, "-o", str(out)])
    assert code == 1 and not out.exists()
    assert "need at least 3 usable views" in capsys.readouterr().err


def test_wrong_board_finds_no_corners_and_says_which_dictionary_the_photos_show(photos):
    with pytest.raises(TooFewViews) as e:
        calibrate(photos, parse_board("charuco:5x7:40:20:DICT_4X4_50"))
    assert all(not v.used for v in e.value.views)
    assert all("no DICT_4X4_50 marker, but" in v.reason and "DICT_6X6_250 markers: is the board DICT_6X6_250?" in v.reason
               for v in e.value.views), [v.reason for v in e.value.views]


def test_a_truncated_jpeg_is_named_as_such(photos, tmp_path):
    cut = tmp_path / "cut.jpg"
    data = photos[0].read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])
    _, views = calibrate([*photos, cut], parse_board(BOARD))
    assert views[-1].path == cut and not views[-1].used and views[-1].reason.startswith("truncated JPEG")


@pytest.mark.parametrize("text", ["charuco:5x7:40:20", "aruco:5x7:40:20:DICT_6X6_250", "charuco:5by7:40:20:DICT_6X6_250",
                                  "charuco:5x7:20:40:DICT_6X6_250", "charuco:5x7:40:20:DICT_NOPE"])
def test_bad_board_specs_are_refused(text):
    with pytest.raises(BoardSpecError):
        parse_board(text)


def test_legacy_layout_is_selectable():
    assert parse_board("charuco:5x6:40:20:DICT_6X6_250:legacy").board().getLegacyPattern()
    assert not parse_board(BOARD).board().getLegacyPattern()


def test_printed_board_has_true_square_size_and_is_detected(tmp_path):
    out = tmp_path / "board.png"
    assert cli.main(["markers", "--board", BOARD, "--dpi", "127", "--output", str(out)]) == 0
    image = cv2.imread(str(out), cv2.IMREAD_GRAYSCALE)
    square_px, margin_px = 200, 50  # 40 mm and 10 mm at 127 dpi = 5 px/mm
    assert image.shape == (7 * square_px + 2 * margin_px, 5 * square_px + 2 * margin_px)
    spec = parse_board(BOARD)
    corners, ids, _, _ = cv2.aruco.CharucoDetector(spec.board()).detectBoard(image)
    assert len(ids) == 24  # every inner corner of the 5x7 board
    # corner 0 sits one square in from the top-left of the board
    assert corners[ids.ravel() == 0].reshape(2).tolist() == pytest.approx([margin_px + square_px] * 2, abs=1.5)
