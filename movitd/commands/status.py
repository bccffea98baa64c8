"""`movitd status`: the running daemon's summary from its health endpoint, for a person on ssh.

Exit code: 0 healthy, 1 answering but not healthy (the reason is printed), 3 no answer.
"""

from __future__ import annotations

import argparse
import json
import sys
import urllib.error
import urllib.parse
import urllib.request
from pathlib import Path

from .. import config as config_mod
from ..health.server import HealthServerError, read_token
from .args import positive_float

DEFAULT_CONFIG = "/etc/movitd/movitd.yaml"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--url", help="the endpoint, e.g. http://127.0.0.1:8080 (default: from the config's health section)")
    parser.add_argument("--config", default=None, help=f"config to take the address and token file from (default {DEFAULT_CONFIG} if present)")
    parser.add_argument("--token", help="bearer token (default: the config's health.token_file, if readable)")
    parser.add_argument("--json", action="store_true", help="print the /status document as it came")
    parser.add_argument("--timeout", type=positive_float, default=3.0, help="seconds to wait for the answer")


def _from_config(args: argparse.Namespace) -> tuple[str, str | None]:
    """(url, token) from --url/--token, falling back to the config's health section."""
    url, token = args.url, args.token
    path = args.config or (DEFAULT_CONFIG if Path(DEFAULT_CONFIG).exists() else None)
    if path is not None and (url is None or token is None):
        health = config_mod.load(path).health
        if url is None and not health.enabled:
            raise config_mod.ConfigError(str(path), None, "health.enabled", "false: the daemon serves no status")
        if url is None:
            host = "127.0.0.1" if health.bind in ("0.0.0.0", "localhost") else "::1" if health.bind == "::" else health.bind
            url = f"http://{f'[{host}]' if ':' in host else host}:{health.port}"
        if token is None and health.token_file is not None:
            try:
                token = read_token(health.token_file)
            except HealthServerError:
                token = None  # not readable by this user: the endpoint will say 401 if it needs one
    url = (url or "http://127.0.0.1:8080").rstrip("/")
    if urllib.parse.urlsplit(url).scheme not in ("http", "https") or not urllib.parse.urlsplit(url).netloc:
        raise config_mod.ConfigError("--url", None, "", f"must be http://HOST:PORT, got {url!r}")
    return url, token


def _num(v: object, fmt: str = "{:.1f}", unit: str = "") -> str:
    return "–" if v is None else fmt.format(v) + unit


def format_summary(s: dict) -> str:
    """A few lines that say whether it tracks, and if not, why."""
    cam, ref, pms = s["camera"], s["reference"], s["processing_ms"]
    running = f", running config {s['running_config']}" if s.get("running_config") else ""
    lines = [f"movitd {s['version']}: {s['state']}, {'healthy' if s['healthy'] else 'NOT HEALTHY: ' + s['reason']}"
             f" (up {_num(s['uptime_s'], '{:.0f}', ' s')}, markers {s['config_digest']}{running})",
             f"camera     {cam['backend']} {cam['mode'][0]}x{cam['mode'][1]} {cam['state']}, "
             f"{_num(cam['fps'])} of {_num(cam['fps_configured'], '{:g}')} fps, exposure {_num(cam['exposure_us'], '{}', ' us')}, "
             f"gain {_num(cam['gain'], '{:.2f}')}, dropped {cam['dropped_frames']}, skipped {cam['skipped_frames']}"
             + (f", calibration {cam['calibration']}" if cam.get("calibration") else ""),
             f"reference  {'seen' if ref['valid'] else 'NOT SEEN'}, {_num(ref['tracked_pct'], '{:.0f}', ' %')} of 10 s, "
             f"last seen {_num(ref['last_seen_s'], '{:.1f}', ' s')} ago"]
    for kind, objects in (("limbs", s["limbs"]), ("singles", s["singles"])):
        if objects:
            lines.append(f"{kind:<10} " + "  ".join(
                f"{name} {_num(o['tracked_pct'], '{:.0f}', '%')} ({_num(o['last_seen_s'], '{:.1f}', ' s')})"
                for name, o in objects.items()))
    lines.append(f"processing p50 {_num(pms['p50'], '{:.1f}', ' ms')}, p95 {_num(pms['p95'], '{:.1f}', ' ms')}, "
                 f"latency {_num(s['latency_ms'], '{:.1f}', ' ms')}")
    outputs = s.get("outputs") or {}
    for name, c in s["sinks"].items():
        o = outputs.get(name)
        state = "" if o is None else ", delivering" if o["delivering"] else \
            f", DELIVERS NOTHING for {_num(o['since_s'], '{:.1f}', ' s')}: {o['reason']}"
        lines.append(f"output     {name}: sent {c['sent']}, failed {c['failed']}, dropped {c['dropped']}{state}")
    r = s.get("reload")
    if r:
        lines.append(f"reload     {r['at']} ({_num(r['ago_s'], '{:.0f}', ' s')} ago): {r['detail']}")
    pi = s.get("pi") or {}
    if pi.get("cpu_temp_c") is not None or pi.get("throttled"):
        thr = pi.get("throttled")
        flags = [k for k, v in (thr or {}).items() if v is True]
        lines.append(f"pi         {_num(pi.get('cpu_temp_c'), '{:.1f}', ' °C')}"
                     + (f", throttled {thr['raw']}" + (f" ({', '.join(flags)})" if flags else "") if thr else ""))
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    try:
        url, token = _from_config(args)
    except config_mod.ConfigError as e:
        print(f"movitd status: {e}", file=sys.stderr)
        return 2
    request = urllib.request.Request(url + "/status", headers={"Authorization": f"Bearer {token}"} if token else {})
    try:
        with urllib.request.urlopen(request, timeout=args.timeout) as response:
            body = response.read()
    except urllib.error.HTTPError as e:
        print(f"movitd status: {url}/status answered {e.code}: {e.read().decode(errors='replace').strip()}",
              file=sys.stderr)
        return 3
    except (urllib.error.URLError, OSError) as e:
        reason = getattr(e, "reason", e)
        print(f"movitd status: no answer from {url} ({reason}); is movitd running with health enabled?",
              file=sys.stderr)
        return 3
    try:
        doc = json.loads(body)
    except ValueError:
        print(f"movitd status: {url}/status did not answer JSON", file=sys.stderr)
        return 3
    if args.json:
        print(json.dumps(doc, indent=1))
    else:
        try:
            text = format_summary(doc)
        except (KeyError, TypeError, IndexError, AttributeError) as e:
            print(f"movitd status: {url}/status is not a movitd status document (no {e}); "
                  f"is another service on that port?", file=sys.stderr)
            return 3
        print(text)
    return 0 if isinstance(doc, dict) and doc.get("healthy") else 1
