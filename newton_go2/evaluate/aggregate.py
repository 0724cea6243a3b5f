"""Results of evaluations -> per-(policy, task) statistics over seeds (mean, sample std, bootstrap CI)
and the matrices and retention rows built from them; also reads training progress of run folders."""

from __future__ import annotations

import csv
import inspect
import json
import math
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import stats

from newton_go2.evaluate.metrics import TASKS
from newton_go2.tasks import HELD_OUT_BASE
from newton_go2.util import jsonl_file, read_jsonl

POLICY_ORDER: tuple[str, ...] = TASKS + ("MTL",)
"""Row order of every matrix; other policy names follow, sorted."""
MTL_POLICY = "MTL"
# The specialist a task's retention is measured against: its own, or for a held-out terrain (never
# trained on) the specialist of the task it replaces the terrain of: C1 stepping stones -> C2.
SPECIALIST_OF: dict[str, str] = {q: q for q in TASKS} | {q: base for q, (base, _) in HELD_OUT_BASE.items()}
MATRIX_METRICS: tuple[str, ...] = ("SR", "FR", "mean_lin_err", "mean_ang_err", "mean_alive_time_s")
AGGREGATED_METRICS: tuple[str, ...] = MATRIX_METRICS + ("success_step_ratio", "terrain_accuracy")
OUTCOMES: tuple[str, ...] = ("success", "survived_no_success", "failed")
METRIC_LABELS = {"SR": "Success rate (SR)", "FR": "Failure rate (FR)",
                 "mean_lin_err": "Mean linear-velocity error [m/s]",
                 "mean_ang_err": "Mean yaw-rate error [rad/s]",
                 "mean_alive_time_s": "Mean alive time [s]",
                 "success_step_ratio": "Mean successful-step ratio",
                 "terrain_accuracy": "Terrain named by the policy's classifier (share of steps)"}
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
    by_level: dict = field(default_factory=dict)
    """by_level[(policy, task)] -> {level: mean over seeds of the SR of that level's episodes}."""
    accuracy_by_level: dict = field(default_factory=dict)
    """accuracy_by_level[(policy, task)] -> {level: mean over seeds of the share of that level's steps
    on which the policy's terrain classifier named the task's terrain} (results that record it)."""
    sr_counts: dict = field(default_factory=dict)
    """sr_counts[(policy, task)] -> ((successes, episodes), ...) in seed order, where every seed's
    result says how many episodes it played."""
    n_results: int = 0
    n_episodes: tuple[int, ...] = ()

    def cell(self, metric: str, policy: str, task: str) -> CellStats | None:
        return self.cells.get((metric, policy, task))

    def has(self, metric: str) -> bool:
        return any(k[0] == metric for k in self.cells)

    def one_seed_counts(self, policy: str, task: str) -> tuple[int, int] | None:
        """(successes, episodes) of a cell evaluated for one seed only; None otherwise (several seeds
        carry their spread over seeds, which the episodes of one seed do not)."""
        counts = self.sr_counts.get((policy, task), ())
        return counts[0] if len(counts) == 1 else None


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


def episode_sr_ci(successes: int, episodes: int) -> tuple[float, float]:
    """``CONFIDENCE_LEVEL`` Wilson score interval of one evaluation's SR from its episodes alone
    (scipy.stats.binomtest; binomial, so conservative for the protocol's levels spread evenly)."""
    ci = stats.binomtest(successes, episodes).proportion_ci(CONFIDENCE_LEVEL, method="wilson")
    return float(ci.low), float(ci.high)


def episode_delta_ci(a: tuple[int, int], b: tuple[int, int]) -> tuple[float, float]:
    """Interval of SR_a - SR_b for two evaluations given as (successes, episodes), from their episodes
    alone: Newcombe's hybrid score interval (1998, method 10), built from the two Wilson intervals."""
    (pa, (la, ua)), (pb, (lb, ub)) = ((k / n, episode_sr_ci(k, n)) for k, n in (a, b))
    d = pa - pb
    return d - math.hypot(pa - la, ub - pb), d + math.hypot(ua - pa, pb - lb)


def welch_t_ci(a: Sequence[float], b: Sequence[float]) -> tuple[float, float]:
    """``CONFIDENCE_LEVEL`` Welch t interval of mean(a) - mean(b) over seeds (scipy.stats.ttest_ind,
    unequal variances). It allows for having few seeds, which a percentile bootstrap does not: with three
    values a side the bootstrap resamples ten multisets each and its interval comes out too narrow.
    Both sides constant: the difference itself. Needs two values a side."""
    va, vb = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if va.size < 2 or vb.size < 2:
        raise ValueError(f"welch_t_ci needs two seeds a side, got {va.size} and {vb.size}")
    if np.ptp(va) == 0 and np.ptp(vb) == 0:
        d = float(va.mean() - vb.mean())
        return d, d
    with warnings.catch_warnings():  # one side constant (SR 1.000 on every seed): scipy warns of precision
        warnings.simplefilter("ignore", category=RuntimeWarning)
        ci = stats.ttest_ind(va, vb, equal_var=False).confidence_interval(CONFIDENCE_LEVEL)
    return float(ci.low), float(ci.high)


