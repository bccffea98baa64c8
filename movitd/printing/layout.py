"""What goes on the printed sheets, in mm: marker faces, bracelet nets, the reference, the ChArUco
board, and the frame every sheet carries (title, "print at 100 %", a 100 mm scale bar).

A bracelet net is its n faces side by side, each w = D tan(pi/n) square with the 8q marker
centred (1q white border when the black square is the default 0.75 w), a glue tab past the last
face, fold marks outside the faces at every face boundary, the limb name and ids printed small
above and below. Nothing is printed on a face but the marker: the white border must stay clean.
A net wider than the sheet is split between faces into parts that each carry a glue tab.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..calibrate_camera import BoardSpec
from ..vision.geometry import face_width
from .vector import PAPERS_MM, Line, Polygon, Rect, Sheet, Text

MARGIN_MM = 10.0  # most printers cannot print the outer 4-6 mm
HEADER_MM = 12.0  # title and "print at 100 %"
FOOTER_MM = 14.0  # scale bar
GAP_MM = 8.0  # between items on a sheet
TAB_MM = 7.0  # glue tab width
LABEL_MM = 2.2  # small text
FOLD_TICK_MM = 3.0
FOLD_GREY = 0.45
CUT_GREY = 0.6


class LayoutError(ValueError):
    """Something that cannot be printed at true size on the chosen paper; the message says what to change."""


def code_cells(dictionary: str, marker_id: int) -> np.ndarray:
    """The marker's cells including its black border, True = white, (cells, cells)."""
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    cells = d.markerSize + 2
    return cv2.aruco.generateImageMarker(d, marker_id, cells, borderBits=1) > 127


def marker_shapes(dictionary: str, marker_id: int, x: float, y: float, black_mm: float, white_mm: float,
                  cls: str = "") -> list[Rect]:
    """A face at (x, y) (top-left of its white border): the white square, the black square, the white
    code cells (merged along rows). `white_mm` is the white border's width on each side."""
    bits = code_cells(dictionary, marker_id)
    n = bits.shape[0]
    cell = black_mm / n
    bx, by = x + white_mm, y + white_mm
    shapes = [Rect(x, y, black_mm + 2 * white_mm, black_mm + 2 * white_mm, fill=1.0, cls=f"face {cls}".strip()),
              Rect(bx, by, black_mm, black_mm, fill=0.0, cls=f"black {cls}".strip())]
    for r in range(n):
        c = 0
        while c < n:
            if bits[r, c]:
                start = c
                while c < n and bits[r, c]:
                    c += 1
                shapes.append(Rect(bx + start * cell, by + r * cell, (c - start) * cell, cell, fill=1.0, cls="cell"))
            else:
                c += 1
    return shapes


@dataclass
class Item:
    """A block to place on a sheet: its size, and its shapes relative to its own top-left."""

    name: str
    w: float
    h: float
    shapes: list = field(default_factory=list)
    note: str = ""  # said on stdout (e.g. how a split net goes together)

    def at(self, x: float, y: float) -> list:
        out = []
        for s in self.shapes:
            if isinstance(s, Rect):
                out.append(Rect(s.x + x, s.y + y, s.w, s.h, s.fill, s.stroke, s.width, s.cls))
            elif isinstance(s, Line):
                out.append(Line(s.x1 + x, s.y1 + y, s.x2 + x, s.y2 + y, s.stroke, s.width, s.dash, s.cls))
            elif isinstance(s, Polygon):
                out.append(Polygon(tuple((px + x, py + y) for px, py in s.points), s.fill, s.stroke, s.width, s.dash, s.cls))
            else:
                out.append(Text(s.x + x, s.y + y, s.text, s.size, s.anchor, s.grey, s.cls))
        return out


def _fold_ticks(x: float, top: float, bottom: float) -> list[Line]:
    """Fold marks just outside the net, above and below: the faces stay unmarked."""
    return [Line(x, top - FOLD_TICK_MM - 0.5, x, top - 0.5, FOLD_GREY, 0.15, (), "fold"),
            Line(x, bottom + 0.5, x, bottom + 0.5 + FOLD_TICK_MM, FOLD_GREY, 0.15, (), "fold")]


