"""The report reproduces the seed's committed 6.1 matrix and writes every artefact."""

from __future__ import annotations

import importlib.util
import inspect
import json
import math
import re
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest
import torch
from click.testing import CliRunner

from newton_go2.cli.report import report
from newton_go2.evaluate.aggregate import (
    POLICY_ORDER,
    aggregate,
    load_results,
    retention_rows,
    summary_row,
)
from newton_go2.evaluate.metrics import TASKS, THRESHOLDS, EpisodeAccumulator, summarize
from newton_go2.evaluate.report import build_report
from newton_go2.util import append_chunk, atomic_write_json

FIXTURE = Path(__file__).parent / "fixtures" / "thesis_matrix"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _fixture_module():
    spec = importlib.util.spec_from_file_location("make_fixture", FIXTURE / "make_fixture.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


THESIS = _fixture_module()


def write_runs(root: Path) -> list[Path]:
    """Two run folders: progress.jsonl with phases.json, and a metrics.csv."""
    a = root / "MTL_s0"
    a.mkdir(parents=True)
    lines = [json.dumps({"iteration": i, "mean_reward": 0.01 * i, "mean_episode_length": 10 + i,
                         "terrain_level": i / 50, "sr/B2": min(1.0, i / 80), "sr/C2": i / 120})
             for i in range(100)]
    (a / "progress.jsonl").write_text("\n".join(lines) + "\n")
    (a / "phases.json").write_text(json.dumps([{"name": "P0", "start_iteration": 0},
                                               {"name": "P1", "start_iteration": 60}]))
    b = root / "A1_s0"
    b.mkdir()
    (b / "metrics.csv").write_text("iteration,mean_reward\n" +
                                   "".join(f"{i},{0.02 * i}\n" for i in range(50)))
    return [a, b]


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    runs = write_runs(root / "runs")
    path = build_report(FIXTURE, root / "out", runs=runs)
    return path, root, runs


def sr_json(built) -> dict:
    return json.loads((built[0].parent / "tables" / "SR.json").read_text())


def test_fixture_has_one_file_per_policy_seed_and_task():
    results = load_results(FIXTURE)
    assert len(results) == 18 * 5
    assert {r["policy"] for r in results} == set(POLICY_ORDER)


def test_sr_mean_matrix_reproduces_committed_6_1(built):
    m = sr_json(built)
    assert m["policies"] == list(POLICY_ORDER)
    assert m["tasks"] == list(THESIS.TASKS)
    for i, p in enumerate(m["policies"]):
        np.testing.assert_allclose(m["mean"][i], THESIS.MEAN_SR[p], atol=1e-4, rtol=0)
        assert m["row_mean"][i] == pytest.approx(THESIS.ROW_MEAN_SR[p], abs=1e-4)
    assert m["n_seeds"] == [[3] * 5] * 6


def test_sr_std_matrix_is_the_sample_std(built):
    m = sr_json(built)
    assert m["std_ddof"] == 1
    for i, p in enumerate(m["policies"]):
        np.testing.assert_allclose(m["std"][i], THESIS.STD_SR[p], atol=1e-3, rtol=0)
    # The committed std is ddof = 1: ddof = 0 misses it (MTL on B2: 0.114 vs 0.1393).
    ddof0 = np.std(THESIS.PER_SEED_SR["MTL"], axis=0, ddof=0)
    assert abs(ddof0[3] - THESIS.STD_SR["MTL"][3]) > 1e-2


def test_bootstrap_ci_brackets_the_mean(built):
    m = sr_json(built)
    for lo_row, mean_row, hi_row in zip(m["ci_low"], m["mean"], m["ci_high"]):
        for lo, mean, hi in zip(lo_row, mean_row, hi_row):
            assert lo - 1e-12 <= mean <= hi + 1e-12


def test_retention_matches_the_committed_means():
    rows = {r["task"]: r for r in retention_rows(aggregate(load_results(FIXTURE)))}
    assert list(rows) == list(THESIS.TASKS)
    for j, q in enumerate(THESIS.TASKS):
        expected = THESIS.MEAN_SR["MTL"][j] - THESIS.MEAN_SR[q][j]
        assert rows[q]["delta"] == pytest.approx(expected, abs=2e-4)
        assert rows[q]["ci_low"] <= rows[q]["delta"] <= rows[q]["ci_high"]
    assert rows["B2"]["delta"] == pytest.approx(0.6415 - 0.9997, abs=2e-4)


def test_multi_task_variants_table(tmp_path):
    """Each MTL-like row gets its Delta per task against the specialists and the 5-point verdict."""
    import shutil

    from newton_go2.evaluate.report import multi_task_markdown

    res = tmp_path / "res"
    shutil.copytree(FIXTURE, res, ignore=shutil.ignore_patterns("*.py", "*.md"))
    for seed in range(3):  # an "MTL-auto" row: the seed's MTL numbers under another name
        (res / f"MTL-auto_s{seed}").mkdir()
        for f in (res / f"MTL_s{seed}").glob("*.json"):
            r = json.loads(f.read_text())
            (res / f"MTL-auto_s{seed}" / f.name).write_text(json.dumps({**r, "policy": "MTL-auto"}))
    agg = aggregate(load_results(res))
    table = multi_task_markdown(agg)
    rows = {line.split("|")[1].strip(): line for line in table.splitlines()[2:] if line.startswith("| ")}
    assert set(rows) == {"MTL", "MTL-auto"} and rows["MTL"].split("|")[2:] == rows["MTL-auto"].split("|")[2:]
    deltas = {r["task"]: r["delta"] for r in retention_rows(agg)}
    cells = [c.strip() for c in rows["MTL"].split("|")[2:-1]]
    assert cells[-2] == f"{100 * min(deltas.values()):+.1f}" == "-52.6"  # gaps: 0.3737 - 0.8993
    assert cells[-1] == "no" and cells[3].startswith(f"{100 * deltas['B2']:+.1f} ± ")
    assert "No multi-task policy" in multi_task_markdown(aggregate(load_results(FIXTURE / "A1_s0")))


def test_held_out_results_stay_in_the_matrices_and_out_of_the_specialist_comparisons(tmp_path):
    """A held-out task (C1: no specialist) among the results: a column of the SR matrix, not of the
    multi-task verdict (which would read "a task is missing") nor of the ablation's tables."""
    import shutil

    from newton_go2.evaluate.report import ablation_markdown, metric_markdown, multi_task_markdown

    res = tmp_path / "res"
    shutil.copytree(FIXTURE, res, ignore=shutil.ignore_patterns("*.py", "*.md"))
    r = json.loads((res / "MTL_s0" / "C2.json").read_text())
    (res / "MTL_s0" / "C1.json").write_text(json.dumps({**r, "task": "C1"}))
    agg = aggregate(load_results(res))
    assert agg.tasks[-1] == "C1" and "| C1 |" in metric_markdown(agg, "SR").splitlines()[0]
    table = multi_task_markdown(agg)
    assert "C1" not in table and "a task is missing" not in table and "| MTL |" in table
    assert "SR C1" not in ablation_markdown(agg) and "SR C2" in ablation_markdown(agg)


def test_a_held_out_only_report_measures_each_terrain_against_its_base_tasks_specialist(tmp_path):
    """`run.sh eval-held-out`'s results (C1, H1..: no task of the benchmark) build a report: retention
    and the multi-task rows are measured against the base's specialist (C1 -> C2, H1 -> B1); the
    benchmark-only sections (ablation, the seed's matrix) are left out, not failed on."""
    from newton_go2.evaluate.report import build_report

    res = tmp_path / "res"
    for policy, held_out, base in (("MTL", "C1", "C2"), ("C2", "C1", "C2"), ("MTL", "H1", "B1"), ("B1", "H1", "B1")):
        r = json.loads((FIXTURE / f"{policy}_s0" / f"{base}.json").read_text())
        r["summary"]["n_episodes"] = 1024  # counted episodes: a one-seed difference gets its interval
        atomic_write_json(res / f"{policy}_s0" / f"{held_out}.json", {**r, "task": held_out})
    agg = aggregate(load_results(res))
    rows = {r["task"]: r for r in retention_rows(agg)}
    assert {q: r["specialist"] for q, r in rows.items()} == {"C1": "C2", "H1": "B1"}
    assert rows["C1"]["delta"] == pytest.approx(agg.cell("SR", "MTL", "C1").mean - agg.cell("SR", "C2", "C1").mean)
    text = build_report(res, tmp_path / "report").read_text()
    assert "| C1 (vs C2) |" in text and "## Held-out terrains" in text
    held_out = text.split("## Held-out terrains")[1].split("\n## ")[0]
    assert f"| MTL | {100 * rows['C1']['delta']:+.1f} [" in held_out
    assert "## Multi-task ablation" not in text and "## Beside the seed" not in text


def test_ablation_table_reads_each_rows_factors_and_card_time_from_its_runs(tmp_path):
    """The multi-task ablation: a row's schedule, learner and task id come from its run's config.json,
    its card time and env steps from chunks.jsonl (mean over its seeds); SR per task is the mean ±
    std over seeds; a run not yet evaluated counts nowhere; the ablation rows with no results are named."""
    import shutil

    from newton_go2.evaluate.report import ABLATION_ROWS, ablation_markdown, run_factors

    res = tmp_path / "res"
    shutil.copytree(FIXTURE, res, ignore=shutil.ignore_patterns("*.py", "*.md"))
    for seed in range(3):  # an "MTL-infer" row: the seed's MTL numbers under another name
        (res / f"MTL-infer_s{seed}").mkdir()
        for f in (res / f"MTL_s{seed}").glob("*.json"):
            (res / f"MTL-infer_s{seed}" / f.name).write_text(json.dumps({**json.loads(f.read_text()), "policy": "MTL-infer"}))
    runs = []
    for seed, wall in ((0, 600.0), (1, 900.0), (3, 100.0)):  # seed 3 still training: no results
        run = tmp_path / "runs" / f"MTL-infer_s{seed}"
        run.mkdir(parents=True)
        atomic_write_json(run / "config.json", {
            "conditioned": False, "schedule": {"name": "auto"}, "task_cfg": {"actor": "terrain_inference", "spawn_yaw_range": 0.2},
            "ppo": {"algorithm": {"class_name": "newton_go2.train.pcgrad:MultiTaskPPO", "surgery": "pcgrad"}}})
        append_chunk(run, {"first_iteration": 0, "last_iteration": 2299, "wall_s": wall, "env_steps": 226_099_200})
        runs.append(run)
    agg = aggregate(load_results(res))
    text = ablation_markdown(agg, runs)
    rows = {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:-1]]
            for line in text.splitlines()[2:] if line.startswith("| ")}
    assert set(rows) == {"MTL", "MTL-infer"}
    assert rows["MTL-infer"][:5] == ["auto", "PPO, pcgrad", "inferred (classifier)", "±0.2 rad", "0, 1, 2"]
    b2 = agg.cell("SR", "MTL-infer", "B2")
    assert rows["MTL-infer"][5 + agg.tasks.index("B2")] == f"{b2.mean:.3f} ± {b2.std:.3f}"
    assert rows["MTL-infer"][-3:] == ["-52.6", "12.5 min", "226.1M"]  # worst: gaps; card time (600 + 900) / 2 s
    assert rows["MTL"][:4] == ["-", "-", "-", "-"]  # no run folder given: its factors unknown, not guessed
    assert run_factors({"ppo": {"algorithm": {"class_name": "PPO"}}, "task_cfg": {"spawn_yaw_per_tile": True,
                        "spawn_yaw_range": 0.2}})["spawn yaw"] == "per tile"  # fmt: skip
    missing = text.split("no results yet: ")[1].split(" (")[0].split(", ")
    assert missing == [r for r in ABLATION_ROWS if r not in ("MTL", "MTL-infer")]


