"""Results folder -> cross-evaluation tables, figures and one Markdown report.

A pure function of stored results: ``build_report(results_dir, out_dir, runs)`` reads every
``<policy_run>/<task>.json`` below ``results_dir`` (see ``load_results``), aggregates over seeds
per (policy, task) and writes, atomically,

* ``tables/<metric>_mean.csv`` (with a row mean), ``<metric>_std.csv``, ``<metric>_cells.csv``
  (long form: n_seeds, mean, std, CI), ``<metric>.md`` and ``<metric>.json`` for each metric of
  ``MATRIX_METRICS``; ``tables/retention.{csv,md,json}``;
* ``figures/*.png``: SR and FR heatmaps, retention bars, outcome bars, FR-vs-SR scatter and
  learning curves of the given run folders (matplotlib, Agg canvas, no display);
* ``report.md`` embedding the tables and, by relative link, every figure.

Statistics over seeds: mean; sample std (ddof = 1, as the seed's aggregate_seeded_eval.py; the
committed 6.1 std matrix reproduces with ddof = 1), NaN (written null / empty / "n/a") with one
seed; 95 % percentile bootstrap CI of the mean (scipy.stats.bootstrap, ``N_RESAMPLES`` resamples,
generator seeded with ``BOOTSTRAP_SEED`` afresh for every cell), both bounds = the value with
fewer than 2 seeds. With 3 seeds the bootstrap CI is coarse (it can only take 10 distinct means);
it is reported because it is honest about how little 3 seeds say, not as a precise interval.
Row mean = mean of the row's cell means over the tasks; NaN if a cell of the row is missing.
"""

from __future__ import annotations

import contextlib
import csv
import inspect
import io
import json
import math
import os
import re
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from matplotlib import colormaps as mpl_colormaps
from matplotlib import style as mpl_style
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from scipy import stats

from newton_go2.evaluate.metrics import TASKS
from newton_go2.util import atomic_write_bytes, atomic_write_json, atomic_write_text

POLICY_ORDER: tuple[str, ...] = TASKS + ("MTL",)
"""Row order of every matrix; other policy names follow, sorted."""
MTL_POLICY = "MTL"
MATRIX_METRICS: tuple[str, ...] = ("SR", "FR", "mean_lin_err", "mean_ang_err", "mean_alive_time_s")
AGGREGATED_METRICS: tuple[str, ...] = MATRIX_METRICS + ("success_step_ratio",)
OUTCOMES: tuple[str, ...] = ("success", "survived_no_success", "failed")
METRIC_LABELS = {"SR": "Success rate (SR)", "FR": "Failure rate (FR)",
                 "mean_lin_err": "Mean linear-velocity error [m/s]",
                 "mean_ang_err": "Mean yaw-rate error [rad/s]",
                 "mean_alive_time_s": "Mean alive time [s]",
                 "success_step_ratio": "Mean successful-step ratio"}
CONFIDENCE_LEVEL = 0.95
N_RESAMPLES = 9999
BOOTSTRAP_SEED = 0


@dataclass(frozen=True)
class CellStats:
    """One metric of one (policy, task) over seeds: values in seed order, n, mean, sample std
    (ddof = 1, NaN if n < 2) and the bootstrap CI of the mean (both = mean if n < 2)."""

    seeds: tuple[int, ...]
    values: tuple[float, ...]
    mean: float
    std: float
    ci_low: float
    ci_high: float

    @property
    def n(self) -> int:
        return len(self.values)


@dataclass(frozen=True)
class Aggregate:
    """Seed aggregate of a results folder. cells[(metric, policy, task)] -> CellStats;
    outcomes[(policy, task)] -> mean outcome split over seeds."""

    policies: tuple[str, ...]
    tasks: tuple[str, ...]
    cells: dict = field(default_factory=dict)
    outcomes: dict = field(default_factory=dict)
    n_results: int = 0
    n_episodes: tuple[int, ...] = ()

    def cell(self, metric: str, policy: str, task: str) -> CellStats | None:
        return self.cells.get((metric, policy, task))

    def has(self, metric: str) -> bool:
        return any(k[0] == metric for k in self.cells)


def ordered(names: Iterable[str], canonical: Sequence[str]) -> tuple[str, ...]:
    """``canonical`` names that occur first, in that order, then the others sorted."""
    names = set(names)
    return tuple(n for n in canonical if n in names) + tuple(sorted(names - set(canonical)))