def _glue_tab(x: float, top: float, h: float) -> list:
    inset = min(2.0, h / 4)
    pts = ((x, top), (x + TAB_MM, top + inset), (x + TAB_MM, top + h - inset), (x, top + h))
    return [Polygon(pts, 0.92, CUT_GREY, 0.15, (), "tab"),
            Text(x + TAB_MM / 2, top + h / 2 + 0.8, "glue", 1.8, "middle", 0.35)]


def bracelet_items(name: str, dictionary: str, ids: tuple[int, ...], diameter_mm: float, face_mm: float | None,
                   max_width_mm: float) -> list[Item]:
    """One net (or its parts when wider than `max_width_mm`) for a bracelet."""
    n = len(ids)
    w = face_width(diameter_mm, n)
    black = face_mm if face_mm is not None else 0.75 * w
    if black > w:
        raise LayoutError(f"{name}: black square {black:.2f} mm is wider than its {w:.2f} mm face "
                          f"(D = {diameter_mm:g} mm): lower face_size_mm")
    per_part = int((max_width_mm - TAB_MM) // w)
    if per_part < 1:
        raise LayoutError(f"{name}: one {w:.1f} mm face and its glue tab do not fit a {max_width_mm:.0f} mm wide sheet")
    size = math.ceil(n / math.ceil(n / per_part))  # as few parts as fit, as even as can be
    parts = [ids[i:i + size] for i in range(0, n, size)]
    head = (f"{name}: ids {' '.join(map(str, ids))} in order round the limb, D {diameter_mm:g} mm, "
            f"faces {w:.2f} mm, black {black:.2f} mm, q {black / 6:.2f} mm")
    top = LABEL_MM * 2 + FOLD_TICK_MM + 1.5  # room for the labels and the fold ticks above
    items = []
    for p, part in enumerate(parts, start=1):
        shapes: list = []
        k0 = sum(len(q) for q in parts[:p - 1])
        label = head if len(parts) == 1 else f"{head} - part {p} of {len(parts)}"
        shapes.append(Text(0, LABEL_MM, label, LABEL_MM, cls="label"))
        shapes.append(Text(0, 2 * LABEL_MM + 0.6, "marker tops toward the hand / foot; close the band with the tab "
                                                  "under the first face", LABEL_MM * 0.8, grey=0.3, cls="label"))
        for j, marker_id in enumerate(part):
            x = j * w
            shapes += marker_shapes(dictionary, marker_id, x, top, black, (w - black) / 2, f"{name} id{marker_id}")
            shapes.append(Text(x + w / 2, top + w + FOLD_TICK_MM + 1.0 + LABEL_MM, f"id {marker_id}", LABEL_MM * 0.9,
                               "middle", 0.25, "label"))
            if j:
                shapes += _fold_ticks(x, top, top + w)
        end = len(part) * w
        shapes += _fold_ticks(end, top, top + w)
        shapes.append(Rect(0, top, end, w, None, CUT_GREY, 0.1, "cut"))  # the outline to cut along
        shapes += _glue_tab(end, top, w)
        note = ""
        if len(parts) > 1:
            nxt = f"glue this tab under part {p + 1}'s first face (id {parts[p][0]})" if p < len(parts) else \
                f"glue this tab under part 1's first face (id {parts[0][0]})"
            faces = f"face {k0 + 1}" if len(part) == 1 else f"faces {k0 + 1}-{k0 + len(part)}"
            note = f"{name} is split into {len(parts)} parts to fit the sheet: part {p} has {faces}; {nxt}"
            shapes.append(Text(0, top + w + FOLD_TICK_MM + 2 * LABEL_MM + 2.0, note, LABEL_MM * 0.8, grey=0.3, cls="label"))
        height = top + w + FOLD_TICK_MM + 2 * LABEL_MM + (4.0 if len(parts) > 1 else 1.5)
        items.append(Item(f"{name}" + (f" part {p}" if len(parts) > 1 else ""), end + TAB_MM, height, shapes, note))
    return items


def flat_marker_item(name: str, dictionary: str, marker_id: int, black_mm: float, caption: str = "") -> Item:
    """A single face: black square inside its 1q white border, a cut outline, the name and id above."""
    q = black_mm / 6.0
    top = LABEL_MM + 1.5
    shapes: list = [Text(0, LABEL_MM, f"{name}: id {marker_id}, black {black_mm:g} mm, q {q:.2f} mm" + caption,
                         LABEL_MM, cls="label")]
    shapes += marker_shapes(dictionary, marker_id, 0, top, black_mm, q, f"{name} id{marker_id}")
    shapes.append(Rect(0, top, black_mm + 2 * q, black_mm + 2 * q, None, CUT_GREY, 0.1, "cut"))
    return Item(name, max(black_mm + 2 * q, 60.0), top + black_mm + 2 * q + 1.0, shapes)


def reference_net_item(dictionary: str, net, name: str = "reference") -> Item:
    """A reference body's flat net (vision.geometry.reference_net): its faces and fold lines."""
    sizes = [f.size_mm for f in net.faces]
    q = min(sizes) / 6.0
    xs = [f.centre_mm[0] for f in net.faces]
    ys = [f.centre_mm[1] for f in net.faces]
    half = [s / 2 + s / 6 for s in sizes]
    x0 = min(x - h for x, h in zip(xs, half))
    x1 = max(x + h for x, h in zip(xs, half))
    y1 = max(y + h for y, h in zip(ys, half))  # sheet y is up: the top is the largest y
    y0 = min(y - h for y, h in zip(ys, half))
    top = 2 * LABEL_MM + FOLD_TICK_MM + 1.5
    ids = " ".join(str(f.id) for f in net.faces)
    fold = f", fold to {net.fold_deg:g} deg inside" if net.fold_deg is not None else ""
    shapes: list = [Text(0, LABEL_MM, f"{name}: ids {ids}, black {min(sizes):g} mm{fold}; top edge toward the head",
                         LABEL_MM, cls="label")]
    for f, h in zip(net.faces, half):
        if f.rotation_deg % 360:
            raise LayoutError(f"{name}: face {f.id} is turned {f.rotation_deg:g} deg on its net; only upright faces print")
        fx, fy = f.centre_mm[0] - h - x0, y1 - (f.centre_mm[1] + h) + top
        shapes += marker_shapes(dictionary, f.id, fx, fy, f.size_mm, f.size_mm / 6.0, f"{name} id{f.id}")
    for xf in net.folds_x_mm:
        shapes += _fold_ticks(xf - x0, top, top + (y1 - y0))
    shapes.append(Rect(0, top, x1 - x0, y1 - y0, None, CUT_GREY, 0.1, "cut"))
    return Item(name, max(x1 - x0, 60.0), top + (y1 - y0) + FOLD_TICK_MM + 2.0, shapes,
                f"{name}: {len(net.faces)} faces, q {q:.2f} mm{fold}")


def board_item(spec: BoardSpec) -> Item:
    """The ChArUco board at true size: black squares, and in the white ones the ArUco markers the
    board's own object points place (OpenCV's layout, so `calibrate-camera` reads it)."""
    board = spec.board()
    cols, rows = board.getChessboardSize()
    sq = board.getSquareLength()
    shapes: list = [Text(0, LABEL_MM, f"ChArUco {spec}: squares {spec.square_mm:g} mm, markers {spec.marker_mm:g} mm "
                                      f"- for movitd calibrate-camera --board {spec}", LABEL_MM, cls="label")]
    top = LABEL_MM + 2.0
    held = set()
    obj = board.getObjPoints()
    for corners in obj:
        c = np.asarray(corners).reshape(4, 3)[:, :2].mean(axis=0)
        held.add((int(c[0] // sq), int(c[1] // sq)))
    shapes.append(Rect(0, top, cols * sq, rows * sq, fill=1.0, cls="board"))
    for r in range(rows):
        for c in range(cols):
            if (c, r) not in held:
                shapes.append(Rect(c * sq, top + r * sq, sq, sq, fill=0.0, cls="square"))
    for marker_id, corners in zip(np.asarray(board.getIds()).ravel(), obj):
        tl = np.asarray(corners).reshape(4, 3)[0]
        shapes += [s for s in marker_shapes(spec.dictionary, int(marker_id), float(tl[0]), float(tl[1]) + top,
                                            spec.marker_mm, 0.0) if s.cls != "face"]
    return Item("board", cols * sq, top + rows * sq, shapes)


def frame_sheet(name: str, title: str, paper: str) -> Sheet:
    """An empty sheet with its title, the "print at 100 %" line and the 100 mm scale bar."""
    w, h = PAPERS_MM[paper]
    sheet = Sheet(name, (w, h))
    sheet.add(Text(MARGIN_MM, MARGIN_MM + 4.0, title, 4.0, cls="title"),
              Text(MARGIN_MM, MARGIN_MM + 9.0, f"print at 100 % (actual size, no 'fit to page'); {paper.upper()} "
                                              f"{w:g} x {h:g} mm; check the scale bar with a ruler", 2.8, cls="note"))
    y = h - MARGIN_MM - 6.0
    x0 = MARGIN_MM
    sheet.add(Rect(x0, y, 100.0, 2.0, fill=0.0, cls="scalebar"))
    for k in range(0, 101, 10):
        sheet.add(Line(x0 + k, y - (2.0 if k % 50 == 0 else 1.0), x0 + k, y + 2.0, 0.0, 0.15, (), "scaletick"))
    sheet.add(Text(x0 + 102.0, y + 2.0, "100 mm", 3.0, cls="scalelabel"))
    return sheet


def content_box(paper: str) -> tuple[float, float, float, float]:
    """(x, y, width, height) of the area items may use on a sheet."""
    w, h = PAPERS_MM[paper]
    return MARGIN_MM, MARGIN_MM + HEADER_MM, w - 2 * MARGIN_MM, h - 2 * MARGIN_MM - HEADER_MM - FOOTER_MM


def pack(items: list[Item], name: str, title: str, paper: str) -> list[Sheet]:
    """Items in rows, top to bottom, as many sheets as they need."""
    bx, by, bw, bh = content_box(paper)
    for it in items:
        if it.w > bw + 1e-6 or it.h > bh + 1e-6:
            raise LayoutError(f"{it.name} is {it.w:.0f} x {it.h:.0f} mm; a {paper.upper()} sheet has "
                              f"{bw:.0f} x {bh:.0f} mm to print on")
    sheets: list[Sheet] = []
    sheet = None
    x = y = row_h = 0.0
    for it in items:
        if sheet is not None and x > 0 and x + it.w > bw:
            x, y, row_h = 0.0, y + row_h + GAP_MM, 0.0
        if sheet is None or y + it.h > bh:
            sheet = frame_sheet(f"{name}-{len(sheets) + 1}", title, paper)
            sheets.append(sheet)
            x = y = row_h = 0.0
        sheet.add(*it.at(bx + x, by + y))
        x += it.w + GAP_MM
        row_h = max(row_h, it.h)
    if len(sheets) > 1:
        for i, s in enumerate(sheets, start=1):
            s.add(Text(PAPERS_MM[paper][0] - MARGIN_MM, MARGIN_MM + 4.0, f"sheet {i} of {len(sheets)}", 3.0, "end"))
    return sheets


def largest_board_square_mm(cols: int, rows: int, paper: str) -> float:
    _, _, bw, bh = content_box(paper)
    return math.floor(min(bw / cols, (bh - LABEL_MM - 2.0) / rows))
