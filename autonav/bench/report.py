"""The report of a results folder (``OUT/report.html``) and the comparison of two folders.

The report is one self-contained HTML file: provenance, rates with 95 % bootstrap intervals
per family, task and controller, matplotlib figures (PNG, embedded), performance profiles,
failure classes with counts and every failed run with the command that reproduces it.
"""

from __future__ import annotations

import base64
import html
import io
import json
import re
from collections import Counter, defaultdict
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from autonav.bench.stats import bootstrap_ci, iqm, paired_difference_ci, performance_profile, probability_of_improvement
from autonav.bench.store import ResultStore, read_rows

Row = Mapping[str, Any]


def _group(r: Row, by: str = "family") -> tuple[str, str, str]:
    key = r[by] if by != "faults" else (r.get("faults") or "none")
    return (str(key), str(r["task"]), str(r.get("controller") or "-"))


def counted(rows: Sequence[Row]) -> list[Row]:
    """Rows that count towards a rate: finished, valid world, and not on the borderline of the truth."""
    return [r for r in rows if r["status"] == "done" and r.get("ok") is not None]


def rates(rows: Sequence[Row], by: str = "family") -> list[dict[str, Any]]:
    """Per (family, stratum or fault set, task, controller): runs, counted, rate right (or success) with its
    95 % interval, and for loops the simulated seconds run.

    The ``family`` key of each entry holds the stratum's name (``by="stratum"``) or the fault set
    (``by="faults"``, loop runs only).
    """
    groups: dict[tuple[str, str, str], list[Row]] = defaultdict(list)
    for r in rows:
        if by == "faults" and r["task"] != "loop":
            continue
        groups[_group(r, by)].append(r)
    out = []
    for (fam, task, ctrl), rs in sorted(groups.items()):
        c = counted(rs)
        x = np.array([1.0 if r["ok"] else 0.0 for r in c])
        rate, lo, hi = bootstrap_ci(x) if len(x) else (float("nan"),) * 3
        d: dict[str, Any] = {
            "family": fam,
            "task": task,
            "controller": ctrl,
            "runs": len(rs),
            "counted": len(c),
            "rate": round(rate, 4),
            "ci95": [round(lo, 4), round(hi, 4)],
            "errors": sum(1 for r in rs if r["status"] in ("error", "timeout")),
            "invalid_worlds": sum(1 for r in rs if r["status"] == "invalid-world"),
            "borderline": sum(1 for r in rs if r["status"] == "done" and r.get("ok") is None),
        }
        if task == "loop":
            sims = [r.get("sim_time_s") for r in rs if r["status"] == "done" and "success" in r]
            known = [float(x) for x in sims if x is not None]
            # Rows from before the metric existed have none: then the sum is unknown, not zero.
            d["simulated_s"] = round(float(np.sum(known)), 1) if len(known) == len(sims) else None
            for k in ("spl", "barn_score"):
                v = [float(r[k]) for r in c if r.get(k) is not None]
                d[f"{k}_mean"] = round(float(np.mean(v)), 4) if v else None
                d[f"{k}_iqm"] = round(iqm(v), 4) if v else None
        if task == "assist":
            done = [r for r in rs if r["status"] == "done" and "success" in r]
            for k in ("time_to_goal_s", "lateral_error_rms_mm", "side_wall_contact_s", "authority_share"):
                v = [float(r[k]) for r in done if r.get(k) is not None]
                d[f"{k}_mean"] = round(float(np.mean(v)), 4) if v else None
            d["forbidden_entries"] = int(sum(int(r.get("forbidden_entries") or 0) for r in done))
            ib = [
                bool(r["inferred_before_last_junction"])
                for r in done
                if r.get("inferred_before_last_junction") is not None
            ]
            d["inferred_before_last_junction"] = round(float(np.mean(ib)), 4) if ib else None
        out.append(d)
    return out


_NUM = re.compile(r"-?\d+(\.\d+)?(e-?\d+)?")
_PATH = re.compile(r"(/[^\s:]+)+")


