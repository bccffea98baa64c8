"""The movitd configuration: YAML in, frozen dataclasses out, every mistake named by file and line.

The schema *is* the dataclasses below. Loading walks them field by field, so an unknown key, a
wrong type or an impossible value stops with one message such as
``movitd.yaml:14: markers.bracelets.left_wrist.diameter_mm: must be > 0, got -3``.
Every section but ``markers`` has defaults. Relative paths are resolved against the config
file's folder, so a config and its calibration travel together.
"""

from __future__ import annotations

import dataclasses
import difflib
import ipaddress
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Union

import yaml

import cv2


class ConfigError(ValueError):
    """A configuration mistake, already phrased as ``file:line: key.path: what is wrong``."""

    def __init__(self, source: str, line: int | None, path: str, message: str):
        self.source, self.line, self.path, self.message = source, line, path, message
        where = f"{source}:{line}" if line else source
        super().__init__(f"{where}: {path}: {message}" if path else f"{where}: {message}")


# --- field constraints -------------------------------------------------------------------------

def _fmt(v: Any) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def _positive(v: Any) -> str | None:
    return None if v > 0 else f"must be > 0, got {_fmt(v)}"


def _non_negative(v: Any) -> str | None:
    return None if v >= 0 else f"must be >= 0, got {_fmt(v)}"


def _port(v: Any) -> str | None:
    return None if 0 < v < 65536 else f"must be a port number 1..65535, got {v}"


def _dictionary(v: Any) -> str | None:
    if v.startswith("DICT_") and hasattr(cv2.aruco, v):
        return None
    names = [n for n in dir(cv2.aruco) if n.startswith("DICT_")]
    close = difflib.get_close_matches(v, names, n=1)
    hint = f" (did you mean {close[0]}?)" if close else ""
    return f"not a cv2.aruco predefined dictionary: {v!r}{hint}"


def _marker_ids(v: Any) -> str | None:
    if any(i < 0 for i in v):
        return f"ids must be >= 0, got {list(v)}"
    if len(set(v)) != len(v):
        return f"an id appears twice: {list(v)}"
    return None


def _fold(v: Any) -> str | None:
    return None if 60.0 <= v <= 150.0 else f"must be 60..150 degrees (90-120 recommended), got {_fmt(v)}"


def _size_pair(v: Any) -> str | None:
    return None if len(v) == 2 and all(x > 0 for x in v) else f"must be [width, height] > 0, got {list(v)}"


def check(fn) -> dict:
    """Field metadata attaching a validator that returns an error string or None."""
    return {"check": fn}


# --- the schema --------------------------------------------------------------------------------

@dataclass(frozen=True)
class SyntheticConfig:
    """The simulated camera's scene (see movitd/camera/synthetic.py)."""

    seed: int = 0
    age_group: Literal["3-5", "6-8", "9-11"] = "9-11"
    distance_mm: float | None = field(default=None, metadata=check(_positive))  # camera to reference marker; None = the scenario's (450, dim-fast-small 1000)
    cycle_s: float = field(default=1.6, metadata=check(_positive))  # one crawling cycle
    illumination: float | None = field(default=None, metadata=check(_positive))  # scene brightness, 1 = office light; None = the scenario's (1, dim-fast-small 0.35)
    noise: float = field(default=1.0, metadata=check(_non_negative))  # sensor noise scale
    blur_samples: int = field(default=6, metadata=check(_positive))  # sub-exposure renders
    realtime: bool = True  # pace frames at camera.fps like a real sensor
    speed_mm_s: float | None = field(default=None, metadata=check(_positive))  # 95th-pct bracelet speed; None = the scenario's (natural pace at cycle_s capped at 304, dim-fast-small 400)
    focus_mm: float | None = field(default=None, metadata=check(_positive))  # lens focus distance; None = distance_mm
    aperture_mm: float = field(default=1.24, metadata=check(_non_negative))  # entrance pupil (OV5647: 3.6 mm f/2.9); 0 = no defocus
    background: Literal["cluttered", "clean"] = "cluttered"  # textured floor, robot frame, toys, light falloff; clean = plain mottled grey (unit tests)
    scenario: Literal["normal", "clutter-touching", "dim-fast-small", "reference-occluded", "limb-hidden"] = "normal"  # hard material for benches (movitd/sim/scenarios.py)
    hide_markers_s: tuple[float, float] | None = field(default=None, metadata=check(
        lambda v: None if 0 <= v[0] < v[1] else f"must be [start_s, end_s] with 0 <= start < end, got {list(v)}"))  # every marker covered in this window of scene time
    cache_mb: float = field(default=48.0, metadata=check(_non_negative))  # realtime: frames rendered once and replayed forward and back; 0 = render every frame live
    faults_file: Path | None = None  # fault injection from outside (bench/soak.py): camera stalls and outages, see camera/synthetic.py


