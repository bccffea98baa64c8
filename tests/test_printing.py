"""The printed kit at true size: SVG and PDF sheets measured back, and read by OpenCV when rasterised."""

import re
import xml.etree.ElementTree as ET
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from movitd import cli
from movitd.calibrate_camera import parse_board
from movitd.printing import bracelet_strip

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "config" / "demo.yaml"
SVG_NS = "{http://www.w3.org/2000/svg}"
PT = 72 / 25.4


def rects(svg: Path, cls: str) -> list[dict]:
    """Every <rect> whose class list contains `cls`, with its numbers as floats (mm)."""
    root = ET.parse(svg).getroot()
    out = []
    for r in root.iter(f"{SVG_NS}rect"):
        if cls in r.get("class", "").split():
            out.append({k: (float(v) if k in ("x", "y", "width", "height") else v) for k, v in r.attrib.items()})
    return out


def rasterise(svg: Path, px_per_mm: float) -> np.ndarray:
    """Our sheets are rectangles on white: paint them in document order, grey levels as written."""
    root = ET.parse(svg).getroot()
    w, h = (float(v) for v in root.get("viewBox").split()[2:])
    img = np.full((round(h * px_per_mm), round(w * px_per_mm)), 255, np.uint8)
    for r in root.iter(f"{SVG_NS}rect"):
        fill = r.get("fill")
        if fill in (None, "none"):
            continue
        x0, y0 = round(float(r.get("x")) * px_per_mm), round(float(r.get("y")) * px_per_mm)
        x1 = round((float(r.get("x")) + float(r.get("width"))) * px_per_mm)
        y1 = round((float(r.get("y")) + float(r.get("height"))) * px_per_mm)
        img[y0:y1, x0:x1] = int(fill[1:3], 16)
    return img


def pdf_pages(path: Path) -> list[tuple[list[float], bytes]]:
    """(MediaBox, decoded content stream) of every page of one of our PDFs."""
    data = path.read_bytes()
    assert data.startswith(b"%PDF-1.4") and data.rstrip().endswith(b"%%EOF")
    objs = {int(m.group(1)): m.group(2) for m in re.finditer(rb"(\d+) 0 obj\n(.*?)\nendobj", data, re.S)}
    # the xref table points at every object
    start = int(re.search(rb"startxref\n(\d+)", data).group(1))
    assert data[start:start + 4] == b"xref"
    pages = []
    for body in objs.values():
        if b"/Type /Page " in body or body.startswith(b"<< /Type /Page /"):
            box = [float(v) for v in re.search(rb"/MediaBox \[([^\]]+)\]", body).group(1).split()]
            content = objs[int(re.search(rb"/Contents (\d+) 0 R", body).group(1))]
            raw = content.split(b"stream\n", 1)[1].rsplit(b"\nendstream", 1)[0]
            pages.append((box, zlib.decompress(raw) if b"FlateDecode" in content else raw))
    return pages


def pdf_rects_pt(content: bytes) -> list[tuple[float, float, float, float]]:
    """Rectangles of a content stream in page points, through its one `cm` (x, y, w, h; y up)."""
    text = content.decode("latin-1")
    a, b, c, d, e, f = (float(v) for v in re.search(r"^(\S+) (\S+) (\S+) (\S+) (\S+) (\S+) cm$", text, re.M).groups())
    out = []
    for m in re.finditer(r"(\S+) (\S+) (\S+) (\S+) re", text):
        x, y, w, h = (float(v) for v in m.groups())
        out.append((a * x + e, d * y + f, a * w, d * h))
    return out


@pytest.fixture(scope="module")
def kit(tmp_path_factory):
    out = tmp_path_factory.mktemp("kit")
    assert cli.main(["markers", "--config", str(DEMO), "--out", str(out)]) == 0
    return out


def test_config_writes_svg_and_pdf_sheets_for_nets_markers_and_board(kit):
    assert sorted(p.name for p in kit.iterdir()) == [
        "board.pdf", "board.svg", "bracelets.pdf", "bracelets.svg", "markers.pdf", "markers.svg"]


def test_svg_is_in_millimetres_on_an_a4_page(kit):
    root = ET.parse(kit / "bracelets.svg").getroot()
    assert (root.get("width"), root.get("height"), root.get("viewBox")) == ("210mm", "297mm", "0 0 210 297")