def level_success(result: dict) -> dict[int, float]:
    """SR of each terrain level a result's episode table played ({} without a table)."""
    eps = result.get("episodes")
    if not isinstance(eps, dict) or "level" not in eps or "success" not in eps:
        return {}
    levels = np.asarray(eps["level"], dtype=np.int64)
    success = np.asarray(eps["success"], dtype=bool)
    return {int(lv): float(success[levels == lv].mean()) for lv in np.unique(levels)}


def level_accuracy(result: dict) -> dict[int, float]:
    """The classifier's share of right steps on each terrain level ({} for a policy without one, or a
    result from before the evaluation recorded it)."""
    by_level = (result.get("terrain_inference") or {}).get("accuracy_by_level") or {}
    return {int(lv): float(v) for lv, v in by_level.items()}


def mean_over_seeds_by_level(per_seed: Sequence[dict[int, float]]) -> dict[int, float]:
    """Mean over the seeds of each level every seed has ({} where that is one level or none: flat
    ground plays a single level, nothing to break down)."""
    per_seed = [d for d in per_seed if d]
    common = sorted(set.intersection(*(set(d) for d in per_seed))) if per_seed else []
    return {lv: math.fsum(d[lv] for d in per_seed) / len(per_seed) for lv in common} if len(common) > 1 else {}


def naming_vs_success(agg: Aggregate, task: str) -> dict | None:
    """Run by run, the share of ``task``'s steps on which a policy's terrain classifier named its
    terrain against the policy's SR there: {"task", "runs": [(policy, seed, named, SR), ...], "rho",
    "p"}, with Spearman's rank correlation over the runs (scipy.stats.spearmanr; NaN with fewer than
    3 runs or a side that does not vary). None where no run has both. The p-value counts the runs as
    independent, which a run trained on from another is not."""
    runs = []
    for policy in agg.policies:
        named, sr = agg.cell("terrain_accuracy", policy, task), agg.cell("SR", policy, task)
        if named and sr:
            by_seed = dict(zip(sr.seeds, sr.values))
            runs += [(policy, s, v, by_seed[s]) for s, v in zip(named.seeds, named.values) if s in by_seed]
    if not runs:
        return None
    x, y = [r[2] for r in runs], [r[3] for r in runs]
    rho = p = math.nan
    if len(runs) >= 3 and len(set(x)) > 1 and len(set(y)) > 1:
        res = stats.spearmanr(x, y)
        rho, p = float(res.statistic), float(res.pvalue)
    return {"task": task, "runs": runs, "rho": rho, "p": p}


def summary_row(result: dict) -> dict:
    """A result's headline numbers, one line a case for the checks under ``results/``: SR, FR, mean
    linear-velocity error, episodes and SR by level (rounded to 3 places)."""
    s = result["summary"]
    return {"SR": s["SR"], "FR": s["FR"], "mean_lin_err": s["mean_lin_err"], "n_episodes": s["n_episodes"],
            "SR_by_level": {lv: round(sr, 3) for lv, sr in level_success(result).items()}}  # fmt: skip


