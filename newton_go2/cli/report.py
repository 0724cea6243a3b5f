"""``newton-go2 report``: results folder -> tables, figures and report.md (thin wrapper)."""

from __future__ import annotations

import json
from pathlib import Path

import click

from newton_go2.cli.common import OutputPath


@click.command("report")
@click.argument("results_dir", type=click.Path(path_type=Path))
@click.option("--out", "out_dir", required=True, type=OutputPath(file_okay=False, path_type=Path),
              help="Folder for report.md, tables/ and figures/ (created if missing).")
@click.option("--runs", "runs", multiple=True,
              type=click.Path(exists=True, file_okay=False, path_type=Path),
              help="Training-run folder with progress.jsonl or metrics.csv (and optional "
                   "phases.json) for learning curves; repeat for several runs.")
@click.option("--results-md", "results_md", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="Markdown file (RESULTS.md) whose ablation block, between the markers "
                   "'<!-- ablation: written by ... -->' and '<!-- ablation: end -->', is rewritten with "
                   "the report's multi-task ablation table and its one-factor contrasts.")
@click.option("--json", "as_json", is_flag=True, help="Print {\"report\": path} as JSON.")
def report(results_dir: Path, out_dir: Path, runs: tuple[Path, ...], results_md: Path | None, as_json: bool) -> None:
    """Build the cross-evaluation report from RESULTS_DIR.

    RESULTS_DIR holds one JSON per policy run and task, <policy_run>/<task>.json, as the
    evaluator writes them. Writes SR / FR / error / alive-time matrices (mean over seeds,
    sample std, 95 % bootstrap CI) as CSV, Markdown and JSON, the retention table and the
    ablation's contrasts (bootstrap and Welch t intervals over seeds), PNG figures and report.md.

    \b
    Examples:
      newton-go2 report results/ --out results/report
      newton-go2 report results/gpu --out results/gpu/report --results-md RESULTS.md
    """
    from newton_go2.evaluate.aggregate import load_results
    from newton_go2.evaluate.report import ablation_block_span, build_report

    if not results_dir.is_dir():
        raise click.BadParameter(f"'{results_dir}' is not a folder.", param_hint="RESULTS_DIR")
    if results_md is not None:
        try:
            ablation_block_span(results_md.read_text(), str(results_md))
        except ValueError as exc:
            raise click.BadParameter(str(exc), param_hint="--results-md") from exc
    try:
        if not load_results(results_dir):
            raise click.BadParameter(
                f"'{results_dir}' holds no result JSON (<policy_run>/<task>.json with policy, "
                "seed, task and summary).", param_hint="RESULTS_DIR")
        path = build_report(results_dir, out_dir, runs, results_md)
    except ValueError as exc:
        raise click.UsageError(str(exc)) from exc
    click.echo(json.dumps({"report": str(path)}) if as_json else f"report: {path}")
