"""The shell scripts: every one parses (``bash -n``), and every row of ``scripts/rows.sh`` (the one
place that says how each row of the benchmark trains) is a ``newton-go2 train`` command the CLI
accepts, checked through the CLI with ``train()`` replaced by a recorder (nothing trains)."""

import os
import subprocess
from pathlib import Path
from types import SimpleNamespace

import pytest
from click.testing import CliRunner

from newton_go2.cli import main
from newton_go2.tasks import load_task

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
    num_envs = num_envs or run.default_num_envs(load_task(task))  # None: train() fills the task's default
    if row in ("A1", "A2", "B1", "B2", "C2"):  # SPEC.md: specialists 1024 envs x 1500 iterations
        assert (num_envs, max_iterations, kw["schedule"]) == (1024, 1500, None)
        assert (kw["init_from"] is not None) == (row == "C2")  # C2 starts from A2
    else:  # multi-task: 4096 envs and a schedule, never hand-picked checkpoints
        assert num_envs == 4096 and kw["schedule"] is not None and kw["init_from"] is None
        distilled = row.startswith("MTL-distill")
        long = row.endswith("-long")  # a run trained on from its base row's finished one, to twice the budget
        assert max_iterations == (1000 if distilled else 4600 if long else 2300)
        assert (kw["distill_from"] is not None) == distilled
        assert (task == "MTL-blind") == (row in ("MTL-blind", "MTL-distill-blind"))  # students without the one-hot
        uncapped = row in ("MTL-distill-uncapped", "MTL-distill-blind")  # auto schedules without level caps
        assert getattr(kw["schedule"], "adapt_caps", True) != uncapped and (kw["schedule"].name == "auto-uncapped") == uncapped
        assert kw["pcgrad"] == (row == "MTL-auto-pcgrad") and kw["cagrad"] == (row == "MTL-auto-cagrad")


def test_c2_waits_for_a_finished_a2(tmp_path):
    """A fresh C2 starts from its seed's A2 run folder only once that run has finished: a half-trained
    A2 (seed 1's chunks are kept as run folders) is refused with a one-line reason, a finished one used."""
    import json

    import torch

    a2 = tmp_path / "logs/A2/A2_s1"
    a2.mkdir(parents=True)
    (a2 / "config.json").write_text(json.dumps({"max_iterations": 1500}))
    torch.save({"iter": 424}, a2 / "model_424.pt")
    cmd = f'source {ROOT}/scripts/rows.sh && row_train_args C2 1 && printf "%s\\n" "${{args[@]}}"'

    def c2():
        return subprocess.run(["bash", "-c", cmd], cwd=tmp_path, capture_output=True, text=True)

    half = c2()
    assert half.returncode == 2 and half.stderr.strip() == (
        "C2 starts from A2_s1, which has not finished (logs/A2/A2_s1): train A2 1 first")
    (tmp_path / "logs/C2/C2_s1").mkdir(parents=True)
    (tmp_path / "logs/C2/C2_s1/config.json").write_text("{}")
    assert c2().returncode == 0  # a C2 run already under way resumes from its own folder
    (tmp_path / "logs/C2/C2_s1/config.json").unlink()
    torch.save({"iter": 1499}, a2 / "model_1499.pt")
    done = c2()
    assert done.returncode == 0 and done.stdout.split()[-2:] == ["--init-from", "logs/A2/A2_s1"]


