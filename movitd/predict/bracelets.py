"""Bracelet geometry per age group (section 3.3.4, Tables 2.1 / 5.2), the table in hw/bracelets.md.

For a limb of diameter D and n faces: face width w = D tan(pi/n) (eq 3.4), the 8q marker fills the
face so the black square is 6/8 w and q = w/8, the outer (circumscribed) diameter is
D_C = D / cos(pi/n), and the bulkiness D_C/D - 1 (eq 3.7 over D) must stay <= 23.6 % (n >= 5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..exposure import exposure_budget_us
from ..vision.geometry import face_width

# Table 2.1: wrist and ankle diameters (mm), mean / 5th / 95th percentile, by age group (months)
DIAMETERS_MM: dict[str, dict[str, tuple[float, float, float]]] = {
    "3-5": {"wrist": (32, 27, 35), "ankle": (37, 31, 41)},
    "6-8": {"wrist": (33, 30, 36), "ankle": (39, 35, 44)},
    "9-11": {"wrist": (34, 31, 38), "ankle": (41, 36, 46)},
}
MAX_BULKINESS = 0.236  # section 3.3.4, agreed with the physical therapists


@dataclass(frozen=True)
class BraceletGeometry:
    age_group: str
    limb: str
    percentile: str  # "mean" | "5th" | "95th"
    diameter_mm: float
    n: int

    @property
    def face_mm(self) -> float:
        return face_width(self.diameter_mm, self.n)

    @property
    def black_mm(self) -> float:
        return 0.75 * self.face_mm

    @property
    def q_mm(self) -> float:
        return self.black_mm / 6.0

    @property
    def outer_mm(self) -> float:
        return self.diameter_mm / math.cos(math.pi / self.n)

    @property
    def bulkiness(self) -> float:
        return self.outer_mm / self.diameter_mm - 1.0

    def exposure_ms(self, speed_mm_s: float = 304.0, gamma: float = 0.5) -> float:
        """Eq 3.8's longest exposure for this face at `speed_mm_s`."""
        return exposure_budget_us(self.q_mm, speed_mm_s, gamma) / 1e3


def table(n: int = 5) -> list[BraceletGeometry]:
    return [BraceletGeometry(age, limb, pct, d, n)
            for age, limbs in DIAMETERS_MM.items() for limb, ds in limbs.items()
            for pct, d in zip(("mean", "5th", "95th"), ds)]


def band_markdown(n: int = 5, thicknesses_mm: tuple[float, ...] = (0.5, 1.0, 2.0)) -> str:
    """What a backing band of thickness t does: the net is printed for D + 2t (the band's outer
    diameter), so faces grow and the outer diameter against the bare limb grows more."""
    head = "| limb (3-5 months, mean) | band t mm | print for D + 2t mm | face w mm | black mm | D_C mm | D_C/D_limb - 1 |"
    rows = [head, "|" + "---|" * 7]
    for limb, (d, _, _) in DIAMETERS_MM["3-5"].items():
        for t in thicknesses_mm:
            g = BraceletGeometry("3-5", limb, "mean", d + 2 * t, n)
            rows.append(f"| {limb} {d:g} mm | {t:g} | {g.diameter_mm:g} | {g.face_mm:.2f} | {g.black_mm:.2f} | "
                        f"{g.outer_mm:.1f} | {100 * (g.outer_mm / d - 1):.1f} % |")
    return "\n".join(rows) + "\n"


def markdown(n: int = 5, speed_mm_s: float = 304.0, gamma: float = 0.5) -> str:
    """The first table of hw/bracelets.md (regenerate with `movitd predict bracelets`)."""
    head = ("| age (months) | limb | percentile | D mm | face w mm | black 6q mm | q mm | D_C mm | "
            f"D_C/D - 1 | t_exp ms at {speed_mm_s:g} mm/s, gamma {gamma:g} |")
    rows = [head, "|" + "---|" * 10]
    for g in table(n):
        rows.append(f"| {g.age_group} | {g.limb} | {g.percentile} | {g.diameter_mm:g} | {g.face_mm:.2f} | "
                    f"{g.black_mm:.2f} | {g.q_mm:.2f} | {g.outer_mm:.1f} | {100 * g.bulkiness:.1f} % | "
                    f"{g.exposure_ms(speed_mm_s, gamma):.2f} |")
    return "\n".join(rows) + "\n"
