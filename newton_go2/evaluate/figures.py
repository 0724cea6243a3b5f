"""The report's figures (matplotlib, Agg canvas, no display): SR/FR heatmaps, retention bars,
outcome bars, FR-vs-SR scatter, success by terrain level, classifier naming vs success, learning
curves with phase boundaries."""

from __future__ import annotations

import contextlib
import io
import math
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib import colormaps as mpl_colormaps
from matplotlib import style as mpl_style
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from PIL import Image

from newton_go2.evaluate.aggregate import (
    METRIC_LABELS,
    MTL_POLICY,
    OUTCOMES,
    Aggregate,
    matrix,
    naming_vs_success,
    retention_rows,
)
from newton_go2.tasks import TERRAIN_IDS
from newton_go2.util import atomic_write_bytes


def _slug(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_") or "run"


FIG_DPI = 120
OUTCOME_COLORS = {"success": "#2a9d8f", "survived_no_success": "#e9c46a", "failed": "#e76f51"}


@contextlib.contextmanager
def _figure(path: Path, **kwargs):
    """A bare Agg Figure under matplotlib's default style, saved atomically to ``path`` as a
    256-colour PNG: a plot has few colours, and the palette file is under half the RGBA one (every
    committed figure travels to each GPU call). Pillow writes no timestamp, so the bytes depend only
    on the data and the library versions."""
    with mpl_style.context("default"):
        fig = Figure(**kwargs)
        yield fig
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=FIG_DPI, bbox_inches="tight")
    with Image.open(buf) as rgba, rgba.convert("RGB") as rgb, rgb.quantize(256) as palette:
        out = io.BytesIO()
        palette.save(out, format="PNG", optimize=True)
    atomic_write_bytes(path, out.getvalue())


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


INTERVAL_KINDS = {"seeds": "seeds, Welch t", "episodes": "episodes"}


def _bounds(r: dict) -> tuple[float, float]:
    """The interval a figure draws: over seeds the Welch t one (the bootstrap's is too narrow on three
    seeds), from the episodes Newcombe's; NaN where the row has neither."""
    if r["ci_from"] == "seeds":
        return r["t_low"], r["t_high"]
    return (r["ci_low"], r["ci_high"]) if r["ci_from"] else (math.nan, math.nan)


def retention_errorbars(rows: Sequence[dict]) -> np.ndarray:
    """(2, n) distances below and above each row's Delta to its interval bounds (``_bounds``); NaN
    for a row without an interval (a one-seed MTL row against a two-seed specialist has none), so
    that no zero-length bar is drawn there, which would read as a tight interval."""
    bounds = [_bounds(r) for r in rows]
    return np.array([[r["delta"] - lo for r, (lo, _) in zip(rows, bounds)],
                     [hi - r["delta"] for r, (_, hi) in zip(rows, bounds)]]).reshape(2, len(rows))


def plot_retention_bars(rows: Sequence[dict], path: Path) -> None:
    """Delta_q per task; error bars = each row's 95 % interval (Welch t over seeds, or from the
    episodes of one seed each: ``retention_rows``' ``ci_from``), none where a row has neither."""
    tasks, delta = [r["task"] for r in rows], np.array([r["delta"] for r in rows])
    kinds = sorted({INTERVAL_KINDS[r["ci_from"]] for r in rows if r["ci_from"]})
    yerr = retention_errorbars(rows)
    has = np.isfinite(yerr).all(axis=0)
    with _figure(path, figsize=(1.1 * len(rows) + 2.5, 3.6)) as fig:
        ax = fig.add_subplot()
        colors = ["#e76f51" if d < 0 else "#2a9d8f" for d in delta]
        ax.bar(range(len(rows)), delta, color=colors)
        if has.any():
            ax.errorbar(np.flatnonzero(has), delta[has], yerr=yerr[:, has], fmt="none", ecolor="black", capsize=4)
        ax.axhline(0.0, color="black", linewidth=0.8)
        ax.set_xticks(range(len(rows)), [f"{t}\n{d:+.3f}" for t, d in zip(tasks, delta)])
        ax.set_ylabel("SR(MTL) - SR(specialist)")
        ax.set_title("Retention" + (f" (95 % interval from the {' / '.join(kinds)})" if kinds else ""))
        lo = min(0.0, float(np.min(np.where(has, delta - yerr[0], delta))))
        hi = max(0.0, float(np.max(np.where(has, delta + yerr[1], delta))))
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