def failure_class(r: Row) -> str:
    """A short class name for a run that was not right (numbers and paths stripped)."""
    if r["status"] == "timeout":
        return "timeout"
    if r["status"] == "error":
        return "error: " + str(r.get("error") or "").split(":")[0]
    out = str(r.get("outcome") or "")
    if out.startswith("refused"):
        msg = _NUM.sub("N", _PATH.sub("FILE", out))
        return msg[:90]
    if r["task"] == "centerline":
        parts = []
        for k in ("ends", "junctions", "loops"):
            f, t = r.get(f"{k}_found"), r.get(f"{k}_true")
            if f is not None and t is not None and f != t:
                parts.append(f"{'missing' if f < t else 'extra'} {k}")
        return ", ".join(parts) or out
    if r["task"] == "plan":
        if r.get("expected") == "feasible" and not r.get("found"):
            return "feasible goal refused"
        return _NUM.sub("N", out)
    return _NUM.sub("N", out)


def reproduce(r: Row, out: str | Path) -> str:
    """The command that reruns this problem by hand."""
    w = Path(out) / "worlds" / str(r["world_key"])
    if r["task"] == "centerline":
        return f"autonav centerline {w}"
    if r["task"] == "plan":
        return f"autonav plan {w} --start START --goal {r['goal']}"
    if r["task"] == "assist":
        mode, kind = str(r["controller"]).split("/")
        return (
            f"autonav assist {w} --operator sim --mode {mode} --operator-kind {kind} --goal {r['goal']}"
            f" --perception {r['perception']} --seed {r['seed']}"
            f" --operator-noise {float(r.get('operator_noise') or 0.6):g}"
            f" --operator-lag-s {float(r.get('operator_lag_s') or 0.2):g} --max-time {float(r.get('max_time_s') or 60):g}"
        )
    cmd = (
        f"autonav run {w} --goal {r['goal']} --controller {r['controller']} --perception {r['perception']}"
        f" --seed {r['seed']}"
    )
    if r.get("faults"):
        cmd += f" --faults {r['faults']}"
    return cmd


# ----------------------------------------------------------------------------- figures


def _png(fig: Any) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode()


def _figures(rows: Sequence[Row], table: Sequence[Mapping[str, Any]]) -> list[tuple[str, str]]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figs: list[tuple[str, str]] = []
    tasks = [t for t in ("centerline", "plan", "loop", "assist") if any(d["task"] == t for d in table)]
    if not tasks:
        return figs
    fig, axes = plt.subplots(1, len(tasks), figsize=(4.2 * len(tasks), 3.4), squeeze=False)
    for ax, task in zip(axes[0], tasks, strict=True):
        ds = [d for d in table if d["task"] == task and d["counted"]]
        labels = [d["family"] + ("" if d["controller"] == "-" else f" {d['controller']}") for d in ds]
        y = np.array([d["rate"] for d in ds])
        err = np.array([[d["rate"] - d["ci95"][0], d["ci95"][1] - d["rate"]] for d in ds]).T if ds else None
        ax.bar(range(len(ds)), y, yerr=err, capsize=4, color="#4c72b0")
        ax.set_xticks(
            range(len(ds)),
            labels,
            fontsize=8,
            rotation=45 if task in ("loop", "assist") else 0,
            ha="right" if task in ("loop", "assist") else "center",
        )
        ax.set_ylim(0, 1.05)
        ax.set_ylabel("right / success rate (share of runs)")
        ax.set_title(task)
        ax.grid(axis="y", alpha=0.3)
    figs.append(("Rates with 95 % bootstrap intervals", _png(fig)))

    boxes = [
        ("centerline", "mean_dev_rel", "mean deviation (local radii)"),
        ("centerline", "centerline_s", "centerline time (s)"),
        ("plan", "length_ratio", "route length / true shortest"),
        ("loop", "time_to_goal_s", "time to goal (s, simulated)"),
        ("loop", "path_ratio", "path length / true route"),
        ("loop", "lateral_error_rms_mm", "lateral error RMS (mm)"),
        ("assist", "time_to_goal_s", "assist: time to goal (s, simulated)"),
        ("assist", "lateral_error_rms_mm", "assist: lateral error RMS (mm)"),
    ]
    boxes = [b for b in boxes if any(r["task"] == b[0] and r.get(b[1]) is not None for r in rows)]
    if boxes:
        ncol = min(3, len(boxes))
        nrow = -(-len(boxes) // ncol)
        fig, axes = plt.subplots(nrow, ncol, figsize=(5.0 * ncol, 3.8 * nrow), squeeze=False)
        for ax in axes.flat[len(boxes) :]:
            ax.set_visible(False)
        for ax, (task, key, label) in zip(axes.flat, boxes, strict=False):
            groups: dict[str, list[float]] = defaultdict(list)
            for r in rows:
                if r["task"] == task and r.get(key) is not None and r["status"] == "done":
                    name = r["family"] + ("" if task not in ("loop", "assist") else f" {r['controller']}")
                    groups[name].append(float(r[key]))
            names = sorted(groups)
            ax.boxplot([groups[n] for n in names], tick_labels=names)
            ax.tick_params(axis="x", labelsize=8, labelrotation=45 if task in ("loop", "assist") else 0)
            ax.set_ylabel(label)
            ax.set_title(task, fontsize=10)
            ax.grid(axis="y", alpha=0.3)
        fig.tight_layout()
        figs.append(("Distributions per family (box: quartiles, whiskers: 1.5 IQR)", _png(fig)))

    loops = [r for r in rows if r["task"] == "loop" and r["status"] == "done"]
    if loops:
        fig, ax = plt.subplots(figsize=(5, 3.4))
        taus = np.linspace(0, 0.5, 201)
        for ctrl in sorted({str(r["controller"]) for r in loops}):
            s = [float(r.get("barn_score") or 0.0) for r in loops if r["controller"] == ctrl]
            ax.plot(taus, performance_profile(s, taus), label=f"{ctrl} (n={len(s)})")
        ax.set_xlabel("BARN score threshold tau")
        ax.set_ylabel("share of runs with score > tau")
        ax.legend(loc="lower left", fontsize=8)
        ax.grid(alpha=0.3)
        figs.append(("Performance profile of the closed loop (BARN score)", _png(fig)))
    cls = [r for r in rows if r["task"] == "centerline" and r.get("max_dev_rel") is not None]
    if cls:
        fig, ax = plt.subplots(figsize=(5, 3.4))
        taus = np.linspace(0, 2, 101)
        for fam in sorted({str(r["family"]) for r in cls}):
            s = [-float(r["max_dev_rel"]) for r in cls if r["family"] == fam]
            ax.plot(taus, performance_profile(s, -taus), label=f"{fam} (n={len(s)})")
        ax.set_xlabel("max deviation threshold (local radii)")
        ax.set_ylabel("share of centerlines within it")
        ax.legend(loc="lower right", fontsize=8)
        ax.grid(alpha=0.3)
        figs.append(("Centerline accuracy profile (worlds the loader accepted)", _png(fig)))
    return figs


# ----------------------------------------------------------------------------- report


def _table(head: Sequence[str], body: Sequence[Sequence[Any]]) -> str:
    th = "".join(f"<th>{html.escape(str(h))}</th>" for h in head)
    trs = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in row) + "</tr>" for row in body)
    return f"<table><tr>{th}</tr>{trs}</table>"


