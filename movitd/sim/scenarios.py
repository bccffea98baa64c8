"""Hard material for the benches, selected by `camera.synthetic.scenario`.

- `normal`: the crawling infant at 450 mm in office light on the cluttered support.
- `clutter-touching`: dark things touching the markers' white borders, the reference's included: a
  strap along one side of the reference, a dark block at one of its corners, a thin cable running
  1 mm outside another side, and a dark cuff on every limb against its bracelet's faces.
- `dim-fast-small`: the camera 1000 mm away (18-25 px black squares on the bracelets), the
  limbs at a 95th-percentile speed of 400 mm/s, dim light; meant for a 2.5 ms exposure at gain 8
  (`Scenario.exposure_us`, `.gain`; `camera_settings` applies them to a Config for a bench).
- `reference-occluded`: every 3 s the reference is partly or wholly covered: a hand-sized blob
  over one corner (0.4 s), a blanket over all of it (0.4 s), a strap over one side's borders (0.4 s).
- `limb-hidden`: limbs tucked under the body inside the view: every 4 s the left wrist's bracelet is
  hidden for 2 s (0.25-2.25 s), the right ankle's for 1 s (1.0-2.0 s) and the right wrist's for 1 s
  (2.6-3.6 s). The limb itself is still drawn; its bracelet's faces are not (`SceneTruth.hidden_ids`).

Scene keys left unset (None) in the config take the scenario's values; keys that are set win.
The truth of every frame says what was covered (`SceneTruth.covered`, `.hidden_ids`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from ..config import Config, SyntheticConfig


@dataclass(frozen=True)
class Scenario:
    name: str
    distance_mm: float = 450.0
    illumination: float = 1.0
    speed_mm_s: float | None = None  # None: the natural pace at cycle_s, capped at 304 mm/s
    touching: bool = False  # clutter against the markers' white borders
    occluding: bool = False  # the reference covered part of the time
    exposure_us: int | None = None  # the camera setting the scenario is made for (None: the planner's)
    gain: float | None = None
    # (limb slot, start_s, end_s) within every HIDDEN_PERIOD_S: the bracelet on that limb is not drawn
    hidden_limbs: tuple[tuple[str, float, float], ...] = ()


HIDDEN_PERIOD_S = 4.0


SCENARIOS: dict[str, Scenario] = {
    "normal": Scenario("normal"),
    "clutter-touching": Scenario("clutter-touching", touching=True),
    "dim-fast-small": Scenario("dim-fast-small", distance_mm=1000.0, illumination=0.35, speed_mm_s=400.0,
                               exposure_us=2500, gain=8.0),
    "reference-occluded": Scenario("reference-occluded", occluding=True),
    "limb-hidden": Scenario("limb-hidden", hidden_limbs=(("left_wrist", 0.25, 2.25), ("right_ankle", 1.0, 2.0),
                                                         ("right_wrist", 2.6, 3.6))),
}


def scenario(sc: SyntheticConfig) -> Scenario:
    return SCENARIOS[sc.scenario]


def resolve(sc: SyntheticConfig) -> SyntheticConfig:
    """`sc` with the scene keys it leaves unset filled in from its scenario."""
    s = scenario(sc)
    return dataclasses.replace(
        sc,
        distance_mm=s.distance_mm if sc.distance_mm is None else sc.distance_mm,
        illumination=s.illumination if sc.illumination is None else sc.illumination,
        speed_mm_s=s.speed_mm_s if sc.speed_mm_s is None else sc.speed_mm_s)


def camera_settings(cfg: Config) -> Config:
    """`cfg` with the exposure and gain its scenario is made for (a bench's set-up), others unchanged."""
    s = scenario(cfg.camera.synthetic)
    cam = cfg.camera
    if s.exposure_us is not None:
        cam = dataclasses.replace(cam, exposure_us=s.exposure_us)
    if s.gain is not None:
        cam = dataclasses.replace(cam, gain=s.gain)
    return dataclasses.replace(cfg, camera=cam)
