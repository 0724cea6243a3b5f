"""Training speed of every recorded GPU chunk, for planning device time: iterations a second per
run, how many runs shared the card, and the logged collection and update seconds an iteration.

Reads docs/training/<run>/{chunks.jsonl, config.json, progress.jsonl.gz}. A chunk copied into a
derived run (MTL-infer-yaw-long_s1 holds MTL-infer-yaw_s1's) is counted once, for its base run. A
chunk is "clean" when every run of its call trained for the same seconds; where a co-runner finished
early the chunk was part shared, part alone, and its rate is marked "mixed" and left out of the
summary, as is a train-seq chunk that had an evaluation beside it.
    python scripts/gpu/rates.py [--root DIR] [--chunks] [RUN ...]
"""

import argparse
import json
import re
import statistics
import sys
from collections import defaultdict
from datetime import datetime
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from newton_go2.util import read_chunks, read_jsonl  # noqa: E402


def run_kind(run_dir: Path) -> tuple[str, int]:
    """What the update costs and the env count: 'classifier' where the actor infers the terrain,
    'distill' for a student (no PPO update), else 'mlp'; '+pcgrad' / '+cagrad' for gradient surgery."""
    try:
        cfg = json.loads((run_dir / "config.json").read_text())
    except (OSError, json.JSONDecodeError):
        return "?", 0
    ppo = cfg.get("ppo", {})
    kind = ("distill" if "student" in ppo else
            "classifier" if cfg.get("task_cfg", {}).get("actor") == "terrain_inference" else "mlp")
    surgery = ppo.get("algorithm", {}).get("surgery", "none")
    return kind + ("" if surgery == "none" else f"+{surgery}"), int(cfg.get("num_envs", 0))


def gpu_chunks(root: Path) -> list[dict]:
    """Every GPU chunk under ``root`` (docs/training), each once, marked clean or mixed."""
    seen, chunks = set(), []
    by_run = {p: read_chunks(p) for p in root.iterdir() if (p / "chunks.jsonl").is_file()}
    # shortest first: a chunk copied into a derived run is credited to its base run
    for run_dir in sorted(by_run, key=lambda p: (max((c["last_iteration"] for c in by_run[p]), default=0), p.name)):
        kind, num_envs = run_kind(run_dir)
        progress = None
        for c in by_run[run_dir]:
            if not c.get("gpu"):
                continue
            key = (c["date"], c["first_iteration"], round(c["wall_s"], 3))
            if key in seen:  # the same chunk, copied into a derived run
                continue
            seen.add(key)
            if progress is None:
                progress = read_jsonl(run_dir / "progress.jsonl")
            rows = [r for r in progress if c["first_iteration"] <= r["iteration"] <= c["last_iteration"]]
            note = c.get("note") or ""
            m = re.search(r"one of (\d+) runs sharing the GPU \(train-many: ([^)]*)\)", note)
            # train-seq's runs train one after another, so each chunk is its own call
            seq = re.search(r"alone on the GPU( but for an evaluation beside it)? \(train-seq: ", note)
            iters = c["last_iteration"] - c["first_iteration"] + 1
            chunks.append({
                "run": run_dir.name, "kind": kind, "num_envs": num_envs, "gpu": c["gpu"].replace("NVIDIA ", ""),
                "date": c["date"], "iterations": iters, "wall_s": c["wall_s"], "rate": iters / c["wall_s"],
                "sharing": int(m.group(1)) if m else 1, "call": m.group(2) if m else f"{run_dir.name} {c['date']}",
                "beside_eval": bool(seq and seq.group(1)),
                "collect_s": _mean(rows, "collect_s"), "learn_s": _mean(rows, "learn_s"),
            })
    # a call's chunks end (their "date") within seconds of each other when all trained the same
    # seconds; a co-runner that finished early ends apart, so its call's groups come out short
    groups: list[list[dict]] = []
    for c in sorted(chunks, key=lambda c: (c["call"], c["gpu"], c["date"])):
        last = groups[-1][-1] if groups else None
        same_call = last and (last["call"], last["gpu"]) == (c["call"], c["gpu"])
        if same_call and _seconds(c["date"]) - _seconds(last["date"]) < 60:
            groups[-1].append(c)
        else:
            groups.append([c])
    for group in groups:
        walls = [c["wall_s"] for c in group]
        clean = (len(group) == group[0]["sharing"] and max(walls) - min(walls) < 0.05 * max(walls)
                 and not any(c["beside_eval"] for c in group))
        for c in group:
            c["clean"] = clean
    return chunks


def _mean(rows: list[dict], key: str) -> float:
    return statistics.fmean(r[key] for r in rows) if rows and key in rows[0] else float("nan")


def _seconds(date: str) -> float:
    return datetime.fromisoformat(date).timestamp()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="*", help="run folders' names (default: all)")
    ap.add_argument("--root", type=Path, default=Path("docs/training"))
    ap.add_argument("--chunks", action="store_true", help="print every chunk, not only the summary")
    args = ap.parse_args(argv)
    if not args.root.is_dir():
        ap.error(f"--root {args.root}: not a folder (expected docs/training)")
    chunks = [c for c in gpu_chunks(args.root) if not args.runs or c["run"] in args.runs]
    if args.chunks:
        print(f"{'date':16s} {'card':21s} {'run':26s} {'iters':>5s} {'wall s':>6s} {'it/s':>5s} {'runs':>4s} "
              f"{'collect':>7s} {'update':>6s}")
        for c in sorted(chunks, key=lambda c: c["date"]):
            print(f"{c['date'][:16]:16s} {c['gpu'][:21]:21s} {c['run'][:26]:26s} {c['iterations']:5d} "
                  f"{c['wall_s']:6.0f} {c['rate']:5.2f} {c['sharing']:4d} {c['collect_s']:7.3f} {c['learn_s']:6.3f}"
                  + ("" if c["clean"] else "  mixed"))
        print()
    summary = defaultdict(list)
    for c in chunks:
        if c["clean"]:
            summary[(c["gpu"], c["kind"], c["num_envs"], c["sharing"])].append(c["rate"])
    print(f"{'card':21s} {'kind':10s} {'envs':>5s} {'runs':>4s} {'chunks':>6s} {'it/s a run (min-max)':>22s} "
          f"{'card it/s':>9s}")
    for (gpu, kind, envs, n), rates in sorted(summary.items()):
        med = statistics.median(rates)
        spread = f"{med:.2f} ({min(rates):.2f}-{max(rates):.2f})"
        print(f"{gpu[:21]:21s} {kind:10s} {envs:5d} {n:4d} {len(rates):6d} {spread:>22s} {med * n:9.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
