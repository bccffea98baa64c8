"""Printing the kit at true size (`movitd markers`, commands/markers.py).

`layout` places faces, bracelet nets, the reference and the ChArUco board on sheets in mm;
`vector` writes those sheets as SVG and PDF; `raster` keeps the PNG output, whose printed size
depends on the dots per inch.
"""

from .raster import MM_PER_INCH, board_image, bracelet_strip, marker_face

__all__ = ["MM_PER_INCH", "board_image", "bracelet_strip", "marker_face"]
