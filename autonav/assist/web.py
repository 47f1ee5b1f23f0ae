"""The operator page: the live twin, keyboard and gamepad, deadman, mode, goal, speed, posterior.

:class:`WebOperator` serves one page and a small JSON API over HTTP on 127.0.0.1 (another
address only when asked) from a daemon thread; it is an operator source like any other
(:class:`~autonav.assist.operators.ApiOperator`), so every command goes through the arbiter,
the actuation map's limits and the supervisor.

API (all JSON):

- ``GET /`` the page; ``GET /state``: time, mode, goal posterior, inferred goal, authority,
  who is in charge, the fixture acting, the deadman, the speed limit, the candidates;
- ``POST /input`` ``{"velocity_mm_s": [x, y, z], "deadman": bool}`` (the page sends it at
  30 Hz while the deadman is held and at once on release; a command older than the
  timeout counts as released, so a closed tab stops the robot);
- ``POST /mode`` ``{"mode": "teleop" | "assist" | "auto"}``, ``POST /goal`` ``{"goal": NAME}``,
  ``POST /speed`` ``{"speed_limit_mm_s": F}``: applied at the next frame.

A bad request gets 400 with the reason (``{"error": ...}``) and changes nothing.
"""

from __future__ import annotations

import json
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import numpy as np

from autonav.assist.operators import ApiOperator, parse_command
from autonav.errors import SettingsError

MAX_BODY_BYTES = 4096


class WebOperator(ApiOperator):
    """The operator page's server (see the module docstring); ``url`` once constructed.

    Parameters
    ----------
    arbiter : AssistArbiter or None
        Whose state the page shows and whose mode, goal and speed it sets (attach later with
        :meth:`attach` when the arbiter is built after the server).
    twin_url : str or None
        The live twin's meshcat page, shown beside the controls.
    host : str
        Address to bind (127.0.0.1: this machine only).
    port : int
        0 picks a free one.
    timeout_s : float
        A command older than this counts as a released deadman, s.
    """

    def __init__(
        self,
        arbiter: Any = None,
        twin_url: str | None = None,
        host: str = "127.0.0.1",
        port: int = 0,
        timeout_s: float = 0.3,
    ) -> None:
        super().__init__(timeout_s)
        self.arbiter = arbiter
        self.twin_url = twin_url
        self.finished: dict[str, Any] | None = None
        self.rejected = 0
        op = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *_: object) -> None:  # no access log on the user's terminal
                return None

            def _send(self, code: int, body: bytes, ctype: str) -> None:
                self.send_response(code)
                self.send_header("Content-Type", ctype)
                self.send_header("Cache-Control", "no-store")
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)

            def _json(self, code: int, obj: Any) -> None:
                self._send(code, json.dumps(obj).encode(), "application/json")

            def do_GET(self) -> None:  # noqa: N802 - http.server's name
                if self.path in ("/", "/index.html"):
                    self._send(200, op.page().encode(), "text/html; charset=utf-8")
                elif self.path == "/state":
                    self._json(200, op.state_json())
                else:
                    self._json(404, {"error": f"no page {self.path}"})

            def do_POST(self) -> None:  # noqa: N802
                try:
                    n = int(self.headers.get("Content-Length") or 0)
                    if n > MAX_BODY_BYTES:
                        raise SettingsError(f"request body over {MAX_BODY_BYTES} bytes")
                    op.handle(self.path, self.rfile.read(n))
                except SettingsError as exc:
                    op.rejected += 1
                    self._json(400, {"error": str(exc)})
                    return
                except Exception as exc:  # noqa: BLE001 - a bug must not kill the page's server
                    op.rejected += 1
                    self._json(500, {"error": f"{type(exc).__name__}: {exc}"})
                    return
                self._json(200, {"ok": True})

        self._server = ThreadingHTTPServer((host, int(port)), Handler)
        self._server.daemon_threads = True
        self.host, self.port = host, int(self._server.server_address[1])
        self.url = f"http://{host}:{self.port}/"
        self._thread = threading.Thread(target=self._server.serve_forever, name="autonav-operator-page", daemon=True)
        self._thread.start()

    def attach(self, arbiter: Any) -> None:
        """The arbiter the page shows and sets."""
        self.arbiter = arbiter

    def handle(self, path: str, body: bytes) -> None:
        """One POST (raises SettingsError naming what is wrong)."""
        if path == "/input":
            v, dead = parse_command(body)
            self.send(v, dead)
            return
        try:
            msg = json.loads(body or b"{}")
        except (ValueError, UnicodeDecodeError) as exc:
            raise SettingsError(f"request is not JSON: {exc}") from None
        if not isinstance(msg, dict):
            raise SettingsError("request must be a JSON object")
        if self.arbiter is None:
            raise SettingsError("the run has not started yet")
        if path == "/mode":
            self.arbiter.request(mode=str(msg.get("mode")))
        elif path == "/goal":
            self.arbiter.request(goal=str(msg.get("goal")))
        elif path == "/speed":
            speed = msg.get("speed_limit_mm_s")
            if isinstance(speed, bool) or not isinstance(speed, (int, float)):
                raise SettingsError(f'"speed_limit_mm_s" must be a number (mm/s), got {speed!r}')
            self.arbiter.request(speed_limit_mm_s=float(speed))
        else:
            raise SettingsError(f"no action {path}")

    def state_json(self) -> dict[str, Any]:
        """What the page shows (``GET /state``)."""
        a = self.arbiter
        out: dict[str, Any] = {"t_s": round(self._t_now, 3), "finished": self.finished}
        if a is None:
            return {**out, "mode": None}
        st = a.state
        return {
            **out,
            "mode": a.mode,
            "speed_limit_mm_s": a.s.speed_limit_mm_s,
            "candidates": list(a.posterior.names),
            "closed": [f"{g.name} ({g.why})" for g in a.map.gates],
            "posterior": dict(st.posterior),
            "goal_inferred": st.goal_inferred,
            "auto_goal": a.auto_goal,
            "authority": round(float(st.authority), 3),
            "in_charge": st.in_charge,
            "fixture": st.fixture,
            "deadman": bool(st.deadman),
            "operator_mm_s": [round(float(x), 3) for x in np.asarray(st.operator_mm_s)],
            "command_mm_s": [round(float(x), 3) for x in np.asarray(st.command_mm_s)],
        }

    def page(self) -> str:
        """The operator page (self-contained: no file or script from elsewhere)."""
        twin = (
            f'<iframe id="twin" src="{self.twin_url}" title="live twin"></iframe>'
            if self.twin_url
            else '<div id="twin">no live twin (run with --view)</div>'
        )
        return _PAGE.replace("{{TWIN}}", twin)

    def close(self) -> None:
        """Stop serving (the port is freed)."""
        self._server.shutdown()
        self._server.server_close()


_PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>autonav assist: operator</title>
<style>
body{margin:0;font:14px system-ui,sans-serif;background:#1d2026;color:#e8e8e8;display:flex;height:100vh}
#twin{flex:1;border:0;background:#000;display:flex;align-items:center;justify-content:center}
#panel{width:330px;padding:12px;overflow:auto;box-sizing:border-box}
h1{font-size:16px;margin:0 0 8px}
.row{margin:8px 0}
button{background:#39404d;color:#eee;border:1px solid #555;padding:5px 9px;border-radius:3px;cursor:pointer}
button.on{background:#2f7d4f;border-color:#4c4}
#dead{padding:10px;text-align:center;font-weight:bold;border-radius:4px;background:#7a2323}
#dead.held{background:#2f7d4f}
.bar{height:14px;background:#2a2f38;margin:2px 0;position:relative}
.bar div{height:100%;background:#d4a72c}
.bar span{position:absolute;left:4px;top:0;font-size:11px;color:#fff}
#err{color:#f88;min-height:1em}
kbd{background:#333;border:1px solid #666;border-radius:3px;padding:0 3px}
</style></head><body>
{{TWIN}}
<div id="panel">
<h1>autonav assist</h1>
<div id="dead">DEADMAN RELEASED: hold <kbd>Space</kbd> (or gamepad A / RT)</div>
<div class="row">Mode:
 <button data-mode="teleop">teleop</button><button data-mode="assist">assist</button><button data-mode="auto">auto</button></div>
<div class="row">Goal (auto): <select id="goal"></select></div>
<div class="row">Speed limit <input id="speed" type="range" min="0.5" max="20" step="0.5"> <span id="speedv"></span> mm/s</div>
<div class="row">Steer: <kbd>W</kbd><kbd>A</kbd><kbd>S</kbd><kbd>D</kbd> or arrows (x, y), <kbd>R</kbd>/<kbd>F</kbd> (z); gamepad left stick</div>
<div class="row">t = <span id="t">-</span> s; in charge: <b id="charge">-</b></div>
<div class="row">Assist authority <div class="bar"><div id="auth" style="width:0"></div><span id="authv"></span></div></div>
<div class="row">Fixture: <span id="fix">-</span></div>
<div class="row">Goal posterior (inferred: <b id="inferred">-</b>)<div id="post"></div></div>
<div class="row" id="closed"></div>
<div id="err"></div>
</div>
<script>
"use strict";
const keys = new Set(); let held = false, lastSent = 0, speed = 8, state = null;
const post = (path, obj) => fetch(path, {method: "POST", headers: {"Content-Type": "application/json"},
  body: JSON.stringify(obj)}).then(r => r.json()).then(j => { document.getElementById("err").textContent = j.error || ""; })
  .catch(e => { document.getElementById("err").textContent = "no connection: " + e; });
function stick() {
  let x = 0, y = 0, z = 0, dead = keys.has(" ");
  if (keys.has("w") || keys.has("arrowup")) y += 1;
  if (keys.has("s") || keys.has("arrowdown")) y -= 1;
  if (keys.has("d") || keys.has("arrowright")) x += 1;
  if (keys.has("a") || keys.has("arrowleft")) x -= 1;
  if (keys.has("r")) z += 1;
  if (keys.has("f")) z -= 1;
  for (const gp of (navigator.getGamepads ? navigator.getGamepads() : [])) {
    if (!gp) continue;
    const ax = Math.abs(gp.axes[0]) > 0.12 ? gp.axes[0] : 0, ay = Math.abs(gp.axes[1]) > 0.12 ? gp.axes[1] : 0;
    x += ax; y -= ay;
    if ((gp.buttons[0] && gp.buttons[0].pressed) || (gp.buttons[7] && gp.buttons[7].value > 0.5)) dead = true;
  }
  const n = Math.hypot(x, y, z); if (n > 1) { x /= n; y /= n; z /= n; }
  return {v: [x * speed, y * speed, z * speed], dead};
}
function tick(now) {
  const s = stick();
  if (s.dead !== held) { held = s.dead; post("/input", {velocity_mm_s: s.v, deadman: held}); lastSent = now; }
  else if (held && now - lastSent > 33) { post("/input", {velocity_mm_s: s.v, deadman: true}); lastSent = now; }
  const d = document.getElementById("dead");
  d.className = held ? "held" : ""; d.textContent = held ? "DEADMAN HELD" : "DEADMAN RELEASED: hold Space (or gamepad A / RT)";
  requestAnimationFrame(tick);
}
addEventListener("keydown", e => { if (e.target.tagName === "SELECT" || e.target.tagName === "INPUT") return;
  keys.add(e.key.toLowerCase()); if (e.key === " " || e.key.startsWith("Arrow")) e.preventDefault(); });
addEventListener("keyup", e => keys.delete(e.key.toLowerCase()));
addEventListener("blur", () => keys.clear());  // a lost focus releases the deadman
for (const b of document.querySelectorAll("button[data-mode]")) b.onclick = () => post("/mode", {mode: b.dataset.mode});
document.getElementById("goal").onchange = e => post("/goal", {goal: e.target.value});
document.getElementById("speed").oninput = e => { speed = +e.target.value; document.getElementById("speedv").textContent = speed;
  post("/speed", {speed_limit_mm_s: speed}); };
function show(s) {
  state = s; document.getElementById("t").textContent = s.t_s.toFixed(1);
  if (!s.mode) return;
  for (const b of document.querySelectorAll("button[data-mode]")) b.className = b.dataset.mode === s.mode ? "on" : "";
  const sel = document.getElementById("goal");
  if (sel.options.length !== s.candidates.length) sel.innerHTML = s.candidates.map(c => `<option>${c}</option>`).join("");
  if (s.auto_goal && document.activeElement !== sel) sel.value = s.auto_goal;
  const sp = document.getElementById("speed");
  if (document.activeElement !== sp) { sp.value = s.speed_limit_mm_s; speed = s.speed_limit_mm_s;
    document.getElementById("speedv").textContent = speed; }
  document.getElementById("charge").textContent = s.in_charge;
  document.getElementById("auth").style.width = (100 * s.authority) + "%";
  document.getElementById("authv").textContent = (100 * s.authority).toFixed(0) + " %";
  document.getElementById("fix").textContent = s.fixture || "none";
  document.getElementById("inferred").textContent = s.goal_inferred || "-";
  document.getElementById("post").innerHTML = Object.entries(s.posterior).map(([k, p]) =>
    `<div class="bar"><div style="width:${100 * p}%"></div><span>${k} ${(100 * p).toFixed(0)} %</span></div>`).join("");
  document.getElementById("closed").textContent = s.closed.length ? "Closed: " + s.closed.join(", ") : "";
  if (s.finished) document.getElementById("err").textContent = "run ended: " + s.finished.reason;
}
setInterval(() => fetch("/state").then(r => r.json()).then(show).catch(() => {}), 100);
requestAnimationFrame(tick);
</script></body></html>
"""
