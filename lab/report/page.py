"""The frame of every report page: one static `report.html` whose assets lie beside it, named by
relative paths (the folder can be copied and opened anywhere), with its style and its one small
script inline: nothing is fetched from anywhere.

The script does two things. A `.trace` block (`trace_block`) is a plot whose time axis spans the
video's: a cursor over it follows the video's time, and a click on it seeks the video there.
A table row with `data-show` shows that image in the page's `#shown` viewer."""

from __future__ import annotations

import csv
import html
from collections.abc import Callable, Sequence
from pathlib import Path

PAGE = "report.html"

STYLE = """
body { font: 14px/1.45 system-ui, sans-serif; margin: 1.5em auto; max-width: 1200px;
       padding: 0 1em; color: #222; }
h1 { font-size: 1.4em; } h2 { font-size: 1.15em; margin-top: 1.8em; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 12.5px; }
th, td { border: 1px solid #ccc; padding: 2px 7px; text-align: left; }
th { background: #f2f2f2; } .scroll { overflow-x: auto; }
tr[data-show] { cursor: pointer; } tr[data-show]:hover, tr.shown { background: #fff3c4; }
img { max-width: 100%; } video { display: block; width: 100%; background: #000; }
.player { max-width: 900px; }
details { margin: 0.4em 0; } summary { cursor: pointer; }
.trace { position: relative; cursor: crosshair; }
.trace img { display: block; width: 100%; }
.cursor { position: absolute; top: 0; bottom: 0; width: 2px; background: #1565c0;
          pointer-events: none; }
.note { color: #666; } pre { background: #f7f7f7; padding: 0.6em; overflow-x: auto; }
.split { display: flex; gap: 1.2em; align-items: flex-start; }
.split > div { flex: 1; min-width: 0; } #viewer { position: sticky; top: 0.5em; }
"""

SCRIPT = """
function timeAt(trace, fraction) {
  const x0 = +trace.dataset.x0, x1 = +trace.dataset.x1, end = +trace.dataset.end;
  return Math.min(Math.max((fraction - x0) / (x1 - x0), 0), 1) * end;
}
function placeCursor(trace, video) {
  const x0 = +trace.dataset.x0, x1 = +trace.dataset.x1, end = +trace.dataset.end;
  const fraction = Math.min(video.currentTime / end, 1);
  trace.querySelector('.cursor').style.left = (100 * (x0 + fraction * (x1 - x0))) + '%';
}
document.querySelectorAll('.trace').forEach(trace => {
  const video = document.getElementById(trace.dataset.video);
  const follow = () => {
    placeCursor(trace, video);
    if (!video.paused) requestAnimationFrame(follow);
  };
  ['timeupdate', 'seeked', 'loadedmetadata', 'play'].forEach(
    e => video.addEventListener(e, follow));
  trace.addEventListener('click', event => {
    const box = trace.getBoundingClientRect();
    video.currentTime = timeAt(trace, (event.clientX - box.left) / box.width);
  });
  placeCursor(trace, video);
});
document.querySelectorAll('[data-seek]').forEach(button => button.addEventListener('click', () => {
  document.getElementById(button.dataset.video).currentTime = +button.dataset.seek;
}));
document.querySelectorAll('tr[data-show]').forEach(row => row.addEventListener('click', () => {
  document.querySelectorAll('tr.shown').forEach(r => r.classList.remove('shown'));
  row.classList.add('shown');
  const shown = document.getElementById('shown');
  shown.src = row.dataset.show;
  shown.alt = row.dataset.caption || row.dataset.show;
  document.getElementById('shown-caption').textContent = shown.alt;
}));
"""


def escape(value: object) -> str:
    return html.escape(str(value), quote=True)


def write_page(folder: Path, title: str, body: str) -> Path:
    """`folder/report.html` with `body` (HTML) under `title`; returns its path."""
    path = folder / PAGE
    path.write_text(
        "<!DOCTYPE html>\n<html lang='en'><head><meta charset='utf-8'>"
        f"<title>{escape(title)}</title><style>{STYLE}</style></head>\n"
        f"<body>\n<h1>{escape(title)}</h1>\n{body}\n<script>{SCRIPT}</script>\n</body></html>\n"
    )
    return path


Link = Callable[[Sequence[object], int], str | None]
"""`link(row, column)`: where the cell `column` of a table's body row `row` links to, or None."""


def table(header: Sequence[str], rows: Sequence[Sequence[object]], link: Link | None = None) -> str:
    """An HTML table; `link` makes cells links."""
    body = []
    for row in rows:
        cells = []
        for j, cell in enumerate(row):
            href = link(row, j) if link else None
            text = escape(cell)
            cells.append(
                f"<td><a href='{escape(href)}'>{text}</a></td>" if href else f"<td>{text}</td>"
            )
        body.append("<tr>" + "".join(cells) + "</tr>")
    return rows_table(header, body)


def rows_table(header: Sequence[str], rows: Sequence[str]) -> str:
    """An HTML table of rows already made (`<tr>...</tr>`), scrolling sideways where wide."""
    head = "".join(f"<th>{escape(h)}</th>" for h in header)
    return (
        f"<div class='scroll'><table><thead><tr>{head}</tr></thead>"
        f"<tbody>{''.join(rows)}</tbody></table></div>"
    )


def csv_table(path: Path, link: Link | None = None) -> str:
    """The CSV file at `path` as an HTML table (its first row the header)."""
    with path.open(newline="") as f:
        header, *rows = list(csv.reader(f))
    return table(header, rows, link)


def image(src: str, alt: str) -> str:
    return f"<img src='{escape(src)}' alt='{escape(alt)}'>"


def trace_block(src: str, alt: str, video: str, x: tuple[float, float], end: float) -> str:
    """The plot at `src` with a cursor at the time of the video `video` (an element id): the
    plot's time axis runs from 0 to `end` s over the fraction `x` of its width."""
    return (
        f"<div class='trace' data-video='{escape(video)}' data-x0='{x[0]}' data-x1='{x[1]}' "
        f"data-end='{end}'>{image(src, alt)}<div class='cursor'></div></div>"
    )


def shown_viewer(first: str, caption: str) -> str:
    """The image a clicked `data-show` row shows, `first` until one is clicked."""
    return (
        f"<div id='shown-box'><img id='shown' src='{escape(first)}' alt='{escape(caption)}'>"
        f"<p id='shown-caption' class='note'>{escape(caption)}</p></div>"
    )