def _ablation_results(tmp_path):
    """Results and run folders of four multi-task rows on B2 and C2, 1024 episodes each: MTL (seeds
    0-2), MTL-auto (0, 1; the schedule changed), MTL-auto-pcgrad (0; the learner) and MTL-infer (0; the
    task id), with the successes of each cell made up but distinct."""
    rows = {"MTL": ({"schedule": {"name": "seed_mtl"}}, (0, 1, 2)), "MTL-auto": ({}, (0, 1)),
            "MTL-auto-pcgrad": ({"ppo": {"algorithm": {"class_name": "MultiTaskPPO", "surgery": "pcgrad"},
                                         "num_steps_per_env": 24}}, (0,)),
            "MTL-infer": ({"conditioned": False, "task_cfg": {"actor": "terrain_inference", "spawn_yaw_range": 0.2}}, (0,))}
    runs = []
    for k, (policy, (change, seeds)) in enumerate(rows.items()):
        for seed in seeds:
            for j, task in enumerate(("B2", "C2")):
                successes = 600 + 90 * k + 17 * seed + 40 * j
                atomic_write_json(tmp_path / "res" / f"{policy}_s{seed}" / f"{task}.json", {
                    "policy": policy, "seed": seed, "task": task,
                    "summary": {"SR": successes / 1024, "FR": 1 - successes / 1024, "n_episodes": 1024}})
            run = tmp_path / "runs" / f"{policy}_s{seed}"
            atomic_write_json(run / "config.json", {
                "task": "MTL", "seed": seed, "num_envs": 4096, "conditioned": True, "schedule": {"name": "auto"},
                "max_iterations": 2300, "task_cfg": {"spawn_yaw_range": 0.2},
                "ppo": {"algorithm": {"class_name": "PPO"}, "num_steps_per_env": 24}, **change})
            (run / "progress.jsonl").write_text('{"iteration": 0, "mean_reward": 1.0}\n')  # a report's run has a curve
            runs.append(run)
    return tmp_path / "res", runs