def test_bracelet_nets_have_true_face_width_black_square_and_one_q_white_border(kit):
    svg = kit / "bracelets.svg"
    blacks = {tuple(r["class"].split()[1:]): r for r in rects(svg, "black")}
    faces = rects(svg, "face")
    assert len(faces) == 20
    expected = {"left_wrist": (23.25, 17.44), "right_wrist": (23.25, 17.44),
                "left_ankle": (26.88, 20.16), "right_ankle": (26.88, 20.16)}
    for face in faces:
        limb = face["class"].split()[1]
        w, black = expected[limb]
        b = blacks[tuple(face["class"].split()[1:])]
        assert face["width"] == pytest.approx(w, abs=0.05) and face["height"] == pytest.approx(w, abs=0.05)
        assert b["width"] == pytest.approx(black, abs=0.05) and b["height"] == pytest.approx(black, abs=0.05)
        assert b["x"] - face["x"] == pytest.approx(black / 6, abs=0.05)  # the white border is 1q
        assert b["y"] - face["y"] == pytest.approx(black / 6, abs=0.05)


def test_every_sheet_has_a_100_mm_scale_bar_and_says_print_at_100_percent(kit):
    for svg in kit.glob("*.svg"):
        bars = rects(svg, "scalebar")
        assert len(bars) == 1 and bars[0]["width"] == pytest.approx(100.0, abs=0.05)
        assert "print at 100 %" in svg.read_text()


def test_pdf_page_is_a4_and_its_scale_bar_is_100_mm(kit):
    (box, content), = pdf_pages(kit / "bracelets.pdf")
    assert box[2:] == pytest.approx([210 * PT, 297 * PT], abs=0.01)
    assert b"(print at 100 % " in content
    bars = [r for r in pdf_rects_pt(content) if abs(abs(r[3]) - 2 * PT) < 0.01]
    assert len(bars) == 1 and bars[0][2] == pytest.approx(100 * PT, abs=0.05 * PT)


def test_letter_paper_gives_letter_pages(tmp_path):
    assert cli.main(["markers", "--config", str(DEMO), "--out", str(tmp_path), "--paper", "letter"]) == 0
    for pdf in tmp_path.glob("*.pdf"):
        for box, _ in pdf_pages(pdf):
            assert box[2:] == pytest.approx([612.0, 792.0], abs=0.01)
    root = ET.parse(tmp_path / "markers.svg").getroot()
    assert root.get("viewBox") == "0 0 215.9 279.4"


def test_rasterised_net_reads_back_in_order_at_true_size(kit):
    px = 10.0
    img = rasterise(kit / "bracelets.svg", px)
    d = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    corners, ids, _ = d.detectMarkers(img)
    found = {int(i): c.reshape(4, 2) for i, c in zip(ids.ravel(), corners)}
    assert sorted(found) == list(range(1, 21))
    row = sorted(range(1, 6), key=lambda i: found[i][:, 0].mean())
    assert row == [1, 2, 3, 4, 5]
    side = np.linalg.norm(found[1][0] - found[1][1]) / px
    assert side == pytest.approx(17.44, abs=0.15)


def test_rasterised_board_is_found_by_the_charuco_detector_with_true_squares(kit):
    px = 8.0
    img = rasterise(kit / "board.svg", px)
    spec = parse_board("charuco:5x7:30:15:DICT_6X6_250")
    corners, ids, _, _ = cv2.aruco.CharucoDetector(spec.board()).detectBoard(img)
    assert len(ids) == 24
    at = dict(zip(ids.ravel().tolist(), corners.reshape(-1, 2)))
    assert np.linalg.norm(at[3] - at[0]) / 3 / px == pytest.approx(30.0, abs=0.1)


def test_a_net_too_wide_for_the_sheet_is_split_and_says_so(tmp_path, capsys):
    cfg = tmp_path / "big.yaml"
    cfg.write_text("markers:\n  reference: {id: 0, size_mm: 60}\n"
                   "  bracelets:\n    thigh: {ids: [1, 2, 3, 4, 5], diameter_mm: 80}\n")
    assert cli.main(["markers", "--config", str(cfg), "--out", str(tmp_path / "out")]) == 0
    out = capsys.readouterr().out
    assert "thigh is split into 2 parts to fit the sheet: part 1 has faces 1-3" in out
    faces = rects(tmp_path / "out" / "bracelets.svg", "face")
    assert len(faces) == 5 and all(f["width"] == pytest.approx(58.12, abs=0.05) for f in faces)
    assert len(rects(tmp_path / "out" / "bracelets.svg", "scalebar")) == 1


def test_a_board_too_big_for_the_paper_is_refused_with_the_size_that_fits(tmp_path, capsys):
    assert cli.main(["markers", "--board", "charuco:5x7:40:20:DICT_6X6_250", "-o", str(tmp_path / "b.pdf")]) == 2
    err = capsys.readouterr().err
    assert "fits with squares up to 35 mm" in err and not (tmp_path / "b.pdf").exists()


