"""Results folder -> cross-evaluation tables, figures and one Markdown report.

A pure function of stored results: ``build_report(results_dir, out_dir, runs)`` reads every
``<policy_run>/<task>.json`` below ``results_dir`` (see ``load_results``), aggregates over seeds
per (policy, task) and writes, atomically,

* ``tables/<metric>_mean.csv`` (with a row mean), ``<metric>_std.csv``, ``<metric>_cells.csv``
  (long form: n_seeds, mean, std, CI), ``<metric>.md`` and ``<metric>.json`` for each metric of
  ``MATRIX_METRICS``; ``tables/retention.{csv,md,json}``; ``tables/ablation_contrasts.{csv,json}``;
* ``figures/*.png``: SR and FR heatmaps, retention bars, outcome bars, FR-vs-SR scatter, the
  classifier's naming against SR run by run, and learning curves of the given run folders
  (matplotlib, Agg canvas, no display);
* ``report.md`` embedding the tables and, by relative link, every figure.

Statistics over seeds: mean; sample std (ddof = 1, as the seed's aggregate_seeded_eval.py; the
committed 6.1 std matrix reproduces with ddof = 1), NaN (written null / empty / "n/a") with one
seed; 95 % percentile bootstrap CI of the mean (scipy.stats.bootstrap, ``N_RESAMPLES`` resamples,
generator seeded with ``BOOTSTRAP_SEED`` afresh for every cell), both bounds = the value with
fewer than 2 seeds. With 3 seeds the bootstrap CI is coarse and too narrow (it can only take 10
distinct means, and nothing in it allows for so few), so a difference between two cells over seeds
(retention, the ablation's contrasts) also carries the Welch t interval (``welch_t_ci``), the one to
read with three seeds.
Where a cell has one seed, the seed comparison and the multi-task table give instead the interval
its episodes alone allow (Wilson for an SR, Newcombe's hybrid score interval for a difference of
two): whether a gap is beyond the sampling noise of 1024 episodes, not how another seed would do.
Row mean = mean of the row's cell means over the tasks; NaN if a cell of the row is missing.
"""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Sequence
from pathlib import Path

from newton_go2.evaluate.aggregate import (
    BOOTSTRAP_SEED,
    CONFIDENCE_LEVEL,
    MATRIX_METRICS,
    METRIC_LABELS,
    MTL_POLICY,
    N_RESAMPLES,
    SPECIALIST_OF,
    Aggregate,
    CellStats,
    aggregate,
    episode_sr_ci,
    load_progress,
    load_results,
    matrix,
    naming_vs_success,
    retention_rows,
    row_means,
    sr_difference,
)
from newton_go2.evaluate import seed_study
from newton_go2.evaluate.figures import FIGURE_TITLES, write_figures
from newton_go2.evaluate.metrics import HELD_OUT_TASKS
from newton_go2.evaluate.metrics import TASKS as BENCHMARK_TASKS
from newton_go2.tasks import HELD_OUT_BASE
from newton_go2.util import atomic_write_json, atomic_write_text


def _num(v: float) -> float | None:
    """JSON value of a float: NaN -> null."""
    return None if v is None or (isinstance(v, float) and math.isnan(v)) else v


def _csv_num(v: float) -> str:
    return "" if math.isnan(v) else format(v, ".10g")


def _fmt(v: float, digits: int) -> str:
    return "n/a" if math.isnan(v) else f"{v:.{digits}f}"


def digits_for(metric: str) -> int:
    return 2 if metric == "mean_alive_time_s" else 4


def cell_text(c: CellStats | None, digits: int) -> str:
    """Markdown cell: 'mean' (1 seed) or 'mean ± std [ci_low, ci_high]'."""
    if c is None:
        return "–"
    if c.n < 2:
        return _fmt(c.mean, digits)
    return (f"{_fmt(c.mean, digits)} ± {_fmt(c.std, digits)} "
            f"[{_fmt(c.ci_low, digits)}, {_fmt(c.ci_high, digits)}]")


def _md_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def metric_markdown(agg: Aggregate, metric: str) -> str:
    """Matrix of one metric: cells mean ± std [95 % CI], plus the row mean."""
    d, means = digits_for(metric), row_means(agg, metric)
    rows = [[f"**{p}**"] + [cell_text(agg.cell(metric, p, t), d) for t in agg.tasks]
            + [_fmt(means[i], d)] for i, p in enumerate(agg.policies)]
    return _md_table(["policy \\ task", *agg.tasks, "mean"], rows)