def test_ablation_contrasts_pair_the_rows_that_differ_in_one_factor(tmp_path):
    """A contrast: two rows whose configs differ in one factor alone, the later row's SR minus the
    earlier one's over the seeds both have evaluated; a bootstrap over seeds where they are several,
    the episodes' Newcombe interval where there is one. Rows two factors apart are not paired."""
    from newton_go2.evaluate.aggregate import episode_delta_ci
    from newton_go2.evaluate.report import ablation_contrasts, ablation_contrasts_markdown

    res, runs = _ablation_results(tmp_path)
    agg = aggregate(load_results(res))
    found = {(c["b"], c["a"]): c for c in ablation_contrasts(agg, runs)}
    assert set(found) == {("MTL-auto", "MTL"), ("MTL-auto-pcgrad", "MTL-auto"), ("MTL-infer", "MTL-auto")}
    schedule = found["MTL-auto", "MTL"]
    assert (schedule["factor"], schedule["from"], schedule["to"], schedule["seeds"]) == ("schedule", "seed_mtl", "auto", [0, 1])
    c2 = schedule["delta"]["C2"]  # MTL_s2 is left out: MTL-auto has no seed 2
    assert c2["ci_from"] == "seeds" and c2["delta"] == pytest.approx(90 / 1024) and c2["n_a"] == c2["n_b"] == 2
    surgery = found["MTL-auto-pcgrad", "MTL-auto"]
    assert surgery["factor"] == "learner" and surgery["seeds"] == [0] and surgery["delta"]["B2"]["ci_from"] == "episodes"
    assert (surgery["delta"]["B2"]["ci_low"], surgery["delta"]["B2"]["ci_high"]) == episode_delta_ci((780, 1024), (690, 1024))
    assert c2["t_low"] < c2["ci_low"] <= c2["delta"] <= c2["ci_high"] < c2["t_high"]  # two seeds a side: t is wide
    assert math.isnan(surgery["delta"]["B2"]["t_low"])  # one seed: no interval over seeds
    text = ablation_contrasts_markdown(agg, runs)
    assert "| MTL-infer - MTL-auto | task id: given (one-hot) -> inferred (classifier) | 0 | +17.6 [" in text
    assert f"{100 * c2['delta']:+.1f} [" in text and " t[" in text and "Welch t interval" in text
    assert "No two multi-task rows" in ablation_contrasts_markdown(agg, runs[:1])


def test_welch_t_ci_is_the_textbook_interval_and_wider_than_the_bootstrap_on_three_seeds():
    """welch_t_ci: mean(a) - mean(b) -/+ t_{0.975, df} * SE with the Welch-Satterthwaite df, in that
    order (a - b); on three seeds a side it holds the percentile bootstrap's interval, which
    resamples three numbers; constant sides give the difference itself; one seed is refused."""
    from scipy import stats

    from newton_go2.evaluate.aggregate import _diff_stat, bootstrap_ci, welch_t_ci

    a, b = [0.895, 0.880, 0.878], [0.819, 0.878, 0.864]  # gaps SR of two rows' three seeds
    va, vb = np.var(a, ddof=1) / 3, np.var(b, ddof=1) / 3
    df = (va + vb) ** 2 / (va ** 2 / 2 + vb ** 2 / 2)
    half = stats.t.ppf(0.975, df) * math.sqrt(va + vb)
    d = np.mean(a) - np.mean(b)
    low, high = welch_t_ci(a, b)
    assert (low, high) == pytest.approx((d - half, d + half), rel=1e-9)
    assert low < 0 < d < high  # the spread over three seeds holds 0 ...
    b_low, b_high = bootstrap_ci([a, b], _diff_stat)
    assert low < b_low and b_high < high and b_low > 0  # ... where the bootstrap's interval does not
    assert welch_t_ci([1.0, 1.0, 1.0], [0.5, 0.5]) == (0.5, 0.5)
    with pytest.raises(ValueError, match="two seeds a side, got 1 and 3"):
        welch_t_ci([0.9], b)