def load_results(folder: str | Path) -> list[dict]:
    """Every result JSON below ``folder`` (any depth, sorted by path).

    A result is a JSON object with at least ``policy`` (str), ``seed`` (int), ``task`` (str) and
    ``summary`` (dict of ``metrics.summarize`` keys; a value may be null = not measured). JSON
    files without policy/task/summary (manifests, report tables) are ignored; a result without
    a seed, or two results for the same (policy, seed, task), is a ValueError. Each returned dict
    gets ``_path`` (relative to folder).
    """
    folder = Path(folder)
    results, seen = [], {}
    for path in sorted(folder.rglob("*.json")):
        try:
            obj = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"{path}: not readable JSON ({exc})") from exc
        if not isinstance(obj, dict) or not all(k in obj for k in ("policy", "task", "summary")):
            continue
        if not isinstance(obj.get("seed"), int):
            raise ValueError(f"{path}: result without an integer 'seed'")
        key = (str(obj["policy"]), obj["seed"], str(obj["task"]))
        if key in seen:
            raise ValueError(f"{path} and {seen[key]} both hold policy/seed/task {key}")
        seen[key] = path
        results.append({**obj, "_path": str(path.relative_to(folder))})
    return results


def _bootstrap_kwargs() -> dict:
    """Seeded generator under the name this scipy accepts (``rng`` since 1.15)."""
    gen = np.random.default_rng(BOOTSTRAP_SEED)
    params = inspect.signature(stats.bootstrap).parameters
    return {"rng": gen} if "rng" in params else {"random_state": gen}


def bootstrap_ci(samples: Sequence[Sequence[float]], statistic) -> tuple[float, float]:
    """Percentile bootstrap CI (``CONFIDENCE_LEVEL``) of ``statistic(*samples, axis)``.

    Returns (statistic, statistic) when any sample has fewer than 2 values.
    """
    arrays = [np.asarray(s, dtype=float) for s in samples]
    if any(a.size < 2 for a in arrays):
        point = float(statistic(*arrays, axis=-1))
        return point, point
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", category=RuntimeWarning)
        res = stats.bootstrap(tuple(arrays), statistic, n_resamples=N_RESAMPLES,
                              confidence_level=CONFIDENCE_LEVEL, method="percentile",
                              vectorized=True, **_bootstrap_kwargs())
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def _mean_stat(x, axis=-1):
    return np.mean(x, axis=axis)


def _diff_stat(x, y, axis=-1):
    return np.mean(x, axis=axis) - np.mean(y, axis=axis)


def seed_stats(seeds: Sequence[int], values: Sequence[float]) -> CellStats:
    """Mean, sample std (ddof = 1) and bootstrap CI of one cell's per-seed values."""
    vals = tuple(float(v) for v in values)
    mean = math.fsum(vals) / len(vals)
    std = float(np.std(vals, ddof=1)) if len(vals) > 1 else math.nan
    low, high = bootstrap_ci([vals], _mean_stat)
    return CellStats(tuple(int(s) for s in seeds), vals, mean, std, low, high)


def aggregate(results: Sequence[dict]) -> Aggregate:
    """Group results by (policy, task) and aggregate every metric over seeds (seed order)."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in results:
        groups.setdefault((str(r["policy"]), str(r["task"])), []).append(r)
    cells, outcomes = {}, {}
    for (policy, task), rs in groups.items():
        rs = sorted(rs, key=lambda r: r["seed"])
        for metric in AGGREGATED_METRICS:
            pairs = [(r["seed"], r["summary"].get(metric)) for r in rs]
            pairs = [(s, v) for s, v in pairs if isinstance(v, (int, float)) and math.isfinite(v)]
            if pairs:
                cells[(metric, policy, task)] = seed_stats(*zip(*pairs))
        splits = [r["summary"].get("outcomes") for r in rs]
        splits = [s for s in splits if isinstance(s, dict) and all(
            isinstance(s.get(o), (int, float)) for o in OUTCOMES)]
        if splits:
            outcomes[(policy, task)] = {o: math.fsum(s[o] for s in splits) / len(splits)
                                        for o in OUTCOMES}
    n_eps = tuple(int(r["summary"]["n_episodes"]) for r in results
                  if isinstance(r["summary"].get("n_episodes"), int))
    return Aggregate(policies=ordered((p for p, _ in groups), POLICY_ORDER),
                     tasks=ordered((t for _, t in groups), TASKS), cells=cells,
                     outcomes=outcomes, n_results=len(results), n_episodes=n_eps)


def matrix(agg: Aggregate, metric: str, stat: str = "mean") -> list[list[float]]:
    """policies x tasks matrix of one CellStats attribute (NaN where a cell is missing)."""
    out = []
    for p in agg.policies:
        row = []
        for t in agg.tasks:
            c = agg.cell(metric, p, t)
            row.append(math.nan if c is None else float(getattr(c, stat)))
        out.append(row)
    return out


def row_means(agg: Aggregate, metric: str) -> list[float]:
    """Mean of each row's cell means over the tasks (NaN if the row misses a task)."""
    rows = matrix(agg, metric)
    return [math.fsum(r) / len(r) if r and not any(math.isnan(v) for v in r) else math.nan
            for r in rows]


