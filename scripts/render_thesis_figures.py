"""Render the report figures of the seed's committed matrix into docs/figures/thesis_*.png.

Input: the fixture tests/fixtures/thesis_matrix (per-seed success of notes/thesis-implementation.md
6.1; FR = the mean FR for every seed, see its README). Regenerate after changing the figures:

    python scripts/render_thesis_figures.py [--out docs/figures]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from newton_go2.evaluate.aggregate import aggregate, load_results
from newton_go2.evaluate.figures import write_figures

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = ROOT / "tests" / "fixtures" / "thesis_matrix"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "figures")
    args = parser.parse_args()
    figs = write_figures(aggregate(load_results(FIXTURE)), args.out, prefix="thesis_")
    for path in figs.values():
        print(path)


if __name__ == "__main__":
    main()
