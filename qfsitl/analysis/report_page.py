"""The reproduction report as files: ``report.html`` (one self-contained page, figures
inline as data URIs), ``report.md`` (figures as relative links) and ``summary.json``.

Input is the JSON-able summary that ``qfsitl paper`` builds (:func:`write_report`'s
docstring lists its keys) and the PNG files of each figure. The page carries a small inline
script that, once loaded, counts the figures the browser decoded into
``<p id="figures-loaded">`` (``data-loaded``/``data-total``) so that a headless browser can
tell a complete page from one with a broken image.
"""

from __future__ import annotations

import base64
import html
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

_STYLE = """
body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;
color:#222;line-height:1.4}
h1{font-size:1.6em}h2{margin-top:2em;border-bottom:1px solid #ccc}
table{border-collapse:collapse;margin:0.8em 0}td,th{border:1px solid #ccc;padding:3px 8px;
font-size:0.92em;text-align:left}th{background:#f4f4f4}
.pass{color:#0a7a22;font-weight:bold}.fail{color:#b00020;font-weight:bold}
.none{color:#8a6d00;font-weight:bold}
.side{display:flex;gap:1.5em;align-items:flex-start}.paper{flex:0 0 30%;background:#f7f7f2;
padding:0.6em 1em;border-left:4px solid #999}.ours{flex:1}.ours img{width:100%;height:auto}
.banner{padding:0.6em 1em;font-size:1.2em}.banner.pass{background:#e3f5e6}
.banner.fail{background:#fbe3e6}
"""

_SCRIPT = """
window.addEventListener('load', function () {
  var imgs = Array.prototype.slice.call(document.images);
  var ok = imgs.filter(function (i) { return i.complete && i.naturalWidth > 0; }).length;
  var p = document.getElementById('figures-loaded');
  p.setAttribute('data-loaded', String(ok));
  p.setAttribute('data-total', String(imgs.length));
  p.textContent = ok + ' of ' + imgs.length + ' figures loaded';
});
"""


def verdict(passed: bool | None) -> str:
    """PASS, FAIL or "not checked"."""
    return "not checked" if passed is None else "PASS" if passed else "FAIL"


def _cls(passed: bool | None) -> str:
    return "none" if passed is None else "pass" if passed else "fail"


def _data_uri(path: Path) -> str:
    return "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def _rows_html(rows: Sequence[Sequence[str]], header: Sequence[str]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _check_rows(checks: Sequence[Mapping[str, Any]], escape: bool) -> list[list[str]]:
    esc = html.escape if escape else str
    rows = []
    for c in checks:
        v = verdict(c["passed"]) if c.get("applicable", True) else "not applicable"
        mark = f'<span class="{_cls(c["passed"])}">{v}</span>' if escape else f"**{v}**"
        rows.append([esc(c["name"]), esc(c["measured"]), esc(c["required"]), mark])
    return rows


def _loop_rows(loops: Sequence[Mapping[str, Any]], escape: bool) -> list[list[str]]:
    esc = html.escape if escape else str
    rows = []
    for lp in loops:
        v = verdict(lp["passed"]) if lp["passed"] is not None else "shown"
        mark = f'<span class="{_cls(lp["passed"])}">{v}</span>' if escape else f"**{v}**"
        rows.append([esc(lp["loop"]), esc(lp["source"]),
                     f"{lp['design_hz']:.3f} Hz / ζ {lp['design_zeta']:.3f}",
                     f"{lp['identified_hz']:.3f} Hz / ζ {lp['identified_zeta']:.3f}", mark])
    return rows


CHECK_HEADER = ("claim", "measured", "required", "result")
LOOP_HEADER = ("loop", "identified from", "design (or its prediction)", "identified", "result")