def test_a_long_row_goes_on_from_its_finished_base_run(tmp_path):
    """MTL-infer-yaw-long's first chunk copies the seed's finished MTL-infer-yaw folder (its newest
    checkpoint, config with the target raised to 4600, logs); a half-trained base is refused with a
    one-line reason, and a folder already under way is left as it is."""
    import json

    import torch

    base, long = tmp_path / "logs/MTL-infer-yaw/MTL-infer-yaw_s1", tmp_path / "logs/MTL-infer-yaw/MTL-infer-yaw-long_s1"
    base.mkdir(parents=True)
    (base / "config.json").write_text(json.dumps({"max_iterations": 2300, "seed": 1}))
    (base / "chunks.jsonl").write_text('{"first_iteration": 0}\n')
    torch.save({"iter": 1335}, base / "model_1335.pt")

    def extend():
        return subprocess.run(["bash", "-c", f"source {ROOT}/scripts/rows.sh && row_extend MTL-infer-yaw-long 1"],
                              cwd=tmp_path, capture_output=True, text=True)  # fmt: skip

    half = extend()
    assert half.returncode == 2 and half.stderr.strip() == (
        "MTL-infer-yaw-long goes on from MTL-infer-yaw_s1, which has not finished "
        "(logs/MTL-infer-yaw/MTL-infer-yaw_s1): train MTL-infer-yaw 1 first") and not long.exists()
    torch.save({"iter": 2299}, base / "model_2299.pt")
    done = extend()
    assert done.returncode == 0, done.stderr
    assert sorted(p.name for p in long.iterdir()) == ["chunks.jsonl", "config.json", "model_2299.pt"]
    assert json.loads((long / "config.json").read_text()) == {"max_iterations": 4600, "seed": 1}
    assert json.loads((base / "config.json").read_text())["max_iterations"] == 2300  # the base run keeps its record
    (long / "model_2499.pt").write_bytes(b"")  # under way: a second call copies nothing over it
    assert extend().returncode == 0 and (long / "model_2499.pt").exists()
    (long / "config.json").write_text("{}")
    assert extend().returncode == 0 and (long / "config.json").read_text() == "{}"


@pytest.mark.parametrize("row, kept", [("C2", ["--max-iterations", "1500"]), ("A1", ["--max-iterations", "1500"]),
                                       ("MTL", ["--schedule", "seed_mtl"])])  # fmt: skip
def test_a_resume_leaves_the_run_folder_its_envs_and_start(tmp_path, row, kept):
    """On a resume the scripts drop --num-envs and --init-from (train keeps the run's own, and refuses
    another --init-from, which for C2 may since have moved from a run folder to a shipped policy)."""
    cmd = f'source {ROOT}/scripts/rows.sh && row_train_args {row} 0 && row_resume_args && printf "%s\\n" "${{args[@]}}"'
    res = subprocess.run(["bash", "-c", cmd], cwd=tmp_path, capture_output=True, text=True)
    assert res.returncode == 0 and res.stdout.split() == kept, res.stderr


def _git(repo: Path, *args: str) -> str:
    return subprocess.run(["git", *args], cwd=repo, capture_output=True, text=True, check=True).stdout


def _scratch_repo(repo: Path, scripts: tuple[str, ...]) -> Path:
    """A git repo holding copies of ``scripts`` and ignoring logs/, with one commit."""
    for rel in scripts:
        (repo / rel).parent.mkdir(parents=True, exist_ok=True)
        (repo / rel).write_text((ROOT / rel).read_text())
    (repo / ".gitignore").write_text("/logs/\n")
    for args in (["init", "-q"], ["config", "user.email", "ci@example.com"], ["config", "user.name", "ci"],
                 ["add", "."], ["commit", "-q", "-m", "init"]):  # fmt: skip
        _git(repo, *args)
    return repo


