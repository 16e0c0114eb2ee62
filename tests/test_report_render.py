"""The comparison written out: Markdown tables and the SVG plot of success rates with intervals."""

import xml.etree.ElementTree as ElementTree

import pytest

from flywheel.errors import UsageError
from flywheel.report import compare_reports
from flywheel.report_render import RENDERERS, render


@pytest.fixture
def comparison(write_report, tmp_path):
    first = write_report(tmp_path / "a.json", [False] * 3 + [True], policy="pi@v1")
    second = write_report(tmp_path / "b.json", [True] * 3 + [False], policy="pi|x@v2", occluded=("wrist",),
                          seed=10_000)
    first.write_text(first.read_text().replace('"occluded": []', '"occluded": ["wrist"]'))
    return compare_reports([first, second])


def test_markdown_holds_the_benchmark_and_one_row_per_iteration(comparison):
    text = render("markdown", comparison)
    assert "seen objects, random scene, xhand, wrist occluded; 4 trials, seeds 10000..10003" in text
    rows = [line for line in text.splitlines() if line.startswith("| ")]
    assert len(rows) == 3 and "pi\\|x@v2" in rows[2]  # a pipe in a name does not break the table
    assert "1/4 (25%)" in rows[1] and "3/4 (75%)" in rows[2] and "+3 / -1 (p = 0.62)" in rows[2]
    assert "D_uni@v1" in rows[1] and "gained seeds [10000, 10001, 10002], lost seeds [10003]" in text


def test_the_svg_plots_each_rate_as_a_bar_of_its_height(comparison):
    root = ElementTree.fromstring(render("svg", comparison))  # well-formed, names escaped
    bars = root.findall("{http://www.w3.org/2000/svg}rect")
    heights = [float(bar.get("height")) for bar in bars]
    assert len(bars) == 2 and heights[1] == pytest.approx(3 * heights[0])
    assert [bar.find("{http://www.w3.org/2000/svg}title").text for bar in bars] == ["pi@v1: 1/4", "pi|x@v2: 3/4"]


def test_an_unknown_format_lists_the_known_ones(comparison):
    with pytest.raises(UsageError, match=", ".join(sorted(RENDERERS))):
        render("pdf", comparison)
