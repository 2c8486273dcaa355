"""`hannes dataset report`: one HTML page that describes a store, readable offline.

The page (``index.html``, everything inline: CSS, SVG charts, JPEG frame strips; no script and
no network) has five sections: a summary, episode counts per scenario and object, a histogram
of episode lengths, quality flags, and one card per episode with its palm frames from start to
end and its action and encoder traces. ``report.json`` beside it holds the same numbers.

Quality flags, each with the step where it starts:

- frozen frames: the same palm frame for at least `FROZEN_MIN_S` (a stalled camera);
- saturated command: a DoF's reference at one bound for more than `SATURATED_FRACTION` of the
  episode (a hand that never opens, a wrist rotating all along), or out of its range at all;
- very short episode: under `SHORT_MIN_S`, or under `SHORT_MEDIAN_FRACTION` of the median length.
"""

from __future__ import annotations

import base64
import html
import json
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..device import CONTROL_RATE_HZ, DOFS, ENCODED_DOFS
from ..errors import HannesError
from ..folders import write_text_atomically
from ..tasks import SCENARIO_TITLE, SCENARIOS
from .schema import ENCODER_KEYS, IMAGE_KEY
from .store import DatasetStore

FROZEN_MIN_S = 0.5
SATURATED_FRACTION = 0.8
SHORT_MIN_S = 1.0
SHORT_MEDIAN_FRACTION = 0.25
FRAMES_PER_STRIP = 6
TRACE_POINTS = 160  # points per trace line at most (longer episodes are subsampled)
REPORT_FILE = "index.html"
DATA_FILE = "report.json"
SECTIONS = ("summary", "counts", "lengths", "flags", "episodes")


@dataclass
class Flag:
    episode: int
    kind: str  # "frozen frames", "saturated command", "out of range", "short episode"
    detail: str
    step: int | None = None


@dataclass
class EpisodeSummary:
    index: int
    scenario: str
    object: str
    length: int
    flags: list[Flag] = field(default_factory=list)


def frozen_runs(images: np.ndarray, min_steps: int) -> list[tuple[int, int]]:
    """(first step, steps) of every run of at least `min_steps` identical consecutive frames."""
    if len(images) < 2:
        return []
    same = np.all(images[1:] == images[:-1], axis=tuple(range(1, images.ndim)))
    runs, start = [], None
    for i, equal in enumerate(np.append(same, False)):
        if equal and start is None:
            start = i
        elif not equal and start is not None:
            if i + 1 - start >= min_steps:
                runs.append((start, i + 1 - start))
            start = None
    return runs


def episode_flags(index: int, arrays: dict[str, np.ndarray], median_length: float) -> list[Flag]:
    """The quality flags of one episode (see the module docstring)."""
    flags = []
    n = len(arrays[IMAGE_KEY])
    frozen_min = max(2, round(FROZEN_MIN_S * CONTROL_RATE_HZ))
    for start, steps in frozen_runs(arrays[IMAGE_KEY], frozen_min):
        flags.append(
            Flag(
                index,
                "frozen frames",
                f"same frame for {steps} steps ({steps / CONTROL_RATE_HZ:.2f} s)",
                start,
            )
        )
    for d in DOFS:
        values = arrays[d.action_key][:, 0]
        outside = np.flatnonzero((values < d.low) | (values > d.high))
        if len(outside):
            flags.append(
                Flag(
                    index,
                    "out of range",
                    f"{d.label} outside [{d.low:g}, {d.high:g}] at {len(outside)} step(s) "
                    f"(from {values[outside].min():g} to {values[outside].max():g})",
                    int(outside[0]),
                )
            )
        for bound in (d.low, d.high):
            at = np.isclose(values, bound, atol=1e-6 * d.span)
            if at.mean() > SATURATED_FRACTION:
                flags.append(
                    Flag(
                        index,
                        "saturated command",
                        f"{d.label} at {bound:g} for {at.mean():.0%} of the episode",
                        int(np.argmax(at)),
                    )
                )
    short = max(SHORT_MIN_S * CONTROL_RATE_HZ, SHORT_MEDIAN_FRACTION * median_length)
    if n < short:
        flags.append(
            Flag(
                index,
                "short episode",
                f"{n} steps ({n / CONTROL_RATE_HZ:.2f} s) against a median of {median_length:g}",
            )
        )
    return flags


