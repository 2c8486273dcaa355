"""`hannes dataset report`: the flags, the page's sections, and the page as headless Chromium
renders it (driven through chromedriver's W3C protocol; skipped without chromium-driver)."""

from __future__ import annotations

import base64
import json
import re
import shutil
import socket
import subprocess
import time
import urllib.request
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from hannes_imitation.cli import main
from hannes_imitation.data.report import SECTIONS, build_report, frozen_runs
from hannes_imitation.data.store import StoreWriter

from helpers.tiny_store import tiny_episode

CLEAN, FROZEN, SATURATED, SHORT, OUT_OF_RANGE = range(5)


def write_store(path: Path) -> Path:
    """Five episodes: a clean one, then one of each flag."""
    with StoreWriter.create(path) as writer:
        for i in range(5):
            episode, label = tiny_episode(i, length=6 if i == SHORT else 40)
            steps = np.arange(len(episode["image_in_hand"]))
            episode["ref_move_wrist_PS"] = np.where(steps < len(steps) // 4, 30.0, 0.0)
            if i == FROZEN:
                episode["image_in_hand"][15:30] = episode["image_in_hand"][15]
            if i == SATURATED:
                episode["ref_move_hand"] = np.full(40, 100.0, dtype=np.float32)
            if i == OUT_OF_RANGE:
                episode["ref_move_wrist_FE"] = np.linspace(50, 110, 40, dtype=np.float32)
            writer.append(episode, label)
    return path


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    folder = tmp_path_factory.mktemp("report")
    store = write_store(folder / "store.zarr")
    result = build_report(store, folder / "out")
    return result, folder


def test_frozen_runs():
    frames = np.arange(10, dtype=np.uint8).repeat(4).reshape(10, 2, 2)[:, :, :, None]
    frames[3:8] = frames[3]
    assert frozen_runs(frames, 5) == [(3, 5)]
    assert frozen_runs(frames, 6) == []
    assert frozen_runs(frames[:1], 2) == []


def test_flags_and_json(report):
    result, folder = report
    data = json.loads((folder / "out" / "report.json").read_text())
    kinds = {e["index"]: {f["kind"] for f in e["flags"]} for e in data["episodes"]}
    assert kinds == {
        CLEAN: set(),
        FROZEN: {"frozen frames"},
        SATURATED: {"saturated command"},
        SHORT: {"short episode"},
        OUT_OF_RANGE: {"out of range"},
    }
    frozen = data["episodes"][FROZEN]["flags"][0]
    assert frozen["step"] == 15 and "15 steps" in frozen["detail"]
    assert "Hand O/C at 100" in data["episodes"][SATURATED]["flags"][0]["detail"]
    assert (result.episodes, result.flags, result.flagged_episodes) == (5, 4, 4)


class _Collect(HTMLParser):
    def __init__(self):
        super().__init__()
        self.ids, self.links = [], []

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if tag == "section":
            self.ids.append(attrs.get("id"))
        for name in ("src", "href"):
            if name in attrs:
                self.links.append(attrs[name])


def test_page_has_the_sections_and_needs_no_network(report):
    result, _ = report
    page = result.path.read_text()
    parser = _Collect()
    parser.feed(page)
    assert parser.ids == list(SECTIONS)
    assert all(link.startswith(("data:image/jpeg;base64,", "#ep-")) for link in parser.links)
    assert "<script" not in page
    assert page.count('class="episode') == 5 and page.count('class="strip"') == 5
    for obj in ("obj0", "obj4"):
        assert obj in page


def test_cli_report_and_bad_input(tmp_path, capsys):
    store = write_store(tmp_path / "store.zarr")
    assert main(["dataset", "report", str(store), "--out", str(tmp_path / "r"), "--quiet"]) == 0
    assert "4 quality flag(s)" in capsys.readouterr().out
    assert (
        main(
            [
                "dataset",
                "report",
                str(store),
                "--out",
                str(tmp_path / "r2"),
                "--episodes",
                "2",
                "--quiet",
            ]
        )
        == 0
    )
    assert (tmp_path / "r2" / "index.html").read_text().count('class="strip"') == 2
    assert (
        main(["dataset", "report", str(tmp_path / "missing.zarr"), "--out", str(tmp_path / "x")])
        == 2
    )


# ---------------------------------------------------------------------------- headless Chromium


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _call(base: str, method: str, path: str, body: dict | None = None, timeout: float = 60):
    data = json.dumps(body).encode() if body is not None else None
    request = urllib.request.Request(
        base + path, data=data, method=method, headers={"Content-Type": "application/json"}
    )
    with urllib.request.urlopen(request, timeout=timeout) as response:
        return json.loads(response.read())["value"]


RENDER_CHECK = """
const images = Array.from(document.images);
return {
  title: document.title,
  sections: Array.from(document.querySelectorAll('section[id]')).map(s => s.id),
  headings: Array.from(document.querySelectorAll('h2')).map(h => h.textContent),
  images: images.length,
  decoded: images.filter(i => i.complete && i.naturalWidth > 0).length,
  charts: document.querySelectorAll('svg').length,
  flagRows: document.querySelectorAll('#flags-table tr.flag').length,
  countCells: document.querySelectorAll('#counts-table td').length,
  width: document.documentElement.scrollWidth,
  height: document.documentElement.scrollHeight,
  remote: performance.getEntriesByType('resource').map(r => r.name)
    .filter(n => !n.startsWith('data:') && !n.startsWith('file:')),
};
"""


def test_renders_in_headless_chromium(report, tmp_path):
    driver, browser = shutil.which("chromedriver"), shutil.which("chromium")
    if not (driver and browser):
        pytest.skip("needs the Debian packages chromium and chromium-driver")
    result, _ = report
    port = _free_port()
    proc = subprocess.Popen(
        [driver, f"--port={port}"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    base = f"http://127.0.0.1:{port}"
    try:
        for _ in range(100):
            try:
                if _call(base, "GET", "/status", timeout=2)["ready"]:
                    break
            except OSError:
                time.sleep(0.1)
        options = {
            "binary": browser,
            "args": [
                "--headless=new",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-dev-shm-usage",
                f"--user-data-dir={tmp_path / 'profile'}",
                "--window-size=1280,1000",
            ],
        }
        session = _call(
            base,
            "POST",
            "/session",
            {"capabilities": {"alwaysMatch": {"goog:chromeOptions": options}}},
        )["sessionId"]
        try:
            _call(base, "POST", f"/session/{session}/url", {"url": result.path.as_uri()})
            page = _call(
                base,
                "POST",
                f"/session/{session}/execute/sync",
                {"script": RENDER_CHECK, "args": []},
            )
            shot = base64.b64decode(_call(base, "GET", f"/session/{session}/screenshot"))
        finally:
            _call(base, "DELETE", f"/session/{session}")
    finally:
        proc.terminate()
        proc.wait(timeout=20)
    assert page["title"] == "Dataset report: store.zarr"
    assert page["sections"] == list(SECTIONS)
    assert page["headings"][0] == "Summary" and len(page["headings"]) == len(SECTIONS)
    assert page["images"] == 5 and page["decoded"] == 5  # every frame strip decoded
    assert page["charts"] == 1 + 5  # the histogram and one trace per episode
    assert page["flagRows"] == 4 and page["countCells"] > 5
    assert page["remote"] == []
    assert page["height"] > 1000
    assert shot.startswith(b"\x89PNG") and len(shot) > 10_000
    assert re.search(rb"IHDR", shot[:32])
