"""An episode as one self-contained SVG: camera frames above, one panel per feature over time below.

Frames where `intervention` was set are shaded in every panel, and a corrective episode's failure-context
and recovery ranges are banded, so a reviewer sees at a glance where a human took over and what followed.
"""

from __future__ import annotations

import base64
import io
from html import escape

import numpy as np

from flywheel.algebra.episode_view import EpisodeView

WIDTH, LEFT, RIGHT = 960, 70, 20
PANEL_HEIGHT, PANEL_GAP, THUMB_HEIGHT = 130, 34, 96
PALETTE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22",
           "#17becf")
BANDS = {"failure_frames": ("#f4a6a6", "failure context"), "recovery_frames": ("#a6dba0", "recovery")}
POINTS_MAX = 800  # per line: enough for the eye, small files for long episodes


def episode_svg(view: EpisodeView, signals: dict[str, np.ndarray],
                frames: dict[str, list[tuple[int, np.ndarray]]]) -> str:
    """The picture `flywheel episodes show --svg FILE` writes."""
    length = view.record.length
    plot_width = WIDTH - LEFT - RIGHT

    def x(frame: float) -> float:
        return LEFT + plot_width * (frame / max(length - 1, 1))

    top = 48
    parts = [f'<text x="{LEFT}" y="20" font-size="14">{escape(_title(view))}</text>',
             f'<text x="{LEFT}" y="36" fill="#555">{escape(_legend(view))}</text>']
    for camera, shots in frames.items():
        parts += _thumbnails(camera, shots, top=top, x=x)
        top += THUMB_HEIGHT + 44
    ticks = sorted({index for shots in frames.values() for index, _ in shots}) or _even_ticks(length)
    for name, values in signals.items():
        parts += _panel(view, name, values, top=top, x=x, ticks=ticks)
        top += PANEL_HEIGHT + PANEL_GAP
    parts += [f'<text x="{x(tick):.1f}" y="{top - PANEL_GAP + 14}" text-anchor="middle">{tick}</text>' for tick in ticks]
    parts.append(f'<text x="{LEFT + plot_width / 2}" y="{top + 6}" text-anchor="middle">frame (at {view.fps:g} fps)</text>')
    top += 12
    head = (f'<svg xmlns="http://www.w3.org/2000/svg" xmlns:xlink="http://www.w3.org/1999/xlink" width="{WIDTH}" '
            f'height="{top + 16}" font-family="sans-serif" font-size="11">')
    return "\n".join([head, f"<title>{escape(_title(view))}</title>", *parts, "</svg>"]) + "\n"


def _even_ticks(length: int) -> list[int]:
    return sorted({round(k * (length - 1) / 5) for k in range(6)}) if length > 1 else [0]


def _title(view: EpisodeView) -> str:
    task = f', task "{view.record.task}"' if view.record.task else ""
    return (f"{view.version} episode {view.record.index}: {view.record.length} frames "
            f"({view.record.length / view.fps:.1f} s){task}")


def _legend(view: EpisodeView) -> str:
    marks = []
    if view.interventions:
        marks.append(f"shaded: intervention ({sum(b - a for a, b in view.interventions)} frames)")
    for field, (_, label) in BANDS.items():
        span = view.record.metadata.get(field)
        if span:
            marks.append(f"{label} band: frames {span[0]}..{span[1]}")
    success = view.record.metadata.get("success")
    marks.append(f"success: {'unknown' if success is None else str(success).lower()}")
    return "; ".join(marks)


def _thumbnails(camera: str, shots: list[tuple[int, np.ndarray]], *, top: float, x) -> list[str]:
    parts = [f'<text x="{LEFT}" y="{top + 10}">{escape(camera)}</text>']
    if not shots:
        return parts
    height, width = shots[0][1].shape[:2]
    scale = THUMB_HEIGHT / height
    span = (WIDTH - LEFT - RIGHT) / len(shots)
    thumb_width = min(width * scale, span - 6)
    for k, (index, image) in enumerate(shots):
        left = LEFT + k * span
        parts.append(f'<image x="{left:.1f}" y="{top + 16}" width="{thumb_width:.1f}" height="{THUMB_HEIGHT}" '
                     f'preserveAspectRatio="xMinYMin meet" style="image-rendering:pixelated" '
                     f'xlink:href="data:image/png;base64,{_png(image)}"><title>frame {index}</title></image>')
        parts.append(f'<text x="{left:.1f}" y="{top + THUMB_HEIGHT + 28}" fill="#555">frame {index}</text>')
    return parts


def _panel(view: EpisodeView, name: str, values: np.ndarray, *, top: float, x, ticks: list[int]) -> list[str]:
    bottom = top + PANEL_HEIGHT
    low, high = float(np.nanmin(values)), float(np.nanmax(values))
    if high - low < 1e-12:
        low, high = low - 0.5, high + 0.5

    def y(value: np.ndarray) -> np.ndarray:
        return bottom - PANEL_HEIGHT * (value - low) / (high - low)

    count = values.shape[1]
    parts = [f'<text x="{LEFT}" y="{top - 6}">{escape(name)} ({count} value{"s" if count != 1 else ""})</text>']
    parts += _bands(view, top=top, x=x)
    parts += [f'<line x1="{x(tick):.1f}" y1="{top}" x2="{x(tick):.1f}" y2="{bottom}" stroke="#bbb" '
              'stroke-dasharray="2,3"/>' for tick in ticks]
    parts += [f'<rect x="{LEFT}" y="{top}" width="{WIDTH - LEFT - RIGHT}" height="{PANEL_HEIGHT}" fill="none" '
              'stroke="#999"/>',
              f'<text x="{LEFT - 6}" y="{top + 10}" text-anchor="end">{high:.3g}</text>',
              f'<text x="{LEFT - 6}" y="{bottom}" text-anchor="end">{low:.3g}</text>']
    stride = max(1, -(-len(values) // POINTS_MAX))
    frames = np.arange(0, len(values), stride)
    names = view.feature(name).names
    for column in range(values.shape[1]):
        points = " ".join(f"{x(f):.1f},{v:.1f}" for f, v in zip(frames, y(values[frames, column])))
        label = names[column] if names and len(names) == values.shape[1] else f"{name}[{column}]"
        parts.append(f'<polyline points="{points}" fill="none" stroke="{PALETTE[column % len(PALETTE)]}" '
                     f'stroke-width="1"><title>{escape(str(label))}</title></polyline>')
    return parts


def _bands(view: EpisodeView, *, top: float, x) -> list[str]:
    def rect(start: float, end: float, colour: str, opacity: float) -> str:
        left = x(max(start - 0.5, 0))
        right = x(min(end - 0.5, view.record.length - 1))
        return (f'<rect x="{left:.1f}" y="{top}" width="{max(right - left, 1.0):.1f}" height="{PANEL_HEIGHT}" '
                f'fill="{colour}" fill-opacity="{opacity}"/>')

    parts = []
    for field, (colour, _) in BANDS.items():
        span = view.record.metadata.get(field)
        if span:
            parts.append(rect(span[0], span[1], colour, 0.35))
    parts += [rect(start, end, "#f0c36d", 0.45) for start, end in view.interventions or ()]
    return parts


def _png(image: np.ndarray) -> str:
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image)).save(buffer, format="PNG", optimize=True)
    return base64.b64encode(buffer.getvalue()).decode("ascii")
