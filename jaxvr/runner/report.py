"""The run report: `metrics.json` and a self-contained `index.html` with relative links.

The page shows the run's status and summary, headline tables first, every table, every plot
and every image group (each PNG links to its EXR), the notes (what was skipped and why), the
resolved config and the environment. It has no scripts and no external resources.
"""

from __future__ import annotations

import html
import json
from pathlib import Path

from .rundir import RunContext, atomic_write_text, write_json

__all__ = ["write_report"]

_CSS = """
body{font-family:system-ui,sans-serif;margin:1.5em auto;max-width:72em;padding:0 1em;
color:#222}
h1{font-size:1.5em}h2{font-size:1.2em;border-bottom:1px solid #ccc;padding-bottom:.2em}
table{border-collapse:collapse;margin:.5em 0 1em}td,th{border:1px solid #ccc;
padding:.2em .5em;text-align:right;font-variant-numeric:tabular-nums}
th{background:#f3f3f3}td:first-child,th:first-child{text-align:left}
figure{display:inline-block;margin:.4em;vertical-align:top;text-align:center}
figure img{border:1px solid #ddd;image-rendering:pixelated;max-width:100%}
.thumb img{width:160px}figcaption{font-size:.85em;max-width:22em}
pre{background:#f7f7f7;padding:.6em;overflow-x:auto;font-size:.85em}
.note{background:#fff7e0;padding:.3em .6em;border-left:3px solid #e0a000;margin:.3em 0}
"""


def _table_html(t) -> str:
    e = html.escape
    head = "".join(f"<th>{e(c)}</th>" for c in t.columns)
    rows = "".join("<tr>" + "".join(f"<td>{e(t.cell(c, v))}</td>"
                                    for c, v in zip(t.columns, r, strict=True)) + "</tr>"
                   for r in t.rows)
    note = f"<p>{e(t.note)}</p>" if t.note else ""
    return (f'<h3 id="table-{e(t.name)}">{e(t.title)}</h3><table><thead><tr>{head}</tr>'
            f'</thead><tbody>{rows}</tbody></table>{note}'
            f'<p><a href="tables/{e(t.name)}.csv">csv</a> · '
            f'<a href="tables/{e(t.name)}.md">markdown</a></p>')


def write_report(ctx: RunContext, *, config_yaml: str, environment: dict, status: dict,
                 title: str, summary: dict) -> None:
    """Write `metrics.json` and `index.html` of the run in `ctx.dir`."""
    metrics = {
        "title": title,
        "status": status,
        "summary": summary,
        "headline": ctx.headline,
        "tables": [t.to_json() for t in ctx.tables],
        "plots": ctx.plots,
        "images": ctx.image_groups,
        "notes": ctx.notes,
    }
    write_json(ctx.dir / "metrics.json", metrics)
    e = html.escape
    parts = [f"<!doctype html><html lang=en><head><meta charset=utf-8><title>{e(title)}</title>"
             f"<style>{_CSS}</style></head><body><h1>{e(title)}</h1>"]
    state = status.get("state", "?")
    parts.append(f"<p>state: <b>{e(state)}</b> · units computed {status.get('units_computed')}"
                 f", reused {status.get('units_reused')} · "
                 f"<a href=metrics.json>metrics.json</a> · <a href=config.yaml>config.yaml</a>"
                 f" · <a href=environment.json>environment.json</a></p>")
    if summary:
        parts.append("<table>" + "".join(
            f"<tr><th>{e(str(k))}</th><td>{e(_fmt(v))}</td></tr>" for k, v in summary.items())
            + "</table>")
    for n in ctx.notes:
        parts.append(f'<div class=note>{e(n)}</div>')
    order = ctx.headline + [t.name for t in ctx.tables if t.name not in ctx.headline]
    by_name = {t.name: t for t in ctx.tables}
    if order:
        parts.append("<h2>Tables</h2>")
        parts += [_table_html(by_name[n]) for n in order]
    if ctx.plots:
        parts.append("<h2>Plots</h2>")
        for p in ctx.plots:
            cap = e(p["title"] + (": " + p["caption"] if p.get("caption") else ""))
            parts.append(f'<figure><a href="{e(p["src"])}"><img src="{e(p["src"])}" '
                         f'alt="{e(p["title"])}"></a><figcaption>{cap}</figcaption></figure>')
    for g in ctx.image_groups:
        parts.append(f"<h2>{e(g['title'])}</h2><div>")
        for it in g["items"]:
            parts.append(f'<figure class=thumb><a href="{e(it["exr"])}"><img src="'
                         f'{e(it["src"])}" alt="{e(it["caption"])}"></a><figcaption>'
                         f'{e(it["caption"])}</figcaption></figure>')
        parts.append("</div>")
    parts.append(f"<h2>Config</h2><pre>{e(config_yaml)}</pre>")
    parts.append(f"<h2>Environment</h2><pre>{e(json.dumps(environment, indent=1))}</pre>")
    parts.append("</body></html>\n")
    atomic_write_text(Path(ctx.dir) / "index.html", "\n".join(parts))


def _fmt(v) -> str:
    if isinstance(v, float):
        return format(v, ".4g")
    return str(v)