def retention_rows(agg: Aggregate, mtl: str = MTL_POLICY) -> list[dict]:
    """Per task q with both cells: SR(MTL, q), SR(spec_q, q), Delta = their difference, its std
    sqrt(std_mtl^2 + std_spec^2) (independent seeds) and a two-sample bootstrap CI."""
    rows = []
    for q in agg.tasks:
        m, s = agg.cell("SR", mtl, q), agg.cell("SR", q, q)
        if m is None or s is None:
            continue
        low, high = bootstrap_ci([m.values, s.values], _diff_stat)
        std = math.hypot(m.std, s.std) if m.n > 1 and s.n > 1 else math.nan
        rows.append({"task": q, "specialist": q, "sr_mtl": m.mean, "sr_specialist": s.mean,
                     "delta": m.mean - s.mean, "delta_std": std, "ci_low": low, "ci_high": high,
                     "n_mtl": m.n, "n_specialist": s.n})
    return rows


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


def retention_markdown(rows: Sequence[dict]) -> str:
    body = [[r["task"], _fmt(r["sr_mtl"], 4), _fmt(r["sr_specialist"], 4), f"{r['delta']:+.4f}",
             _fmt(r["delta_std"], 4), f"[{r['ci_low']:+.4f}, {r['ci_high']:+.4f}]",
             f"{r['n_mtl']} / {r['n_specialist']}"] for r in rows]
    return _md_table(["task", "SR MTL", "SR specialist", "Delta", "std", "95 % CI",
                      "seeds (MTL / spec)"], body)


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
            "ci_high", "n_mtl", "n_specialist"]
    atomic_write_text(table_dir / "retention.csv", _csv_text(keys, [
        [_csv_num(r[k]) if isinstance(r[k], float) else r[k] for k in keys] for r in rows]))
    atomic_write_text(table_dir / "retention.md", "# Retention\n\n" + retention_markdown(rows))
    atomic_write_json(table_dir / "retention.json",
                      [{k: _num(r[k]) for k in keys} for r in rows])


def load_progress(run_dir: str | Path) -> dict:
    """Learning-curve data of one run folder.

    ``progress.jsonl``: one JSON object per iteration with ``iteration``, ``mean_reward`` and
    optional ``mean_episode_length``, ``terrain_level``, ``sr/<task>``, ``share/<terrain>``; or
    ``metrics.csv`` with the same column names. ``phases.json`` (optional):
    ``[{"name": str, "start_iteration": int}, ...]``. Returns {"name", "columns": {key: [float]},
    "phases": [...]} with rows sorted by iteration; missing values are NaN.
    """
    run_dir = Path(run_dir)
    if (run_dir / "progress.jsonl").is_file():
        lines = (run_dir / "progress.jsonl").read_text().splitlines()
        records = [json.loads(ln) for ln in lines if ln.strip()]
    elif (run_dir / "metrics.csv").is_file():
        with open(run_dir / "metrics.csv", newline="") as f:
            records = [{k: v for k, v in row.items() if v not in ("", None)}
                       for row in csv.DictReader(f)]
    else:
        raise ValueError(f"{run_dir}: no progress.jsonl or metrics.csv")
    records = sorted((r for r in records if "iteration" in r), key=lambda r: float(r["iteration"]))
    keys = ordered({k for r in records for k in r}, ("iteration", "mean_reward"))
    columns = {k: [math.nan if r.get(k) is None else float(r[k]) for r in records] for k in keys}
    phases = []
    if (run_dir / "phases.json").is_file():
        phases = json.loads((run_dir / "phases.json").read_text())
    return {"name": run_dir.name, "columns": columns, "phases": phases}