def test_the_report_rewrites_the_ablation_block_of_results_md_and_nothing_else(tmp_path):
    """--results-md: what lies between the markers becomes the report's ablation block, the rest of the
    file stays byte for byte, a second run changes nothing; a file without the markers is refused
    with a one-line reason before anything is written."""
    from newton_go2.evaluate.report import ABLATION_BEGIN, ABLATION_END, ablation_block

    res, runs = _ablation_results(tmp_path)
    md = tmp_path / "RESULTS.md"
    head, tail = "# Results\n\nprose before\n\n", "\n\nprose after\n"
    md.write_text(f"{head}{ABLATION_BEGIN}\nstale table\n{ABLATION_END}{tail}")
    args = [str(res), "--out", str(tmp_path / "report"), *(a for r in runs for a in ("--runs", str(r))), "--results-md", str(md)]
    ok = CliRunner().invoke(report, args)
    assert ok.exit_code == 0, ok.output
    text = md.read_text()
    block = ablation_block(aggregate(load_results(res)), runs)
    assert text == f"{head}{ABLATION_BEGIN}\n\n{block}\n{ABLATION_END}{tail}" and "stale" not in text
    assert "| MTL-auto - MTL | schedule: seed_mtl -> auto |" in text
    stored = json.loads((tmp_path / "report" / "tables" / "ablation_contrasts.json").read_text())
    assert len(stored) == 3 * 2  # three contrasts x two tasks
    c2 = next(r for r in stored if (r["row"], r["against"], r["task"]) == ("MTL-auto", "MTL", "C2"))
    assert c2["seeds"] == [0, 1] and c2["ci_from"] == "seeds" and c2["delta"] == pytest.approx(90 / 1024)
    assert CliRunner().invoke(report, args).exit_code == 0 and md.read_text() == text
    md.write_text("# Results\n")
    bad = CliRunner().invoke(report, [*args[:-2], "--results-md", str(md), "--out", str(tmp_path / "other")])
    assert bad.exit_code == 2 and "--results-md" in bad.output and "has no ablation block" in bad.output
    assert "Traceback" not in bad.output and not (tmp_path / "other").exists() and md.read_text() == "# Results\n"


def test_results_md_ablation_block_is_what_the_report_writes():
    """RESULTS.md's ablation table and contrasts are those the committed results and training records
    give (the run folders scripts/gpu/fetch.sh passes: docs/training's GPU runs): a fetch that did not
    rewrite them, or a hand edit inside the block, fails here."""
    from newton_go2.evaluate.report import ablation_block, ablation_block_span
    from newton_go2.util import run_gpus

    root = Path(__file__).parents[1]
    if not (root / "RESULTS.md").is_file():
        pytest.skip("RESULTS.md is held back (scripts/gpu/slim.sh out)")
    runs = [d for d in sorted((root / "docs" / "training").iterdir()) if d.is_dir() and run_gpus(d)]
    text = (root / "RESULTS.md").read_text()
    start, end = ablation_block_span(text, "RESULTS.md")
    assert text[start:end].strip() == ablation_block(aggregate(load_results(root / "results" / "gpu")), runs).strip()


def test_results_md_contents_lists_every_section():
    """RESULTS.md's Contents links every ## and ### heading, in order, by its GitHub anchor: a
    section added without its line (or a heading renamed under it) fails here."""
    root = Path(__file__).parents[1]
    if not (root / "RESULTS.md").is_file():
        pytest.skip("RESULTS.md is held back (scripts/gpu/slim.sh out)")
    text = (root / "RESULTS.md").read_text()
    headings = re.findall(r"^#{2,3} (.+)$", text, flags=re.M)
    links = re.findall(r"^ *- \[(.+)\]\(#([^)]+)\)$", text.split("Contents:", 1)[1].split("\n## ", 1)[0], flags=re.M)
    assert [h for h, _ in links] == headings
    assert [a for _, a in links] == [re.sub(r"[^\w\- ]", "", h.lower()).replace(" ", "-") for h in headings]


def test_ablation_rows_are_rows_that_scripts_train():
    import subprocess

    from newton_go2.evaluate.report import ABLATION_ROWS

    rows = subprocess.run(["bash", "-c", "source scripts/rows.sh && echo $ROWS"], cwd=Path(__file__).parents[1],
                          capture_output=True, text=True, check=True).stdout.split()
    assert set(ABLATION_ROWS) <= set(rows)


def test_summary_row_reads_sr_by_level_from_the_episode_table():
    episodes = {"level": [0, 0, 0, 9, 9], "success": [True, True, False, False, True]}
    result = {"summary": {"SR": 0.6, "FR": 0.4, "mean_lin_err": 0.1, "n_episodes": 5}, "episodes": episodes}
    row = summary_row(result)
    assert row["SR_by_level"] == {0: 0.667, 9: 0.5}
    assert (row["SR"], row["FR"], row["n_episodes"]) == (0.6, 0.4, 5)
    assert summary_row({**result, "episodes": None})["SR_by_level"] == {}  # no table: no levels


def test_episode_intervals_match_newcombe_1998():
    """Wilson and Newcombe's hybrid score interval against the worked examples of Newcombe (1998)."""
    from newton_go2.evaluate.aggregate import episode_delta_ci, episode_sr_ci

    assert episode_sr_ci(81, 263) == pytest.approx((0.2553, 0.3662), abs=1e-4)
    assert episode_delta_ci((56, 70), (48, 80)) == pytest.approx((0.0524, 0.3339), abs=1e-4)
    assert episode_delta_ci((9, 10), (3, 10)) == pytest.approx((0.1705, 0.8090), abs=1e-4)


