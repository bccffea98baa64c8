"""The /status numbers in Prometheus text exposition format (version 0.0.4), written by hand.

The format is a few lines of text; a client library would add a dependency and a registry of
global state for what is a projection of one dict.
"""

from __future__ import annotations

import math

CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"


def _escape(value: str) -> str:
    return value.replace("\\", "\\\\").replace("\n", "\\n").replace('"', '\\"')


class _Writer:
    def __init__(self) -> None:
        self.lines: list[str] = []
        self._declared: set[str] = set()

    def add(self, name: str, kind: str, help_text: str, value: float | int | bool | None,
            labels: dict[str, str] | None = None) -> None:
        if value is None:
            return
        name = "movitd_" + name
        if name not in self._declared:
            self._declared.add(name)
            self.lines.append(f"# HELP {name} {help_text}")
            self.lines.append(f"# TYPE {name} {kind}")
        label = ""
        if labels:
            label = "{" + ",".join(f'{k}="{_escape(str(v))}"' for k, v in labels.items()) + "}"
        v = float(value)
        text = "NaN" if math.isnan(v) else ("+Inf" if v == math.inf else "-Inf" if v == -math.inf else repr(v))
        self.lines.append(f"{name}{label} {text}")


def render(status: dict) -> str:
    """Prometheus text for one /status document."""
    w = _Writer()
    w.add("up", "gauge", "1 when /healthz is 200 (frames flow, the reference was seen recently)", status["healthy"])
    w.add("info", "gauge", "version and marker configuration digest", 1,
          {"version": status["version"], "config_digest": status["config_digest"], "state": status["state"]})
    w.add("uptime_seconds", "gauge", "seconds since the daemon started", status["uptime_s"])
    w.add("frames_total", "counter", "frames processed", status["frames"])
    cam = status["camera"]
    w.add("camera_streaming", "gauge", "1 while the camera delivers frames", cam["state"] == "streaming")
    w.add("fps", "gauge", "frames processed per second (last 2 s)", cam["fps"])
    w.add("fps_configured", "gauge", "frame rate the sensor is set to", cam["fps_configured"])
    w.add("exposure_microseconds", "gauge", "exposure the sensor applied to the last frame", cam["exposure_us"])
    w.add("gain", "gauge", "analogue gain the sensor applied to the last frame", cam["gain"])
    w.add("dropped_frames_total", "counter", "frames the hand-over queue dropped (tracking was busy)",
          cam["dropped_frames"])
    w.add("skipped_frames_total", "counter", "gaps in frame numbers before tracking", cam["skipped_frames"])
    ref = status["reference"]
    w.add("reference_valid", "gauge", "1 when the last frame had the reference pose", ref["valid"])
    w.add("reference_tracked_ratio", "gauge", "share of frames with the reference, last 10 s",
          None if ref["tracked_pct"] is None else ref["tracked_pct"] / 100.0)
    w.add("reference_last_seen_seconds", "gauge", "seconds since the reference was last seen", ref["last_seen_s"])
    for kind, objects in (("limb", status["limbs"]), ("single", status["singles"])):
        for name, o in objects.items():
            labels = {kind: name}
            w.add(f"{kind}_valid", "gauge", f"1 when the last frame had a usable {kind} position", o["valid"], labels)
            w.add(f"{kind}_tracked_ratio", "gauge", f"share of frames with a usable {kind} position, last 10 s",
                  None if o["tracked_pct"] is None else o["tracked_pct"] / 100.0, labels)
            w.add(f"{kind}_last_seen_seconds", "gauge", f"seconds since the {kind} was last usable",
                  o["last_seen_s"], labels)
    for q, key in (("0.5", "p50"), ("0.95", "p95")):
        v = status["processing_ms"][key]
        w.add("processing_seconds", "gauge", "per-frame processing time quantiles, last 10 s",
              None if v is None else v / 1e3, {"quantile": q})
    if status["latency_ms"] is not None:
        w.add("latency_seconds", "gauge", "capture (mid-exposure) to pose ready, last frame", status["latency_ms"] / 1e3)
    for sink, c in status["sinks"].items():
        for key in ("sent", "failed", "dropped"):
            w.add(f"sink_{key}_total", "counter", f"messages {key} per output", c[key], {"sink": sink})
    pi = status.get("pi") or {}
    w.add("cpu_temperature_celsius", "gauge", "CPU temperature (thermal_zone0)", pi.get("cpu_temp_c"))
    for flag, value in (pi.get("throttled") or {}).items():
        if flag != "raw":
            w.add("throttled", "gauge", "Raspberry Pi firmware throttling flags (get_throttled)", value, {"flag": flag})
    return "\n".join(w.lines) + "\n"
