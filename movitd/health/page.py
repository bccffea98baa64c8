"""GET /: the set-up page. The live view and the numbers, refreshing, for aiming the camera and the lights.

The numbers are rendered into the HTML on the server too, so the page says something useful even
before its script runs (or with scripts off); the script then polls /status once a second and
reloads the view image as soon as the previous one has arrived (never more than one in flight).
"""

from __future__ import annotations

import html


def _fmt(v: object, unit: str = "") -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        v = f"{v:.1f}"
    return f"{v}{unit}"


def _sink_text(c: dict, o: dict | None) -> str:
    """An output's counters and, for one health requires, whether it delivers (and if not, why). The
    page's script (_SCRIPT) writes the same text."""
    text = f"sent {c['sent']}, failed {c['failed']}, dropped {c['dropped']}"
    if o is None:
        return text
    return text + (", delivering" if o["delivering"] else f", DELIVERS NOTHING for {_fmt(o['since_s'], ' s')}: {o['reason']}")


def _rows(status: dict) -> str:
    cam, ref, pms = status["camera"], status["reference"], status["processing_ms"]
    pi = status.get("pi") or {}
    thr = pi.get("throttled")
    rows = [
        ("state", "state", status["state"]),
        ("health", "reason", status["reason"]),
        ("camera", "camera", f"{cam['backend']} {cam['mode'][0]}x{cam['mode'][1]}, {cam['state']}"),
        ("fps", "fps", f"{_fmt(cam['fps'])} of {_fmt(cam['fps_configured'])}"),
        ("exposure / gain", "exposure", f"{_fmt(cam['exposure_us'], ' us')} / "
                                        f"{'–' if cam['gain'] is None else format(cam['gain'], '.2f')}"),
        ("frames dropped / missed", "dropped", f"{cam['dropped_frames']} / {cam['skipped_frames']}"),
        ("processing ms p50 / p95", "processing", f"{_fmt(pms['p50'])} / {_fmt(pms['p95'])}"),
        ("reference", "reference", f"{'seen' if ref['valid'] else 'NOT SEEN'}, {_fmt(ref['tracked_pct'], ' %')} "
                                   f"of 10 s, last {_fmt(ref['last_seen_s'], ' s')} ago"),
    ]
    for name, o in list(status["limbs"].items()) + list(status["singles"].items()):
        rows.append((name, f"obj-{name}", f"{_fmt(o['tracked_pct'], ' %')} of 10 s, last {_fmt(o['last_seen_s'], ' s')} ago"))
    outputs = status.get("outputs") or {}
    for name, c in status["sinks"].items():
        rows.append((name, f"sink-{name}", _sink_text(c, outputs.get(name))))
    reload = status.get("reload")
    rows.append(("last reload", "reload", "–" if not reload else f"{reload['at']}: {reload['detail']}"))
    rows.append(("CPU temperature", "cpu_temp", _fmt(pi.get("cpu_temp_c"), " °C")))
    if thr is not None:
        now = [k for k in ("under_voltage", "arm_freq_capped", "throttled", "soft_temp_limit") if thr.get(k)]
        rows.append(("throttling", "throttled", f"{thr['raw']}: {', '.join(now) if now else 'none now'}"))
    rows.append(("uptime / version", "uptime", f"{_fmt(status['uptime_s'], ' s')}, movitd {status['version']}, "
                                               f"markers {status['config_digest']}, config {status.get('running_config')}"))
    return "\n".join(f'<tr><th>{html.escape(label)}</th><td data-key="{html.escape(key)}">{html.escape(str(value))}</td></tr>'
                     for label, key, value in rows)


