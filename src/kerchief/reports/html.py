"""Shared pieces of the HTML reports: self-contained pages (figures embedded as base64 PNG),
readable number formats, small tables, one stylesheet with print rules.
"""

from __future__ import annotations

import base64
import html
import io
import math
from collections.abc import Iterable, Sequence
from datetime import UTC, datetime
from typing import Any

# A ns value this large is a point in time on an epoch clock (after 1973), not a duration.
EPOCH_NS_MIN = 10**17

STYLE = """
:root{--ink:#1d2430;--mute:#5b6472;--line:#d9dde3;--card:#f5f7fa;--good:#1b7f3b;--bad:#b3261e}
body{font:15px/1.45 system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;color:var(--ink);
 max-width:72em;margin:1.5em auto;padding:0 1em}
h1{font-size:1.5em;margin:0 0 .2em} h2{font-size:1.15em;margin:1.6em 0 .5em;
 border-bottom:1px solid var(--line);padding-bottom:.2em}
.sub{color:var(--mute);margin:0 0 1em}
.headline{display:grid;grid-template-columns:repeat(auto-fill,minmax(8.5em,1fr));gap:.6em}
.card{background:var(--card);border:1px solid var(--line);border-radius:6px;padding:.5em .7em}
.card .label{font-size:.8em;color:var(--mute);text-transform:uppercase;letter-spacing:.03em}
.card .value{font-size:1.3em;font-weight:600;font-variant-numeric:tabular-nums}
.card .note{font-size:.8em;color:var(--mute)}
.ok{color:var(--good)} .fail{color:var(--bad)}
table{border-collapse:collapse;font-size:.93em;font-variant-numeric:tabular-nums;margin:.3em 0}
th,td{padding:3px 8px;border-bottom:1px solid var(--line);text-align:left;vertical-align:top}
th{background:var(--card);font-weight:600} td.num,th.num{text-align:right} td.num{white-space:nowrap}
figure{margin:1em 0} figure img{max-width:100%;height:auto;display:block}
figcaption{font-size:.85em;color:var(--mute)}
details{margin:.6em 0} summary{cursor:pointer;font-weight:600}
.problems{border-left:4px solid var(--bad);padding:.3em .8em;background:#fdf3f2}
.scroll{overflow-x:auto}
pre{white-space:pre-wrap;font-size:.8em;background:var(--card);padding:.6em}
@media print{body{max-width:none;margin:0;font-size:11px} figure,table,.card{break-inside:avoid}
 h2{break-after:avoid} a{color:inherit;text-decoration:none} summary{list-style:none}}
@page{size:A4;margin:12mm}
"""

# Closed <details> do not print: open them all for printing.
PRINT_SCRIPT = (
    "window.addEventListener('beforeprint',()=>"
    "document.querySelectorAll('details').forEach(d=>d.open=true));"
)


def esc(value: Any) -> str:
    return html.escape(str(value), quote=True)


def finite(value: Any) -> float | None:
    """``value`` as a float when it is a finite number, else None."""
    if isinstance(value, bool) or value is None:
        return None
    try:
        x = float(value)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def fmt_num(value: Any, spec: str = ".3g", unit: str = "") -> str:
    x = finite(value)
    if x is None:
        return "—"
    return f"{x:{spec}}{' ' + unit if unit else ''}"


def fmt_t90(summary: dict) -> str:
    """A summary's (or its sim's) t90: seconds, "not reached" (censored: null with a
    reason), or — where nothing was measured."""
    t90 = finite(summary.get("t90_s"))
    if t90 is not None:
        return f"{t90:.2f} s"
    return "not reached" if summary.get("t90_reason") else "—"


def fmt_pct(value: Any, digits: int = 1) -> str:
    """A ratio (0.94) as a percentage (94.0 %)."""
    x = finite(value)
    return "—" if x is None else f"{100 * x:.{digits}f} %"


def fmt_pp(value: Any, digits: int = 1) -> str:
    """A difference of ratios in percentage points, signed."""
    x = finite(value)
    return "—" if x is None else f"{100 * x:+.{digits}f} pp"


def mean_sd(values: Iterable[Any]) -> tuple[float | None, float | None, int]:
    """Mean, sd (n−1; None below two values) and count of the finite values."""
    xs = [v for v in (finite(x) for x in values) if v is not None]
    if not xs:
        return None, None, 0
    mean = sum(xs) / len(xs)
    sd = math.sqrt(sum((x - mean) ** 2 for x in xs) / (len(xs) - 1)) if len(xs) > 1 else None
    return mean, sd, len(xs)


