"""Appendix A: the position error per pixel of corner error, in closed form (eqs A.11, A.17-A.19).

The case it solves: one square marker of side L whose centre is at (t1, t2, t3) in the camera
frame, turned by the planar angle phi about the camera's y axis, no lens distortion. The
derivatives are for one corner (the top right) moving by a pixel with the centre held, i.e. the
marker appearing a pixel larger on all sides.

Eq A.19 as printed has `+ L sin(phi)` in its numerator where differentiating A.14 gives
`+ u L sin(phi)`; the two agree at phi = 0, the case the dissertation evaluates. This module
uses the derivative of A.14.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class PerPixel:
    dt1_du: float  # mm per px (A.17)
    dt2_dv: float  # mm per px (A.18)
    dt3_du: float  # mm per px (A.19)

    @property
    def norm(self) -> float:
        """Error magnitude for a one-pixel error (the three combined, dominated by t3)."""
        return math.sqrt(self.dt1_du ** 2 + self.dt2_dv ** 2 + self.dt3_du ** 2)

    def iid_rms_mm(self, sigma_px: float) -> float:
        """The RMS position error the same case has under independent Gaussian noise of sigma_px on
        each of the 8 corner coordinates (what the Monte Carlo draws), to first order, for phi = 0:
        the centre is the mean of 4 corners (sigma/2 in u and in v) and the apparent half-size a
        least-squares fit over all 8 coordinates (sigma/sqrt(8)), so
        sigma_t1 = |A.17| sigma/2, sigma_t2 = |A.18| sigma/2, sigma_t3 = |A.19| sigma/sqrt(8)."""
        return sigma_px * math.sqrt((self.dt1_du / 2) ** 2 + (self.dt2_dv / 2) ** 2 + self.dt3_du ** 2 / 8)


def per_pixel(L: float, t1: float, t2: float, t3: float, phi_deg: float, fx: float, fy: float, cx: float) -> PerPixel:
    """Eqs A.17-A.19 for a marker of side L (mm) at (t1, t2, t3) mm, planar angle phi."""
    s, c = math.sin(math.radians(phi_deg)), math.cos(math.radians(phi_deg))
    u = fx * (2 * t1 + L * c) / (2 * t3 - L * s) + cx  # A.11, the top-right corner
    d = 2 * cx - 2 * u
    dt1_du = (2 * t3 - L * s) / (2 * fx)  # A.17
    dt2_dv = -(2 * t3 - L * s) / (2 * fy)  # A.18
    dt3_du = -2 * (2 * fx * t1 + fx * L * c - cx * L * s + u * L * s) / d ** 2 - L * s / d  # A.19, from A.14
    return PerPixel(dt1_du, dt2_dv, dt3_du)
