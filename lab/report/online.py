"""The report page of an online study (`twin study online`): the table per intervention and mode,
the paired table, the times to detection and the stopping distances as plots, and the run pages
of the episodes that kept a video (the first ones of each intervention and mode), each written
here too."""

from __future__ import annotations

import csv
import itertools
import os
from collections.abc import Sequence
from pathlib import Path

from lab.report.page import PAGE, csv_table, escape, image, write_page
from lab.report.run import run_page


def online_page(root: Path) -> Path:
    """Write the study's `report.html` and the run pages of its episodes with a video; returns
    the study page's path. `root` is the study folder or its subset's `modes_<a+b>` subfolder,
    whose episodes lie in the folder above."""
    episodes = root.parent if root.name.startswith("modes_") else root
    with (root / "table.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    title = (root / "table.md").read_text().splitlines()
    runs: dict[tuple[str, str], list[Path]] = {}
    for row in rows:
        group = episodes / row["intervention"] / row["scenario"]
        if not group.is_dir():  # a pooled row (recoverable modes, all failure modes)
            continue
        folders = [f for f in group.iterdir() if (f / "episode.mp4").exists()]
        folders.sort(key=lambda f: int(f.name) if f.name.isdigit() else f.name)
        for folder in folders:
            run_page(folder)
        runs[(row["intervention"], row["scenario"])] = folders
    words = itertools.takewhile(lambda line: not line.startswith("|"), title[1:])
    about = " ".join(line for line in words if line.strip())

    def link(row: Sequence[object], column: int) -> str | None:
        del column
        return f"#runs-{row[0]}-{row[1]}" if runs.get((str(row[0]), str(row[1]))) else None

    body = [
        f"<p>{escape(about)}</p>",
        "<h2>Per intervention and mode</h2>",
        csv_table(root / "table.csv", link),
        "<h2>Paired on the same seeds</h2>",
        csv_table(root / "paired.csv"),
        "<h2>Time to detection and stopping distance</h2>",
        image("ttd.png", "time to detection") + image("stops.png", "stopping distance"),
        "<h2>Episodes with a video</h2>",
    ]
    listed = []
    for (intervention, mode), folders in runs.items():
        if not folders:
            continue
        links = " · ".join(
            f"<a href='{escape(Path(os.path.relpath(f / PAGE, root)).as_posix())}'>seed "
            f"{escape(f.name)}</a>"
            for f in folders
        )
        listed.append(
            f"<li id='runs-{escape(intervention)}-{escape(mode)}'>{escape(intervention)}, "
            f"{escape(mode)}: {links}</li>"
        )
    body.append(f"<ul>{''.join(listed)}</ul>" if listed else "<p class='note'>None kept.</p>")
    task = title[0].removeprefix("# ") if title else "online study"
    return write_page(root, task, "\n".join(body))
