"""Vector sheets in millimetres, written as SVG and as PDF without a drawing library.

A sheet is a page size and a list of shapes (rectangles, polygons, lines, text), coordinates in
mm from the top-left corner, y down, grey levels 0 (black) .. 1 (white). SVG keeps mm as its user
unit (width="210mm" with a viewBox of 210 units), so a viewer or printer at 100 % reproduces
every length; the PDF's content stream is scaled once by 72/25.4 with the same y-down origin, so
the numbers in both files are the same mm. Text uses the PDF base-14 Helvetica (no embedding).
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import escape

PT_PER_MM = 72.0 / 25.4
PAPERS_MM: dict[str, tuple[float, float]] = {"a4": (210.0, 297.0), "letter": (215.9, 279.4)}


@dataclass(frozen=True)
class Rect:
    x: float
    y: float
    w: float
    h: float
    fill: float | None = 0.0  # grey, None = not filled
    stroke: float | None = None
    width: float = 0.1  # stroke width, mm
    cls: str = ""  # SVG class, for tests and for whoever edits the file


@dataclass(frozen=True)
class Polygon:
    points: tuple[tuple[float, float], ...]
    fill: float | None = None
    stroke: float | None = 0.5
    width: float = 0.15
    dash: tuple[float, ...] = ()
    cls: str = ""


@dataclass(frozen=True)
class Line:
    x1: float
    y1: float
    x2: float
    y2: float
    stroke: float = 0.0
    width: float = 0.2
    dash: tuple[float, ...] = ()  # on/off lengths, mm
    cls: str = ""


@dataclass(frozen=True)
class Text:
    x: float
    y: float  # baseline
    text: str
    size: float = 2.5  # mm (cap height about 0.7 of it)
    anchor: str = "start"  # "start" | "middle" | "end"
    grey: float = 0.0
    cls: str = ""


Shape = Rect | Polygon | Line | Text


@dataclass
class Sheet:
    name: str
    size_mm: tuple[float, float]
    shapes: list[Shape] = field(default_factory=list)

    def add(self, *shapes: Shape) -> None:
        self.shapes.extend(shapes)


def _n(v: float) -> str:
    s = f"{v:.4f}".rstrip("0").rstrip(".")
    return s if s not in ("-0", "") else "0"


def _grey_svg(g: float | None) -> str:
    if g is None:
        return "none"
    v = round(255 * min(max(g, 0.0), 1.0))
    return f"#{v:02x}{v:02x}{v:02x}"


def to_svg(sheet: Sheet) -> str:
    w, h = sheet.size_mm
    out = ['<?xml version="1.0" encoding="UTF-8"?>',
           f'<svg xmlns="http://www.w3.org/2000/svg" width="{_n(w)}mm" height="{_n(h)}mm" '
           f'viewBox="0 0 {_n(w)} {_n(h)}">',
           f"<title>{escape(sheet.name)}</title>",
           f'<rect x="0" y="0" width="{_n(w)}" height="{_n(h)}" fill="#ffffff"/>']
    for s in sheet.shapes:
        cls = f' class="{s.cls}"' if s.cls else ""
        if isinstance(s, Rect):
            stroke = f' stroke="{_grey_svg(s.stroke)}" stroke-width="{_n(s.width)}"' if s.stroke is not None else ""
            out.append(f'<rect{cls} x="{_n(s.x)}" y="{_n(s.y)}" width="{_n(s.w)}" height="{_n(s.h)}" '
                       f'fill="{_grey_svg(s.fill)}"{stroke}/>')
        elif isinstance(s, Polygon):
            pts = " ".join(f"{_n(x)},{_n(y)}" for x, y in s.points)
            dash = f' stroke-dasharray="{" ".join(_n(d) for d in s.dash)}"' if s.dash else ""
            out.append(f'<polygon{cls} points="{pts}" fill="{_grey_svg(s.fill)}" stroke="{_grey_svg(s.stroke)}" '
                       f'stroke-width="{_n(s.width)}"{dash}/>')
        elif isinstance(s, Line):
            dash = f' stroke-dasharray="{" ".join(_n(d) for d in s.dash)}"' if s.dash else ""
            out.append(f'<line{cls} x1="{_n(s.x1)}" y1="{_n(s.y1)}" x2="{_n(s.x2)}" y2="{_n(s.y2)}" '
                       f'stroke="{_grey_svg(s.stroke)}" stroke-width="{_n(s.width)}"{dash}/>')
        else:
            out.append(f'<text{cls} x="{_n(s.x)}" y="{_n(s.y)}" font-family="Helvetica, Arial, sans-serif" '
                       f'font-size="{_n(s.size)}" text-anchor="{s.anchor}" fill="{_grey_svg(s.grey)}">'
                       f"{escape(s.text)}</text>")
    out.append("</svg>")
    return "\n".join(out) + "\n"


# --- PDF ---------------------------------------------------------------------------------------

# Helvetica advance widths (per 1000 em) for the characters our labels use; others count as 556.
_HELV = {" ": 278, ",": 278, ".": 278, "-": 333, "(": 333, ")": 333, "/": 278, ":": 278, "%": 889,
         "=": 584, "+": 584, "|": 260, "'": 191, "x": 500, "i": 222, "l": 222, "j": 222, "t": 278,
         "f": 278, "r": 333, "m": 833, "w": 722, "I": 278, "M": 833, "W": 944, "_": 556}


def text_width_mm(text: str, size: float) -> float:
    """Approximate Helvetica width, for placing end-anchored and centred text in the PDF."""
    return sum(_HELV.get(c, 556) for c in text) / 1000.0 * size


def _pdf_str(text: str) -> str:
    raw = text.encode("cp1252", errors="replace").decode("latin-1")
    return "(" + raw.replace("\\", "\\\\").replace("(", "\\(").replace(")", "\\)") + ")"


def _content(sheet: Sheet) -> bytes:
    w, h = sheet.size_mm
    ops = [f"{_n(PT_PER_MM)} 0 0 {_n(-PT_PER_MM)} 0 {_n(h * PT_PER_MM)} cm"]  # mm, origin top-left, y down
    for s in sheet.shapes:
        if isinstance(s, Rect):
            paint = ""
            if s.fill is not None:
                ops.append(f"{_n(s.fill)} g")
                paint = "f"
            if s.stroke is not None:
                ops.append(f"{_n(s.stroke)} G {_n(s.width)} w [] 0 d")
                paint = "B" if paint else "S"
            ops.append(f"{_n(s.x)} {_n(s.y)} {_n(s.w)} {_n(s.h)} re {paint}")
        elif isinstance(s, (Polygon, Line)):
            pts = s.points if isinstance(s, Polygon) else ((s.x1, s.y1), (s.x2, s.y2))
            dash = "[" + " ".join(_n(d) for d in s.dash) + "] 0 d"
            ops.append(f"{_n(s.stroke if s.stroke is not None else 0)} G {_n(s.width)} w {dash}")
            path = f"{_n(pts[0][0])} {_n(pts[0][1])} m " + " ".join(f"{_n(x)} {_n(y)} l" for x, y in pts[1:])
            if isinstance(s, Polygon):
                fill = s.fill is not None
                if fill:
                    ops.append(f"{_n(s.fill)} g")
                ops.append(path + " h " + ("B" if fill and s.stroke is not None else "f" if fill else "S"))
            else:
                ops.append(path + " S")
        else:
            tw = text_width_mm(s.text, s.size)
            x = s.x - (tw / 2 if s.anchor == "middle" else tw if s.anchor == "end" else 0.0)
            # the page's y is flipped, so the text matrix flips it back to stay upright
            ops.append(f"BT {_n(s.grey)} g /F1 {_n(s.size)} Tf 1 0 0 -1 {_n(x)} {_n(s.y)} Tm {_pdf_str(s.text)} Tj ET")
    return ("\n".join(ops) + "\n").encode("latin-1")


def to_pdf(sheets: list[Sheet], compress: bool = True) -> bytes:
    """One page per sheet, PDF 1.4, each page's MediaBox its sheet's size."""
    objects: list[bytes] = []  # object i+1

    def add(body: bytes) -> int:
        objects.append(body)
        return len(objects)

    catalog = add(b"")  # filled in below
    pages = add(b"")
    font = add(b"<< /Type /Font /Subtype /Type1 /BaseFont /Helvetica /Encoding /WinAnsiEncoding >>")
    kids = []
    for sheet in sheets:
        data = _content(sheet)
        if compress:
            data = zlib.compress(data)
        stream = add(b"<< /Length %d%s >>\nstream\n" % (len(data), b" /Filter /FlateDecode" if compress else b"")
                     + data + b"\nendstream")
        w, h = (v * PT_PER_MM for v in sheet.size_mm)
        kids.append(add(f"<< /Type /Page /Parent {pages} 0 R /MediaBox [0 0 {_n(w)} {_n(h)}] "
                        f"/Resources << /Font << /F1 {font} 0 R >> >> /Contents {stream} 0 R >>".encode()))
    objects[catalog - 1] = f"<< /Type /Catalog /Pages {pages} 0 R >>".encode()
    objects[pages - 1] = (f"<< /Type /Pages /Kids [{' '.join(f'{k} 0 R' for k in kids)}] "
                          f"/Count {len(kids)} >>").encode()
    out = bytearray(b"%PDF-1.4\n%\xe2\xe3\xcf\xd3\n")
    offsets = []
    for i, body in enumerate(objects, start=1):
        offsets.append(len(out))
        out += b"%d 0 obj\n" % i + body + b"\nendobj\n"
    xref = len(out)
    out += b"xref\n0 %d\n0000000000 65535 f \n" % (len(objects) + 1)
    out += b"".join(b"%010d 00000 n \n" % o for o in offsets)
    out += b"trailer\n<< /Size %d /Root %d 0 R >>\nstartxref\n%d\n%%%%EOF\n" % (len(objects) + 1, catalog, xref)
    return bytes(out)


def write(sheets: list[Sheet], folder: Path, stem: str, formats: tuple[str, ...]) -> list[Path]:
    """`stem.pdf` (all pages) and `stem.svg` (or `stem-1.svg`, `stem-2.svg`, ... for several pages)."""
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    if "pdf" in formats:
        p = folder / f"{stem}.pdf"
        p.write_bytes(to_pdf(sheets))
        written.append(p)
    if "svg" in formats:
        for i, sheet in enumerate(sheets, start=1):
            p = folder / (f"{stem}.svg" if len(sheets) == 1 else f"{stem}-{i}.svg")
            p.write_text(to_svg(sheet), encoding="utf-8")
            written.append(p)
    return written

