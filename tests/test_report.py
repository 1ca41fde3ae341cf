"""`twin report`: the pages of a run, an offline study and an online study, made by the studies at
tiny size, copied elsewhere (relative paths only) and opened in a headless Chromium: no console
error, every image and video loaded, seeking the video moves the cursor, a clicked episode shows
its trace. Screenshots go to `$DVRK_TWIN_SCREENSHOTS` when it is set (to look at them)."""

from __future__ import annotations

import os
import re
import shutil
from collections.abc import Iterator
from html.parser import HTMLParser
from pathlib import Path

import pytest
from browser import Browser, chromium_path
from helpers import run_twin

TINY = ("--encoder", "dinov2_tiny", "--policy", "expert", "--workers", "1")
STUDY = ("--task", "needle_pickup", *TINY, "--modes", "needle_drop", "--per-mode", "1")

LOADED = """(async () => {
  const images = [...document.images];
  await Promise.all(images.map(
    i => i.complete ? 0 : new Promise(r => { i.onload = i.onerror = r; })));
  const videos = [...document.querySelectorAll('video')];
  await Promise.all(videos.map(v => v.readyState >= 2 ? 0 : new Promise(r => {
    v.addEventListener('loadeddata', r, {once: true}); v.addEventListener('error', r, {once: true});
  })));
  return {images: images.map(i => [i.getAttribute('src'), i.naturalWidth]),
          videos: videos.map(v => [v.getAttribute('src'), v.readyState, v.duration])};
})()"""

SEEK = """(async (fraction) => {
  const video = document.getElementById('run-video'), trace = document.querySelector('.trace');
  video.currentTime = fraction * +trace.dataset.end;
  await new Promise(r => video.addEventListener('seeked', r, {once: true}));
  await new Promise(r => requestAnimationFrame(r));
  return parseFloat(trace.querySelector('.cursor').style.left);
})"""


def _printed_report(stdout: str) -> Path:
    (line,) = [line for line in stdout.splitlines() if line.startswith("report: ")]
    return Path(line.removeprefix("report: "))


@pytest.fixture(scope="module")
def pages(tmp_path_factory: pytest.TempPathFactory, tiny_monitored: Path) -> dict[str, Path]:
    """The three kinds of page, made by the online and the offline study (the offline one reuses
    the online one's rollouts), in a copy of the folders moved away from where they were made."""
    work = tmp_path_factory.mktemp("report") / "work"
    shutil.copytree(tiny_monitored, work)
    online = run_twin(
        "study", "online", *STUDY, "--nominal", "1", "--threshold", "episode",
        "--intervene", "pause", "--videos", "1", cwd=work,
    )  # fmt: skip
    assert online.returncode == 0, online.stderr[-3000:]
    offline = run_twin(
        "study", "offline", *STUDY, "--nominal", "1", "--calibration", "1", "--alpha", "0.5",
        cwd=work,
    )  # fmt: skip
    assert offline.returncode == 0, offline.stderr[-3000:]
    made = {
        "online": work / _printed_report(online.stdout),
        "offline": work / _printed_report(offline.stdout),
    }
    assert all(p.name == "report.html" and p.exists() for p in made.values()), made
    moved = tmp_path_factory.mktemp("copied")
    for kind, page in made.items():
        shutil.copytree(page.parent.parent, moved / kind)  # the study folder with its subset
    found = {k: moved / k / made[k].parent.name / "report.html" for k in made}
    runs = sorted((moved / "online" / "pause" / "needle_drop").glob("*/report.html"))
    assert len(runs) == 1, "the online study writes the page of its episode with a video"
    return {**found, "run": runs[0]}


class _References(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.found: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        for name, value in attrs:
            if name in ("src", "href", "data-show") and value and not value.startswith("#"):
                self.found.append(value)


def test_every_reference_is_a_relative_path_to_a_file_beside_the_page(pages: dict) -> None:
    for kind, page in pages.items():
        parser = _References()
        parser.feed(page.read_text())
        assert parser.found, kind
        for ref in parser.found:
            assert not re.match(r"^[a-z]+:|^/", ref), (kind, ref)  # no URL, no absolute path
            assert (page.parent / ref).exists(), (kind, ref)


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    executable = chromium_path()
    if executable is None:
        pytest.skip("no Chromium on this machine (make test installs Debian's where it can)")
    with Browser(executable) as opened:
        yield opened


def test_the_pages_load_in_a_real_browser(pages: dict, browser: Browser) -> None:
    shots = os.environ.get("DVRK_TWIN_SCREENSHOTS")
    for kind, page in pages.items():
        browser.open(page)
        loaded = browser.evaluate(LOADED)
        assert loaded["images"], kind
        assert all(width > 0 for _, width in loaded["images"]), (kind, loaded["images"])
        if kind == "run":
            ((src, ready, duration),) = loaded["videos"]
            assert src == "episode.mp4" and ready >= 2 and duration > 0, loaded["videos"]
        assert browser.errors == [], (kind, browser.errors)
        if shots:
            Path(shots).mkdir(parents=True, exist_ok=True)
            browser.screenshot(Path(shots) / f"report_{kind}.png")


def test_seeking_the_video_moves_the_cursor(pages: dict, browser: Browser) -> None:
    browser.open(pages["run"])
    browser.evaluate(LOADED)
    x0, x1 = (
        float(browser.evaluate(f"document.querySelector('.trace').dataset.{a}"))
        for a in ("x0", "x1")
    )
    for fraction in (0.25, 0.75):
        left = browser.evaluate(f"{SEEK}({fraction})")
        assert left == pytest.approx(100 * (x0 + fraction * (x1 - x0)), abs=0.5), fraction
    assert browser.errors == []


def test_a_clicked_episode_shows_its_trace(pages: dict, browser: Browser) -> None:
    browser.open(pages["offline"])
    browser.evaluate(LOADED)
    rows = browser.evaluate(
        "[...document.querySelectorAll('tr[data-show]')].map(r => r.dataset.show)"
    )
    assert len(rows) == 3  # the held-out success, the needle drop's failure, the calibration
    shown = browser.evaluate(
        """(async () => { const row = document.querySelectorAll('tr[data-show]')[2]; row.click();
        const img = document.getElementById('shown');
        await (img.complete ? 0 : new Promise(r => { img.onload = img.onerror = r; }));
        return [img.getAttribute('src'), img.naturalWidth]; })()"""
    )
    assert shown[0] == rows[2] and shown[1] > 0
    assert browser.errors == []


def test_a_folder_that_is_no_run_or_study_is_refused(tmp_path: Path) -> None:
    refused = run_twin("report", str(tmp_path))
    assert refused.returncode == 1
    (line,) = refused.stderr.strip().splitlines()
    assert "is not a run folder" in line and "online study" in line
