"""Phase schedules for multi-task training: per-phase terrain shares, level cap, learning rate,
iterations and task-config overrides, read from a JSON file and validated key by key.

The seed study's hand-made schedule ships as ``schedules/seed_mtl.json`` (P0, P1 step-up, P1 ramp,
P2). Terrain geometry is fixed for a run, so the seed's "easier stairs" of P1 step-up come from the
level cap (level 0 steps are 4-5 cm here) rather than from regenerated tiles.

Two readings of the seed's per-phase level bound ship: ``seed_mtl`` caps the level every episode
plays (SPEC.md: start = min(curriculum level, c)); ``seed_mtl_maxinit`` does what the seed's code
did (``../shared/notes/thesis-implementation.md`` 4.3: no cap code; each phase was a new run whose
levels were drawn from U{0..max_init_terrain_level} and then climbed freely), with ``init_level_max``
redrawing every env's level at the phase switch and a cap only where the seed changed the geometry.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from newton_go2 import tasks as T

SHIPPED = Path(__file__).parent / "schedules"
PHASE_KEYS = {"name", "iterations", "learning_rate", "terrain_shares", "level_cap", "init_level_max", "tasks"}


@dataclass(frozen=True)
class Phase:
    name: str
    iterations: int
    learning_rate: float | None = None
    terrain_shares: dict | None = None  # terrain type -> share (normalised)
    level_cap: int | dict | None = None  # one cap, or terrain type -> cap (types not named: no cap)
    tasks: dict = field(default_factory=dict)  # task name -> overrides of its TaskCfg (see tasks.with_overrides)
    init_level_max: int | None = None  # at the switch every env's level is redrawn from U{0..this}


@dataclass(frozen=True)
class Schedule:
    name: str
    phases: tuple[Phase, ...]

    @property
    def total_iterations(self) -> int:
        return sum(p.iterations for p in self.phases)

    def phase_at(self, iteration: int) -> tuple[int, Phase]:
        """Index and phase that iteration ``iteration`` (0-based) belongs to (the last one past the end)."""
        start = 0
        for i, phase in enumerate(self.phases):
            if iteration < start + phase.iterations:
                return i, phase
            start += phase.iterations
        return len(self.phases) - 1, self.phases[-1]

    def boundaries(self) -> list[dict]:
        """``[{"name", "start_iteration"}]`` as the report draws them."""
        out, start = [], 0
        for p in self.phases:
            out.append({"name": p.name, "start_iteration": start})
            start += p.iterations
        return out

    def task_overrides(self, phase: Phase) -> dict[str, T.TaskCfg]:
        return {name: T.with_overrides(T.load_task(name), ov) for name, ov in phase.tasks.items()}


def _phase(raw: dict, where: str) -> Phase:
    if not isinstance(raw, dict):
        raise ValueError(f"{where}: a phase must be an object, got {raw!r}")
    unknown = set(raw) - PHASE_KEYS
    if unknown:
        raise ValueError(f"{where}: unknown key {sorted(unknown)[0]!r}; allowed: {', '.join(sorted(PHASE_KEYS))}")
    name = str(raw.get("name", where))
    iterations = raw.get("iterations")
    if not isinstance(iterations, int) or iterations < 1:
        raise ValueError(f"{where} ({name}): 'iterations' must be an integer >= 1, got {iterations!r}")
    lr = raw.get("learning_rate")
    if lr is not None and (not isinstance(lr, (int, float)) or not 0 < lr < 1):
        raise ValueError(f"{where} ({name}): 'learning_rate' must be in (0, 1), got {lr!r}")
    shares = raw.get("terrain_shares")
    if shares is not None:
        bad = set(shares) - set(T.TERRAIN_IDS)
        if bad:
            raise ValueError(f"{where} ({name}): unknown terrain {sorted(bad)[0]!r}; allowed: {', '.join(T.TERRAIN_IDS)}")
        if any(not isinstance(v, (int, float)) or v < 0 for v in shares.values()) or sum(shares.values()) <= 0:
            raise ValueError(f"{where} ({name}): terrain shares must be non-negative with a positive sum, got {shares}")
    cap = raw.get("level_cap")
    level = lambda v: isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= 9  # noqa: E731
    if isinstance(cap, dict):
        bad = set(cap) - set(T.TERRAIN_IDS)
        if bad:
            raise ValueError(f"{where} ({name}): level_cap: unknown terrain {sorted(bad)[0]!r}; "
                             f"allowed: {', '.join(T.TERRAIN_IDS)}")  # fmt: skip
        if not all(level(v) for v in cap.values()):
            raise ValueError(f"{where} ({name}): 'level_cap' values must be integers in 0..9, got {cap}")
    elif cap is not None and not level(cap):
        raise ValueError(f"{where} ({name}): 'level_cap' must be an integer in 0..9 or terrain -> integer, got {cap!r}")
    init_max = raw.get("init_level_max")
    if init_max is not None and not level(init_max):
        raise ValueError(f"{where} ({name}): 'init_level_max' must be an integer in 0..9, got {init_max!r}")
    tasks = raw.get("tasks", {})
    for task_name, overrides in tasks.items():
        try:
            T.with_overrides(T.load_task(task_name), overrides)  # validates every key and value type
        except (ValueError, TypeError) as e:
            raise ValueError(f"{where} ({name}): tasks.{task_name}: {e}") from None
    return Phase(name, iterations, lr, shares, cap, tasks, init_max)


def load_schedule(source: str | Path) -> Schedule:
    """A schedule from a JSON file, or a shipped one by name (``seed_mtl``)."""
    path = Path(source)
    if not path.exists() and (SHIPPED / f"{source}.json").exists():
        path = SHIPPED / f"{source}.json"
    if not path.exists():
        shipped = ", ".join(p.stem for p in sorted(SHIPPED.glob("*.json")))
        raise ValueError(f"schedule {source!r} not found (a JSON file, or a shipped name: {shipped})")
    try:
        raw = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"schedule {path}: not valid JSON ({e})") from None
    unknown = set(raw) - {"name", "phases"}
    if unknown:
        raise ValueError(f"schedule {path}: unknown key {sorted(unknown)[0]!r}; allowed: name, phases")
    phases = raw.get("phases")
    if not isinstance(phases, list) or not phases:
        raise ValueError(f"schedule {path}: 'phases' must be a non-empty list")
    return Schedule(str(raw.get("name", path.stem)), tuple(_phase(p, f"phase {i}") for i, p in enumerate(phases)))
