#!/usr/bin/env python3
"""The table of every capture of a batch folder (scripts/batch.sh --out DIR), and DIR/index.html linking each
capture's report page.

  scripts/batch-summary.py DIR [--json] [--no-html]

Per capture: status (ok, failed, queued, running, interrupted, missing: never run), wall time, peak memory (of the
whole chain, and of its `hlr run` beside the plan's estimate of it), images and pixels, mesh vertices, RMSE x100 against ground truth where the workspace has
one (hlr synth workspaces: ground_truth/; the mean over the views, as `hlr eval` scores it) and, for a capture that
failed, its error. The captures are the manifest's, as the last batch.sh run parsed it (DIR/batch/captures.json),
and any other status record under DIR/batch/status/. Exits 1 when any capture is not ok (failed, interrupted or
never run), 0 otherwise (queued and running count as not failed). Standard library only.
"""

from __future__ import annotations

import argparse
import html
import json
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import batch_records as rec  # noqa: E402


def rows(out: Path) -> list[dict]:
    names: list[str] = []
    captures = {}
    listing = out / "batch" / "captures.json"
    if listing.is_file():
        for c in json.loads(listing.read_text()):
            names.append(c["name"])
            captures[c["name"]] = c
    status_dir = out / "batch" / "status"
    if status_dir.is_dir():
        for p in sorted(status_dir.glob("*.json")):
            if p.stem not in captures:
                names.append(p.stem)
    result = []
    for name in names:
        r = rec.read_status(out, name) or {}
        status, why = rec.effective_status(r or None)
        report = r.get("report")
        est = r.get("estimate") or {}
        result.append({
            "name": name,
            "capture": r.get("capture") or captures.get(name, {}).get("path"),
            "status": status,
            "why": why if status != "ok" else "",
            "exit_code": r.get("exit_code"),
            "wall_seconds": r.get("wall_seconds"),
            "cpu_seconds": r.get("cpu_seconds"),
            "peak_memory_bytes": r.get("peak_memory_bytes"),
            "hlr_run_peak_memory_bytes": next((st.get("peak_memory_bytes") for st in r.get("steps") or []
                                               if st.get("step") == "hlr run"), None),
            "estimated_peak_memory_bytes": est.get("peak_memory_bytes"),
            "images": r.get("images"),
            "pixels": r.get("pixels"),
            "mesh_vertices": r.get("mesh_vertices"),
            "rmse_x100": r.get("rmse_x100"),
            "report": report if report and (out / report).is_file() and status == "ok" else None,
            "log": r.get("log"),
            "start": r.get("start"),
            "end": r.get("end"),
            "hlr_version": r.get("hlr_version"),
        })
    return result


def fmt(v, spec: str, scale: float = 1.0, unit: str = "") -> str:
    if v is None:
        return "-"
    return f"{v / scale if scale != 1.0 else v:{spec}}{unit}"


def table(rs: list[dict]) -> str:
    head = ["capture", "status", "wall", "peak mem", "hlr run", "plan", "images", "Mpixel", "mesh verts", "RMSE x100",
            "error"]
    lines = []
    for r in rs:
        lines.append([
            r["name"], r["status"], fmt(r["wall_seconds"], ".1f", unit=" s"),
            fmt(r["peak_memory_bytes"], ".0f", 2**20, " MiB"), fmt(r["hlr_run_peak_memory_bytes"], ".0f", 2**20, " MiB"),
            fmt(r["estimated_peak_memory_bytes"], ".0f", 2**20, " MiB"),
            fmt(r["images"], "d"), fmt(r["pixels"], ".2f", 1e6), fmt(r["mesh_vertices"], "d"),
            fmt(r["rmse_x100"], ".3f"), r["why"][:160],
        ])
    widths = [max(len(h), *(len(x[i]) for x in lines)) if lines else len(h) for i, h in enumerate(head)]
    out = ["  ".join(h.ljust(w) for h, w in zip(head, widths)).rstrip()]
    out.append("  ".join("-" * w for w in widths))
    out += ["  ".join(c.ljust(w) for c, w in zip(x, widths)).rstrip() for x in lines]
    counts: dict[str, int] = {}
    for r in rs:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    out.append(f"{len(rs)} captures: " + ", ".join(f"{n} {s}" for s, n in sorted(counts.items())))
    return "\n".join(out) + "\n"


