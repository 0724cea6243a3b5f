"""The shell scripts: every one parses (``bash -n``), and every row of ``scripts/rows.sh`` (the one
place that says how each row of the benchmark trains) is a ``newton-go2 train`` command the CLI
accepts, checked through the CLI with ``train()`` replaced by a recorder (nothing trains)."""

import subprocess
from pathlib import Path
from types import SimpleNamespace

import pytest
from click.testing import CliRunner

from newton_go2.cli import main

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = sorted(p.relative_to(ROOT).as_posix() for p in (ROOT / "scripts").rglob("*.sh"))


def _bash(cmd: str) -> str:
    return subprocess.run(["bash", "-c", cmd], cwd=ROOT, capture_output=True, text=True, check=True).stdout


ROWS = _bash("source scripts/rows.sh && echo $ROWS").split()


@pytest.mark.parametrize("script", SCRIPTS)
def test_script_parses(script):
    subprocess.run(["bash", "-n", script], cwd=ROOT, check=True)


def _row(row: str, seed: int = 0) -> tuple[str, list[str]]:
    out = _bash(f'source scripts/rows.sh && row_train_args {row} {seed} && echo "$task" && printf "%s\\n" "${{args[@]}}"')
    task, *args = out.splitlines()
    return task, args


def test_rows_cover_the_benchmark():
    assert ROWS[:6] == ["A1", "A2", "B1", "B2", "C2", "MTL"]
    bad = subprocess.run(["bash", "-c", "source scripts/rows.sh && row_train_args NOPE 0"], cwd=ROOT,
                         capture_output=True, text=True)  # fmt: skip
    assert bad.returncode == 2 and "unknown row NOPE" in bad.stderr


@pytest.mark.parametrize("row", ROWS)
def test_row_is_a_train_command_the_cli_accepts(row, monkeypatch):
    import newton_go2.train.run as run

    calls = []
    done = SimpleNamespace(run_dir="logs/x", last_iteration=0, checkpoint="logs/x/model_0.pt", env_steps=0, wall_s=0.0)
    monkeypatch.setattr(run, "train", lambda *a, **k: calls.append((a, k)) or done)
    task, args = _row(row)
    res = CliRunner().invoke(main, ["train", "--task", task, "--seed", "0", "--device", "cpu", *args])
    assert res.exit_code == 0 and len(calls) == 1, res.output
    (task_arg, num_envs, max_iterations, seed, _device), kw = calls[0]
    assert (task_arg, seed) == (task, 0)
    if row in ("A1", "A2", "B1", "B2", "C2"):  # SPEC.md: specialists 1024 envs x 1500 iterations
        assert (num_envs, max_iterations, kw["schedule"]) == (1024, 1500, None)
        assert (kw["init_from"] is not None) == (row == "C2")  # C2 starts from A2
    else:  # multi-task: 4096 envs and a schedule, never hand-picked checkpoints
        assert num_envs == 4096 and kw["schedule"] is not None and kw["init_from"] is None
        distilled = row.startswith("MTL-distill")
        assert max_iterations == (1000 if distilled else 2300) and (kw["distill_from"] is not None) == distilled
        uncapped = row == "MTL-distill-uncapped"  # the one row whose auto schedule keeps no level caps
        assert getattr(kw["schedule"], "adapt_caps", True) != uncapped and (kw["schedule"].name == "auto-uncapped") == uncapped
        assert kw["pcgrad"] == (row == "MTL-auto-pcgrad") and kw["cagrad"] == (row == "MTL-auto-cagrad")