def aggregate(results: Sequence[dict]) -> Aggregate:
    """Group results by (policy, task) and aggregate every metric over seeds (seed order)."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in results:
        groups.setdefault((str(r["policy"]), str(r["task"])), []).append(r)
    cells, outcomes, by_level, accuracy_by_level, sr_counts = {}, {}, {}, {}, {}
    for (policy, task), rs in groups.items():
        rs = sorted(rs, key=lambda r: r["seed"])
        for metric in AGGREGATED_METRICS:
            pairs = [(r["seed"], r["summary"].get(metric)) for r in rs]
            pairs = [(s, v) for s, v in pairs if isinstance(v, (int, float)) and math.isfinite(v)]
            if pairs:
                cells[(metric, policy, task)] = seed_stats(*zip(*pairs))
        counts = [(r["summary"].get("SR"), r["summary"].get("n_episodes")) for r in rs]
        if all(isinstance(sr, (int, float)) and isinstance(n, int) and n > 0 for sr, n in counts):
            sr_counts[(policy, task)] = tuple((round(sr * n), n) for sr, n in counts)  # SR = successes / n
        splits = [r["summary"].get("outcomes") for r in rs]
        splits = [s for s in splits if isinstance(s, dict) and all(
            isinstance(s.get(o), (int, float)) for o in OUTCOMES)]
        if splits:
            outcomes[(policy, task)] = {o: math.fsum(s[o] for s in splits) / len(splits)
                                        for o in OUTCOMES}
        for table, per_result in ((by_level, level_success), (accuracy_by_level, level_accuracy)):
            if mean := mean_over_seeds_by_level([per_result(r) for r in rs]):
                table[(policy, task)] = mean
    n_eps = tuple(int(r["summary"]["n_episodes"]) for r in results
                  if isinstance(r["summary"].get("n_episodes"), int))
    return Aggregate(policies=ordered((p for p, _ in groups), POLICY_ORDER),
                     tasks=ordered((t for _, t in groups), TASKS), cells=cells,
                     outcomes=outcomes, by_level=by_level, accuracy_by_level=accuracy_by_level,
                     sr_counts=sr_counts, n_results=len(results),
                     n_episodes=n_eps)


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


def sr_difference(agg: Aggregate, a: tuple[str, str], b: tuple[str, str],
                  seeds: Iterable[int] | None = None) -> dict | None:
    """SR(a) - SR(b) for two (policy, task) cells, over ``seeds`` (every seed of each cell where
    None): the two means, their difference, its std sqrt(std_a^2 + std_b^2) (independent seeds) and
    an interval, ``ci_from`` saying of what: "seeds" (two-sample bootstrap over seeds, both cells with
    several), "episodes" (one seed each: ``episode_delta_ci`` of their episodes) or "" (neither; NaN
    bounds); with "seeds" also ``t_low``/``t_high``, the ``welch_t_ci`` over the same seeds (NaN
    otherwise). None where a cell is missing or holds none of ``seeds``."""
    keep = None if seeds is None else set(seeds)
    picked = []
    for key in (a, b):
        c = agg.cell("SR", *key)
        if c is None:
            return None
        idx = [i for i, s in enumerate(c.seeds) if keep is None or s in keep]
        if not idx:
            return None
        counts = agg.sr_counts.get(key)
        picked.append(([c.values[i] for i in idx], [counts[i] for i in idx] if counts else None))
    (va, na), (vb, nb) = picked
    mean_a, mean_b = math.fsum(va) / len(va), math.fsum(vb) / len(vb)
    if len(va) > 1 and len(vb) > 1:
        (low, high), ci_from = bootstrap_ci([va, vb], _diff_stat), "seeds"
        t_low, t_high = welch_t_ci(va, vb)
        std = math.hypot(float(np.std(va, ddof=1)), float(np.std(vb, ddof=1)))
    else:
        t_low = t_high = math.nan
        (low, high), ci_from = ((episode_delta_ci(na[0], nb[0]), "episodes") if len(va) == len(vb) == 1
                                and na and nb else ((math.nan, math.nan), ""))  # fmt: skip
        std = math.nan
    return {"a": mean_a, "b": mean_b, "delta": mean_a - mean_b, "delta_std": std, "ci_low": low,
            "ci_high": high, "ci_from": ci_from, "t_low": t_low, "t_high": t_high, "n_a": len(va),
            "n_b": len(vb)}


def retention_rows(agg: Aggregate, mtl: str = MTL_POLICY) -> list[dict]:
    """Per task q with both cells: SR(MTL, q), SR(spec_q, q) (``SPECIALIST_OF``), Delta = their
    difference, its std and intervals (``sr_difference`` over every seed of each)."""
    rows = []
    for q in agg.tasks:
        spec = SPECIALIST_OF.get(q, q)
        d = sr_difference(agg, (mtl, q), (spec, q))
        if d is None:
            continue
        rows.append({"task": q, "specialist": spec, "sr_mtl": d["a"], "sr_specialist": d["b"],
                     "delta": d["delta"], "delta_std": d["delta_std"], "ci_low": d["ci_low"],
                     "ci_high": d["ci_high"], "ci_from": d["ci_from"], "t_low": d["t_low"],
                     "t_high": d["t_high"], "n_mtl": d["n_a"], "n_specialist": d["n_b"]})
    return rows


def load_progress(run_dir: str | Path) -> dict:
    """Learning-curve data of one run folder.

    ``progress.jsonl``: one JSON object per iteration with ``iteration``, ``mean_reward`` and
    optional ``mean_episode_length``, ``terrain_level``, ``sr/<task>``, ``share/<terrain>``; or
    ``metrics.csv`` with the same column names. ``phases.json`` (optional):
    ``[{"name": str, "start_iteration": int}, ...]``. Returns {"name", "columns": {key: [float]},
    "phases": [...]} with rows sorted by iteration; missing values are NaN.
    """
    run_dir = Path(run_dir)
    if jsonl_file(run_dir / "progress.jsonl").is_file():  # plain or gzipped
        records = read_jsonl(run_dir / "progress.jsonl")
    elif (run_dir / "metrics.csv").is_file():
        with open(run_dir / "metrics.csv", newline="") as f:
            records = [{k: v for k, v in row.items() if v not in ("", None)}
                       for row in csv.DictReader(f)]
    else:
        raise ValueError(f"{run_dir}: no progress.jsonl(.gz) or metrics.csv")
    records = sorted((r for r in records if "iteration" in r), key=lambda r: float(r["iteration"]))
    keys = ordered({k for r in records for k in r}, ("iteration", "mean_reward"))
    columns = {k: [math.nan if r.get(k) is None else float(r[k]) for r in records] for k in keys}
    phases = []
    if (run_dir / "phases.json").is_file():
        phases = json.loads((run_dir / "phases.json").read_text())
    return {"name": run_dir.name, "columns": columns, "phases": phases}