def failure_classes(rows: Sequence[Row]) -> list[dict[str, Any]]:
    c = Counter(
        (r["task"], r["family"], failure_class(r))
        for r in rows
        if r["status"] in ("error", "timeout") or (r["status"] == "done" and r.get("ok") is False)
    )
    return [{"task": t, "family": f, "class": k, "count": n} for (t, f, k), n in c.most_common()]


def summarize(out: str | Path) -> dict[str, Any]:
    """The report's figures as data (``bench report --json``)."""
    rows = read_rows(out)
    return {
        "out": str(out),
        "runs": len(rows),
        "rates": rates(rows),
        "rates_by_stratum": rates(rows, "stratum"),
        "rates_by_faults": rates(rows, "faults"),
        "controllers": controller_pairs(rows),
        "failure_classes": failure_classes(rows),
    }


def write_report(out: str | Path) -> Path:
    """Write ``OUT/report.html`` and return its path."""
    rows = read_rows(out)
    st = ResultStore(out, writer=False)
    try:
        exps = st.experiments()
    finally:
        st.close()
    table = rates(rows)
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'><title>autonav bench report</title><style>"
        "body{font-family:sans-serif;margin:2em;max-width:1400px}table{border-collapse:collapse;margin:1em 0}"
        "td,th{border:1px solid #ccc;padding:3px 7px;font-size:13px;text-align:left}th{background:#eee}"
        "img{max-width:100%}code{font-size:12px}</style></head><body>",
        f"<h1>autonav bench report: {html.escape(str(out))}</h1>",
        f"<p>{len(rows)} runs. Rates count finished runs on valid worlds; runs on the borderline of the truth "
        "(robot size within one voxel of the largest that fits) are left out and counted apart.</p>",
        "<h2>Experiments (provenance)</h2>",
        _table(
            [
                "id",
                "suite",
                "started",
                "seconds",
                "executor",
                "workers",
                "commit",
                "host",
                "cpus",
                "python",
                "new",
                "failed",
            ],
            [
                [
                    e["id"],
                    e["name"],
                    e["started"],
                    e["seconds"],
                    e["executor"],
                    e["workers"],
                    e["git_commit"],
                    e["host"],
                    e["cpu_count"],
                    e["python"],
                    e["new"],
                    e["failed"],
                ]
                for e in exps
            ],
        ),
        "<details><summary>package versions</summary><pre>"
        + html.escape(json.dumps(json.loads(exps[-1]["versions"]) if exps else {}, indent=1))
        + "</pre></details>",
        "<h2>Rates per family, task and controller</h2>",
        _table(
            [
                "family",
                "task",
                "controller",
                "runs",
                "counted",
                "rate",
                "95 % CI",
                "SPL mean",
                "BARN IQM",
                "errors",
                "invalid worlds",
                "borderline",
            ],
            [
                [
                    d["family"],
                    d["task"],
                    d["controller"],
                    d["runs"],
                    d["counted"],
                    d["rate"],
                    f"[{d['ci95'][0]}, {d['ci95'][1]}]",
                    d.get("spl_mean", ""),
                    d.get("barn_score_iqm", ""),
                    d["errors"],
                    d["invalid_worlds"],
                    d["borderline"],
                ]
                for d in table
            ],
        ),
    ]
    parts.append("<h2>Rates per stratum (the suite's world entries)</h2>")
    parts.append(
        _table(
            [
                "stratum",
                "task",
                "controller",
                "runs",
                "counted",
                "rate",
                "95 % CI",
                "errors",
                "invalid worlds",
                "borderline",
            ],
            [
                [
                    d["family"],
                    d["task"],
                    d["controller"],
                    d["runs"],
                    d["counted"],
                    d["rate"],
                    f"[{d['ci95'][0]}, {d['ci95'][1]}]",
                    d["errors"],
                    d["invalid_worlds"],
                    d["borderline"],
                ]
                for d in rates(rows, "stratum")
            ],
        )
    )
    by_faults = rates(rows, "faults")
    if any(d["family"] != "none" for d in by_faults):
        parts.append("<h2>Closed loop per fault set</h2>")
        parts.append(
            _table(
                ["faults", "controller", "runs", "counted", "success", "95 % CI", "simulated s", "SPL mean", "errors"],
                [
                    [
                        d["family"],
                        d["controller"],
                        d["runs"],
                        d["counted"],
                        d["rate"],
                        f"[{d['ci95'][0]}, {d['ci95'][1]}]",
                        d["simulated_s"],
                        d.get("spl_mean", ""),
                        d["errors"],
                    ]
                    for d in by_faults
                ],
            )
        )
    pairs = controller_pairs(rows)
    if pairs:
        parts.append("<h2>Controllers on the same loop problems (paired)</h2>")
        parts.append(
            _table(
                [
                    "family",
                    "A",
                    "B",
                    "problems",
                    "success A",
                    "success B",
                    "B - A",
                    "95 % CI",
                    "P(B's BARN score > A's)",
                ],
                [
                    [
                        d["family"],
                        d["a"],
                        d["b"],
                        d["problems"],
                        d["success_a"],
                        d["success_b"],
                        d["difference"],
                        f"[{d['ci95'][0]}, {d['ci95'][1]}]",
                        d["p_b_better"],
                    ]
                    for d in pairs
                ],
            )
        )
    for title, png in _figures(rows, table):
        parts.append(f"<h2>{html.escape(title)}</h2><img src='data:image/png;base64,{png}'>")
    parts.append("<h2>Failure classes</h2>")
    parts.append(
        _table(
            ["task", "family", "class", "count"],
            [[d["task"], d["family"], d["class"], d["count"]] for d in failure_classes(rows)],
        )
    )
    bad = [r for r in rows if r["status"] in ("error", "timeout") or (r["status"] == "done" and r.get("ok") is False)]
    parts.append(f"<h2>Failed runs ({len(bad)})</h2>")
    parts.append(
        _table(
            ["problem", "task", "family", "stratum", "outcome", "reproduce"],
            [
                [r["problem_id"], r["task"], r["family"], r["stratum"], str(r.get("outcome"))[:160], reproduce(r, out)]
                for r in bad
            ],
        )
    )
    parts.append("</body></html>")
    path = Path(out) / "report.html"
    path.write_text("\n".join(parts), encoding="utf-8")
    return path


