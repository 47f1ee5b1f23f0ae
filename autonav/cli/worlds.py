"""``autonav worlds`` and ``autonav show``."""

from __future__ import annotations

import argparse
from typing import Any

from autonav.cli.common import EXIT_OK, emit


def cmd_worlds(a: argparse.Namespace) -> int:
    from autonav.world import list_world_ids, resolve_world

    rows = [resolve_world(i).summary() for i in list_world_ids()]
    if a.json:
        emit(rows)
    else:
        for r in rows:
            m = r["mesh"]
            print(
                f"{r['id']:<12} {r['robot']['kind']:<5} d={r['robot']['diameter_mm']:g} mm  "
                f"start={r['start']['name']}  goals={','.join(r['goals'])}  "
                f"faces={m['faces']} volume={m['volume_mm3']:.0f} mm^3"
            )
    return EXIT_OK


def cmd_show(a: argparse.Namespace) -> int:
    from autonav.world import resolve_world

    w = resolve_world(a.world)
    s = w.summary()
    if a.view or a.html:
        import sys
        import threading

        from autonav.fileio import check_writable, write_text_atomic
        from autonav.viz.meshcat_twin import TwinView

        if a.html:
            check_writable(a.html, "--html")
        view = TwinView(w, host=a.host)
        try:
            sys.stderr.write(f"autonav show: meshcat server listening on {view.url}\n")
            if a.html:
                write_text_atomic(a.html, view.static_html(), "--html")
                s["html"] = str(a.html)
            if a.view:
                s["url"] = view.url
                if not a.json:
                    print(f"meshcat: {view.url}  (Ctrl-C to close)", flush=True)
                else:
                    emit(s)
                    sys.stdout.flush()
                try:
                    threading.Event().wait()
                except KeyboardInterrupt:
                    return EXIT_OK  # the CLI turns a received signal into exit 130 / 143
        finally:
            view.close()
    if a.json:
        emit(s)
    else:
        print(f"{w.id}: {w.title}")
        print(f"  {w.description}")
        r = s["robot"]
        print(f"  robot: {r['kind']}, diameter {r['diameter_mm']:g} mm, length {r['length_mm']:g} mm")
        print(f"  start: {w.start.name} {list(w.start.position_mm)} mm")
        for g in w.goals:
            print(f"  goal:  {g.name} {list(g.position_mm)} mm")
        for f in w.fiducials:
            print(f"  fiducial: {f.name} {list(f.position_mm)} mm")
        m = s["mesh"]
        print(
            f"  lumen: {m['faces']} faces, watertight={m['watertight']}, volume {m['volume_mm3']:.1f} mm^3, "
            f"{m['components']} component(s)"
        )
        for rep in m["repairs"]:
            print(f"  repaired: {rep}")
        if a.html:
            print(f"  wrote {a.html}")
    return EXIT_OK


def register(sub: Any) -> None:
    p = sub.add_parser("worlds", help="list the built-in worlds")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_worlds)

    p = sub.add_parser("show", help="summarize a world; --view opens it in meshcat")
    p.add_argument("world", help="world id (maze-v1) or path to a world.toml")
    p.add_argument("--json", action="store_true")
    p.add_argument("--view", action="store_true", help="serve the twin in meshcat (on --host)")
    p.add_argument(
        "--host", default="127.0.0.1", help="address the twin's server binds (default 127.0.0.1, this machine only)"
    )
    p.add_argument("--html", metavar="FILE", help="write meshcat's self-contained static page")
    p.set_defaults(func=cmd_show)