def _interval(low: float, high: float, digits: int, scale: float = 1.0) -> str:
    """'[low, high]' with signs, or 'n/a'."""
    return "n/a" if math.isnan(low) else f"[{scale * low:+.{digits}f}, {scale * high:+.{digits}f}]"


def retention_markdown(rows: Sequence[dict]) -> str:
    def task(r: dict) -> str:  # a held-out terrain is measured against its base task's specialist
        return r["task"] if r["specialist"] == r["task"] else f"{r['task']} (vs {r['specialist']})"

    body = [[task(r), _fmt(r["sr_mtl"], 4), _fmt(r["sr_specialist"], 4), f"{r['delta']:+.4f}",
             _fmt(r["delta_std"], 4), _interval(r["ci_low"], r["ci_high"], 4), r["ci_from"] or "-",
             _interval(r["t_low"], r["t_high"], 4), f"{r['n_mtl']} / {r['n_specialist']}"] for r in rows]
    return _md_table(["task", "SR MTL", "SR specialist", "Delta", "std", "95 % CI", "CI from",
                      "95 % Welch t CI (seeds)", "seeds (MTL / spec)"], body)


def _csv_text(header: Sequence[str], rows: Sequence[Sequence]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    return buf.getvalue()


def metric_json(agg: Aggregate, metric: str) -> dict:
    """Everything about one metric: matrices of mean/std/CI/n, row mean, per-seed values."""
    per_seed = {p: {t: {str(s): v for s, v in zip(c.seeds, c.values)}
                    for t in agg.tasks if (c := agg.cell(metric, p, t)) is not None}
                for p in agg.policies}
    mats = {stat: [[_num(v) for v in row] for row in matrix(agg, metric, stat)]
            for stat in ("mean", "std", "ci_low", "ci_high")}
    n = [[0 if (c := agg.cell(metric, p, t)) is None else c.n for t in agg.tasks]
         for p in agg.policies]
    return {"metric": metric, "policies": list(agg.policies), "tasks": list(agg.tasks), **mats,
            "n_seeds": n, "row_mean": [_num(v) for v in row_means(agg, metric)],
            "per_seed": per_seed, "std_ddof": 1,
            "ci": {"method": "percentile bootstrap of the mean over seeds",
                   "confidence_level": CONFIDENCE_LEVEL, "n_resamples": N_RESAMPLES,
                   "seed": BOOTSTRAP_SEED}}


def write_metric_tables(agg: Aggregate, metric: str, table_dir: Path) -> None:
    """<metric>_mean.csv, _std.csv, _cells.csv, .md and .json under table_dir."""
    means, stds = matrix(agg, metric), matrix(agg, metric, "std")
    rm = row_means(agg, metric)
    atomic_write_text(table_dir / f"{metric}_mean.csv", _csv_text(
        ["policy", *agg.tasks, "mean"],
        [[p, *map(_csv_num, means[i]), _csv_num(rm[i])] for i, p in enumerate(agg.policies)]))
    atomic_write_text(table_dir / f"{metric}_std.csv", _csv_text(
        ["policy", *agg.tasks], [[p, *map(_csv_num, stds[i])] for i, p in enumerate(agg.policies)]))
    cells = [[p, t, c.n, _csv_num(c.mean), _csv_num(c.std), _csv_num(c.ci_low),
              _csv_num(c.ci_high)] for p in agg.policies for t in agg.tasks
             if (c := agg.cell(metric, p, t)) is not None]
    atomic_write_text(table_dir / f"{metric}_cells.csv", _csv_text(
        ["policy", "task", "n_seeds", "mean", "std", "ci_low", "ci_high"], cells))
    atomic_write_text(table_dir / f"{metric}.md",
                      f"# {METRIC_LABELS[metric]}\n\n{metric_markdown(agg, metric)}")
    atomic_write_json(table_dir / f"{metric}.json", metric_json(agg, metric))


def write_retention_tables(rows: Sequence[dict], table_dir: Path) -> None:
    keys = ["task", "specialist", "sr_mtl", "sr_specialist", "delta", "delta_std", "ci_low",
            "ci_high", "ci_from", "t_low", "t_high", "n_mtl", "n_specialist"]
    atomic_write_text(table_dir / "retention.csv", _csv_text(keys, [
        [_csv_num(r[k]) if isinstance(r[k], float) else r[k] for k in keys] for r in rows]))
    atomic_write_text(table_dir / "retention.md", "# Retention\n\n" + retention_markdown(rows))
    atomic_write_json(table_dir / "retention.json",
                      [{k: _num(r[k]) for k in keys} for r in rows])


def _is_multi_task(policy: str) -> bool:
    return policy == MTL_POLICY or policy.startswith(MTL_POLICY + "-")


def _benchmark_tasks(agg: Aggregate) -> list[str]:
    """The results' tasks that have specialists (A1..C2): what the multi-task tables compare. Held-out
    terrains (C1, H1-H3) stay in the matrices only."""
    return [q for q in agg.tasks if q in BENCHMARK_TASKS]


def multi_task_markdown(agg: Aggregate, tasks: Sequence[str] | None = None) -> str:
    """Every multi-task row (``MTL`` and its ``MTL-*`` variants) against the specialists: Delta_q in
    points per task (``tasks``: the benchmark's where None), the worst one, and whether all are within
    5 points (the goal beyond the seed)."""
    tasks = _benchmark_tasks(agg) if tasks is None else list(tasks)
    body = []
    for policy in agg.policies:
        if not _is_multi_task(policy):
            continue
        ret = {r["task"]: r for r in retention_rows(agg, policy) if r["task"] in tasks}
        if not ret:
            continue
        cells = []
        for q in tasks:
            r = ret.get(q)
            std = "" if r is None or math.isnan(r["delta_std"]) else f" ± {100 * r['delta_std']:.1f}"
            if r is not None and r["ci_from"] == "episodes":  # one seed each: how far the episodes reach
                std = " " + _interval(r["ci_low"], r["ci_high"], 1, 100)
            cells.append("n/a" if r is None else f"{100 * r['delta']:+.1f}{std}")
        worst = min(r["delta"] for r in ret.values())
        verdict = ("yes" if worst >= -0.05 else "no") if len(ret) == len(tasks) else "n/a (a task is missing)"
        body.append([policy, *cells, f"{100 * worst:+.1f}", verdict])
    if not body:
        return "No multi-task policy with specialists to compare in the results.\n"
    return (_md_table(["policy", *[f"Delta {q}" for q in tasks], "worst", "within 5 points"], body)
            + f"\n± std over seeds; [a, b] where both cells have one seed: the {CONFIDENCE_LEVEL:.0%} interval "
            "of the difference from the episodes alone (Newcombe's hybrid score interval of two Wilson "
            "intervals), i.e. whether a gap is beyond the sampling noise of the episodes, not how "
            "another seed would do.\n")


# The multi-task rows issue 7's ablation compares (scripts/rows.sh trains each): the seed's manual
# phases (as SPEC.md caps them, and as the seed's code drew levels), the automatic schedule with and
# without gradient surgery, and no given task id (scan only, or a learned terrain classifier).
ABLATION_ROWS = ("MTL", "MTL-maxinit", "MTL-yaw", "MTL-auto", "MTL-auto-pcgrad", "MTL-auto-cagrad", "MTL-blind",
                 "MTL-infer", "MTL-infer-yaw")


def run_factors(cfg: dict) -> dict[str, str]:
    """What a multi-task run's config.json says it varied: schedule, learner, task id, spawn yaw."""
    algo = cfg["ppo"]["algorithm"]
    learner = "distillation" if algo["class_name"] == "Distillation" else f"PPO, {algo.get('surgery', 'none')}"
    task_cfg = cfg.get("task_cfg") or {}
    actor = task_cfg.get("actor", "mlp")
    task_id = "given (one-hot)" if cfg.get("conditioned") else "inferred (classifier)" if actor == "terrain_inference" \
        else "none (scan only)"
    yaw = "per tile" if task_cfg.get("spawn_yaw_per_tile") else \
        f"±{task_cfg['spawn_yaw_range']:.1f} rad" if "spawn_yaw_range" in task_cfg else "-"
    return {"schedule": (cfg.get("schedule") or {}).get("name", "-"), "learner": learner, "task id": task_id,
            "spawn yaw": yaw}


def _runs_by_row(run_dirs: Sequence[str | Path]) -> dict[str, list[Path]]:
    """Run folders with a config.json, by row: "MTL-infer_s2" -> "MTL-infer"."""
    runs: dict[str, list[Path]] = {}
    for run in map(Path, run_dirs):
        if (run / "config.json").is_file() and "_s" in run.name:
            runs.setdefault(run.name.rsplit("_s", 1)[0], []).append(run)
    return runs


def _evaluated_seeds(agg: Aggregate, policy: str) -> set[int]:
    """The seeds of a policy evaluated on every benchmark task of the results."""
    tasks = _benchmark_tasks(agg)
    cells = [agg.cell("SR", policy, q) for q in tasks]
    return set.intersection(*(set(c.seeds) for c in cells)) if all(cells) else set()


def _seeds_within(agg: Aggregate, policy: str, seeds: Sequence[int], points: float = 5.0) -> str:
    """'k of n': how many of the seeds are, alone, within ``points`` of the specialists' mean on every task."""
    tasks = _benchmark_tasks(agg)
    spec = [agg.cell("SR", q, q) for q in tasks]
    if not seeds or not all(spec):
        return "n/a"
    worst = [min(c.values[c.seeds.index(s)] - sc.mean for c, sc in
                 zip((agg.cell("SR", policy, q) for q in tasks), spec)) for s in seeds]  # fmt: skip
    return f"{sum(w >= -points / 100 for w in worst)} of {len(seeds)}"


def ablation_markdown(agg: Aggregate, run_dirs: Sequence[str | Path] = ()) -> str:
    """Every multi-task row with results: its factors (from its runs' config.json), SR per task (mean
    ± std over seeds), how many of its seeds are within 5 points of the specialists everywhere, its
    worst gap to the specialists (the seed mean's), and the card time and env steps of a run
    (chunks.jsonl, mean over its evaluated seeds); then the ablation rows with no results yet."""
    tasks = _benchmark_tasks(agg)
    import json

    from newton_go2.util import read_chunks

    runs = _runs_by_row(run_dirs)
    body, present = [], set()
    for policy in agg.policies:
        if not _is_multi_task(policy):
            continue
        present.add(policy)
        folders = runs.get(policy, [])
        factors = run_factors(json.loads((folders[0] / "config.json").read_text())) if folders else {}
        sr = {q: agg.cell("SR", policy, q) for q in tasks}
        cells = ["n/a" if c is None else f"{c.mean:.3f}" + ("" if math.isnan(c.std) else f" ± {c.std:.3f}")
                 for c in sr.values()]  # fmt: skip
        seeds = sorted({s for c in sr.values() if c is not None for s in c.seeds})
        ret = [r for r in retention_rows(agg, policy) if r["task"] in tasks]
        worst = f"{100 * min(r['delta'] for r in ret):+.1f}" if ret and len(ret) == len(tasks) else "n/a"
        # only the evaluated seeds' runs: a run still training would pull the mean down
        done = [run for run in folders if run.name.rsplit("_s", 1)[1] in {str(s) for s in seeds}]
        chunks = [ch for ch in map(read_chunks, done) if ch]
        wall = [sum(float(k.get("wall_s", 0.0)) for k in ch) for ch in chunks]
        steps = [sum(int(k.get("env_steps", 0)) for k in ch) for ch in chunks]
        body.append([policy, *(factors.get(k, "-") for k in ("schedule", "learner", "task id", "spawn yaw")),
                     ", ".join(map(str, seeds)), *cells,
                     _seeds_within(agg, policy, sorted(_evaluated_seeds(agg, policy))), worst,
                     f"{sum(wall) / len(wall) / 60:.1f} min" if wall else "-",
                     f"{sum(steps) / len(steps) / 1e6:.1f}M" if steps else "-"])  # fmt: skip
    missing = [r for r in ABLATION_ROWS if r not in present]
    text = (_md_table(["row", "schedule", "learner (gradient surgery)", "task id", "spawn yaw", "seeds",
                       *(f"SR {q}" for q in tasks), "seeds within 5 points", "worst Delta (points)",
                       "card time a run", "env steps a run"], body)  # fmt: skip
            + "\nCard time: the wall-clock of a run's chunks (chunks.jsonl), start-up included; chunks that "
            "shared a card with other runs count in full. Distilled rows train after their teachers. "
            "Seeds within 5 points: the seeds whose own SR is within 5 points of the specialists' mean on "
            "every task; worst Delta: the row's mean over seeds against the specialists' mean.\n"
            if body else "No multi-task row in the results.\n")
    if missing:
        text += f"\nAblation rows with no results yet: {', '.join(missing)} (scripts/rows.sh trains each).\n"
    return text


def ablation_contrasts(agg: Aggregate, run_dirs: Sequence[str | Path] = ()) -> list[dict]:
    """Every pair of multi-task rows whose runs' config.json differ in exactly one factor (those of
    ``run_factors`` and the iterations): per task the SR of the later row (in the matrix order)
    minus the earlier one's, over the seeds both have evaluated on every task (``sr_difference``)."""
    tasks = _benchmark_tasks(agg)
    import json

    factors = {}
    for policy, folders in _runs_by_row(run_dirs).items():
        if _is_multi_task(policy) and policy in agg.policies:
            cfg = json.loads(folders[0].joinpath("config.json").read_text())
            factors[policy] = {**run_factors(cfg), "iterations": str(cfg.get("max_iterations", "-"))}
    names = [p for p in agg.policies if p in factors]
    out = []
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            changed = [k for k in factors[a] if factors[a][k] != factors[b][k]]
            shared = sorted(_evaluated_seeds(agg, a) & _evaluated_seeds(agg, b))
            if len(changed) != 1 or not shared:
                continue
            out.append({"a": a, "b": b, "factor": changed[0], "from": factors[a][changed[0]],
                        "to": factors[b][changed[0]], "seeds": shared,
                        "delta": {q: sr_difference(agg, (b, q), (a, q), shared) for q in tasks}})
    return out


def ablation_contrasts_markdown(agg: Aggregate, run_dirs: Sequence[str | Path] = ()) -> str:
    """One row per ``ablation_contrasts`` pair: per task the difference in points and its interval."""
    tasks = _benchmark_tasks(agg)

    def cell(d: dict) -> str:
        text = f"{100 * d['delta']:+.1f}" + (" " + _interval(d["ci_low"], d["ci_high"], 1, 100) if d["ci_from"] else "")
        return text + (" t" + _interval(d["t_low"], d["t_high"], 1, 100) if d["ci_from"] == "seeds" else "")

    body = [[f"{c['b']} - {c['a']}", f"{c['factor']}: {c['from']} -> {c['to']}", ", ".join(map(str, c["seeds"])),
             *(cell(c["delta"][q]) for q in tasks)] for c in ablation_contrasts(agg, run_dirs)]  # fmt: skip
    if not body:
        return "No two multi-task rows in the results differ in one factor alone.\n"
    header = ["contrast", "the one factor changed", "seeds compared", *(f"Delta SR {q} (points)" for q in tasks)]
    return (_md_table(header, body)
            + f"\nOver the seeds both rows have evaluated. [a, b]: {CONFIDENCE_LEVEL:.0%} interval of the "
            "difference, a two-sample bootstrap over those seeds where they are several, Newcombe's hybrid "
            "score interval of the episodes where there is one (the spread over seeds is not in it then). "
            f"t[a, b]: the {CONFIDENCE_LEVEL:.0%} Welch t interval over the same seeds, which allows for "
            "having only a few: with three seeds a side the bootstrap resamples three numbers and comes out "
            "too narrow, so a difference is read as beyond the spread over seeds only where t[a, b] holds "
            "no 0.\n")


def write_contrast_tables(contrasts: Sequence[dict], table_dir: Path) -> None:
    """tables/ablation_contrasts.{csv,json}: one line per contrast and task (long form)."""
    keys = ["delta", "ci_low", "ci_high", "ci_from", "t_low", "t_high", "n_a", "n_b"]
    rows = [{"row": c["b"], "against": c["a"], "factor": c["factor"], "from": c["from"], "to": c["to"],
             "seeds": c["seeds"], "task": q, **{k: _num(d[k]) for k in keys}}
            for c in contrasts for q, d in c["delta"].items() if d is not None]  # fmt: skip
    head = ["row", "against", "factor", "from", "to", "seeds", "task", *keys]

    def cell(key: str, v):
        if key == "seeds":
            return " ".join(map(str, v))
        return _csv_num(v) if isinstance(v, float) else "" if v is None else v

    atomic_write_text(table_dir / "ablation_contrasts.csv",
                      _csv_text(head, [[cell(k, r[k]) for k in head] for r in rows]))
    atomic_write_json(table_dir / "ablation_contrasts.json", rows)


def ablation_block(agg: Aggregate, run_dirs: Sequence[str | Path] = ()) -> str:
    """The ablation table, then its one-factor contrasts: the report's section and RESULTS.md's block."""
    return (ablation_markdown(agg, run_dirs) + "\nOne factor changed at a time:\n\n"
            + ablation_contrasts_markdown(agg, run_dirs))


# RESULTS.md's ablation block: `newton-go2 report --results-md RESULTS.md` rewrites what lies between
ABLATION_BEGIN = "<!-- ablation: written by `newton-go2 report --results-md`; edits inside are overwritten -->"
ABLATION_END = "<!-- ablation: end -->"


def ablation_block_span(text: str, where: str = "the file") -> tuple[int, int]:
    """Start and end of what lies between the ablation markers in ``text``; ValueError without them."""
    start, end = text.find(ABLATION_BEGIN), text.find(ABLATION_END)
    if start < 0 or end < start:
        raise ValueError(f"{where} has no ablation block to write into: add a line '{ABLATION_BEGIN}' "
                         f"and, below it, a line '{ABLATION_END}'")
    return start + len(ABLATION_BEGIN), end


def write_results_md_block(path: str | Path, block: str) -> Path:
    """Replace what lies between the ablation markers of ``path`` with ``block`` (atomic)."""
    text = Path(path).read_text()
    start, end = ablation_block_span(text, str(path))
    return atomic_write_text(Path(path), text[:start] + "\n\n" + block + "\n" + text[end:])


def terrain_inference_markdown(agg: Aggregate) -> str:
    """The policies that infer their terrain: on each task the share of evaluated steps their
    classifier named that task's terrain (mean ± std over seeds)."""
    rows = [[p] + [cell_text(agg.cell("terrain_accuracy", p, t), 3) for t in agg.tasks]
            for p in agg.policies if any(agg.cell("terrain_accuracy", p, t) for t in agg.tasks)]
    return _md_table(["policy", *agg.tasks], rows)


def naming_vs_success_markdown(agg: Aggregate) -> str:
    """Per task, Spearman's rank correlation over the runs between how often a run's classifier named
    the task's terrain and its SR there (``naming_vs_success``)."""
    rows = [[d["task"], str(len(d["runs"])), _fmt(d["rho"], 2), _fmt(d["p"], 2)]
            for d in (naming_vs_success(agg, t) for t in agg.tasks) if d]
    return _md_table(["task", "runs", "Spearman rho", "p"], rows)


def by_level_markdown(agg: Aggregate, table: dict | None = None) -> str:
    """SR per terrain level for every (policy, task) with an episode table: where a policy breaks
    (or, given ``table=agg.accuracy_by_level``, its classifier's share of right steps per level)."""
    table = agg.by_level if table is None else table
    levels = sorted({lv for d in table.values() for lv in d})
    rows = [[p, t, *(f"{table[(p, t)][lv]:.2f}" if lv in table[(p, t)] else "-" for lv in levels)]
            for p in agg.policies for t in agg.tasks if (p, t) in table]  # fmt: skip
    if not rows:
        return "No episode tables with terrain levels in the results.\n"
    return _md_table(["policy", "task", *(f"L{lv}" for lv in levels)], rows)


def seed_comparison_markdown(agg: Aggregate) -> str:
    """Our SR beside the seed's (``seed_study.SR_MEAN``) for every cell both have; specialists on their
    own task are checked against the target (at least the seed's SR, ``SPECIALIST_TARGET_PCT``)."""
    rows = []
    for policy in agg.policies:
        base = policy.split("_")[0]  # "B1" and run names such as "B1_s0" share the seed's row
        for task in agg.tasks:
            c, seed = agg.cell("SR", policy, task), seed_study.SR_MEAN.get(base, {}).get(task)
            if c is None or seed is None:
                continue
            target = ""
            if base == task:
                target = "met" if seed_study.meets_specialist_target(task, c.mean) else "missed"
            counts = agg.one_seed_counts(policy, task)
            interval = "[{:.3f}, {:.3f}]".format(*episode_sr_ci(*counts)) if counts else ""
            rows.append([policy, task, cell_text(c, 3), interval, f"{seed:.3f}", f"{100 * (c.mean - seed):+.1f}",
                         target])  # fmt: skip
    if not rows:
        return "No policy named like the seed's (A1, A2, B1, B2, C2, MTL) in the results.\n"
    return (_md_table(["policy", "task", "SR (ours)", f"ours, {CONFIDENCE_LEVEL:.0%} (episodes)", "SR (seed)",
                       "difference (points)", "target"], rows)  # fmt: skip
            + "\nThe interval, for a cell of one seed: Wilson score interval of its SR from the episodes alone "
            "(the spread over seeds is not in it).\n")


def runs_markdown(run_dirs: Sequence[str | Path]) -> str:
    """One row per training run folder with config.json and progress.jsonl: what ran, where, how long.
    Training time = the sum of the per-iteration collection and update times (set-up excluded);
    chunks and notes come from chunks.jsonl (runs from before it show "-")."""
    import json

    from newton_go2.util import iterations_done, jsonl_file, read_chunks, read_jsonl, run_cards

    rows = []
    for run in map(Path, run_dirs):
        if not ((run / "config.json").is_file() and jsonl_file(run / "progress.jsonl").is_file()):
            continue
        cfg = json.loads((run / "config.json").read_text())
        prog = read_jsonl(run / "progress.jsonl")
        if not prog:
            continue
        its = iterations_done(run)
        steps = its * int(cfg["ppo"]["num_steps_per_env"]) * int(cfg["num_envs"]) * int(cfg.get("world_size") or 1)
        train_s = sum(float(r.get("collect_s", 0.0)) + float(r.get("learn_s", 0.0)) for r in prog)
        chunks = read_chunks(run)
        where = " + ".join(run_cards(run)) or cfg.get("device")  # a resumed run may have moved cards
        notes = "; ".join(dict.fromkeys(c["note"] for c in chunks if c.get("note")))
        rows.append([run.name, cfg["task"], str(cfg["seed"]), str(cfg["num_envs"]), str(where), str(its),
                     f"{steps:,}", f"{train_s / 60:.1f} min", str(len(chunks) or "-"), notes or "-"])
    if not rows:
        return "No run folder with config.json and progress.jsonl given.\n"
    return _md_table(["run", "task", "seed", "envs", "device", "iterations", "env steps",
                      "training time (iterations only)", "chunks in chunks.jsonl", "notes"], rows)  # fmt: skip


def render_markdown(agg: Aggregate, figs: dict[str, Path], out_dir: Path,
                    results_dir: Path, runs: Sequence[str | Path] = ()) -> str:
    """The report: inputs, method, SR/FR/retention/other tables, every figure by relative link."""
    n = [agg.cell(m, p, t).n for (m, p, t) in agg.cells if m == "SR"] or [0]
    src = os.path.relpath(results_dir, out_dir)
    src = str(results_dir) if src.startswith(os.path.join(os.pardir, os.pardir)) else src
    eps = (f"; episodes per pair {min(agg.n_episodes)}–{max(agg.n_episodes)}"
           if agg.n_episodes else "")
    parts = [
        "# newton-go2 evaluation report\n",
        f"Results: `{src}` ({agg.n_results} result files); policies {', '.join(agg.policies)};"
        f" tasks {', '.join(agg.tasks)}; seeds per cell {min(n)}–{max(n)}{eps}.\n",
        "Cells: mean over seeds ± sample std (ddof = 1; n/a with one seed) "
        f"[{CONFIDENCE_LEVEL:.0%} percentile bootstrap CI of the mean over seeds, scipy.stats."
        f"bootstrap, {N_RESAMPLES} resamples, seed {BOOTSTRAP_SEED}; with one seed only the value"
        " is shown; with three seeds this interval is too narrow, and the differences below also give a"
        " Welch t interval over seeds]. Row mean = mean of the cell means over tasks (n/a if a cell is"
        " missing).\n",
    ]

    def fig(name: str) -> None:
        if name in figs:
            rel = os.path.relpath(figs[name], out_dir).replace(os.sep, "/")
            parts.append(f"![{FIGURE_TITLES.get(name, name)}]({rel})\n")

    for metric, fig_name in (("SR", "sr_heatmap"), ("FR", "fr_heatmap")):
        if agg.has(metric):
            parts += [f"## {METRIC_LABELS[metric]}\n", metric_markdown(agg, metric)]
            fig(fig_name)
    ret = retention_rows(agg)
    parts.append("## Retention: Delta_q = SR(MTL, q) - SR(specialist_q, q)\n")
    parts.append(retention_markdown(ret) if ret else "No MTL / specialist pair in the results.\n")
    parts.append("Delta std = sqrt(std_MTL^2 + std_spec^2) (independent seeds); the CI is a "
                 "two-sample percentile bootstrap of the difference of the means over seeds, or, where "
                 "both cells have one seed, Newcombe's hybrid score interval of their episodes; a held-out terrain's "
                 "specialist is its base task's (\"H1 (vs B1)\"); the Welch t "
                 "CI is over the same seeds and allows for having few (with three a side the bootstrap's "
                 "comes out too narrow).\n")
    fig("retention")
    benchmark = _benchmark_tasks(agg)  # none in a held-out-only report: its benchmark sections are left out
    if benchmark:
        parts.append("## Multi-task variants beside the specialists (points)\n")
        parts.append(multi_task_markdown(agg))
        parts.append("## Multi-task ablation\n")
        parts.append(ablation_block(agg, runs))
    held_out = [q for q in agg.tasks if q in HELD_OUT_TASKS]
    if held_out:
        parts.append("## Held-out terrains: multi-task rows against the base task's specialist (points)\n")
        parts.append("Terrains no policy trained on; each task is its base task with the terrain swapped ("
                     + ", ".join(f"{q}: {SPECIALIST_OF[q]} with {HELD_OUT_BASE[q][1].replace('_', ' ')}"
                                 for q in held_out)
                     + "), so the base's specialist is the bar.\n")
        parts.append(multi_task_markdown(agg, held_out))
    if agg.has("terrain_accuracy"):
        parts.append("## Terrain inference (no task id given)\n")
        parts.append(terrain_inference_markdown(agg))
        parts.append("The share of the evaluated steps (every step of the counted episodes) on which the "
                     "policy's classifier named the task's terrain (A1, A2 flat; B1 rough; B2 stairs; C2 gaps; a "
                     "held-out terrain its base task's: C1 gaps, H1-H3 rough); "
                     "each result's `terrain_inference` gives the share named for every terrain.\n")
        if agg.accuracy_by_level:  # evaluations that record it (session 72 on)
            parts.append("The same share by terrain level (mean over seeds; `terrain_inference.accuracy_by_level`):\n")
            parts.append(by_level_markdown(agg, agg.accuracy_by_level))
        if "naming_vs_sr" in figs:
            parts.append("Naming against success, run by run: the rank correlation over the runs of a task between "
                         "the share of steps a run named right and its SR (scipy.stats.spearmanr; the p-value "
                         "counts the runs as independent, which a run trained on from another is not):\n")
            parts.append(naming_vs_success_markdown(agg))
            fig("naming_vs_sr")
    if benchmark:  # the seed evaluated the benchmark's tasks only
        parts.append("## Beside the seed\n")
        parts.append(f"Seed: {seed_study.TRAINING}; its SR matrix is the mean of 3 seeds.\n")
        parts.append(seed_comparison_markdown(agg))
    parts.append("## Outcomes and failure vs success\n")
    fig("outcomes")
    fig("fr_vs_sr")
    if agg.by_level:
        parts.append("## Success rate by terrain level (mean over seeds)\n")
        parts.append(by_level_markdown(agg))
        fig("sr_by_level")
    for metric in MATRIX_METRICS[2:] + ("success_step_ratio",):
        if agg.has(metric):
            parts += [f"## {METRIC_LABELS[metric]}\n", metric_markdown(agg, metric)]
    if runs:
        parts += ["## Training runs\n", runs_markdown(runs)]
    learning = sorted(k for k in figs if k.startswith("learning_"))
    if learning:
        parts.append("## Learning curves\n")
        for name in learning:
            fig(name)
    parts.append("Tables (CSV, Markdown, JSON) are in `tables/`.\n")
    return "\n".join(parts)


def build_report(results_dir: str | Path, out_dir: str | Path,
                 runs: Sequence[str | Path] = (), results_md: str | Path | None = None) -> Path:
    """Write tables/, figures/ and report.md for ``results_dir`` under ``out_dir``.

    ``runs``: training-run folders for learning curves (see ``load_progress``) and the ablation's
    factors. ``results_md``: a Markdown file (RESULTS.md) whose ablation block is rewritten with the
    report's ablation table and contrasts. Raises ValueError when the folder holds no result or
    ``results_md`` has no ablation block (checked before anything is written). Returns the path of
    report.md.
    """
    results_dir, out_dir = Path(results_dir), Path(out_dir)
    if results_md is not None:
        ablation_block_span(Path(results_md).read_text(), str(results_md))
    results = load_results(results_dir)
    if not results:
        raise ValueError(f"{results_dir}: no result JSON (policy/seed/task/summary) found")
    agg = aggregate(results)
    table_dir, fig_dir = out_dir / "tables", out_dir / "figures"
    for metric in MATRIX_METRICS + ("success_step_ratio",):
        if agg.has(metric):
            write_metric_tables(agg, metric, table_dir)
    write_retention_tables(retention_rows(agg), table_dir)
    write_contrast_tables(ablation_contrasts(agg, runs), table_dir)
    figs = write_figures(agg, fig_dir, [load_progress(r) for r in runs])
    text = render_markdown(agg, figs, out_dir, results_dir, runs)
    if results_md is not None:
        write_results_md_block(results_md, ablation_block(agg, runs))
    return atomic_write_text(out_dir / "report.md", text)