# ------------------------------------------------------------------------------------- drawing


def _svg_histogram(lengths: np.ndarray, width: int = 560, height: int = 220) -> str:
    bins = min(30, max(1, len(np.unique(lengths))))
    counts, edges = np.histogram(lengths, bins=bins)
    left, bottom, top, right = 48, 36, 12, 12
    plot_w, plot_h = width - left - right, height - top - bottom
    peak = max(int(counts.max()), 1)
    bar_w = plot_w / len(counts)
    parts = [
        f'<svg class="chart" viewBox="0 0 {width} {height}" width="{width}" height="{height}" '
        'role="img" aria-label="episode length histogram">'
    ]
    for i, c in enumerate(counts):
        h = plot_h * c / peak
        x, y = left + i * bar_w, top + plot_h - h
        parts.append(
            f'<rect x="{x:.1f}" y="{y:.1f}" width="{max(bar_w - 1, 1):.1f}" height="{h:.1f}" '
            f'fill="#4c72b0"><title>{edges[i]:.0f}-{edges[i + 1]:.0f} steps: {c}</title></rect>'
        )
    axis_y = top + plot_h
    parts.append(
        f'<line x1="{left}" y1="{axis_y}" x2="{left + plot_w}" y2="{axis_y}" stroke="#333"/>'
    )
    parts.append(f'<line x1="{left}" y1="{top}" x2="{left}" y2="{axis_y}" stroke="#333"/>')
    for value in np.linspace(edges[0], edges[-1], 5):
        x = left + plot_w * (value - edges[0]) / max(edges[-1] - edges[0], 1e-9)
        parts.append(f'<text x="{x:.1f}" y="{axis_y + 14}" text-anchor="middle">{value:.0f}</text>')
    for value in sorted({0, peak // 2, peak}):
        y = axis_y - plot_h * value / peak
        parts.append(f'<text x="{left - 6}" y="{y + 4:.1f}" text-anchor="end">{value}</text>')
    parts.append(
        f'<text x="{left + plot_w / 2}" y="{height - 4}" text-anchor="middle">'
        f"episode length [steps at {CONTROL_RATE_HZ:g} Hz]</text>"
    )
    parts.append(
        f'<text x="12" y="{top + plot_h / 2}" text-anchor="middle" '
        f'transform="rotate(-90 12 {top + plot_h / 2})">episodes</text>'
    )
    parts.append("</svg>")
    return "".join(parts)


def _svg_traces(
    arrays: dict[str, np.ndarray],
    encoder_ranges: dict[str, tuple[float, float]],
    colours: dict[str, str],
    width: int = 480,
    height: int = 130,
) -> str:
    """Actions (solid, scaled to their DoF's bounds) and encoders (dashed, scaled to the store's
    range of each) over time."""
    n = len(arrays[IMAGE_KEY])
    steps = np.unique(np.linspace(0, n - 1, min(n, TRACE_POINTS)).round().astype(int))
    left, bottom, top, right = 34, 18, 6, 6
    plot_w, plot_h = width - left - right, height - top - bottom

    def polyline(values: np.ndarray, lo: float, hi: float, colour: str, dashed: bool, title):
        scaled = np.clip((values[steps] - lo) / max(hi - lo, 1e-9), -0.05, 1.05)
        xs = left + plot_w * steps / max(n - 1, 1)
        ys = top + plot_h * (1 - scaled)
        points = " ".join(f"{x:.1f},{y:.1f}" for x, y in zip(xs, ys, strict=True))
        dash = ' stroke-dasharray="4 3"' if dashed else ""
        return (
            f'<polyline points="{points}" fill="none" stroke="{colour}" stroke-width="1.4"'
            f"{dash}><title>{html.escape(title)}</title></polyline>"
        )

    parts = [
        f'<svg class="trace" viewBox="0 0 {width} {height}" width="{width}" height="{height}" '
        'role="img" aria-label="action and encoder traces">',
        f'<rect x="{left}" y="{top}" width="{plot_w}" height="{plot_h}" fill="#fafafa" '
        'stroke="#bbb"/>',
    ]
    for d in DOFS:
        values = arrays[d.action_key][:, 0]
        parts.append(polyline(values, d.low, d.high, colours[d.name], False, f"{d.label} command"))
    for d in ENCODED_DOFS:
        lo, hi = encoder_ranges[d.encoder_key]
        values = arrays[d.encoder_key][:, 0]
        parts.append(polyline(values, lo, hi, colours[d.name], True, f"{d.label} encoder"))
    duration = (n - 1) / CONTROL_RATE_HZ
    parts.append(f'<text x="{left}" y="{height - 4}">0 s</text>')
    parts.append(
        f'<text x="{left + plot_w}" y="{height - 4}" text-anchor="end">{duration:.1f} s</text>'
    )
    parts.append(f'<text x="{left - 4}" y="{top + 8}" text-anchor="end">max</text>')
    parts.append(f'<text x="{left - 4}" y="{top + plot_h}" text-anchor="end">min</text>')
    parts.append("</svg>")
    return "".join(parts)


def _strip(images: np.ndarray, count: int) -> tuple[str, list[int]]:
    """Evenly spaced frames side by side, as a JPEG data URI, and their steps."""
    import cv2  # heavy: not loaded by `hannes --help` (the command's defaults come from here)

    steps = sorted(set(np.linspace(0, len(images) - 1, count).round().astype(int).tolist()))
    strip = np.concatenate([images[s] for s in steps], axis=1)
    ok, data = cv2.imencode(
        ".jpg", cv2.cvtColor(strip, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 85]
    )
    if not ok:
        raise HannesError("could not encode a frame strip as JPEG")
    return "data:image/jpeg;base64," + base64.b64encode(data.tobytes()).decode(), steps


# ---------------------------------------------------------------------------------------- page

CSS = """
body { font-family: system-ui, sans-serif; margin: 24px; color: #222; max-width: 1200px; }
h1 { font-size: 1.5em; } h2 { border-bottom: 1px solid #ddd; padding-bottom: 4px; }
table { border-collapse: collapse; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 3px 8px; text-align: right; }
th, td:first-child, td.text { text-align: left; }
.chart text, .trace text { font-size: 10px; fill: #444; }
.episode { border: 1px solid #ddd; border-radius: 6px; padding: 8px; margin: 8px 0;
  display: flex; gap: 12px; align-items: center; flex-wrap: wrap; }
.episode.flagged { border-color: #d62728; }
.episode h3 { margin: 0; font-size: 0.95em; width: 100%; }
.badge { background: #d62728; color: white; border-radius: 4px; padding: 1px 6px;
  font-size: 0.8em; margin-left: 6px; font-weight: normal; }
.strip { image-rendering: pixelated; border: 1px solid #ccc; }
.legend span { margin-right: 14px; } .ok { color: #2ca02c; }
"""


def _counts_table(episodes: list[EpisodeSummary]) -> str:
    counts = Counter((e.object, e.scenario) for e in episodes)
    scenarios = [s for s in SCENARIOS if any(e.scenario == s for e in episodes)]
    objects = sorted({e.object for e in episodes})
    head = "".join(f"<th>{html.escape(SCENARIO_TITLE[s])}</th>" for s in scenarios)
    rows = []
    for obj in objects:
        cells = "".join(f"<td>{counts.get((obj, s), 0)}</td>" for s in scenarios)
        total = sum(counts.get((obj, s), 0) for s in scenarios)
        rows.append(f"<tr><td>{html.escape(obj)}</td>{cells}<td><b>{total}</b></td></tr>")
    totals = "".join(
        f"<td><b>{sum(1 for e in episodes if e.scenario == s)}</b></td>" for s in scenarios
    )
    rows.append(f"<tr><td><b>all objects</b></td>{totals}<td><b>{len(episodes)}</b></td></tr>")
    return (
        f'<table id="counts-table"><tr><th>object</th>{head}<th>all scenarios</th></tr>'
        + "".join(rows)
        + "</table>"
    )


def _flags_section(episodes: list[EpisodeSummary]) -> str:
    flags = [f for e in episodes for f in e.flags]
    if not flags:
        return '<p class="ok">No quality flags: every episode passed every check.</p>'
    kinds = Counter(f.kind for f in flags)
    flagged = sum(1 for e in episodes if e.flags)
    summary = ", ".join(f"{k}: {v}" for k, v in sorted(kinds.items()))
    rows = "".join(
        f'<tr class="flag"><td><a href="#ep-{f.episode}">{f.episode}</a></td>'
        f'<td class="text">{html.escape(episodes[f.episode].scenario)}</td>'
        f'<td class="text">{html.escape(episodes[f.episode].object)}</td>'
        f'<td class="text">{html.escape(f.kind)}</td>'
        f'<td class="text">{html.escape(f.detail)}</td>'
        f"<td>{'' if f.step is None else f.step}</td></tr>"
        for f in flags
    )
    return (
        f"<p>{flagged} of {len(episodes)} episodes flagged ({summary}).</p>"
        '<table id="flags-table"><tr><th>episode</th><th>scenario</th><th>object</th>'
        f"<th>flag</th><th>detail</th><th>from step</th></tr>{rows}</table>"
    )


@dataclass
class Report:
    path: Path
    episodes: int
    shown: int
    flags: int
    flagged_episodes: int

    def line(self) -> str:
        return (
            f"wrote {self.path}: {self.episodes} episodes ({self.shown} drawn), "
            f"{self.flags} quality flag(s) on {self.flagged_episodes} episode(s)"
        )


def build_report(
    store_path: str | Path,
    out_dir: str | Path,
    *,
    max_episodes: int | None = None,
    frames: int = FRAMES_PER_STRIP,
    progress: bool = False,
) -> Report:
    """Write `out_dir/index.html` and `out_dir/report.json` for a store. Flags cover every
    episode; cards (frame strip and traces) the first `max_episodes` (default all)."""
    from matplotlib.colors import to_hex

    from .preview import DOF_COLOURS  # the preview figure's colours

    if frames < 1:
        raise HannesError("--frames must be at least 1")
    if max_episodes is not None and max_episodes < 0:
        raise HannesError("--episodes must be >= 0")
    store = DatasetStore(store_path)
    if store.n_episodes == 0:
        raise HannesError(f"{store_path} holds no episodes to report on")
    colours = {name: to_hex(c) for name, c in DOF_COLOURS.items()}
    lengths = store.episode_lengths
    median = float(np.median(lengths))
    encoder_ranges = {}
    for key in ENCODER_KEYS:
        values = store.read(key, 0, store.n_steps)
        encoder_ranges[key] = (float(values.min()), float(values.max()))
    shown = store.n_episodes if max_episodes is None else min(max_episodes, store.n_episodes)
    episodes, cards = [], []
    for e in tqdm(range(store.n_episodes), desc="report", unit="ep", disable=not progress):
        arrays = store.episode(e)
        label = store.labels[e]
        summary = EpisodeSummary(
            e, store.scenarios[e], str(label.get("object", "-")), int(lengths[e])
        )
        summary.flags = episode_flags(e, arrays, median)
        episodes.append(summary)
        if e < shown:
            cards.append(_card(summary, arrays, encoder_ranges, colours, frames))
    page = _page(store, episodes, cards, shown, colours)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomically(out / REPORT_FILE, page)
    data = {
        "store": str(store.path),
        "episodes": [
            {
                **{k: v for k, v in asdict(s).items() if k != "flags"},
                "flags": [asdict(f) for f in s.flags],
            }
            for s in episodes
        ],
        "thresholds": {
            "frozen_min_s": FROZEN_MIN_S,
            "saturated_fraction": SATURATED_FRACTION,
            "short_min_s": SHORT_MIN_S,
            "short_median_fraction": SHORT_MEDIAN_FRACTION,
        },
    }
    write_text_atomically(out / DATA_FILE, json.dumps(data, indent=2))
    n_flags = sum(len(s.flags) for s in episodes)
    return Report(
        out / REPORT_FILE, len(episodes), shown, n_flags, sum(1 for s in episodes if s.flags)
    )


def _card(summary: EpisodeSummary, arrays, encoder_ranges, colours, frames: int) -> str:
    uri, steps = _strip(arrays[IMAGE_KEY], frames)
    badges = "".join(f'<span class="badge">{html.escape(f.kind)}</span>' for f in summary.flags)
    h, w = arrays[IMAGE_KEY].shape[1:3]
    return (
        f'<div class="episode{" flagged" if summary.flags else ""}" id="ep-{summary.index}">'
        f"<h3>episode {summary.index} · {html.escape(summary.scenario)} · "
        f"{html.escape(summary.object)} · {summary.length} steps "
        f"({summary.length / CONTROL_RATE_HZ:.1f} s){badges}</h3>"
        f'<img class="strip" src="{uri}" width="{w * len(steps)}" height="{h}" '
        f'alt="palm frames of episode {summary.index} at steps {steps}" '
        f'title="steps {", ".join(map(str, steps))}">'
        + _svg_traces(arrays, encoder_ranges, colours)
        + "</div>"
    )


def _page(store: DatasetStore, episodes, cards, shown: int, colours) -> str:
    lengths = np.array([e.length for e in episodes])
    legend = "".join(
        f'<span style="color:{colours[d.name]}">━ {html.escape(d.label)} command</span>'
        for d in DOFS
    ) + "".join(
        f'<span style="color:{colours[d.name]}">┅ {html.escape(d.label)} encoder</span>'
        for d in ENCODED_DOFS
    )
    scenario_counts = Counter(e.scenario for e in episodes)
    summary_rows = [
        ("store", html.escape(str(store.path))),
        ("schema", str(store.schema_version)),
        ("episodes", str(len(episodes))),
        ("steps", f"{int(lengths.sum())} ({lengths.sum() / CONTROL_RATE_HZ / 60:.1f} min)"),
        (
            "episode length",
            f"min {lengths.min()}, median {np.median(lengths):g}, max {lengths.max()} steps",
        ),
        (
            "scenarios",
            ", ".join(f"{s} {scenario_counts[s]}" for s in SCENARIOS if s in scenario_counts),
        ),
        ("objects", str(len({e.object for e in episodes}))),
        ("flagged episodes", str(sum(1 for e in episodes if e.flags))),
    ]
    summary = "".join(f'<tr><td>{k}</td><td class="text">{v}</td></tr>' for k, v in summary_rows)
    more = (
        f"<p>Showing the first {shown} of {len(episodes)} episodes (--episodes).</p>"
        if shown < len(episodes)
        else ""
    )
    title = f"Dataset report: {html.escape(store.path.name)}"
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title>
<meta name="viewport" content="width=device-width, initial-scale=1">
<style>{CSS}</style></head>
<body>
<h1>{title}</h1>
<section id="summary"><h2>Summary</h2><table>{summary}</table></section>
<section id="counts"><h2>Episodes per scenario and object</h2>{_counts_table(episodes)}</section>
<section id="lengths"><h2>Episode lengths</h2>{_svg_histogram(lengths)}</section>
<section id="flags"><h2>Quality flags</h2>{_flags_section(episodes)}
<p>Checks: the same palm frame for {FROZEN_MIN_S:g} s or more; a command at one bound for more
than {SATURATED_FRACTION:.0%} of the episode, or outside its range; an episode shorter than
{SHORT_MIN_S:g} s or {SHORT_MEDIAN_FRACTION:.0%} of the median length.</p></section>
<section id="episodes"><h2>Episodes</h2>
<p class="legend">{legend}</p>
<p>Commands are drawn between their device bounds, encoders between the store's lowest and
highest reading; frames run from the first to the last step.</p>{more}
{"".join(cards)}
</section>
</body></html>
"""