def test_history_parks_an_unfinished_run_and_a_new_checkout_restores_it(tmp_path):
    """scripts/gpu/history.sh: park commits a run's checkpoint with its record and drops the
    checkpoint from the tree in the next commit, leaving other staged work alone; in a fresh clone
    `restore` rebuilds the run folder under logs/ from history, and skips a run whose record has
    moved past the parked checkpoint."""
    import gzip
    import json

    repo = _scratch_repo(tmp_path / "repo", ("scripts/gpu/history.sh", "scripts/gpu/slim.sh"))

    def record(name: str, iterations: int):
        d = repo / "docs/training" / name
        d.mkdir(parents=True, exist_ok=True)
        (d / "config.json").write_text(json.dumps({"task": name[:2], "max_iterations": 1500}))
        (d / "chunks.jsonl").write_text('{"date": "2026-12-16"}\n')
        rows = "".join(json.dumps({"iteration": i}) + "\n" for i in range(iterations))
        (d / "progress.jsonl.gz").write_bytes(gzip.compress(rows.encode(), mtime=0))
        (d / "train.log.gz").write_bytes(gzip.compress(f"it {iterations - 1}\n".encode(), mtime=0))

    for name, its in (("A1_s1", 5), ("B2_s1", 3)):
        record(name, its)
        ckpt = repo / "logs" / name[:2] / name / f"model_{its - 1}.pt"
        ckpt.parent.mkdir(parents=True)
        ckpt.write_bytes(name.encode() * 100)
    (repo / "staged.txt").write_text("work in progress\n")
    _git(repo, "add", "staged.txt")
    for name, its in (("A1_s1", 5), ("B2_s1", 3)):
        subprocess.run(["bash", "scripts/gpu/history.sh", "park", f"logs/{name[:2]}/{name}/model_{its - 1}.pt",
                        "--keep", f"docs/training/{name}"], cwd=repo, check=True, capture_output=True)  # fmt: skip
    assert _git(repo, "ls-files", "logs") == ""  # not in the tree: it does not travel to device calls
    assert "docs/training/A1_s1/config.json" in _git(repo, "ls-files")
    assert _git(repo, "status", "--porcelain").splitlines() == ["A  staged.txt"]  # left staged, not committed
    assert "staged.txt" not in _git(repo, "log", "--name-only", "--format=")

    record("B2_s1", 10)  # B2_s1 trained on (and was not parked again): its old checkpoint is stale
    _git(repo, "add", "docs/training/B2_s1")
    _git(repo, "commit", "-q", "-m", "B2_s1 went on")
    clone = tmp_path / "clone"
    subprocess.run(["git", "clone", "-q", str(repo), str(clone)], check=True)
    out = subprocess.run(["bash", "scripts/gpu/history.sh", "restore"], cwd=clone, check=True,
                         capture_output=True, text=True).stdout  # fmt: skip
    run = clone / "logs/A1/A1_s1"
    assert (run / "model_4.pt").read_bytes() == b"A1_s1" * 100
    assert [json.loads(ln)["iteration"] for ln in (run / "progress.jsonl").read_text().splitlines()] == [0, 1, 2, 3, 4]
    assert {p.name for p in run.iterdir()} == {"model_4.pt", "config.json", "chunks.jsonl", "progress.jsonl", "train.log"}
    assert (run / "train.log").read_text() == "it 4\n"  # unpacked: the next chunk appends to it
    assert not (clone / "logs/B2/B2_s1").exists() and "B2_s1: parked checkpoint is iteration 2" in out


