"""``newton-go2 demo``: shipped-policy manifest, weights-only export, the small report end to end (CPU).

A real 1-iteration A1 checkpoint from ``train()`` is exported twice (two policy names) into a
policies folder in tmp_path; the demo runs on the plane tasks only (A1, A2), 2 envs x 1 episode
of 0.4 s per pair, so the whole module takes seconds with a warm Warp kernel cache.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner
from PIL import Image

from newton_go2.cli.demo import demo
from newton_go2.evaluate import demo as D

FAST = ["--tasks", "A1,A2", "--episodes", "2", "--num-envs", "2", "--episode-length-s", "0.4"]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    from newton_go2.train.run import train

    root = tmp_path_factory.mktemp("demo_train")
    return train("A1", 4, 1, device="cpu", log_root=root / "logs", run_name="r_s0", echo=lambda *a: None)


@pytest.fixture(scope="module")
def policies(run, tmp_path_factory):
    folder = tmp_path_factory.mktemp("policies")
    D.export_pretrained(run.run_dir, "A1", folder, command="newton-go2 train --task A1 --num-envs 4 --max-iterations 1")
    D.export_pretrained(run.checkpoint, "A1-copy", folder)
    return folder


@pytest.fixture(scope="module")
def demo_out(policies, tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "rep"
    result = CliRunner().invoke(demo, ["--policies", str(policies), "--out", str(out), *FAST])
    assert result.exit_code == 0, result.output
    return out, result.output


def _manifest(folder: Path) -> dict:
    return json.loads((folder / "manifest.json").read_text())


def _write_manifest(folder: Path, obj) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "manifest.json").write_text(json.dumps(obj))
    return folder


# --- export: weights only, manifest entry ---------------------------------------------------
def test_export_is_weights_only(run, policies):
    from newton_go2.train.policy import load_policy

    path = policies / "A1_s0.pt"
    shipped = torch.load(path, weights_only=True)
    assert set(shipped) == {"actor_state_dict", "iter", "infos"}  # no critic, no optimiser
    assert shipped["iter"] == 0 and shipped["infos"]["task"] == "A1"
    assert path.stat().st_size < Path(run.checkpoint).stat().st_size / 2
    obs = torch.randn(3, 235)
    from tensordict import TensorDict

    td = TensorDict({"policy": obs}, batch_size=[3])
    mine, theirs = load_policy(path), load_policy(run.checkpoint)
    assert (mine.task, mine.seed, mine.iteration, mine.obs_dim) == ("A1", 0, 0, 235)
    torch.testing.assert_close(mine(td), theirs(td))


def test_export_manifest_entries(run, policies, tmp_path):
    entries = _manifest(policies)["policies"]
    assert [e["name"] for e in entries] == ["A1", "A1-copy"]
    a1 = entries[0]
    assert set(a1) == set(D.ENTRY_KEYS)
    assert (a1["task"], a1["seed"], a1["file"], a1["iterations"]) == ("A1", 0, "A1_s0.pt", 1)
    assert a1["env_steps"] == 1 * 24 * 4  # iterations x steps per env x envs
    assert a1["train_wall_s"] > 0 and a1["gpu"] is None  # trained on the CPU
    assert a1["command"].startswith("newton-go2 train") and entries[1]["command"] is None
    config = json.loads((run.run_dir / "config.json").read_text())
    assert a1["git_sha"] == config["git_sha"]
    # the same name and seed again replaces the entry in place; a new name is appended
    folder = tmp_path / "p"
    for name in ("X", "Y", "X"):
        D.export_pretrained(run.checkpoint, name, folder, gpu="NVIDIA H100 80GB HBM3")
    entries = _manifest(folder)["policies"]
    assert [e["name"] for e in entries] == ["X", "Y"] and entries[0]["gpu"] == "NVIDIA H100 80GB HBM3"
    assert sorted(p.name for p in folder.iterdir()) == ["X_s0.pt", "Y_s0.pt", "manifest.json"]
    assert D.read_manifest(folder) == entries
    with pytest.raises(ValueError, match="folder name"):
        D.export_pretrained(run.checkpoint, "bad name", folder)


def test_export_names_every_card_of_a_chunked_run(run, tmp_path):
    # a run resumed on another card: config.json names the first, chunks.jsonl every chunk's
    import shutil

    src = tmp_path / "run"
    shutil.copytree(run.run_dir, src)
    config = json.loads((src / "config.json").read_text())
    (src / "config.json").write_text(json.dumps({**config, "gpu": "H100"}))
    (src / "chunks.jsonl").write_text("".join(json.dumps({"gpu": g}) + "\n" for g in ("H100", "H200", "H200")))
    D.export_pretrained(src, "A1", tmp_path / "p")
    assert _manifest(tmp_path / "p")["policies"][0]["gpu"] == "H100 + H200"


# --- the demo end to end ------------------------------------------------------------------------
def test_demo_writes_the_report(demo_out):
    out, output = demo_out
    report = out / "report" / "report.md"
    assert output.strip().splitlines()[-1] == f"report: {report}"
    text = report.read_text()
    for fig in ("sr_heatmap.png", "outcomes.png", "rollout.png", "rollout.gif"):
        assert f"](figures/{fig})" in text, fig
        assert (out / "report" / "figures" / fig).is_file(), fig
    assert "## Rollout" in text and "## Demo evaluation" in text
    assert "**This is a small demo evaluation, not the benchmark's protocol numbers.**" in text
    assert "2 policies x 2 tasks = 4 pairs; per pair 2 envs x 1 episode(s) = 2 episodes" in text
    assert "**Episodes shortened to 0.4 s (protocol: 20 s)" in text
    assert "small demo evaluation: 2 episodes of 0.4 s per pair" in output


def test_demo_images_are_valid(demo_out):
    out, _ = demo_out
    fig_dir = out / "report" / "figures"
    for name in ("sr_heatmap.png", "outcomes.png", "rollout.png"):
        with Image.open(fig_dir / name) as img:
            img.verify()
            assert img.format == "PNG"
    with Image.open(fig_dir / "rollout.gif") as gif:
        assert gif.format == "GIF" and gif.n_frames == D.ROLLOUT_STEPS // 2 + 1
    with Image.open(fig_dir / "rollout.png") as still:
        assert still.size == gif.size


def test_demo_results_and_settings(demo_out, policies):
    out, _ = demo_out
    for name in ("A1", "A1-copy"):
        for task in ("A1", "A2"):
            r = json.loads((out / "results" / f"{name}_s0" / f"{task}.json").read_text())
            assert (r["policy"], r["task"], r["num_envs"], r["episodes_per_env"]) == (name, task, 2, 1)
            assert r["summary"]["n_episodes"] == 2 and r["task_cfg_overrides"] == {"episode_length_s": 0.4}
            assert r["demo"] == {"small": True, "manifest_entry": next(
                e for e in _manifest(policies)["policies"] if e["name"] == name)}
    assert len(json.loads((out / "results" / "summary.json").read_text())) == 4
    info = json.loads((out / "demo.json").read_text())
    s = info["settings"]
    assert (s["tasks"], s["episodes"], s["num_envs"], s["episodes_per_env"]) == (["A1", "A2"], 2, 2, 1)
    assert (s["episode_length_s"], s["device"], s["seed"], s["small"]) == (0.4, "cpu", 0, True)
    assert s["terrain"] == D.CPU_TERRAIN and s["levels"] == [0, 9]
    assert info["manifest"] == _manifest(policies)
    assert set(info["timings"]) >= {"evaluate_s", "rollout_s", "gif_s", "report_s", "total_s"}
    assert info["rollout"]["policy"] == "A1" and info["rollout"]["task"] == "A1"
    assert not list(out.parent.glob(".rep.*"))  # no staging folder left behind


def test_out_folder_is_checked(policies, tmp_path):
    other = tmp_path / "mine"
    other.mkdir()
    (other / "notes.txt").write_text("keep me")
    result = CliRunner().invoke(demo, ["--policies", str(policies), "--out", str(other), *FAST])
    assert result.exit_code == 2 and "holds no demo.json" in result.output
    assert (other / "notes.txt").read_text() == "keep me"


# --- no shipped policies, bad manifests -------------------------------------------------------
def _one_line_error(result, exit_code: int = 2) -> str:
    assert result.exit_code == exit_code, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: "), result.output
    return lines[0]


def test_no_manifest_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setattr(D, "PRETRAINED_DIR", tmp_path / "pretrained")
    line = _one_line_error(CliRunner().invoke(demo, ["--out", str(tmp_path / "o")]))
    assert "no pretrained policies are shipped yet" in line
    assert "newton-go2 train" in line and "export_pretrained" in line and "--policies DIR" in line
    assert not (tmp_path / "o").exists()


def test_shipped_policies_are_what_their_manifest_says():
    """The package's own pretrained/ (the demo's default): a valid manifest, at least the five
    specialists, and every file a weights-only checkpoint that loads as the task, seed and iteration
    count its entry names (no optimiser state or critic travels with the package)."""
    assert (D.PRETRAINED_DIR / "README.md").is_file()
    entries = D.read_manifest()
    assert {e["name"] for e in entries} >= {"A1", "A2", "B1", "B2", "C2"}
    for entry in entries:
        path = D.PRETRAINED_DIR / entry["file"]
        stored = torch.load(path, weights_only=True)
        assert set(stored) == {"actor_state_dict", "iter", "infos"}, path
        assert stored["iter"] + 1 == entry["iterations"], path  # iter counts from 0
        policy = D.load_shipped_policy(entry, D.PRETRAINED_DIR)
        assert (policy.task, policy.seed) == (entry["task"], entry["seed"])


def test_bad_manifests_are_refused(policies, tmp_path):
    good = _manifest(policies)["policies"][0]
    ckpt = (policies / good["file"]).read_bytes()

    def folder(name, manifest, with_file=True):
        f = _write_manifest(tmp_path / name, manifest)
        if with_file:
            (f / good["file"]).write_bytes(ckpt)
        return f

    cases = {
        "unknown_key": ({"policies": [{**good, "gpus": "x"}]}, "unknown key 'gpus'"),
        "unknown_top": ({"policies": [good], "extra": 1}, "unknown key 'extra'"),
        "missing_key": ({"policies": [{k: v for k, v in good.items() if k != "seed"}]}, "missing key 'seed'"),
        "bad_task": ({"policies": [{**good, "task": "Z9"}]}, "key 'task' = 'Z9'"),
        "bad_type": ({"policies": [{**good, "iterations": "many"}]}, "key 'iterations'"),
        "empty": ({"policies": []}, "non-empty list"),
        "duplicate": ({"policies": [good, good]}, "both A1 seed 0"),
        "missing_file": ({"policies": [{**good, "file": "nope.pt"}]}, "file 'nope.pt' not found"),
        "wrong_task": ({"policies": [{**good, "task": "A2"}]}, "the checkpoint is task A1 seed 0"),
    }
    for name, (manifest, message) in cases.items():
        f = folder(name, manifest)
        with pytest.raises(ValueError, match=message.replace("(", r"\(")):
            D.run_demo(f, tmp_path / f"out_{name}", tasks=["A1"], episodes=1, num_envs=1)
        assert not (tmp_path / f"out_{name}").exists(), name
    # the CLI: one line, exit code 2, the bad key / the missing file named
    line = _one_line_error(CliRunner().invoke(demo, ["--policies", str(tmp_path / "unknown_key"), *FAST]))
    assert "unknown key 'gpus'" in line and "manifest.json" in line
    line = _one_line_error(CliRunner().invoke(demo, ["--policies", str(tmp_path / "missing_file"), *FAST]))
    assert "nope.pt" in line
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "manifest.json").write_text("{not json")
    line = _one_line_error(CliRunner().invoke(demo, ["--policies", str(tmp_path / "broken"), *FAST]))
    assert "not readable JSON" in line


def test_full_conflicts_and_help():
    runner = CliRunner()
    line = _one_line_error(runner.invoke(demo, ["--full", "--episode-length-s", "2"]))
    assert "20 s" in line
    line = _one_line_error(runner.invoke(demo, ["--full", "--episodes", "8"]))
    assert "1024" in line
    result = runner.invoke(demo, ["--help"])
    assert result.exit_code == 0 and "newton-go2 demo --device cuda:0 --full" in result.output
    assert "minutes on a laptop CPU" in " ".join(result.output.split())  # help text is re-wrapped


def test_spread_levels():
    assert D.spread_levels(2) == [0, 9] and D.spread_levels(4) == [0, 3, 6, 9]
    assert D.spread_levels(1) == [0] and D.spread_levels(10) is None and D.spread_levels(1024) is None
    assert D.spread_levels(8) == [0, 1, 3, 4, 5, 6, 8, 9]


def test_demo_plays_one_seed_per_policy_unless_all_seeds(policies, tmp_path):
    """As seeds get shipped the default demo stays one policy per name (its lowest seed)."""
    folder = tmp_path / "two_seeds"
    folder.mkdir()
    shipped = torch.load(policies / "A1_s0.pt", weights_only=True)
    entry = next(e for e in _manifest(policies)["policies"] if e["name"] == "A1")
    for seed in (1, 0):  # listed seed 1 first: the lowest seed wins, not the first entry
        data = {**shipped, "infos": {**shipped["infos"], "seed": seed}}
        torch.save(data, folder / f"A1_s{seed}.pt")
    _write_manifest(folder, {"policies": [{**entry, "seed": s, "file": f"A1_s{s}.pt"} for s in (1, 0)]})
    fast = {"tasks": ["A1"], "episodes": 1, "num_envs": 1, "episode_length_s": 0.4, "rollout_steps": 2}
    D.run_demo(folder, tmp_path / "one", **fast)
    played = json.loads((tmp_path / "one" / "demo.json").read_text())["settings"]["policies"]
    assert [(e["name"], e["seed"]) for e in played] == [("A1", 0)]
    D.run_demo(folder, tmp_path / "all", all_seeds=True, **fast)
    info = json.loads((tmp_path / "all" / "demo.json").read_text())
    assert sorted(e["seed"] for e in info["settings"]["policies"]) == [0, 1] and info["settings"]["all_seeds"]
