"""`flywheel report EVAL.json ...`: iterations compared on one benchmark, as a table, Markdown, SVG; CI gates."""

from __future__ import annotations

from pathlib import Path

from flywheel.atomic_files import replace_text
from flywheel.cli.context import Context
from flywheel.cli.parsing import add_command, checked_output


def register(subparsers, common) -> None:
    cmd = add_command(subparsers, "report", help="compare evaluation reports of successive iterations (and gate CI)",
                      example="flywheel report eval_v1.json eval_v2.json --markdown report.md --svg report.svg "
                              "--fail-on-regression", common=common, json_output=True)
    cmd.add_argument("reports", metavar="EVAL.json", nargs="+", type=Path,
                     help="files written by `flywheel eval --report`, oldest iteration first")
    cmd.add_argument("--markdown", metavar="FILE", type=Path, help="also write the comparison as Markdown")
    cmd.add_argument("--svg", metavar="FILE", type=Path, help="also plot the success rates (with intervals) as SVG")
    cmd.add_argument("--fail-below", metavar="RATE", type=float,
                     help="exit 8 when the newest iteration's success rate is below RATE (0 to 1)")
    cmd.add_argument("--fail-on-regression", action="store_true",
                     help="exit 8 when the newest iteration lost more trials than it gained against the one before "
                          "and McNemar's exact test puts that below p = 0.05")
    cmd.set_defaults(handler=run_report)


def run_report(ctx: Context) -> int:
    from flywheel.report import check_gates, checked_threshold, compare_reports
    from flywheel.report_render import describe_benchmark, render, table_rows

    args = ctx.args
    checked_threshold(args.fail_below)  # before any file is written or anything printed
    targets = {name: checked_output(f"--{name}", target) for name, target in (("markdown", args.markdown),
                                                                               ("svg", args.svg)) if target is not None}
    comparison = compare_reports(list(args.reports))
    for name, target in targets.items():
        replace_text(target, render(name, comparison))

    def human() -> None:
        rows = table_rows(comparison)
        widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
        print(f"benchmark: {describe_benchmark(comparison.benchmark)}")
        for row in rows:
            print("  ".join(cell.ljust(width) for cell, width in zip(row, widths)).rstrip())

    ctx.emit(comparison.to_json(), human)
    check_gates(comparison, fail_below=args.fail_below, fail_on_regression=args.fail_on_regression)
    return 0