@dataclass(frozen=True)
class CameraConfig:
    backend: Literal["picamera2", "opencv", "images", "synthetic"] = "synthetic"
    calibration: Path | None = None  # OpenCV FileStorage YAML; None = nominal OV5647 at `mode`
    fps: float = field(default=40.0, metadata=check(_positive))
    mode: tuple[int, int] = field(default=(1296, 972), metadata=check(_size_pair))  # sensor output size
    exposure_us: int | None = field(default=None, metadata=check(_positive))  # None = from the speed budget
    gain: float = field(default=2.0, metadata=check(_positive))  # analogue gain
    device: int | str = 0  # opencv backend: device index or path
    path: Path | None = None  # images backend: a folder of frames or a video file
    loop: bool = False  # images backend: start over at the end
    timeout_s: float = field(default=2.0, metadata=check(_positive))  # no frame for this long = camera stopped
    # the rolling shutter of the camera the frames come from, us from one row's exposure to the next
    # (0: a global shutter); None = the backend's (camera.row_time_s)
    row_time_us: float | None = field(default=None, metadata=check(_non_negative))
    synthetic: SyntheticConfig = SyntheticConfig()


@dataclass(frozen=True)
class ReferenceConfig:
    """One flat marker (`id`), or a rigid reference body (`ids` + `layout`, see vision/geometry.py)."""

    size_mm: float = field(metadata=check(_positive))  # side of the black square (6q), every face
    id: int | None = field(default=None, metadata=check(_non_negative))  # a single flat marker
    ids: tuple[int, ...] | None = field(default=None, metadata=check(_marker_ids))  # a body's faces
    layout: Literal["tent", "board"] | None = None  # tent: two faces folded along a ridge; board: flat grid
    fold_deg: float = field(default=110.0, metadata=check(_fold))  # tent: inside angle between its faces
    columns: int | None = field(default=None, metadata=check(_positive))  # board: faces per row; None = one row
    spacing_mm: float | None = field(default=None, metadata=check(_positive))  # board: centre pitch; None = 8q

    @property
    def marker_ids(self) -> tuple[int, ...]:
        return self.ids if self.ids is not None else (self.id,)


@dataclass(frozen=True)
class BraceletConfig:
    ids: tuple[int, ...] = field(metadata=check(_marker_ids))  # one per face, in order around the limb
    diameter_mm: float = field(metadata=check(_positive))
    face_size_mm: float | None = field(default=None, metadata=check(_positive))  # black square; default 0.75·w
    thickness_mm: float = field(default=0.0, metadata=check(_non_negative))


@dataclass(frozen=True)
class SingleConfig:
    id: int = field(metadata=check(_non_negative))
    size_mm: float = field(metadata=check(_positive))