def render_html(summary: Mapping[str, Any], images: Mapping[int, Sequence[Path]]) -> str:
    """The self-contained page."""
    ok = summary["all_passed"]
    parts = [f"<!doctype html><html lang='en'><head><meta charset='utf-8'>"
             f"<title>{html.escape(summary['title'])}</title><style>{_STYLE}</style>"
             f"<script>{_SCRIPT}</script></head><body>",
             f"<h1>{html.escape(summary['title'])}</h1>",
             f"<p class='banner {_cls(ok)}'>{'every check passed' if ok else 'CHECKS FAILED'}"
             f" — {summary['passed']} of {summary['total']} checks pass; flown with "
             f"<b>{html.escape(summary['mode'])}</b></p>",
             "<p id='figures-loaded' data-loaded='0' data-total='?'>figures loading…</p>",
             f"<p>{html.escape(summary['intro'])}</p>"]
    for fig in summary["figures"]:
        n = fig["number"]
        imgs = "".join(f"<img alt='Fig. {n}: {html.escape(p.stem)}' src='{_data_uri(p)}'>"
                       for p in images.get(n, ()))
        note = f"<p><i>{html.escape(fig['note'])}</i></p>" if fig.get("note") else ""
        parts.append(
            f"<h2 id='fig{n}'>Fig. {n}</h2><div class='side'><div class='paper'><b>The paper"
            f"</b><p>“{html.escape(fig['caption'])}”</p><p><b>Shows:</b> "
            f"{html.escape(fig['shows'])}</p></div><div class='ours'><b>Ours</b>"
            f"{note}{imgs}</div></div>"
            + _rows_html(_check_rows(fig["checks"], True), CHECK_HEADER))
    parts.append("<h2 id='loops'>Designed and identified loops (§V)</h2>"
                 + _rows_html(_loop_rows(summary["loops"], True), LOOP_HEADER))
    th = summary.get("theory", {})
    if "fig5_pd_offset_m" in th:
        measured = th.get("fig5_pd_offset_measured_m")
        parts.append("<h2 id='theory'>Theory beside measurement</h2>" + _rows_html(
            [["Fig. 5 PD altitude offset g(m/m̂ − 1)/kp",
              f"{th['fig5_pd_offset_m']:.4f} m",
              "—" if measured is None else f"{measured:.4f} m"]],
            ("quantity", "theory", "measured")))
    parts.append("<h2 id='versions'>Versions and seeds</h2>" + _rows_html(
        [[html.escape(k), html.escape(str(v))] for k, v in summary["versions"].items()]
        + [[f"seed of {html.escape(k)}", str(v)] for k, v in summary["seeds"].items()],
        ("what", "value")))
    parts.append("</body></html>")
    return "\n".join(parts)


def _md_table(rows: Sequence[Sequence[str]], header: Sequence[str]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def render_markdown(summary: Mapping[str, Any], images: Mapping[int, Sequence[Path]],
                    base: Path) -> str:
    """The same report as Markdown; figures linked relative to ``base``."""
    ok = summary["all_passed"]
    out = [f"# {summary['title']}", "",
           f"**{'Every check passed' if ok else 'CHECKS FAILED'}** — {summary['passed']} of "
           f"{summary['total']} checks pass; flown with **{summary['mode']}**.", "",
           summary["intro"], ""]
    for fig in summary["figures"]:
        n = fig["number"]
        out += [f"## Fig. {n}", "", f"> *The paper:* “{fig['caption']}”", ">",
                f"> *Shows:* {fig['shows']}", ""]
        if fig.get("note"):
            out += [f"*{fig['note']}*", ""]
        out += [f"![Fig. {n}: {p.stem}]({p.relative_to(base).as_posix()})"
                for p in images.get(n, ())]
        out += ["", _md_table(_check_rows(fig["checks"], False), CHECK_HEADER), ""]
    out += ["## Designed and identified loops (§V)", "",
            _md_table(_loop_rows(summary["loops"], False), LOOP_HEADER), ""]
    th = summary.get("theory", {})
    if "fig5_pd_offset_m" in th:
        measured = th.get("fig5_pd_offset_measured_m")
        out += ["## Theory beside measurement", "", _md_table(
            [["Fig. 5 PD altitude offset g(m/m̂ − 1)/kp", f"{th['fig5_pd_offset_m']:.4f} m",
              "—" if measured is None else f"{measured:.4f} m"]],
            ("quantity", "theory", "measured")), ""]
    out += ["## Versions and seeds", "", _md_table(
        [[k, str(v)] for k, v in summary["versions"].items()]
        + [[f"seed of {k}", str(v)] for k, v in summary["seeds"].items()], ("what", "value")),
        ""]
    return "\n".join(out)


def write_report(out_dir: str | Path, summary: Mapping[str, Any],
                 images: Mapping[int, Sequence[Path]]) -> list[Path]:
    """Write report.html, report.md and summary.json into ``out_dir``.

    ``summary`` keys: title, mode, intro, all_passed, passed, total, figures (number,
    caption, shows, note, checks: name/measured/required/passed), loops (loop, source,
    design_hz, design_zeta, identified_hz, identified_zeta, passed), theory, versions,
    seeds. ``images`` maps a figure number to its PNG files (inside ``out_dir``).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "report.html", out / "report.md", out / "summary.json"]
    paths[0].write_text(render_html(summary, images), encoding="utf-8")
    paths[1].write_text(render_markdown(summary, images, out), encoding="utf-8")
    paths[2].write_text(json.dumps(summary, indent=2, sort_keys=True, default=str) + "\n",
                        encoding="utf-8")
    return paths