def _slug(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_") or "run"


FIG_DPI = 120
OUTCOME_COLORS = {"success": "#2a9d8f", "survived_no_success": "#e9c46a", "failed": "#e76f51"}


@contextlib.contextmanager
def _figure(path: Path, **kwargs):
    """A bare Agg Figure under matplotlib's default style, saved atomically to ``path`` as PNG
    (no 'Software' metadata, so the bytes depend only on the data and the matplotlib version)."""
    with mpl_style.context("default"):
        fig = Figure(**kwargs)
        yield fig
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=FIG_DPI, metadata={"Software": None},
                    bbox_inches="tight")
    atomic_write_bytes(path, buf.getvalue())


def plot_heatmap(agg: Aggregate, metric: str, title: str, cmap: str, path: Path) -> None:
    """policies x tasks heatmap of a rate in [0, 1], cells annotated 'mean' (± std if seeds > 1)."""
    means, stds = np.array(matrix(agg, metric)), np.array(matrix(agg, metric, "std"))
    nr, nc = means.shape
    with _figure(path, figsize=(1.3 * nc + 2.2, 0.62 * nr + 1.4)) as fig:
        ax = fig.add_subplot()
        colors = mpl_colormaps[cmap].with_extremes(bad="0.85")
        im = ax.imshow(np.ma.masked_invalid(means), cmap=colors, vmin=0.0, vmax=1.0, aspect="auto")
        for i in range(nr):
            for j in range(nc):
                m, s = means[i, j], stds[i, j]
                text = "–" if math.isnan(m) else f"{m:.3f}"
                text += "" if math.isnan(m) or math.isnan(s) else f"\n±{s:.3f}"
                ax.text(j, i, text, ha="center", va="center", fontsize=8,
                        color="white" if not math.isnan(m) and m > 0.6 else "black")
        ax.set_xticks(range(nc), agg.tasks)
        ax.set_yticks(range(nr), agg.policies)
        ax.set_xlabel("evaluated task")
        ax.set_ylabel("policy")
        ax.set_title(title)
        fig.colorbar(im, ax=ax, fraction=0.05)


def plot_retention_bars(rows: Sequence[dict], path: Path) -> None:
    """Delta_q per task; error bars = the bootstrap CI when both cells have > 1 seed."""
    tasks, delta = [r["task"] for r in rows], np.array([r["delta"] for r in rows])
    with_ci = any(r["n_mtl"] > 1 and r["n_specialist"] > 1 for r in rows)
    yerr = (np.array([[d - r["ci_low"] for d, r in zip(delta, rows)],
                      [r["ci_high"] - d for d, r in zip(delta, rows)]]) if with_ci else None)
    with _figure(path, figsize=(1.1 * len(rows) + 2.5, 3.6)) as fig:
        ax = fig.add_subplot()
        colors = ["#e76f51" if d < 0 else "#2a9d8f" for d in delta]
        ax.bar(range(len(rows)), delta, color=colors, yerr=yerr, capsize=4 if with_ci else 0)
        ax.axhline(0.0, color="black", linewidth=0.8)
        ax.set_xticks(range(len(rows)), [f"{t}\n{d:+.3f}" for t, d in zip(tasks, delta)])
        ax.set_ylabel("SR(MTL) - SR(specialist)")
        ax.set_title("Retention" + (" (95 % bootstrap CI over seeds)" if with_ci else ""))
        lo = min(0.0, float(np.min(delta - (yerr[0] if with_ci else 0))))
        hi = max(0.0, float(np.max(delta + (yerr[1] if with_ci else 0))))
        ax.set_ylim(lo - 0.08, hi + 0.08)


def plot_outcome_bars(agg: Aggregate, outcomes: Sequence[str], path: Path) -> None:
    """One panel per task, a stacked bar per policy: success / survived without success / failed
    (mean split over seeds); the task's specialist is labelled in bold."""
    tasks = [t for t in agg.tasks if any((p, t) in agg.outcomes for p in agg.policies)]
    with _figure(path, figsize=(max(6.0, 0.42 * len(agg.policies) * len(tasks) + 1.5), 3.8)) as fig:
        axes = fig.subplots(1, len(tasks), sharey=True, squeeze=False)[0]
        for ax, task in zip(axes, tasks):
            pols = [p for p in agg.policies if (p, task) in agg.outcomes]
            bottom = np.zeros(len(pols))
            for o in outcomes:
                h = np.array([agg.outcomes[(p, task)][o] for p in pols])
                ax.bar(range(len(pols)), h, bottom=bottom, color=OUTCOME_COLORS[o],
                       label=o.replace("_", " "), width=0.8)
                bottom += h
            ax.set_xticks(range(len(pols)), pols, rotation=90, fontsize=8)
            for lbl, p in zip(ax.get_xticklabels(), pols):
                lbl.set_fontweight("bold" if p == task else "normal")
            ax.set_title(task)
            ax.set_ylim(0.0, 1.0)
        axes[0].set_ylabel("fraction of episodes")
        handles, labels = axes[0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="upper center", ncol=len(outcomes), fontsize=8,
                   bbox_to_anchor=(0.5, 1.06))