def default_bracelets() -> dict[str, BraceletConfig]:
    """The four limbs of the dissertation's suit, used when `markers.bracelets` is absent."""
    return {
        "left_wrist": BraceletConfig(ids=(1, 2, 3, 4, 5), diameter_mm=32.0),
        "right_wrist": BraceletConfig(ids=(6, 7, 8, 9, 10), diameter_mm=32.0),
        "left_ankle": BraceletConfig(ids=(11, 12, 13, 14, 15), diameter_mm=37.0),
        "right_ankle": BraceletConfig(ids=(16, 17, 18, 19, 20), diameter_mm=37.0),
    }


@dataclass(frozen=True)
class MarkersConfig:
    reference: ReferenceConfig
    dictionary: str = field(default="DICT_4X4_50", metadata=check(_dictionary))
    bracelets: dict[str, BraceletConfig] = field(default_factory=default_bracelets)  # absent key: four limbs
    singles: dict[str, SingleConfig] = field(default_factory=dict)


@dataclass(frozen=True)
class MotionConfig:
    max_speed_mm_s: float = field(default=304.0, metadata=check(_positive))
    blur_gamma: float = field(default=0.5, metadata=check(_positive))


@dataclass(frozen=True)
class UdpOutput:
    type: Literal["udp"]
    host: str = "127.0.0.1"  # unicast, broadcast or multicast group
    port: int = field(default=5005, metadata=check(_port))
    format: Literal["json", "binary"] = "json"
    ttl: int = field(default=1, metadata=check(_positive))  # multicast hops
    interface: str | None = None  # multicast: local interface IP
    broadcast: bool = False


@dataclass(frozen=True)
class SerialOutput:
    type: Literal["serial"]
    port: str = "/dev/serial0"
    baud: int = field(default=115200, metadata=check(_positive))
    queue: int = field(default=8, metadata=check(_positive))  # frames waiting; oldest dropped beyond


@dataclass(frozen=True)
class FileOutput:
    type: Literal["file"]
    path: Path = Path("/var/lib/movitd/sessions")  # a folder: one NDJSON log per session
    rotate_mb: float = field(default=64.0, metadata=check(_positive))


Output = Union[UdpOutput, SerialOutput, FileOutput]


@dataclass(frozen=True)
class AuthConfig:
    key_file: Path | None = None  # shared HMAC key; readable by the service user only


@dataclass(frozen=True)
class StatusConfig:
    interval_s: float = field(default=5.0, metadata=check(_positive))  # one-line status to the log


def _bind_address(v: Any) -> str | None:
    if v == "localhost":
        return None
    try:
        ipaddress.ip_address(v)
    except ValueError:
        return f"must be an IP address (127.0.0.1 = this machine only, 0.0.0.0 = every interface) or localhost, got {v!r}"
    return None


@dataclass(frozen=True)
class HealthConfig:
    """The read-only health/status HTTP endpoint (movitd/health/). Localhost unless chosen otherwise."""

    enabled: bool = True
    bind: str = field(default="127.0.0.1", metadata=check(_bind_address))  # beyond localhost: an explicit choice
    port: int = field(default=8080, metadata=check(_port))
    token_file: Path | None = None  # a bearer token every request must carry; readable by the service user only
    reference_timeout_s: float = field(default=2.0, metadata=check(_positive))  # /healthz: reference seen within this
    output_timeout_s: float = field(default=2.0, metadata=check(_positive))  # /healthz: each udp/serial output delivered within this


@dataclass(frozen=True)
class Config:
    markers: MarkersConfig
    camera: CameraConfig = CameraConfig()
    motion: MotionConfig = MotionConfig()
    outputs: tuple[Output, ...] = ()
    auth: AuthConfig = AuthConfig()
    status: StatusConfig = StatusConfig()
    health: HealthConfig = HealthConfig()
    source: Path | None = None  # the file this came from (not a YAML key)


_NOT_KEYS = {"source"}


# --- YAML with line numbers --------------------------------------------------------------------

def _line(node: yaml.Node | None) -> int | None:
    return node.start_mark.line + 1 if node is not None else None


