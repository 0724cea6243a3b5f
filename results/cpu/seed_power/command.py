"""CPU check: how many seeds a side would tell a difference of a few points apart on one task.

Reads each ROW's protocol SR on TASK over its evaluated seeds (``results/gpu/<row>_s<seed>/<task>.json``),
pools their spread over seeds (root mean square of the rows' sample std, ddof = 1), and gives the
power of a two-sided two-sample t test at 95 % (noncentral t, equal seeds a side, that pooled std) to
find each DELTA, for 3 to 20 seeds a side, and the fewest seeds a side that reach 80 %. No simulation.

    python results/cpu/seed_power/command.py OUT.json [TASK] [ROWS] [DELTAS]
    python results/cpu/seed_power/command.py OUT.json C2 MTL-auto,MTL-auto-pcgrad,MTL-infer,MTL-infer-yaw 0.03,0.045
"""

import json
import sys
from pathlib import Path

import numpy as np
from scipy import stats

from newton_go2.util import atomic_write_text

if len(sys.argv) < 2:
    sys.exit("usage: python results/cpu/seed_power/command.py OUT.json [TASK] [ROWS] [DELTAS]")
out = Path(sys.argv[1])
task = sys.argv[2] if len(sys.argv) > 2 else "C2"
rows = (sys.argv[3] if len(sys.argv) > 3 else "MTL-auto,MTL-auto-pcgrad,MTL-infer,MTL-infer-yaw").split(",")
try:
    deltas = [float(d) for d in (sys.argv[4] if len(sys.argv) > 4 else "0.03,0.045").split(",")]
except ValueError as err:
    sys.exit(f"DELTAS must be numbers, comma-separated ({err})")
results = Path("results/gpu")


def seed_srs(row: str) -> dict[int, float]:
    found = {}
    for path in sorted(results.glob(f"{row}_s*/{task}.json")):
        seed = path.parent.name.rsplit("_s", 1)[1]
        if seed.isdigit():
            found[int(seed)] = json.loads(path.read_text())["summary"]["SR"]
    if len(found) < 2:
        sys.exit(f"row {row!r} has {len(found)} evaluated seeds on {task} under {results}; two are needed")
    return found


def power(n: int, delta: float, std: float) -> float:
    """Two-sided two-sample t test at 95 %, n a side: P(reject) when the true difference is delta."""
    df, shift = 2 * n - 2, delta / (std * np.sqrt(2 / n))
    crit = stats.t.ppf(0.975, df)
    return float(stats.nct.sf(crit, df, shift) + stats.nct.cdf(-crit, df, shift))


per_row = {row: seed_srs(row) for row in rows}
stds = {row: float(np.std(list(v.values()), ddof=1)) for row, v in per_row.items()}
pooled = float(np.sqrt(np.mean(np.square(list(stds.values())))))
table = {f"{d:.3f}": {n: power(n, d, pooled) for n in range(3, 21)} for d in deltas}
need = {k: next((n for n, p in v.items() if p >= 0.8), None) for k, v in table.items()}
report = {"task": task, "rows": {r: {"sr_by_seed": per_row[r], "std": stds[r]} for r in rows},
          "pooled_std": pooled, "power": table, "seeds_a_side_for_80_percent": need}
atomic_write_text(out, json.dumps(report, indent=1, sort_keys=True) + "\n")
lines = [f"{task}: seed std " + ", ".join(f"{r} {100 * s:.1f}" for r, s in stds.items())
         + f" points; pooled {100 * pooled:.1f}"]
for k, v in table.items():
    lines.append(f"delta {100 * float(k):.1f} points: power " + ", ".join(f"{n} seeds {p:.2f}" for n, p in v.items()
                                                                      if n in (3, 5, 8, 10, 15, 20))
                 + f"; 80 % at {need[k]} seeds a side")
print("\n".join(lines))