def test_one_seed_cells_get_episode_intervals(tmp_path):
    """With one seed a cell the variants table and the seed comparison give intervals from the
    episodes: here the counts of MTL-distill-uncapped_s0 and C2_s0 on C2 (921 and 999 of 1024)."""
    from newton_go2.evaluate.report import multi_task_markdown, seed_comparison_markdown

    def write(policy, task, successes):
        sr = successes / 1024
        summary = {"SR": sr, "FR": 1 - sr, "n_episodes": 1024}
        (tmp_path / f"{policy}_s0").mkdir(exist_ok=True)
        (tmp_path / f"{policy}_s0" / f"{task}.json").write_text(
            json.dumps({"policy": policy, "seed": 0, "task": task, "summary": summary}))

    write("C2", "C2", 999)
    write("MTL-distill-uncapped", "C2", 921)
    agg = aggregate(load_results(tmp_path))
    assert agg.one_seed_counts("C2", "C2") == (999, 1024)
    row = next(line for line in multi_task_markdown(agg).splitlines() if line.startswith("| MTL"))
    assert "-7.6 [-9.8, -5.6]" in row and row.rstrip(" |").endswith("no")
    seed_row = next(line for line in seed_comparison_markdown(agg).splitlines() if line.startswith("| C2 "))
    assert "| 0.976 | [0.964, 0.983] | 0.899 |" in seed_row
    (tmp_path / "C2_s1").mkdir()  # a second seed: its spread is over seeds, no one-seed interval
    (tmp_path / "C2_s1" / "C2.json").write_text((tmp_path / "C2_s0" / "C2.json").read_text().replace('"seed": 0', '"seed": 1'))
    agg = aggregate(load_results(tmp_path))
    assert agg.one_seed_counts("C2", "C2") is None and agg.sr_counts[("C2", "C2")] == ((999, 1024),) * 2
    assert "[" not in next(line for line in multi_task_markdown(agg).splitlines() if line.startswith("| MTL"))


def test_retention_with_one_seed_each_reads_the_episodes(tmp_path):
    """The seed's MTL row with one seed: its retention interval comes from the episodes (not a
    zero-width 'CI' of one value), and with nothing to go on it is n/a."""
    from newton_go2.evaluate.report import retention_markdown

    for policy, successes, n in (("C2", 999, 1024), ("MTL", 921, 1024), ("B2", 1022, None), ("MTL", 700, None)):
        task = "C2" if n else "B2"
        summary = {"SR": successes / 1024, **({"n_episodes": n} if n else {})}
        atomic_write_json(tmp_path / f"{policy}_s0" / f"{task}.json",
                          {"policy": policy, "seed": 0, "task": task, "summary": summary})
    rows = {r["task"]: r for r in retention_rows(aggregate(load_results(tmp_path)))}
    assert rows["C2"]["ci_from"] == "episodes"
    assert (100 * rows["C2"]["ci_low"], 100 * rows["C2"]["ci_high"]) == pytest.approx((-9.76, -5.58), abs=0.01)
    assert rows["B2"]["ci_from"] == "" and math.isnan(rows["B2"]["ci_low"])  # no episode counts
    table = retention_markdown(list(rows.values()))
    assert "[-0.0976, -0.0558] | episodes |" in table and "| n/a | - |" in table
    path = build_report(tmp_path, tmp_path / "report")
    stored = {r["task"]: r for r in json.loads((path.parent / "tables" / "retention.json").read_text())}
    assert stored["B2"]["ci_low"] is None and stored["C2"]["ci_from"] == "episodes"


def test_every_figure_is_a_png_and_embedded(built):
    path, _, _ = built
    figs = sorted((path.parent / "figures").glob("*.png"))
    names = {f.stem for f in figs}
    assert {"sr_heatmap", "fr_heatmap", "retention", "outcomes", "fr_vs_sr",
            "learning_MTL_s0", "learning_A1_s0", "learning_reward"} <= names
    text = path.read_text()
    for f in figs:
        data = f.read_bytes()
        assert data.startswith(PNG_MAGIC) and data[12:16] == b"IHDR"
        assert matplotlib.image.imread(f).ndim == 3
        assert f"](figures/{f.name})" in text
    for link in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text):
        assert (path.parent / link).is_file()


def test_tables_are_written(built):
    tables = built[0].parent / "tables"
    for metric in ("SR", "FR"):
        for suffix in ("_mean.csv", "_std.csv", "_cells.csv", ".md", ".json"):
            assert (tables / f"{metric}{suffix}").is_file()
    header = (tables / "SR_mean.csv").read_text().splitlines()[0]
    assert header == "policy,A1,A2,B1,B2,C2,mean"
    assert json.loads((tables / "retention.json").read_text())[3]["task"] == "B2"
    text = built[0].read_text()
    assert "| **MTL** | 0.9955 ± 0.0055" in text  # 0.99547: committed 0.9954 within 1e-4
    # The fixture has no error / alive-time metrics, so those tables are left out.
    assert not (tables / "mean_lin_err.json").exists()


def test_report_is_deterministic(built, tmp_path):
    path, _, runs = built
    again = build_report(FIXTURE, tmp_path / "out", runs=runs)
    first = sorted(p.relative_to(path.parent) for p in path.parent.rglob("*") if p.is_file())
    second = sorted(p.relative_to(again.parent) for p in again.parent.rglob("*") if p.is_file())
    assert first == second
    for rel in first:
        assert (path.parent / rel).read_bytes() == (again.parent / rel).read_bytes(), rel


def test_load_results_rejects_duplicates_and_missing_seed(tmp_path):
    good = {"policy": "A1", "seed": 0, "task": "A1", "summary": {"SR": 1.0}}
    atomic_write_json(tmp_path / "A1_s0" / "A1.json", good)
    atomic_write_json(tmp_path / "summary.json", {"A1": {"SR": 1.0}})  # not a result: ignored
    assert len(load_results(tmp_path)) == 1
    atomic_write_json(tmp_path / "copy" / "A1.json", good)
    with pytest.raises(ValueError, match="both hold"):
        load_results(tmp_path)
    (tmp_path / "copy" / "A1.json").unlink()
    atomic_write_json(tmp_path / "x" / "A1.json", {**good, "seed": None})
    with pytest.raises(ValueError, match="seed"):
        load_results(tmp_path)