class _Builder:
    def __init__(self, source: str, base_dir: Path):
        self.source = source
        self.base_dir = base_dir

    def fail(self, node: yaml.Node | None, path: str, message: str) -> typing.NoReturn:
        raise ConfigError(self.source, _line(node), path, message)

    def scalar(self, node: yaml.Node) -> Any:
        loader = yaml.SafeLoader("")
        try:
            return loader.construct_object(node, deep=True)
        finally:
            loader.dispose()

    def build(self, tp: Any, node: yaml.Node, path: str) -> Any:
        origin = typing.get_origin(tp)
        args = typing.get_args(tp)
        if dataclasses.is_dataclass(tp):
            return self.dataclass(tp, node, path)
        if origin in (Union, types.UnionType):
            if isinstance(node, yaml.ScalarNode) and node.tag.endswith(":null") and type(None) in args:
                return None
            options = [a for a in args if a is not type(None)]
            if all(dataclasses.is_dataclass(a) for a in options):
                return self.tagged(options, node, path)
            errors = []
            for a in options:
                try:
                    return self.build(a, node, path)
                except ConfigError as e:
                    errors.append(e)
            raise errors[0]
        if origin is Literal:
            v = self.scalar(node) if isinstance(node, yaml.ScalarNode) else None
            if v not in args:
                close = difflib.get_close_matches(str(v), [str(a) for a in args], n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                self.fail(node, path, f"must be one of {', '.join(map(str, args))}; got {v!r}{hint}")
            return v
        if origin is tuple:
            if not isinstance(node, yaml.SequenceNode):
                self.fail(node, path, f"must be a list, got {self.describe(node)}")
            items = node.value
            if len(args) == 2 and args[1] is Ellipsis:
                return tuple(self.build(args[0], n, f"{path}[{i}]") for i, n in enumerate(items))
            if len(items) != len(args):
                self.fail(node, path, f"must be a list of {len(args)} values, got {len(items)}")
            return tuple(self.build(a, n, f"{path}[{i}]") for i, (a, n) in enumerate(zip(args, items)))
        if origin is dict:
            if not isinstance(node, yaml.MappingNode):
                self.fail(node, path, f"must be a mapping, got {self.describe(node)}")
            out = {}
            for k, v in node.value:
                key = str(self.scalar(k))
                if key in out:
                    self.fail(k, f"{path}.{key}", "appears twice")
                out[key] = self.build(args[1], v, f"{path}.{key}")
            return out
        if not isinstance(node, yaml.ScalarNode):
            self.fail(node, path, f"must be {self.type_name(tp)}, got {self.describe(node)}")
        v = self.scalar(node)
        if tp is Path:
            if not isinstance(v, str) or not v:
                self.fail(node, path, f"must be a path, got {v!r}")
            p = Path(v).expanduser()
            return p if p.is_absolute() else self.base_dir / p
        if tp is float and isinstance(v, int) and not isinstance(v, bool):
            v = float(v)
        if tp is bool and not isinstance(v, bool) or tp is not bool and isinstance(v, bool):
            self.fail(node, path, f"must be {self.type_name(tp)}, got {v!r}")
        if not isinstance(v, tp):
            self.fail(node, path, f"must be {self.type_name(tp)}, got {v!r}")
        if tp is float and not math.isfinite(v):
            self.fail(node, path, f"must be a finite number, got {v!r}")
        return v

    def tagged(self, options: list[type], node: yaml.Node, path: str) -> Any:
        """A list item chosen by its `type:` key (outputs)."""
        if not isinstance(node, yaml.MappingNode):
            self.fail(node, path, f"must be a mapping with a 'type' key, got {self.describe(node)}")
        by_tag = {typing.get_args(typing.get_type_hints(cls)["type"])[0]: cls for cls in options}
        for k, v in node.value:
            if self.scalar(k) == "type":
                tag = self.scalar(v)
                if tag not in by_tag:
                    close = difflib.get_close_matches(str(tag), list(by_tag), n=1)
                    hint = f" (did you mean {close[0]!r}?)" if close else ""
                    self.fail(v, f"{path}.type", f"must be one of {', '.join(by_tag)}; got {tag!r}{hint}")
                return self.dataclass(by_tag[tag], node, path)
        self.fail(node, f"{path}.type", f"missing; one of {', '.join(by_tag)}")

    def dataclass(self, cls: type, node: yaml.Node, path: str) -> Any:
        if isinstance(node, yaml.ScalarNode) and node.tag.endswith(":null"):
            node = yaml.MappingNode("tag:yaml.org,2002:map", [], node.start_mark, node.end_mark)
        if not isinstance(node, yaml.MappingNode):
            self.fail(node, path, f"must be a mapping, got {self.describe(node)}")
        hints = typing.get_type_hints(cls)
        fields = {f.name: f for f in dataclasses.fields(cls) if f.name not in _NOT_KEYS}
        values: dict[str, Any] = {}
        for k, v in node.value:
            key = str(self.scalar(k))
            sub = f"{path}.{key}" if path else key
            if key not in fields:
                close = difflib.get_close_matches(key, list(fields), n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                self.fail(k, sub, f"unknown key{hint}; expected one of {', '.join(fields)}")
            if key in values:
                self.fail(k, sub, "appears twice")
            value = self.build(hints[key], v, sub)
            chk = fields[key].metadata.get("check")
            err = chk(value) if chk is not None and value is not None else None
            if err:
                self.fail(v, sub, err)
            values[key] = value
        for name, f in fields.items():
            if name not in values and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                self.fail(node, f"{path}.{name}" if path else name, "missing (required)")
        return cls(**values)

    @staticmethod
    def describe(node: yaml.Node) -> str:
        if isinstance(node, yaml.MappingNode):
            return "a mapping"
        if isinstance(node, yaml.SequenceNode):
            return "a list"
        return repr(node.value)

    @staticmethod
    def type_name(tp: Any) -> str:
        return {int: "an integer", float: "a number", str: "a string", bool: "true or false"}.get(tp, str(tp))


def _find(node: yaml.Node, *keys: str | int) -> yaml.Node | None:
    """The node at a key path, for pointing cross-field errors at the right line."""
    for key in keys:
        if isinstance(node, yaml.MappingNode):
            node = next((v for k, v in node.value if k.value == key), None)
        elif isinstance(node, yaml.SequenceNode) and isinstance(key, int) and key < len(node.value):
            node = node.value[key]
        else:
            return None
        if node is None:
            return None
    return node


def _reference_checks(r: ReferenceConfig, node: yaml.Node | None, b: _Builder) -> None:
    """A flat reference has `id`; a reference body has `ids` and a `layout` its faces fit."""
    path = "markers.reference"
    if (r.id is None) == (r.ids is None):
        b.fail(node, path, "give either id (one flat marker) or ids and layout (a rigid body), not "
                           + ("both" if r.id is not None else "neither"))
    body_keys = ("layout", "fold_deg", "columns", "spacing_mm")
    if r.id is not None:
        for key in body_keys:
            if _find(node, key) is not None:
                b.fail(_find(node, key), f"{path}.{key}", "only a reference body (ids: [...]) has a layout")
        return
    if r.layout is None:
        b.fail(node, f"{path}.layout", "missing (required with ids): tent or board")
    ids_node = _find(node, "ids")
    if r.layout == "tent":
        if len(r.ids) != 2:
            b.fail(ids_node, f"{path}.ids", f"a tent has 2 faces, got {len(r.ids)}")
        for key in ("columns", "spacing_mm"):
            if _find(node, key) is not None:
                b.fail(_find(node, key), f"{path}.{key}", "a board key; a tent has fold_deg")
    if r.layout == "board":
        if len(r.ids) < 2:
            b.fail(ids_node, f"{path}.ids", f"a board needs at least 2 faces, got {len(r.ids)}")
        if _find(node, "fold_deg") is not None:
            b.fail(_find(node, "fold_deg"), f"{path}.fold_deg", "a tent key; a board is flat")
        cols = r.columns if r.columns is not None else len(r.ids)
        if len(r.ids) % cols:
            b.fail(_find(node, "columns"), f"{path}.columns",
                   f"{len(r.ids)} faces do not fill rows of {cols}")
        if r.spacing_mm is not None and r.spacing_mm < r.size_mm * 8.0 / 6.0:
            b.fail(_find(node, "spacing_mm"), f"{path}.spacing_mm",
                   f"faces would overlap: the pitch must be >= the printed face (8q = "
                   f"{r.size_mm * 8.0 / 6.0:.2f} mm), got {r.spacing_mm:g}")


def _cross_checks(cfg: Config, root: yaml.Node, b: _Builder, live_camera: bool = True) -> None:
    """Rules that span fields: every marker id is used once, bracelets have enough faces."""
    m = cfg.markers
    owner: dict[int, str] = {}
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, m.dictionary))
    n_ids = dictionary.bytesList.shape[0]

    def claim(marker_id: int, path: str, node: yaml.Node | None) -> None:
        if marker_id >= n_ids:
            b.fail(node, path, f"id {marker_id} is not in {m.dictionary} (ids 0..{n_ids - 1})")
        if marker_id in owner:
            b.fail(node, path, f"id {marker_id} is already used by {owner[marker_id]}")
        owner[marker_id] = path

    _reference_checks(m.reference, _find(root, "markers", "reference"), b)
    if m.reference.id is not None:
        claim(m.reference.id, "markers.reference.id", _find(root, "markers", "reference", "id"))
    for i, marker_id in enumerate(m.reference.ids or ()):
        claim(marker_id, f"markers.reference.ids[{i}]", _find(root, "markers", "reference", "ids", i))
    for name, br in m.bracelets.items():
        path = f"markers.bracelets.{name}.ids"
        if len(br.ids) < 3:
            b.fail(_find(root, "markers", "bracelets", name, "ids"), path,
                   f"a bracelet needs at least 3 faces, got {len(br.ids)}")
        for i, marker_id in enumerate(br.ids):
            claim(marker_id, f"{path}[{i}]", _find(root, "markers", "bracelets", name, "ids", i))
    for name, single in m.singles.items():
        path = f"markers.singles.{name}.id"
        if name in m.bracelets:
            b.fail(_find(root, "markers", "singles", name), f"markers.singles.{name}",
                   "name already used by a bracelet")
        claim(single.id, path, _find(root, "markers", "singles", name, "id"))
    if live_camera and cfg.camera.backend == "images" and cfg.camera.path is None:
        b.fail(_find(root, "camera"), "camera.path", "the images backend needs a folder or video file")


def parse(text: str, source: str = "<config>", base_dir: Path | None = None, live_camera: bool = True) -> Config:
    """A Config from YAML text; `source` names the file in error messages.

    `live_camera=False` for commands that take their frames elsewhere (`movitd track REC`): keys only
    the configured camera needs (the images backend's path) are not required then."""
    base = base_dir if base_dir is not None else Path.cwd()
    b = _Builder(source, base)
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        raise ConfigError(source, mark.line + 1 if mark else None, "",
                          f"not valid YAML: {e.problem or e.context}") from None
    if root is None:
        raise ConfigError(source, None, "", "empty file; at least 'markers' is required")
    cfg = b.dataclass(Config, root, "")
    _cross_checks(cfg, root, b, live_camera)
    return cfg


def load(path: str | Path, live_camera: bool = True) -> Config:
    """Load and validate a config file; raises ConfigError naming file, line and key (see parse)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise ConfigError(str(p), None, "", f"cannot read: {e.strerror}") from None
    cfg = parse(text, source=p.name if p.parent == Path(".") else str(p), base_dir=p.resolve().parent,
                live_camera=live_camera)
    return dataclasses.replace(cfg, source=p.resolve())
