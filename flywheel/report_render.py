"""How a comparison of iterations is written out: Markdown for people and CI pages, SVG for the plot.

Renderers are registered by name (`markdown`, `svg`); `flywheel report --markdown FILE --svg FILE` uses them.
"""

from __future__ import annotations

from html import escape
from typing import Callable, Protocol

from flywheel.errors import UsageError
from flywheel.report import Comparison, Iteration


class Renderer(Protocol):
    def __call__(self, comparison: Comparison) -> str: ...


RENDERERS: dict[str, Renderer] = {}


def renderer(name: str) -> Callable[[Renderer], Renderer]:
    def register(function: Renderer) -> Renderer:
        RENDERERS[name] = function
        return function

    return register


def render(name: str, comparison: Comparison) -> str:
    if name not in RENDERERS:
        raise UsageError(f"unknown report format {name!r}; choose one of {', '.join(sorted(RENDERERS))}")
    return RENDERERS[name](comparison)


def describe_benchmark(benchmark: dict) -> str:
    occluded = f", {', '.join(benchmark['occluded'])} occluded" if benchmark["occluded"] else ""
    last = benchmark["seed"] + benchmark["trials"] - 1
    named = f"{benchmark['name']} (" if benchmark.get("name") else ""
    return (f"{named}{benchmark['mode']}, {benchmark['objects']} objects, {benchmark['scene']} scene, {benchmark['embodiment']}"
            f"{occluded}; {benchmark['trials']} trials, seeds {benchmark['seed']}..{last}, "
            f"{benchmark['max_seconds']:g} s each" + (")" if named else ""))


def _closest(iteration: Iteration) -> str:
    return "-" if iteration.median_closest_m is None else f"{100 * iteration.median_closest_m:.1f} cm"


def table_rows(comparison: Comparison) -> list[list[str]]:
    """Header and one row per iteration, as text cells (the terminal and Markdown share them)."""
    rows = [["#", "policy", "trained on", "successes", "95% interval", "touched", "lifted", "closest",
             "vs previous"]]
    for k, it in enumerate(comparison.iterations):
        low, high = it.interval
        versus = "-"
        if k:
            change = comparison.changes[k - 1]
            versus = f"+{len(change.gained)} / -{len(change.lost)} (p = {change.p_value:.2f})"
        settings = " ".join(f"{key}={value}" for key, value in it.settings)
        rows.append([str(k + 1), it.policy + (f" [{settings}]" if settings else ""), ", ".join(it.trained_on) or "-",
                     f"{it.successes}/{len(it.outcomes)} ({it.rate:.0%})", f"{low:.0%} to {high:.0%}", str(it.touched),
                     str(it.lifted), _closest(it), versus])
    return rows


@renderer("markdown")
def markdown(comparison: Comparison) -> str:
    rows = table_rows(comparison)
    lines = ["# Evaluation report", "", f"Benchmark: {describe_benchmark(comparison.benchmark)}.", "",
             "| " + " | ".join(rows[0]) + " |", "|" + "---|" * len(rows[0])]
    lines += ["| " + " | ".join(cell.replace("|", "\\|") for cell in row) + " |" for row in rows[1:]]
    lines += ["", "Successes with Wilson 95 % intervals. *vs previous*: trials (same seeds) gained and lost against "
              "the iteration before, with McNemar's exact p-value over the trials whose outcome changed.", ""]
    for k, change in enumerate(comparison.changes):
        if change.gained or change.lost:
            lines.append(f"- {comparison.iterations[k + 1].policy}: gained seeds {list(change.gained) or '-'}, "
                         f"lost seeds {list(change.lost) or '-'}")
    return "\n".join(lines).rstrip() + "\n"


@renderer("svg")
def svg(comparison: Comparison) -> str:
    """Success rate per iteration as bars with their 95 % intervals as whiskers."""
    width, height, left, bottom, top = 120 + 90 * len(comparison.iterations), 300, 60, 60, 30
    plot = height - bottom - top

    def y(rate: float) -> float:
        return top + plot * (1 - rate)

    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" font-family="sans-serif" '
             'font-size="12">', f'<title>{escape(describe_benchmark(comparison.benchmark))}</title>',
             f'<line x1="{left}" y1="{top}" x2="{left}" y2="{top + plot}" stroke="black"/>',
             f'<line x1="{left}" y1="{top + plot}" x2="{width - 20}" y2="{top + plot}" stroke="black"/>']
    for tick in (0.0, 0.25, 0.5, 0.75, 1.0):
        parts.append(f'<text x="{left - 8}" y="{y(tick) + 4:.1f}" text-anchor="end">{tick:.0%}</text>')
        parts.append(f'<line x1="{left}" y1="{y(tick):.1f}" x2="{width - 20}" y2="{y(tick):.1f}" stroke="#ddd"/>')
    for k, it in enumerate(comparison.iterations):
        centre = left + 50 + 90 * k
        low, high = it.interval
        parts += [
            f'<rect x="{centre - 25}" y="{y(it.rate):.1f}" width="50" height="{plot * it.rate:.1f}" fill="#4a7fb5">'
            f'<title>{escape(it.policy)}: {it.successes}/{len(it.outcomes)}</title></rect>',
            f'<line x1="{centre}" y1="{y(high):.1f}" x2="{centre}" y2="{y(low):.1f}" stroke="black"/>',
            f'<line x1="{centre - 8}" y1="{y(high):.1f}" x2="{centre + 8}" y2="{y(high):.1f}" stroke="black"/>',
            f'<line x1="{centre - 8}" y1="{y(low):.1f}" x2="{centre + 8}" y2="{y(low):.1f}" stroke="black"/>',
            f'<text x="{centre}" y="{top + plot + 18}" text-anchor="middle">{escape(it.policy)}</text>',
            f'<text x="{centre}" y="{top + plot + 34}" text-anchor="middle">{it.successes}/{len(it.outcomes)}</text>',
        ]
    parts.append(f'<text x="{left}" y="{top - 12}">success rate (95 % interval)</text>')
    parts.append("</svg>")
    return "\n".join(parts) + "\n"