CORNER_SR, CORNER_FR = 0.9, 0.1
"""The crowded good corner of the FR-vs-SR scatter, where points are not labelled."""


def plot_fr_vs_sr(agg: Aggregate, mtl: str, path: Path) -> None:
    """FR against SR for every (policy, task): colour = task; star = specialist on its own task,
    diamond = MTL, circle = other cross-evaluations; dashed line SR + FR = 1."""
    palette = mpl_colormaps["tab10"]
    with _figure(path, figsize=(6.2, 5.2)) as fig:
        ax = fig.add_subplot()
        ax.plot([0, 1], [1, 0], linestyle="--", color="0.6", linewidth=0.8)
        for j, task in enumerate(agg.tasks):
            for p in agg.policies:
                sr, fr = agg.cell("SR", p, task), agg.cell("FR", p, task)
                if sr is None or fr is None:
                    continue
                marker = "*" if p == task else ("D" if p == mtl else "o")
                ax.scatter(sr.mean, fr.mean, color=palette(j % 10), marker=marker,
                           s=140 if marker == "*" else 45, edgecolors="black", linewidths=0.4)
                if sr.mean < CORNER_SR or fr.mean > CORNER_FR:
                    ax.annotate(p, (sr.mean, fr.mean), xytext=(4, 3),
                                textcoords="offset points", fontsize=6)
        task_handles = [Line2D([], [], color=palette(j % 10), marker="s", linestyle="", label=t)
                        for j, t in enumerate(agg.tasks)]
        kind_handles = [Line2D([], [], color="0.4", marker=m, linestyle="", label=lbl)
                        for m, lbl in (("*", "specialist, own task"), ("D", mtl),
                                       ("o", "cross-evaluation"))]
        ax.legend(handles=task_handles + kind_handles, fontsize=7, loc="upper right",
                  title="colour = evaluated task", title_fontsize=7)
        ax.set_xlim(-0.03, 1.03)
        ax.set_ylim(-0.03, 1.03)
        ax.set_xlabel("success rate (SR)\n"
                      f"(policy names omitted where SR >= {CORNER_SR} and FR <= {CORNER_FR})")
        ax.set_ylabel("failure rate (FR)")
        ax.set_title("Failure vs success (mean over seeds)")


def _curve_panels(cols: dict) -> list[tuple[str, list[str]]]:
    """(y label, column keys) of each learning-curve panel with data."""
    def has(k):
        return k in cols and any(not math.isnan(v) for v in cols[k])
    panels = [(lbl, [k]) for k, lbl in (("mean_reward", "mean reward"),
                                        ("mean_episode_length", "episode length [steps]"),
                                        ("terrain_level", "mean terrain level")) if has(k)]
    for prefix, lbl in (("sr/", "success rate"), ("share/", "sampling share")):
        keys = [k for k in cols if k.startswith(prefix) and has(k)]
        if keys:
            panels.append((lbl, keys))
    return panels


def plot_learning_curves(run: dict, path: Path) -> None:
    """Stacked panels over iterations (reward, episode length, terrain level, per-task SR,
    sampling shares: whichever the run logged), phase starts as dashed vertical lines."""
    cols = run["columns"]
    panels = _curve_panels(cols) or [("mean reward", [])]
    with _figure(path, figsize=(7.5, 2.1 * len(panels) + 0.6)) as fig:
        axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
        for ax, (label, keys) in zip(axes, panels):
            for k in keys:
                ax.plot(cols["iteration"], cols[k], linewidth=1.0, label=k.split("/")[-1])
            if len(keys) > 1 or (keys and "/" in keys[0]):
                ax.legend(fontsize=7, ncol=min(5, len(keys)))
            ax.set_ylabel(label, fontsize=8)
            for ph in run["phases"]:
                ax.axvline(float(ph["start_iteration"]), color="0.5", linestyle="--", linewidth=0.8)
        for ph in run["phases"]:
            axes[0].annotate(str(ph.get("name", "")), (float(ph["start_iteration"]), 1.0),
                             xycoords=("data", "axes fraction"), xytext=(2, -10),
                             textcoords="offset points", fontsize=7, color="0.3")
        axes[-1].set_xlabel("iteration")
        axes[0].set_title(f"Learning curves: {run['name']}")