def plot_sr_by_level(agg: Aggregate, path: Path) -> None:
    """One panel per task, a line per policy: SR of the episodes played on each terrain level
    (mean over seeds); the task's specialist drawn thick."""
    tasks = [t for t in agg.tasks if any((p, t) in agg.by_level for p in agg.policies)]
    palette = mpl_colormaps["tab10"]
    with _figure(path, figsize=(max(6.0, 2.6 * len(tasks)), 3.4)) as fig:
        axes = fig.subplots(1, len(tasks), sharey=True, squeeze=False)[0]
        for ax, task in zip(axes, tasks):
            for i, p in enumerate(agg.policies):
                sr = agg.by_level.get((p, task))
                if sr:
                    ax.plot(list(sr), list(sr.values()), marker="o", ms=3, color=palette(i % 10),
                            lw=2.5 if p == task else 1.2, label=p)
            ax.set_title(task)
            ax.set_xticks(sorted({lv for p in agg.policies for lv in agg.by_level.get((p, task), {})}))
            ax.set_xlabel("terrain level")
            ax.set_ylim(-0.02, 1.02)
            ax.grid(alpha=0.3)
        axes[0].set_ylabel("success rate")
        handles, labels = [], []
        for ax in axes:  # every policy once
            for h, lbl in zip(*ax.get_legend_handles_labels()):
                if lbl not in labels:
                    handles.append(h)
                    labels.append(lbl)
        fig.legend(handles, labels, loc="upper center", ncol=min(len(labels), 8), fontsize=8,
                   bbox_to_anchor=(0.5, 1.08))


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


def plot_naming_vs_success(panels: Sequence[dict], policies: Sequence[str], path: Path) -> None:
    """One panel per task (``naming_vs_success`` of each), a point per run of a policy with a terrain
    classifier: the share of steps it named the task's terrain against its SR (colour = policy in
    ``policies`` order, label = seed); the title gives Spearman's rho over the runs."""
    policies = [p for p in policies if any(r[0] == p for d in panels for r in d["runs"])]
    palette = mpl_colormaps["tab10"]
    with _figure(path, figsize=(max(6.0, 2.8 * len(panels)), 3.4)) as fig:
        axes = fig.subplots(1, len(panels), sharey=True, squeeze=False)[0]
        for ax, d in zip(axes, panels):
            for policy, seed, named, sr in d["runs"]:
                ax.scatter(named, sr, color=palette(policies.index(policy) % 10), s=30, edgecolors="black",
                           linewidths=0.4)
                ax.annotate(f"s{seed}", (named, sr), xytext=(3, 2), textcoords="offset points", fontsize=6)
            rho = "n/a" if math.isnan(d["rho"]) else f"{d['rho']:+.2f}"
            ax.set_title(f"{d['task']}: Spearman rho {rho} ({len(d['runs'])} runs)", fontsize=9)
            ax.set_xlim(-0.02, 1.02)
            ax.set_xlabel("share of steps named right")
            ax.grid(alpha=0.3)
        axes[0].set_ylabel("success rate")
        handles = [Line2D([], [], color=palette(i % 10), marker="o", linestyle="", label=p)
                   for i, p in enumerate(policies)]
        fig.legend(handles=handles, loc="upper center", ncol=min(len(handles), 6), fontsize=8,
                   bbox_to_anchor=(0.5, 1.1))


SMOOTH_ITERATIONS = 25  # the rolling mean of per-iteration episode pools (a few episodes each: noise)


def _curve_panels(cols: dict) -> list[tuple[str, list[str]]]:
    """(y label, column keys) of each learning-curve panel with data. Per task, the success rate
    each env last reached (``sr_latest/``, what the protocol counts and the auto schedule reads)
    where the run logged it, else the iteration's pooled episodes (``sr/``); the schedule's own
    shares (``auto/share/``) where it chose them, else the share of the iteration's finished
    episodes (``share/``); pooled columns are drawn as a rolling mean."""
    def has(k):
        return k in cols and any(not math.isnan(v) for v in cols[k])

    def prefixed(prefix):
        return [k for k in cols if k.startswith(prefix) and has(k)]

    panels = [(lbl, [k]) for k, lbl in (("mean_reward", "mean reward"),
                                        ("mean_episode_length", "episode length [steps]")) if has(k)]
    levels = [k for k in ("terrain_level", "played_level") if has(k)]
    if levels:
        panels.append(("mean terrain level", levels))
    sr = prefixed("sr_latest/")
    panels.append(("success rate\n(each env's latest)", sr) if sr else
                  (f"success rate\n({SMOOTH_ITERATIONS}-it. mean)", prefixed("sr/")))
    order = TERRAIN_IDS  # flat, rough, stairs, gap: the colours of A2, B1, B2, C2 in the panel above
    share = sorted(prefixed("auto/share/"), key=lambda k: (order + (k,)).index(k.split("/")[-1]))
    panels.append(("sampling share\n(schedule)", share) if share else
                  (f"finished-episode share\n({SMOOTH_ITERATIONS}-it. mean)", prefixed("share/")))
    return [(lbl, keys) for lbl, keys in panels if keys]