def test_fetch_files_a_fresh_run_leaves_parking_to_the_end_and_refuses_another_of_the_same_name(tmp_path):
    """scripts/gpu/fetch.sh on what a device call brings back: a run seen here for the first time
    (no folder under logs/) is filed, its log gzipped under docs/training, its checkpoint left under
    logs/ with a reminder to park it once after the last device call (no commit: each park counts
    twice toward the submission's size cap); a different run of the same name (another first chunk)
    is refused with exit 2 and the commands that move the kept one aside. The first call's tarball
    comes in parts (run.sh splits one over 15 MiB: $OUT returns no file over 16 MiB), joined here."""
    import gzip
    import io
    import json
    import tarfile

    import torch

    repo = _scratch_repo(tmp_path / "repo", ("scripts/gpu/fetch.sh", "scripts/gpu/history.sh", "scripts/gpu/slim.sh", "scripts/rows.sh"))

    def tarball(folder: Path, date: str, parts: bool = False) -> Path:
        run = "logs/B1/B1_s1"
        buf = io.BytesIO()
        torch.save({"iter": 1}, buf)
        files = {"config.json": json.dumps({"task": "B1", "max_iterations": 1500}).encode(),
                 "chunks.jsonl": (json.dumps({"date": date}) + "\n").encode(),
                 "progress.jsonl": b'{"iteration": 0}\n{"iteration": 1}\n', "train.log": b"it 1\n",
                 "model_1.pt": buf.getvalue()}  # fmt: skip
        folder.mkdir(parents=True)
        with tarfile.open(folder / "run_B1_s1.tgz", "w:gz") as tar:
            for name, data in files.items():
                info = tarfile.TarInfo(f"{run}/{name}")
                info.size = len(data)
                tar.addfile(info, io.BytesIO(data))
        if parts:  # as `split -b` cuts it: run_B1_s1.tgz.part-aa, -ab
            whole = (folder / "run_B1_s1.tgz").read_bytes()
            (folder / "run_B1_s1.tgz").unlink()
            (folder / "run_B1_s1.tgz.part-aa").write_bytes(whole[:100])
            (folder / "run_B1_s1.tgz.part-ab").write_bytes(whole[100:])
        return folder

    def fetch(folder: Path):
        return subprocess.run(["bash", "scripts/gpu/fetch.sh", str(folder)], cwd=repo, capture_output=True, text=True)

    done = fetch(tarball(tmp_path / "call1", "2026-12-16T10:00:00+00:00", parts=True))
    assert done.returncode == 0, done.stderr
    assert "iteration 2/1500" in done.stdout and "parked in" not in done.stdout
    assert "unfinished, under logs/ only: logs/B1/B1_s1" in done.stdout and "park-unfinished" in done.stdout
    record = repo / "docs/training/B1_s1"
    assert {p.name for p in record.iterdir()} == {"config.json", "chunks.jsonl", "progress.jsonl.gz", "train.log.gz"}
    assert gzip.decompress((record / "train.log.gz").read_bytes()) == b"it 1\n"
    assert _git(repo, "ls-files", "logs") == "" and (repo / "logs/B1/B1_s1/model_1.pt").is_file()
    assert _git(repo, "rev-list", "--count", "HEAD") == "1\n"  # nothing committed by the fetch

    other = fetch(tarball(tmp_path / "call2", "2026-12-17T10:00:00+00:00"))
    assert other.returncode == 2 and "is another run than logs/B1/B1_s1" in other.stderr
    assert "git mv docs/training/B1_s1" in other.stderr