def evaluator_like_result(policy: str, seed: int, task: str, fail_every: int) -> dict:
    """A result as the evaluator writes it, from a tiny EpisodeAccumulator rollout."""
    acc = EpisodeAccumulator(4, 2, THRESHOLDS[task])
    for t in range(40):
        cmd = torch.tensor([[0.5, 0.0, 0.2]] * 4)
        v = torch.tensor([[0.45 - 0.05 * e, 0.0, 0.0] for e in range(4)])
        w = torch.tensor([[0.0, 0.0, 0.1]] * 4)
        done = torch.tensor([(t + 1) % (fail_every + 3 * e) == 0 for e in range(4)])
        failed = done & torch.tensor([e % 2 == 0 for e in range(4)])
        acc.step(cmd, v, w, done, failed)
    table = acc.episode_table()
    return {"policy": policy, "seed": seed, "task": task, "summary": summarize(table),
            "episodes": table}


def test_single_seed_results_with_all_metrics(tmp_path):
    res = tmp_path / "results"
    for policy in ("A1", "MTL", "Z_extra"):
        for task in ("A1", "B2"):
            atomic_write_json(res / f"{policy}_s0" / f"{task}.json",
                              evaluator_like_result(policy, 0, task, 5 + len(policy)))
    path = build_report(res, res / "report")
    m = json.loads((path.parent / "tables" / "mean_lin_err.json").read_text())
    assert m["policies"] == ["A1", "MTL", "Z_extra"]
    assert m["std"][0][0] is None  # one seed: no sample std
    assert m["ci_low"][0][0] == m["ci_high"][0][0] == m["mean"][0][0]
    text = path.read_text()
    assert "Mean alive time [s]" in text and "](figures/retention.png)" in text
    assert math.isnan(retention_rows(aggregate(load_results(res)))[0]["delta_std"])
    # The report's own tables in results/report are not mistaken for results.
    assert len(load_results(res)) == 6


def test_cli(tmp_path):
    runner = CliRunner()
    help_text = runner.invoke(report, ["--help"]).output
    assert "newton-go2 report results/ --out results/report" in help_text
    assert "Examples:\n  newton-go2 report results/ --out results/report" in \
        inspect.cleandoc(report.help)
    missing = runner.invoke(report, [str(tmp_path / "nope"), "--out", str(tmp_path / "o")])
    assert missing.exit_code == 2 and "is not a folder" in missing.output
    (tmp_path / "empty").mkdir()
    empty = runner.invoke(report, [str(tmp_path / "empty"), "--out", str(tmp_path / "o")])
    assert empty.exit_code == 2 and "holds no result JSON" in empty.output
    ok = runner.invoke(report, [str(FIXTURE), "--out", str(tmp_path / "o")])
    assert ok.exit_code == 0, ok.output
    assert ok.output.strip() == f"report: {tmp_path / 'o' / 'report.md'}"


def test_seed_numbers_match_the_fixture():
    from newton_go2.evaluate import seed_study

    for policy, row in THESIS.MEAN_SR.items():
        assert [seed_study.SR_MEAN[policy][t] for t in seed_study.TASKS] == pytest.approx(row, abs=1e-9)
    assert seed_study.meets_specialist_target("A1", 0.9866) and not seed_study.meets_specialist_target("A1", 0.9864)
    assert seed_study.meets_specialist_target("B2", 0.9995) and not seed_study.meets_specialist_target("B2", 0.9990)


def test_beside_the_seed_section(built):
    """On the seed's own numbers every difference is 0.0 and every specialist meets its target."""
    text = built[0].read_text()
    section = text.split("## Beside the seed")[1].split("\n## ")[0]
    rows = [r.split("|")[1:-1] for r in section.splitlines() if r.startswith("| ") and "policy" not in r]
    assert len(rows) == 30
    assert all(float(r[5]) == 0.0 for r in rows), rows
    assert all(r[3].strip() == "" for r in rows)  # three seeds a cell: no one-seed episode interval
    targets = {r[0].strip(): r[6].strip() for r in rows if r[0].strip() == r[1].strip()}
    assert targets == {"A1": "met", "A2": "met", "B1": "met", "B2": "met", "C2": "met"}


def test_training_runs_table(tmp_path):
    from newton_go2.evaluate.report import runs_markdown

    run = tmp_path / "B1_s0"
    run.mkdir()
    atomic_write_json(run / "config.json", {"task": "B1", "seed": 0, "num_envs": 1024, "device": "cuda:0",
                                            "gpu": "NVIDIA H100 80GB HBM3", "world_size": 1,
                                            "ppo": {"num_steps_per_env": 24}})  # fmt: skip
    (run / "progress.jsonl").write_text("".join(json.dumps({"iteration": i, "collect_s": 0.2, "learn_s": 0.1}) + "\n"
                                                for i in range(1500)))  # fmt: skip
    (tmp_path / "empty").mkdir()
    row = runs_markdown([run, tmp_path / "empty"]).splitlines()[2]
    assert row == "| B1_s0 | B1 | 0 | 1024 | NVIDIA H100 80GB HBM3 | 1500 | 36,864,000 | 7.5 min | - | - |"
    # chunks.jsonl: the cards of every chunk and their notes
    append_chunk(run, {"first_iteration": 0, "last_iteration": 699, "gpu": "NVIDIA H100 80GB HBM3", "note": "3 runs shared the GPU"})
    append_chunk(run, {"first_iteration": 700, "last_iteration": 1499, "gpu": "NVIDIA H200", "note": None})
    row = runs_markdown([run]).splitlines()[2]
    assert row.endswith("| NVIDIA H100 80GB HBM3 + NVIDIA H200 | 1500 | 36,864,000 | 7.5 min | 2 | 3 runs shared the GPU |")
    # a first chunk from before chunks.jsonl existed is still named, by config.json
    (run / "chunks.jsonl").write_text(json.dumps({"first_iteration": 700, "gpu": "NVIDIA H200"}) + "\n")
    assert "| NVIDIA H100 80GB HBM3 + NVIDIA H200 | 1500 |" in runs_markdown([run]).splitlines()[2]


