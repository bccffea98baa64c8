"""Write calibrated values back into a config file without disturbing the rest of it.

Only the scalar text of the edited keys changes (comments, order, quoting and blank lines stay),
the result is validated with config.parse before anything touches the disk, and the file is
replaced atomically: temp file in the same folder, fsync, rename, fsync the folder. A crash at
any point leaves either the old file or the new one, never half of one, and no temp file.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import yaml

from . import config


class ConfigEditError(ValueError):
    """The file cannot be edited safely (not YAML, unexpected layout, result invalid)."""


def _format(value: Any) -> str:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TypeError(f"only numbers are written back, got {value!r}")
    if isinstance(value, int):
        return str(value)
    return repr(round(float(value), 4))


def _offset(text: str, mark: yaml.Mark) -> int:
    return mark.index  # PyYAML counts characters of the str it was given


def set_camera_values(text: str, values: dict[str, Any], source: str = "<config>") -> str:
    """`text` with camera.<key> set to each value; keys missing from the file are added."""
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.YAMLError as e:
        raise ConfigEditError(f"{source}: not valid YAML ({e})") from None
    if not isinstance(root, yaml.MappingNode):
        raise ConfigEditError(f"{source}: the top level is not a mapping")
    camera_key = camera = None
    for k, v in root.value:
        if k.value == "camera":
            camera_key, camera = k, v
    edits: list[tuple[int, int, str]] = []  # (start, end, replacement), applied back to front
    if camera is None:
        tail = "" if text.endswith("\n") or not text else "\n"
        body = "".join(f"  {k}: {_format(v)}\n" for k, v in values.items())
        return text + tail + "camera:\n" + body
    if isinstance(camera, yaml.MappingNode):
        present = {k.value: v for k, v in camera.value}
        missing = {k: v for k, v in values.items() if k not in present}
        for key, value in values.items():
            node = present.get(key)
            if node is None:
                continue
            if not isinstance(node, yaml.ScalarNode):
                raise ConfigEditError(f"{source}:{node.start_mark.line + 1}: camera.{key} is not a plain value")
            edits.append((_offset(text, node.start_mark), _offset(text, node.end_mark), _format(value)))
        if missing:
            if camera.flow_style:
                # `camera: {fps: 40}` -> `camera: {fps: 40, exposure_us: 4780, gain: 2.5}`
                close = text.rindex("}", 0, _offset(text, camera.end_mark))
                sep = ", " if camera.value else ""
                extra = sep + ", ".join(f"{k}: {_format(v)}" for k, v in missing.items())
                edits.append((close, close, extra))
            else:
                first_key = camera.value[0][0]
                indent = " " * first_key.start_mark.column
                # After the line holding the mapping's last value, so the new keys stay inside it.
                last_line_end = text.find("\n", _offset(text, camera.value[-1][1].end_mark) - 1)
                at = len(text) if last_line_end < 0 else last_line_end + 1
                lines = "".join(f"{indent}{k}: {_format(v)}\n" for k, v in missing.items())
                if last_line_end < 0:
                    lines = "\n" + lines
                edits.append((at, at, lines))
    elif isinstance(camera, yaml.ScalarNode) and camera.tag.endswith(":null"):
        # `camera:` with nothing under it: the keys go on new lines after it.
        indent = " " * (camera_key.start_mark.column + 2)
        line_end = text.find("\n", _offset(text, camera_key.end_mark))
        at = len(text) if line_end < 0 else line_end + 1
        lines = "".join(f"{indent}{k}: {_format(v)}\n" for k, v in values.items())
        edits.append((at, at, ("\n" if line_end < 0 else "") + lines))
        if camera.value:  # an explicit `null` / `~` must go
            edits.append((_offset(text, camera.start_mark), _offset(text, camera.end_mark), ""))
    else:
        raise ConfigEditError(f"{source}:{camera.start_mark.line + 1}: camera is not a mapping")
    for start, end, new in sorted(edits, reverse=True):
        text = text[:start] + new + text[end:]
    return text


def write_camera_values(path: str | Path, values: dict[str, Any]) -> None:
    """Set camera.<key> values in the config file at `path`, atomically, keeping its comments."""
    p = Path(path)
    old = p.read_text(encoding="utf-8")
    new = set_camera_values(old, values, source=str(p))
    config.parse(new, source=str(p), base_dir=p.resolve().parent)  # never write a config that fails to load
    atomic_write(p, new)


def atomic_write(path: Path, text: str) -> None:
    """Replace `path` with `text` so that a crash leaves the old content or the new, and no temp file."""
    folder = path.resolve().parent
    mode = path.stat().st_mode & 0o7777 if path.exists() else 0o644
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    dir_fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)