def test_park_unfinished_parks_a_session_once_and_the_size_check_reads_it(tmp_path):
    """history.sh park-unfinished: every unfinished run's newest checkpoint (not a finished run's)
    and the kernel cache go into one commit pair; a second call finds nothing new; a newer checkpoint
    of one run parks that one alone. scripts/submission_size.sh counts each park twice (added, then
    removed) and exits 2 over a cap."""
    import torch

    scripts = ("scripts/gpu/history.sh", "scripts/gpu/slim.sh", "scripts/rows.sh", "scripts/submission_size.sh")
    repo = _scratch_repo(tmp_path / "repo", scripts)
    (repo / ".gitignore").write_text("/logs/\n/.gpu/\n")
    _git(repo, "commit", "-qam", "ignore .gpu")
    base = _git(repo, "rev-parse", "HEAD").strip()
    rng = torch.Generator().manual_seed(0)
    for name, it, last in (("A1_s1", 424, 1500), ("B2_s1", 371, 1500), ("B1_s0", 1499, 1500)):
        run = repo / "logs" / name[:2] / name
        run.mkdir(parents=True)
        (run / "config.json").write_text(f'{{"max_iterations": {last}}}')
        torch.save({"iter": it, "w": torch.rand(64 * 1024, generator=rng)}, run / f"model_{it}.pt")  # 256 KiB
        (repo / "docs/training" / name).mkdir(parents=True)
        (repo / "docs/training" / name / "chunks.jsonl").write_text('{"date": "2026-12-21"}\n')
    extended = repo / "logs/C2/C2_s1"  # a run folder made here (row_extend's copy): no record yet
    extended.mkdir(parents=True)
    (extended / "config.json").write_text('{"max_iterations": 3000}')
    (extended / "progress.jsonl").write_text('{"iteration": 0}\n')
    torch.save({"iter": 1499}, extended / "model_1499.pt")
    (repo / ".gpu/kcache").mkdir(parents=True)
    (repo / ".gpu/kcache/kcache.tar.xz.part-aa").write_bytes(b"cubins" * 1000)

    def history(*args: str) -> str:
        return subprocess.run(["bash", "scripts/gpu/history.sh", *args], cwd=repo, check=True,
                              capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)}).stdout  # fmt: skip

    dry = history("park-unfinished", "--dry-run")
    assert "would park logs/A1/A1_s1/model_424.pt" in dry and "B1_s0" not in dry
    assert _git(repo, "rev-parse", "HEAD").strip() == base
    history("park-unfinished")
    parked = _git(repo, "log", "--format=%s", f"{base}..HEAD").splitlines()
    assert len(parked) == 2 and parked[1].startswith(
        "park logs/A1/A1_s1/model_424.pt logs/B2/B2_s1/model_371.pt logs/C2/C2_s1/model_1499.pt .gpu/kcache/")
    tracked = _git(repo, "ls-files").splitlines()
    assert _git(repo, "ls-files", "logs", ".gpu") == "" and "docs/training/A1_s1/chunks.jsonl" in tracked
    assert {"docs/training/C2_s1/config.json", "docs/training/C2_s1/progress.jsonl.gz"} <= set(tracked)  # written, kept
    assert "nothing new to park" in history("park-unfinished")
    torch.save({"iter": 500}, repo / "logs/A1/A1_s1/model_500.pt")  # the next chunk of A1_s1 alone
    (repo / "logs/A1/A1_s1/model_424.pt").unlink()
    history("park-unfinished")
    assert _git(repo, "log", "-1", "--skip=1", "--format=%s").startswith("park logs/A1/A1_s1/model_500.pt:")

    def size(caps: dict) -> subprocess.CompletedProcess:
        return subprocess.run(["bash", "scripts/submission_size.sh", base], cwd=repo, capture_output=True, text=True,
                              env={**os.environ, **caps})  # fmt: skip

    ok = size({})
    diffs_mib = float(ok.stdout.split("diffs ")[1].split()[0])
    assert ok.returncode == 0 and "4 commits" in ok.stdout
    assert diffs_mib >= 2 * 2 * 0.25  # two 256 KiB checkpoints, each added and removed
    assert size({"NG2_CAP_DIFFS_MIB": "0"}).returncode == 2