# ----------------------------------------------------------------------------- compare


def compare(out_a: str | Path, out_b: str | Path) -> dict[str, Any]:
    """B against A on the problems both ran: per (family, task, controller), rate A, rate B, B - A with a
    paired 95 % interval, and the probability that B's score beats A's on a problem.

    The score is ``ok`` (right / success) for centerline and plan, the BARN score for loops.
    """
    a = {r["problem_id"]: r for r in read_rows(out_a)}
    b = {r["problem_id"]: r for r in read_rows(out_b)}
    shared = sorted(set(a) & set(b))
    groups: dict[tuple[str, str, str], list[str]] = defaultdict(list)
    for pid in shared:
        if a[pid]["status"] == "done" and b[pid]["status"] == "done" and None not in (a[pid]["ok"], b[pid]["ok"]):
            groups[_group(a[pid])].append(pid)

    def score(r: Row) -> float:
        if r["task"] == "loop":
            return float(r.get("barn_score") or 0.0)
        return 1.0 if r["ok"] else 0.0

    out = []
    for (fam, task, ctrl), ids in sorted(groups.items()):
        xa = np.array([1.0 if a[i]["ok"] else 0.0 for i in ids])
        xb = np.array([1.0 if b[i]["ok"] else 0.0 for i in ids])
        d, lo, hi = paired_difference_ci(xa, xb)
        sa, sb = np.array([score(a[i]) for i in ids]), np.array([score(b[i]) for i in ids])
        # Paired: the share of problems where B scores higher (ties a half).
        p_imp = float(np.mean((sb > sa) + 0.5 * (sb == sa)))
        out.append(
            {
                "family": fam,
                "task": task,
                "controller": ctrl,
                "problems": len(ids),
                "rate_a": round(float(xa.mean()), 4),
                "rate_b": round(float(xb.mean()), 4),
                "difference": round(d, 4),
                "ci95": [round(lo, 4), round(hi, 4)],
                "p_improvement": round(p_imp, 4),
                "p_improvement_unpaired": round(probability_of_improvement(sb, sa), 4),
            }
        )
    return {
        "a": str(out_a),
        "b": str(out_b),
        "shared_problems": len(shared),
        "only_a": len(set(a) - set(b)),
        "only_b": len(set(b) - set(a)),
        "groups": out,
    }