def _smoothed(values: Sequence[float], window: int) -> np.ndarray:
    """Rolling mean over the last ``window`` finite values (NaN where none yet)."""
    v = np.asarray(values, float)
    ok = np.isfinite(v)
    csum, cnt = np.cumsum(np.where(ok, v, 0.0)), np.cumsum(ok)
    lag = lambda a: np.concatenate([np.zeros(window), a[:-window]])[: len(a)]  # noqa: E731
    n = cnt - lag(cnt)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, (csum - lag(csum)) / n, np.nan)


def plot_learning_curves(run: dict, path: Path) -> None:
    """Stacked panels over iterations (reward, episode length, terrain level, per-task SR,
    sampling shares: whichever the run logged), phase starts as dashed vertical lines."""
    cols = run["columns"]
    panels = _curve_panels(cols) or [("mean reward", [])]
    with _figure(path, figsize=(7.5, 2.1 * len(panels) + 0.6)) as fig:
        axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
        names = {"terrain_level": "curriculum", "played_level": "played (under the cap)"}
        for ax, (label, keys) in zip(axes, panels):
            for k in keys:
                pooled = k.startswith(("sr/", "share/"))
                y = _smoothed(cols[k], SMOOTH_ITERATIONS) if pooled else cols[k]
                ax.plot(cols["iteration"], y, linewidth=1.0, label=names.get(k, k.split("/")[-1]))
            if len(keys) > 1 or (keys and "/" in keys[0]):
                ax.legend(fontsize=7, ncol=min(5, len(keys)))
            ax.set_ylabel(label, fontsize=8)
            for ph in run["phases"]:
                ax.axvline(float(ph["start_iteration"]), color="0.5", linestyle="--", linewidth=0.8)
        for i, ph in enumerate(run["phases"]):  # every other name a line lower: close phases do not overlap
            axes[0].annotate(str(ph.get("name", "")), (float(ph["start_iteration"]), 1.0),
                             xycoords=("data", "axes fraction"), xytext=(2, -10 - 9 * (i % 2)),
                             textcoords="offset points", fontsize=7, color="0.3")
        axes[-1].set_xlabel("iteration")
        axes[0].set_title(f"Learning curves: {run['name']}")


def tab20_index(i: int) -> int:
    """The i-th of tab20's colours, its ten strong ones first, then their light partners (tab20
    lists each strong colour beside its light one, which side by side read as one)."""
    return (2 * i) % 20 + (i // 10) % 2


def plot_reward_overlay(runs: Sequence[dict], path: Path) -> None:
    """Mean reward over iterations of every run on one axis: a colour per row, a line style per seed
    (the default colour cycle repeats after ten runs, which a benchmark's runs outnumber)."""
    row_seed = {run["name"]: re.fullmatch(r"(.*?)(?:_s(\d+))?", run["name"]).groups() for run in runs}
    rows = sorted({row for row, _ in row_seed.values()})
    palette = mpl_colormaps["tab20"]
    styles = ("-", "--", ":", "-.")
    with _figure(path, figsize=(8.5, 3.6)) as fig:
        ax = fig.add_subplot()
        for run in runs:
            cols = run["columns"]
            if "mean_reward" in cols:
                row, seed = row_seed[run["name"]]
                ax.plot(cols["iteration"], cols["mean_reward"], linewidth=1.0, label=run["name"],
                        color=palette(tab20_index(rows.index(row))),
                        linestyle=styles[int(seed or 0) % len(styles)])
        ax.set_xlabel("iteration")
        ax.set_ylabel("mean reward")
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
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
    if agg.by_level:
        plot_sr_by_level(agg, out("sr_by_level"))
    naming = [d for d in (naming_vs_success(agg, t) for t in agg.tasks) if d]
    if naming:
        plot_naming_vs_success(naming, agg.policies, out("naming_vs_sr"))
    names = [_slug(r["name"]) for r in runs]
    for i, run in enumerate(runs):
        slug = names[i] if names.count(names[i]) == 1 else f"{names[i]}_{i}"
        plot_learning_curves(run, out(f"learning_{slug}"))
    if len(runs) > 1:
        plot_reward_overlay(runs, out("learning_reward"))
    return figs


FIGURE_TITLES = {"sr_heatmap": "Success-rate matrix", "fr_heatmap": "Failure-rate matrix",
                 "retention": "Retention (MTL minus specialist)",
                 "outcomes": "Outcome split per task", "fr_vs_sr": "Failure vs success",
                 "sr_by_level": "Success rate by terrain level",
                 "naming_vs_sr": "Classifier naming vs success, run by run"}