def fmt_mean_sd(
    values: Iterable[Any], spec: str = ".3g", unit: str = "", scale: float = 1.0
) -> str:
    """``mean ± sd unit`` of the finite values (only the mean for one value)."""
    mean, sd, _ = mean_sd(values)
    if mean is None:
        return "—"
    tail = f" {unit}" if unit else ""
    if sd is None:
        return f"{mean * scale:{spec}}{tail}"
    return f"{mean * scale:{spec}} ± {sd * scale:{spec.replace('+', '')}}{tail}"


def fmt_reached(values: Iterable[Any], spec: str = ".2f", unit: str = "s") -> str:
    """A censored time (t90) over a group: mean ± sd of the times reached and how many of
    all reached it, "3.20 ± 0.10 s (2/3 reached)" or "not reached (0/2)"; a time not
    reached (None or NaN) is counted, never averaged in."""
    values = list(values)
    return fmt_reached_stats(*mean_sd(values), len(values), spec, unit)


def fmt_reached_stats(
    mean: Any, sd: Any, reached: int, total: int, spec: str = ".2f", unit: str = "s"
) -> str:
    """:func:`fmt_reached` from a group's figures already computed (mean and sd of the
    ``reached`` times out of ``total``)."""
    mean, sd = finite(mean), finite(sd)
    if not reached or mean is None:
        return f"not reached (0/{total})"
    spread = f" ± {sd:{spec}}" if sd is not None else ""
    return f"{mean:{spec}}{spread} {unit} ({int(reached)}/{int(total)} reached)"


def fmt_duration_ns(ns: Any) -> str:
    x = finite(ns)
    if x is None:
        return "—"
    a = abs(x)
    if a < 1e3:
        return f"{x:.0f} ns"
    if a < 1e6:
        return f"{x / 1e3:.3g} µs"
    if a < 1e9:
        return f"{x / 1e6:.4g} ms"
    if a < 3600e9:
        return f"{x / 1e9:.4g} s"
    days, rest = divmod(a / 1e9, 86400)
    hours, rest = divmod(rest, 3600)
    minutes, seconds = divmod(rest, 60)
    sign = "−" if x < 0 else ""
    head = f"{int(days)} d " if days else ""
    return f"{sign}{head}{int(hours):02d}:{int(minutes):02d}:{seconds:06.3f}"


def fmt_time_ns(ns: Any) -> str:
    """An epoch-ns time as a UTC date and time (ms), a small value as a duration."""
    x = finite(ns)
    if x is None:
        return "—"
    if abs(x) >= EPOCH_NS_MIN:
        t = datetime.fromtimestamp(int(ns) // 1_000_000 / 1e3, tz=UTC)
        return t.strftime("%Y-%m-%d %H:%M:%S.%f")[:-3] + " UTC"
    return fmt_duration_ns(x)


def card(label: str, value: str, note: str = "", css: str = "") -> str:
    cls = f"value {css}".strip()
    tail = f'<div class="note">{note}</div>' if note else ""
    return (
        f'<div class="card"><div class="label">{esc(label)}</div>'
        f'<div class="{cls}">{esc(value)}</div>{tail}</div>'
    )


def table(
    header: Sequence[str], rows: Iterable[Sequence[Any]], numeric: Sequence[bool] = ()
) -> str:
    """A small HTML table; cells are escaped unless they are ``Raw``."""
    num = list(numeric) + [False] * (len(header) - len(numeric))
    head = "".join(
        f'<th class="num">{esc(h)}</th>' if n else f"<th>{esc(h)}</th>"
        for h, n in zip(header, num, strict=True)
    )
    body = []
    for row in rows:
        cells = []
        for cell, n in zip(row, num, strict=False):
            text = cell.html if isinstance(cell, Raw) else esc(cell)
            cells.append(f'<td class="num">{text}</td>' if n else f"<td>{text}</td>")
        body.append(f"<tr>{''.join(cells)}</tr>")
    rows_html = "".join(body)
    return f'<div class="scroll"><table><thead><tr>{head}</tr></thead><tbody>{rows_html}</tbody></table></div>'


class Raw:
    """Markup to put in a table cell as is (already escaped)."""

    def __init__(self, markup: str) -> None:
        self.html = markup


def pyplot():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def png_bytes(fig, dpi: int = 110) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, dpi=dpi, format="png")
    return buf.getvalue()


def figure_html(png: bytes, alt: str, caption: str) -> str:
    data = base64.b64encode(png).decode("ascii")
    return (
        f'<figure><img src="data:image/png;base64,{data}" alt="{esc(alt)}">'
        f"<figcaption>{esc(caption)}</figcaption></figure>"
    )


def page(title: str, body: str) -> str:
    return (
        '<!doctype html>\n<html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width,initial-scale=1">'
        f"<title>{esc(title)}</title><style>{STYLE}</style></head>\n"
        f"<body>\n{body}\n<script>{PRINT_SCRIPT}</script>\n</body></html>\n"
    )