def test_success_by_terrain_level(tmp_path):
    """SR per level from the episode tables, averaged over seeds; flat ground (one level) and
    results without tables are left out."""
    res = tmp_path / "results"
    tables = {  # seed -> (levels, successes) of B1's episodes
        0: ([0, 0, 1, 1, 2, 2], [1, 1, 1, 0, 0, 0]),
        1: ([0, 0, 1, 1, 2, 2], [1, 0, 1, 1, 1, 0]),
    }
    for seed, (levels, success) in tables.items():
        table = {"level": levels, "success": success}
        atomic_write_json(res / f"B1_s{seed}" / "B1.json", {"policy": "B1", "seed": seed, "task": "B1",
                          "summary": {"SR": float(np.mean(success))}, "episodes": table})  # fmt: skip
        atomic_write_json(res / f"B1_s{seed}" / "A1.json", {"policy": "B1", "seed": seed, "task": "A1",
                          "summary": {"SR": 1.0}, "episodes": {"level": [0, 0], "success": [1, 1]}})  # fmt: skip
    agg = aggregate(load_results(res))
    assert agg.by_level == {("B1", "B1"): {0: 0.75, 1: 0.75, 2: 0.25}}
    path = build_report(res, res / "report")
    text = path.read_text()
    assert "| B1 | B1 | 0.75 | 0.75 | 0.25 |" in text and "](figures/sr_by_level.png)" in text
    assert (path.parent / "figures" / "sr_by_level.png").read_bytes().startswith(PNG_MAGIC)
    built_text = build_report(FIXTURE, tmp_path / "fixture_report").read_text()  # no episode tables
    assert "by terrain level" not in built_text


def test_reward_overlay_colours_rows_apart():
    # a colour per row (strong tab20 colours before their light partners), a line style per seed
    from newton_go2.evaluate.figures import tab20_index

    first = [tab20_index(i) for i in range(20)]
    assert sorted(first) == list(range(20))
    assert all(k % 2 == 0 for k in first[:10]) and all(k % 2 == 1 for k in first[10:])


def test_retention_errorbars_only_where_a_row_has_an_interval():
    """A row without an interval (one MTL seed against several specialist seeds) gets no error bar,
    not a zero-length one; rows with an interval get its distances below and above Delta (over
    seeds, the Welch t interval's)."""
    from newton_go2.evaluate.figures import retention_errorbars

    rows = [{"delta": -0.1, "ci_low": -0.15, "ci_high": -0.02, "ci_from": "episodes"},
            {"delta": 0.02, "ci_low": math.nan, "ci_high": math.nan, "ci_from": ""},
            {"delta": 0.03, "ci_low": 0.01, "ci_high": 0.05, "ci_from": "seeds", "t_low": -0.02, "t_high": 0.09}]
    err = retention_errorbars(rows)
    assert err.shape == (2, 3) and err[:, 0] == pytest.approx([0.05, 0.08]) and np.isnan(err[:, 1]).all()
    assert err[:, 2] == pytest.approx([0.05, 0.06])  # over seeds the bars are the Welch t interval's
    assert retention_errorbars([]).shape == (2, 0)


def test_learning_curves_draw_per_env_success_and_the_schedules_shares_where_logged():
    """The curves prefer what the run measured best: each env's latest outcome over the pooled
    episodes of one iteration (a few, so noise), the schedule's shares over the finished-episode
    share; the pooled columns that remain are drawn as a rolling mean."""
    from newton_go2.evaluate.figures import SMOOTH_ITERATIONS, _curve_panels, _smoothed

    cols = {"iteration": [0.0, 1.0], "mean_reward": [0.0, 1.0], "terrain_level": [2.0, 2.0],
            "played_level": [1.0, 1.0], "sr/B2": [0.0, 1.0], "sr_latest/B2": [0.5, 0.6],
            "share/B2": [0.2, 0.9], "auto/share/stairs": [0.4, 0.4], "auto/share/flat": [0.6, 0.6]}  # fmt: skip
    panels = dict(_curve_panels(cols))
    assert panels["mean terrain level"] == ["terrain_level", "played_level"]
    assert panels["success rate\n(each env's latest)"] == ["sr_latest/B2"]
    assert panels["sampling share\n(schedule)"] == ["auto/share/flat", "auto/share/stairs"]  # terrain order
    older = dict(_curve_panels({k: v for k, v in cols.items() if not k.startswith(("sr_latest/", "auto/"))}))
    assert older[f"success rate\n({SMOOTH_ITERATIONS}-it. mean)"] == ["sr/B2"]
    assert older[f"finished-episode share\n({SMOOTH_ITERATIONS}-it. mean)"] == ["share/B2"]
    assert np.allclose(_smoothed([1.0, math.nan, 3.0, 5.0], 2), [1.0, 1.0, 3.0, 4.0])
    assert np.isnan(_smoothed([math.nan, 2.0], 2)[0])