def controller_pairs(rows: Sequence[Row]) -> list[dict[str, Any]]:
    """Controllers against each other on the same loop problems (same world, goal, seed, faults, perception).

    Per family and pair (A, B): success rates, B - A with a paired 95 % interval, and the share of
    problems where B's BARN score beats A's (ties a half).
    """
    by: dict[tuple, dict[str, Row]] = defaultdict(dict)
    for r in rows:
        if r["task"] == "loop" and r["status"] == "done" and r.get("ok") is not None:
            key = (r["family"], r["world_key"], r["goal"], r["seed"], r["faults"], r["perception"])
            by[key][str(r["controller"])] = r
    ctrls = sorted({c for d in by.values() for c in d})
    out = []
    for i, ca in enumerate(ctrls):
        for cb in ctrls[i + 1 :]:
            for fam in sorted({k[0] for k in by} | {"all"}):
                pairs = [(d[ca], d[cb]) for k, d in by.items() if ca in d and cb in d and fam in ("all", k[0])]
                if not pairs:
                    continue
                xa = np.array([1.0 if p[0]["ok"] else 0.0 for p in pairs])
                xb = np.array([1.0 if p[1]["ok"] else 0.0 for p in pairs])
                d, lo, hi = paired_difference_ci(xa, xb)
                sa = np.array([float(p[0].get("barn_score") or 0) for p in pairs])
                sb = np.array([float(p[1].get("barn_score") or 0) for p in pairs])
                out.append(
                    {
                        "family": fam,
                        "a": ca,
                        "b": cb,
                        "problems": len(pairs),
                        "success_a": round(float(xa.mean()), 4),
                        "success_b": round(float(xb.mean()), 4),
                        "difference": round(d, 4),
                        "ci95": [round(lo, 4), round(hi, 4)],
                        "p_b_better": round(float(np.mean((sb > sa) + 0.5 * (sb == sa))), 4),
                    }
                )
    return out