def test_slim_leaves_the_records_behind_until_in_and_refuses_commits_meanwhile(tmp_path):
    """scripts/gpu/slim.sh: `out` takes the records (results/, docs/, RESULTS.md, the multi-task
    weights) out of what travels to a device call (neither tracked nor untracked-unignored) without
    touching them on disk, keeps the code and the specialists' weights, refuses while a record has
    uncommitted changes, and blocks commits until `in`, which puts the index back (and a record
    deleted meanwhile, from HEAD). A park (history.sh) runs `in` first."""
    scripts = ("scripts/gpu/slim.sh", "scripts/gpu/history.sh")
    repo = _scratch_repo(tmp_path / "repo", scripts)
    records = {"results/gpu/A1_s0/A1.json": "{}", "docs/training/A1_s0/config.json": "{}", "RESULTS.md": "r",
               "newton_go2/pretrained/MTL_s0.pt": "m"}
    kept = {"newton_go2/pretrained/A2_s0.pt": "a", "newton_go2/env.py": "code"}
    for rel, text in {**records, **kept}.items():
        (repo / rel).parent.mkdir(parents=True, exist_ok=True)
        (repo / rel).write_text(text)
    _git(repo, "add", ".")
    _git(repo, "commit", "-qm", "records")
    everything = set(_git(repo, "ls-files").split())

    def travels() -> set[str]:
        return set(_git(repo, "ls-files", "--cached", "--others", "--exclude-standard").split())

    def run(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(["bash", *args], cwd=repo, capture_output=True, text=True)

    (repo / "RESULTS.md").write_text("edited, not committed")
    refused = run("scripts/gpu/slim.sh", "out")
    assert refused.returncode == 2 and "RESULTS.md" in refused.stderr and travels() == everything
    _git(repo, "checkout", "--", "RESULTS.md")
    assert "held back" in run("scripts/gpu/slim.sh", "out").stdout
    assert travels() == everything - set(records) and set(kept) <= travels()
    assert all((repo / rel).read_text() == text for rel, text in records.items())
    assert subprocess.run(["git", "commit", "-qm", "x", "--allow-empty"], cwd=repo, capture_output=True).returncode == 1
    (repo / "docs/training/A1_s0/config.json").unlink()
    assert "tracked" in run("scripts/gpu/slim.sh", "in").stdout
    assert travels() == everything and _git(repo, "status", "--porcelain") == ""
    assert run("scripts/gpu/slim.sh", "in").stdout == ""  # nothing to do once in
    run("scripts/gpu/slim.sh", "out")
    # `carry`: a held-back record travels after all (eval-held-out reads the shipped MTL weights);
    # a path that is no committed file is refused by name
    assert "1 held-back files travel again" in run("scripts/gpu/slim.sh", "carry", "newton_go2/pretrained/MTL_s0.pt").stdout
    assert travels() == everything - set(records) | {"newton_go2/pretrained/MTL_s0.pt"}
    bad = run("scripts/gpu/slim.sh", "carry", "newton_go2/pretrained/MTL_s9.pt")
    assert bad.returncode == 2 and "MTL_s9.pt is not a committed file" in bad.stderr
    run("scripts/gpu/history.sh", "park-unfinished", "--dry-run")
    assert travels() == everything and "slim: in" in run("scripts/gpu/slim.sh", "status").stdout
    assert _git(repo, "status", "--porcelain") == ""


def test_kcache_aot_packs_only_the_cuda_half_as_restore_cache_unpacks_it(tmp_path):
    import importlib.util
    import tarfile

    import warp as wp

    spec = importlib.util.spec_from_file_location("kcache_aot", ROOT / "scripts/gpu/kcache_aot.py")
    kcache_aot = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(kcache_aot)
    cache = tmp_path / "cache"
    for name, files in {"wp_m_aaaaaaa": ["wp_m_aaaaaaa.o", "wp_m_aaaaaaa.meta", "wp_m_aaaaaaa.cpp"],
                        "wp_m_bbbbbbb": ["wp_m_bbbbbbb.sm90.cubin", "wp_m_bbbbbbb.meta", "wp_m_bbbbbbb.cu"]}.items():
        (cache / name).mkdir(parents=True)
        for f in files:
            (cache / name / f).write_text(f)
    out = tmp_path / "kcache"
    out.mkdir()
    (out / "kcache.tar.xz.part-ab").write_text("a stale part of an older packing")
    assert kcache_aot.pack(cache, out) > 0
    assert sorted(p.name for p in out.iterdir()) == ["kcache.tar.xz.part-aa"]
    with tarfile.open(out / "kcache.tar.xz.part-aa") as tar:
        files = sorted(m.name for m in tar.getmembers() if m.isfile())
    v = wp.__version__
    assert files == [f"{v}/wp_m_bbbbbbb/wp_m_bbbbbbb.meta", f"{v}/wp_m_bbbbbbb/wp_m_bbbbbbb.sm90.cubin"]


def test_rates_counts_a_copied_chunk_once_and_leaves_a_part_shared_one_out(tmp_path, capsys):
    import importlib.util
    import json
    import shutil

    spec = importlib.util.spec_from_file_location("rates", ROOT / "scripts/gpu/rates.py")
    rates = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(rates)

    def chunk(first, last, wall, date, note):
        return {"first_iteration": first, "last_iteration": last, "wall_s": wall, "gpu": "NVIDIA H200",
                "date": f"2026-12-24T{date}+00:00", "note": note}

    pair = "one of 2 runs sharing the GPU (train-many: MTL-auto:0 MTL-infer:0)"
    runs = {  # a pair that trained 400 s side by side, then MTL-infer alone; MTL-auto's co-runner ended early
        "MTL-auto_s0": ("mlp", [chunk(0, 599, 400.0, "10:00:00", pair), chunk(600, 899, 300.0, "10:10:00", pair)]),
        "MTL-infer_s0": ("terrain_inference", [chunk(0, 399, 400.0, "10:00:05", pair),
                                               chunk(400, 499, 100.0, "10:05:00", pair),
                                               chunk(500, 999, 250.0, "10:20:00", "one of 1 runs sharing the GPU "
                                                     "(train-many: MTL-infer:0)")]),
    }
    seq = "alone on the GPU{} (train-seq: MTL-auto:1 MTL-blind:0)"  # one after another: the second beside an evaluation
    runs["MTL-auto_s1"] = ("mlp", [chunk(0, 2299, 800.0, "12:00:00", seq.format(""))])
    runs["MTL-blind_s0"] = ("mlp", [chunk(0, 199, 100.0, "12:02:00", seq.format(" but for an evaluation beside it"))])
    alone = "one of 1 runs sharing the GPU (train-many: MTL-infer-long:0)"  # a derived run holds its base's chunks
    runs["MTL-infer-long_s0"] = ("terrain_inference", runs["MTL-infer_s0"][1] + [chunk(1000, 1999, 400.0, "11:00:00", alone)])
    for name, (actor, chunks) in runs.items():
        d = tmp_path / name
        d.mkdir()
        (d / "config.json").write_text(json.dumps({"num_envs": 4096, "task_cfg": {"actor": actor}}))
        (d / "chunks.jsonl").write_text("".join(json.dumps(c) + "\n" for c in chunks))
        rows = [{"iteration": i, "collect_s": 0.2, "learn_s": 0.1 if actor == "mlp" else 0.2} for i in range(2000)]
        (d / "progress.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    extra = {"MTL-distill_s0": ({"student": {}}, "13:00:00"), "MTL-auto-pcgrad_s0": ({"algorithm": {"surgery": "pcgrad"}}, "13:10:00")}
    for name, (ppo, date) in extra.items():
        d = tmp_path / name  # what the update costs: a student's, or PPO's with gradient surgery
        d.mkdir()
        (d / "config.json").write_text(json.dumps({"num_envs": 4096, "task_cfg": {"actor": "mlp"}, "ppo": ppo}))
        (d / "chunks.jsonl").write_text(json.dumps(chunk(0, 99, 50.0, date, "")) + "\n")
    kinds = {c["run"]: c["kind"] for c in rates.gpu_chunks(tmp_path)}
    assert kinds["MTL-distill_s0"] == "distill" and kinds["MTL-auto-pcgrad_s0"] == "mlp+pcgrad"
    assert kinds["MTL-infer_s0"] == "classifier" and kinds["MTL-auto_s0"] == "mlp"
    for name in ("MTL-distill_s0", "MTL-auto-pcgrad_s0"):
        shutil.rmtree(tmp_path / name)
    got = rates.gpu_chunks(tmp_path)
    assert len(got) == 8  # MTL-infer-long's copies counted once, for MTL-infer
    by = {(c["run"], c["iterations"]): c for c in got}
    assert [c["run"] for c in got].count("MTL-infer-long_s0") == 1
    assert by[("MTL-auto_s0", 600)]["clean"] and by[("MTL-infer_s0", 400)]["clean"]
    assert by[("MTL-auto_s0", 600)]["rate"] == 1.5 and by[("MTL-auto_s0", 600)]["learn_s"] == pytest.approx(0.1)
    assert not by[("MTL-auto_s0", 300)]["clean"] and not by[("MTL-infer_s0", 100)]["clean"]  # co-runner ended early
    assert by[("MTL-infer_s0", 500)]["clean"] and by[("MTL-infer_s0", 500)]["sharing"] == 1
    assert by[("MTL-auto_s1", 2300)]["clean"] and not by[("MTL-blind_s0", 200)]["clean"]
    assert rates.main(["--root", str(tmp_path)]) == 0
    table = capsys.readouterr().out.splitlines()
    assert [ln.split()[1:5] for ln in table[1:]] == [["classifier", "4096", "1", "2"], ["classifier", "4096", "2", "1"],
                                                      ["mlp", "4096", "1", "1"], ["mlp", "4096", "2", "1"]]  # kind, envs, runs, chunks
    assert table[-1].split()[-1] == "3.00"  # the pair's card total: 1.5 a run x 2