def test_terrain_inference_table_lists_only_the_policies_with_a_classifier(tmp_path):
    """The report's terrain-inference table: the classifier's share of right steps per task, mean ±
    std over seeds, for the policies whose results carry one; the others are left out."""
    from newton_go2.evaluate.report import terrain_inference_markdown

    for policy, seed, task, acc in (("MTL-infer", 0, "B2", 0.90), ("MTL-infer", 1, "B2", 0.80),
                                    ("MTL-infer", 0, "C2", 0.75), ("MTL", 0, "B2", None)):  # fmt: skip
        summary = {"SR": 0.5, "FR": 0.5, "n_episodes": 1024, **({} if acc is None else {"terrain_accuracy": acc})}
        (tmp_path / f"{policy}_s{seed}").mkdir(exist_ok=True)
        (tmp_path / f"{policy}_s{seed}" / f"{task}.json").write_text(
            json.dumps({"policy": policy, "seed": seed, "task": task, "summary": summary}))
    agg = aggregate(load_results(tmp_path))
    rows = [line for line in terrain_inference_markdown(agg).splitlines()[2:]]
    assert len(rows) == 1 and rows[0].startswith("| MTL-infer |")
    cells = [c.strip() for c in rows[0].split("|")[2:-1]]
    assert cells[agg.tasks.index("B2")].startswith("0.850 ± 0.071") and cells[agg.tasks.index("C2")] == "0.750"
    assert agg.accuracy_by_level == {}  # none of these results records it by level


def test_classifier_accuracy_by_level_is_the_mean_over_seeds_of_the_levels_all_seeds_have(tmp_path):
    """``terrain_inference.accuracy_by_level`` of each result, averaged over seeds on the levels every
    seed played, and written as a by-level table in the report's terrain-inference section."""
    from newton_go2.evaluate.report import by_level_markdown

    for seed, by_level in ((0, {"0": 0.9, "1": 0.5, "2": 0.7}), (1, {"0": 0.7, "1": 0.3})):
        (tmp_path / f"MTL-infer_s{seed}").mkdir()
        (tmp_path / f"MTL-infer_s{seed}" / "C2.json").write_text(json.dumps({
            "policy": "MTL-infer", "seed": seed, "task": "C2", "summary": {"SR": 0.5, "n_episodes": 8, "terrain_accuracy": 0.6},
            "terrain_inference": {"terrain": "gap", "accuracy_by_level": by_level}}))  # fmt: skip
    agg = aggregate(load_results(tmp_path))
    assert agg.accuracy_by_level == {("MTL-infer", "C2"): pytest.approx({0: 0.8, 1: 0.4})}
    assert by_level_markdown(agg, agg.accuracy_by_level).splitlines()[2] == "| MTL-infer | C2 | 0.80 | 0.40 |"


def test_readme_status_table_is_what_the_results_say():
    """Every success rate in the README's status table is the committed protocol result it names
    (results/gpu/<run>/<task>.json, three decimals): a table left behind by a fetch fails here."""
    root = Path(__file__).parents[1]
    results = root / "results" / "gpu"
    if not results.is_dir():
        pytest.skip("results/gpu is held back (scripts/gpu/slim.sh out)")
    srs = {(r["policy"], r["seed"], r["task"]): r["summary"]["SR"] for r in load_results(results)}

    def sr(run: str, task: str) -> str:
        policy, seed = run.rsplit("_s", 1)
        return f"{srs[policy, int(seed), task]:.3f}"

    checked = 0
    for line in (root / "README.md").read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 4:
            continue
        values = re.fullmatch(r"(?:A1\.\.C2: )?(\d\.\d{3}) / (\d\.\d{3}) / (\d\.\d{3}) / (\d\.\d{3}) / (\d\.\d{3})",
                              cells[2])
        if values is None:
            continue
        specialists = re.fullmatch(r"A1\.\.C2 specialists, seed (\d)", cells[0])
        run = re.match(r"(\S+_s\d) \(", cells[0])
        if specialists:
            want = [sr(f"{t}_s{specialists.group(1)}", t) for t in TASKS]
        else:
            assert run, f"a status row the test cannot place: {cells[0]!r}"
            want = [sr(run.group(1), t) for t in TASKS]
        assert list(values.groups()) == want, cells[0]
        checked += 1
    assert checked >= 14  # the rows the table had when this test came (16 since session 71)


def test_naming_vs_success_ranks_runs_and_is_drawn(tmp_path):
    """Run by run, the classifier's share of right steps against SR: Spearman's rho over the runs of
    each task (here SR falls as the naming rises: -1), n/a where a side does not vary; policies
    without a classifier are left out; the report tabulates it and embeds the figure."""
    from newton_go2.evaluate.aggregate import naming_vs_success
    from newton_go2.evaluate.report import naming_vs_success_markdown

    cases = [("MTL-infer", 0, 0.99, 0.86), ("MTL-infer", 1, 0.90, 0.90), ("MTL-infer-yaw", 0, 0.80, 0.95),
             ("MTL-infer-yaw", 1, 0.70, 0.97)]  # fmt: skip
    for policy, seed, named, sr in [*cases, ("MTL", 0, None, 0.5)]:
        folder = tmp_path / "results" / f"{policy}_s{seed}"
        folder.mkdir(parents=True)
        for task, acc, rate in (("C2", named, sr), ("A1", None if named is None else 0.18, 1.0)):
            summary = {"SR": rate, "FR": 1 - rate, "n_episodes": 100}
            if acc is not None:
                summary["terrain_accuracy"] = acc
            result = {"policy": policy, "seed": seed, "task": task, "summary": summary}
            (folder / f"{task}.json").write_text(json.dumps(result))
    agg = aggregate(load_results(tmp_path / "results"))
    gaps = naming_vs_success(agg, "C2")
    assert sorted(gaps["runs"]) == sorted(cases) and gaps["rho"] == pytest.approx(-1.0)
    assert math.isnan(naming_vs_success(agg, "A1")["rho"]) and naming_vs_success(agg, "B2") is None
    table = naming_vs_success_markdown(agg).splitlines()[2:]
    assert table[0].startswith("| A1 | 4 | n/a |") and table[1].startswith("| C2 | 4 | -1.00 |")
    path = build_report(tmp_path / "results", tmp_path / "report")
    assert (tmp_path / "report" / "figures" / "naming_vs_sr.png").read_bytes().startswith(PNG_MAGIC)
    assert "](figures/naming_vs_sr.png)" in path.read_text()