_SCRIPT = r"""
const token = new URLSearchParams(location.search).get("token");
const q = token ? "token=" + encodeURIComponent(token) : "";
const f1 = v => v === null || v === undefined ? "–" : (typeof v === "number" && !Number.isInteger(v) ? v.toFixed(1) : String(v));
function set(key, text) { const el = document.querySelector(`td[data-key="${CSS.escape(key)}"]`); if (el) el.textContent = text; }
async function poll() {
  try {
    const r = await fetch("/status" + (q ? "?" + q : ""), {cache: "no-store"});
    const s = await r.json();
    const c = s.camera, ref = s.reference, p = s.processing_ms;
    document.body.dataset.state = s.state;
    set("state", s.state); set("reason", s.reason);
    set("camera", `${c.backend} ${c.mode[0]}x${c.mode[1]}, ${c.state}`);
    set("fps", `${f1(c.fps)} of ${f1(c.fps_configured)}`);
    set("exposure", `${f1(c.exposure_us)} us / ${c.gain === null ? "–" : c.gain.toFixed(2)}`);
    set("dropped", `${c.dropped_frames} / ${c.skipped_frames}`);
    set("processing", `${f1(p.p50)} / ${f1(p.p95)}`);
    set("reference", `${ref.valid ? "seen" : "NOT SEEN"}, ${f1(ref.tracked_pct)} % of 10 s, last ${f1(ref.last_seen_s)} s ago`);
    for (const [n, o] of Object.entries({...s.limbs, ...s.singles}))
      set("obj-" + n, `${f1(o.tracked_pct)} % of 10 s, last ${f1(o.last_seen_s)} s ago`);
    for (const [n, k] of Object.entries(s.sinks)) {
      const o = (s.outputs || {})[n];
      set("sink-" + n, `sent ${k.sent}, failed ${k.failed}, dropped ${k.dropped}` +
          (!o ? "" : o.delivering ? ", delivering" : `, DELIVERS NOTHING for ${f1(o.since_s)} s: ${o.reason}`));
    }
    set("reload", s.reload ? `${s.reload.at}: ${s.reload.detail}` : "–");
    if (s.pi) set("cpu_temp", s.pi.cpu_temp_c === null ? "–" : `${f1(s.pi.cpu_temp_c)} °C`);
    set("uptime", `${f1(s.uptime_s)} s, movitd ${s.version}, markers ${s.config_digest}, config ${s.running_config}`);
    document.getElementById("updated").textContent = new Date().toLocaleTimeString();
    document.body.dataset.polls = String(Number(document.body.dataset.polls || 0) + 1);
  } catch (e) { document.getElementById("updated").textContent = "no answer: " + e; }
  setTimeout(poll, 1000);
}
const view = document.getElementById("view");
view.addEventListener("load", () => {
  document.body.dataset.views = String(Number(document.body.dataset.views || 0) + 1);
  setTimeout(() => { view.src = "/view.jpg?" + (q ? q + "&" : "") + "t=" + Date.now(); }, 250);
});
view.addEventListener("error", () => setTimeout(() => { view.src = "/view.jpg?" + (q ? q + "&" : "") + "t=" + Date.now(); }, 1000));
setTimeout(poll, 1000);
"""

_STYLE = """
body { font: 14px system-ui, sans-serif; margin: 12px; background: #111; color: #ddd; }
main { display: grid; grid-template-columns: minmax(0, 800px) minmax(300px, 1fr); gap: 16px; align-items: start; }
@media (max-width: 900px) { main { grid-template-columns: 1fr; } }
img { width: 100%; height: auto; border: 1px solid #444; background: #000; }
table { border-collapse: collapse; }
th { text-align: left; padding: 2px 12px 2px 0; color: #999; font-weight: normal; }
td { padding: 2px 0; font-variant-numeric: tabular-nums; }
body[data-state="tracking"] h1 span { color: #5d5; }
h1 span { color: #fb3; }
a { color: #8cf; }
"""


def render(status: dict, token: str | None = None) -> str:
    """The whole page, with `status` (a /status document) already filled in."""
    suffix = f"?token={html.escape(token)}" if token else ""
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><meta name="viewport" content="width=device-width">
<title>movitd: {html.escape(status['state'])}</title><style>{_STYLE}</style></head>
<body data-state="{html.escape(status['state'])}">
<h1>movitd <span>{html.escape(status['state'])}</span></h1>
<main>
<img id="view" src="/view.jpg{suffix}" alt="live camera view (no frame yet)">
<div><table id="numbers">
{_rows(status)}
</table><p>updated <span id="updated">at page load</span> · <a href="/status{suffix}">/status</a> ·
<a href="/metrics{suffix}">/metrics</a> · <a href="/healthz{suffix}">/healthz</a></p></div>
</main>
<script>{_SCRIPT}</script>
</body></html>
"""