def plot_reward_overlay(runs: Sequence[dict], path: Path) -> None:
    """Mean reward over iterations of every run on one axis."""
    with _figure(path, figsize=(7.5, 3.6)) as fig:
        ax = fig.add_subplot()
        for run in runs:
            cols = run["columns"]
            if "mean_reward" in cols:
                ax.plot(cols["iteration"], cols["mean_reward"], linewidth=1.0, label=run["name"])
        ax.set_xlabel("iteration")
        ax.set_ylabel("mean reward")
        ax.legend(fontsize=7)
        ax.set_title("Mean reward of all runs")


def write_figures(agg: Aggregate, fig_dir: Path, runs: Sequence[dict] = (),
                  prefix: str = "") -> dict[str, Path]:
    """Every figure the data allows, as fig_dir/<prefix><name>.png; returns {name: path}."""
    figs: dict[str, Path] = {}

    def out(name: str) -> Path:
        figs[name] = fig_dir / f"{prefix}{name}.png"
        return figs[name]

    for metric, name, cmap in (("SR", "sr_heatmap", "YlGnBu"), ("FR", "fr_heatmap", "OrRd")):
        if agg.has(metric):
            plot_heatmap(agg, metric, METRIC_LABELS[metric], cmap, out(name))
    ret = retention_rows(agg)
    if ret:
        plot_retention_bars(ret, out("retention"))
    if agg.outcomes:
        plot_outcome_bars(agg, OUTCOMES, out("outcomes"))
    if agg.has("SR") and agg.has("FR"):
        plot_fr_vs_sr(agg, MTL_POLICY, out("fr_vs_sr"))
    names = [_slug(r["name"]) for r in runs]
    for i, run in enumerate(runs):
        slug = names[i] if names.count(names[i]) == 1 else f"{names[i]}_{i}"
        plot_learning_curves(run, out(f"learning_{slug}"))
    if len(runs) > 1:
        plot_reward_overlay(runs, out("learning_reward"))
    return figs


FIGURE_TITLES = {"sr_heatmap": "Success-rate matrix", "fr_heatmap": "Failure-rate matrix",
                 "retention": "Retention (MTL minus specialist)",
                 "outcomes": "Outcome split per task", "fr_vs_sr": "Failure vs success"}


def render_markdown(agg: Aggregate, figs: dict[str, Path], out_dir: Path,
                    results_dir: Path) -> str:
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
        " is shown]. Row mean = mean of the cell means over tasks (n/a if a cell is missing).\n",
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
                 "two-sample percentile bootstrap of the difference of the means.\n")
    fig("retention")
    parts.append("## Outcomes and failure vs success\n")
    fig("outcomes")
    fig("fr_vs_sr")
    for metric in MATRIX_METRICS[2:] + ("success_step_ratio",):
        if agg.has(metric):
            parts += [f"## {METRIC_LABELS[metric]}\n", metric_markdown(agg, metric)]
    learning = sorted(k for k in figs if k.startswith("learning_"))
    if learning:
        parts.append("## Learning curves\n")
        for name in learning:
            fig(name)
    parts.append("Tables (CSV, Markdown, JSON) are in `tables/`.\n")
    return "\n".join(parts)


def build_report(results_dir: str | Path, out_dir: str | Path,
                 runs: Sequence[str | Path] = ()) -> Path:
    """Write tables/, figures/ and report.md for ``results_dir`` under ``out_dir``.

    ``runs``: training-run folders for learning curves (see ``load_progress``). Raises ValueError
    when the folder holds no result. Returns the path of report.md.
    """
    results_dir, out_dir = Path(results_dir), Path(out_dir)
    results = load_results(results_dir)
    if not results:
        raise ValueError(f"{results_dir}: no result JSON (policy/seed/task/summary) found")
    agg = aggregate(results)
    table_dir, fig_dir = out_dir / "tables", out_dir / "figures"
    for metric in MATRIX_METRICS + ("success_step_ratio",):
        if agg.has(metric):
            write_metric_tables(agg, metric, table_dir)
    write_retention_tables(retention_rows(agg), table_dir)
    figs = write_figures(agg, fig_dir, [load_progress(r) for r in runs])
    text = render_markdown(agg, figs, out_dir, results_dir)
    return atomic_write_text(out_dir / "report.md", text)