def test_single_face_as_svg_from_the_file_suffix(tmp_path):
    out = tmp_path / "face.svg"
    assert cli.main(["markers", "--id", "7", "--size-mm", "30", "-o", str(out)]) == 0
    (black,) = rects(out, "black")
    assert black["width"] == pytest.approx(30.0, abs=0.05)


def test_unknown_format_is_refused(tmp_path):
    with pytest.raises(SystemExit) as e:
        cli.main(["markers", "--config", str(DEMO), "--out", str(tmp_path), "--format", "bmp"])
    assert e.value.code == 2


# --- PNG stays available ----------------------------------------------------------------------

def test_printed_bracelet_strip_carries_its_faces_in_order():
    strip, w_mm, black_mm = bracelet_strip("DICT_4X4_50", (1, 2, 3, 4, 5), 32.0, None, 600)
    assert w_mm == pytest.approx(23.25, abs=0.01) and black_mm == pytest.approx(0.75 * w_mm, rel=0.02)
    paper = cv2.copyMakeBorder(strip, 50, 50, 50, 50, cv2.BORDER_CONSTANT, value=255)
    corners, ids, _ = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)).detectMarkers(paper)
    order = [int(i) for _, i in sorted(zip([c[0, :, 0].mean() for c in corners], ids.ravel()))]
    assert order == [1, 2, 3, 4, 5]
    side_px = np.linalg.norm(corners[0][0, 0] - corners[0][0, 1])
    assert side_px / 600 * 25.4 == pytest.approx(black_mm, rel=0.02)


def test_printing_a_config_as_png_says_which_sizes_to_put_back_when_pixels_round_them(tmp_path, capsys):
    assert cli.main(["markers", "--config", str(DEMO), "--format", "png", "--dpi", "600", "-o", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    # 600 dpi cannot draw a 17.44 mm square in whole grid cells: the tool says what it drew instead
    assert "the tracker assumes 17.44 mm: set markers.bracelets.left_wrist.face_size_mm: 17.53" in out
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "bracelet-left_ankle.png", "bracelet-left_wrist.png", "bracelet-right_ankle.png",
        "bracelet-right_wrist.png", "reference-id0.png"]


def test_a_tent_reference_prints_as_its_net_faces_2q_apart_with_the_fold_between(tmp_path, capsys):
    cfg = tmp_path / "tent.yaml"
    cfg.write_text("markers:\n  reference: {ids: [0, 21], size_mm: 40, layout: tent, fold_deg: 110}\n")
    assert cli.main(["markers", "--config", str(cfg), "--out", str(tmp_path / "out")]) == 0
    assert "fold to 110 deg inside" in capsys.readouterr().out
    svg = tmp_path / "out" / "markers.svg"
    left, right = sorted(rects(svg, "black"), key=lambda r: r["x"])
    assert left["width"] == pytest.approx(40.0, abs=0.05) and right["width"] == pytest.approx(40.0, abs=0.05)
    gap = right["x"] - (left["x"] + left["width"])
    assert gap == pytest.approx(2 * 40 / 6, abs=0.05)  # each face's white border meets at the ridge
    folds = [ln for ln in ET.parse(svg).getroot().iter(f"{SVG_NS}line") if ln.get("class") == "fold"]
    assert len(folds) == 2  # above and below the net, at the ridge
    assert all(float(ln.get("x1")) == pytest.approx(left["x"] + left["width"] + gap / 2, abs=0.05) for ln in folds)


def test_a_band_with_thickness_prints_the_faces_the_tracker_models(tmp_path):
    """Faces on a band t thick lie on the polygon round D + 2t: the net must be as wide as the model."""
    from movitd import config
    from movitd.vision.geometry import marker_set
    cfg = tmp_path / "band.yaml"
    cfg.write_text("markers:\n  reference: {id: 0, size_mm: 60}\n"
                   "  bracelets:\n    left_wrist: {ids: [1, 2, 3, 4, 5], diameter_mm: 32, thickness_mm: 2}\n")
    out = tmp_path / "kit"
    assert cli.main(["markers", "--config", str(cfg), "--out", str(out)]) == 0
    model = marker_set(config.load(cfg).markers).bracelets[0]
    w = (32 + 2 * 2) * np.tan(np.pi / 5)  # 26.16 mm, not the bare limb's 23.25
    black = model.faces[0].size
    assert black == pytest.approx(0.75 * w)
    faces, blacks = rects(out / "bracelets.svg", "face"), rects(out / "bracelets.svg", "black")
    assert len(faces) == 5
    assert all(f["width"] == pytest.approx(w, abs=0.05) for f in faces)
    assert all(b["width"] == pytest.approx(black, abs=0.05) for b in blacks)