def index_html(out: Path, rs: list[dict]) -> str:
    """One self-contained page: the table, each name linked to its report page (relative links, so the folder
    can be copied or served as it is), each failure with its error and a link to its log."""
    e = html.escape
    body = []
    for r in rs:
        name = (f'<a href="{e(r["report"])}">{e(r["name"])}</a>' if r["report"] else e(r["name"]))
        log = f' <a href="{e(os.path.join("batch", "logs", r["name"] + ".log"))}">log</a>' if r["log"] else ""
        body.append(
            f'<tr class="{e(r["status"])}"><td>{name}</td><td>{e(r["status"])}{log}</td>'
            f'<td>{fmt(r["wall_seconds"], ".1f", unit=" s")}</td>'
            f'<td>{fmt(r["peak_memory_bytes"], ".0f", 2**20, " MiB")}</td>'
            f'<td>{fmt(r["hlr_run_peak_memory_bytes"], ".0f", 2**20, " MiB")}</td>'
            f'<td>{fmt(r["estimated_peak_memory_bytes"], ".0f", 2**20, " MiB")}</td>'
            f'<td>{fmt(r["images"], "d")}</td><td>{fmt(r["pixels"], ".2f", 1e6)}</td>'
            f'<td>{fmt(r["mesh_vertices"], "d")}</td><td>{fmt(r["rmse_x100"], ".3f")}</td>'
            f'<td>{e(r["why"])}</td></tr>')
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>hlr batch: {e(str(out))}</title>
<style>
body {{ font-family: sans-serif; margin: 2em; }}
table {{ border-collapse: collapse; }}
td, th {{ border: 1px solid #ccc; padding: 0.3em 0.6em; text-align: left; vertical-align: top; }}
tr.failed, tr.interrupted {{ background: #fdd; }}
tr.queued, tr.running {{ background: #ffd; }}
</style></head><body>
<h1>hlr batch: {len(rs)} captures</h1>
<p>{e(str(out))}. Each name links to its <code>hlr run</code> report page; peak memory is the largest measured
resident set of the capture's chain (COLMAP's included), "hlr run" that of its <code>hlr run</code> alone and
"plan" the <code>hlr run --plan</code> estimate of it.</p>
<table><thead><tr><th>capture</th><th>status</th><th>wall</th><th>peak memory</th><th>hlr run</th><th>plan</th>
<th>images</th>
<th>Mpixel</th><th>mesh vertices</th><th>RMSE&times;100</th><th>error</th></tr></thead>
<tbody>
{chr(10).join(body)}
</tbody></table></body></html>
"""


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("dir", type=Path, help="the batch folder (batch.sh --out DIR)")
    p.add_argument("--json", action="store_true", help="print the rows as one JSON object instead of the table")
    p.add_argument("--no-html", action="store_true", help="do not write DIR/index.html")
    a = p.parse_args()
    out = a.dir.resolve()
    if not (out / "batch").is_dir():
        print(f"batch-summary.py: error: {out}: not a batch folder (no batch/ inside: scripts/batch.sh --out DIR "
              "makes one)", file=sys.stderr)
        return 2
    rs = rows(out)
    if not a.no_html:
        page = out / "index.html"
        tmp = page.with_name(f".index.html.{os.getpid()}.tmp")
        tmp.write_text(index_html(out, rs))
        os.replace(tmp, page)
    if a.json:
        print(json.dumps({"dir": str(out), "captures": rs}, indent=2))
    else:
        sys.stdout.write(table(rs))
        if not a.no_html:
            print(f"index page: {out / 'index.html'}")
    return 0 if all(r["status"] in ("ok", "queued", "running") for r in rs) else 1


if __name__ == "__main__":
    sys.exit(main())
