"""`twin report PATH`: the report page of a run folder, an offline study or an online study,
told apart by the files each keeps."""

from __future__ import annotations

from pathlib import Path

from lab.report.offline import EPISODES, offline_page
from lab.report.online import online_page
from lab.report.run import run_page


def write_report(path: Path) -> Path:
    """Write `report.html` for the folder `path` (a run, an offline or an online study); returns
    its path. A folder that is none of them is refused with what each would hold."""
    path = Path(path)
    if not path.is_dir():
        raise FileNotFoundError(f"{path} is not a folder: give a run folder or a study's folder")
    if (path / "metrics.json").exists() and (path / "scores.csv").exists():
        return run_page(path)
    if (path / "paired.csv").exists() and (path / "table.csv").exists():
        return online_page(path)
    if (path / EPISODES).exists():
        return offline_page(path)
    if (path / "table.csv").exists() and (path / "time_to_detection.csv").exists():
        raise FileNotFoundError(
            f"{path} is an offline study made before its episodes were kept ({EPISODES}): run "
            "the study again to write it (its rollouts are reused)"
        )
    raise FileNotFoundError(
        f"{path} is not a run folder (metrics.json, scores.csv), an offline study ({EPISODES}) "
        "or an online study (table.csv, paired.csv)"
    )
