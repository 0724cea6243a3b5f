"""Every command's --help shows an example; bad values give a one-line error and exit code 2."""

import click
import pytest
from click.testing import CliRunner

from newton_go2.cli import main


def _commands(group, prefix=()):
    yield prefix
    if isinstance(group, click.Group):
        for name, cmd in group.commands.items():
            yield from _commands(cmd, prefix + (name,))


@pytest.mark.parametrize("path", list(_commands(main)), ids=lambda p: " ".join(p) or "newton-go2")
def test_help_shows_an_example(path):
    result = CliRunner().invoke(main, [*path, "--help"])
    assert result.exit_code == 0, result.output
    assert "Example" in result.output and "newton-go2" in result.output


@pytest.mark.parametrize("args, needle", [
    (["bench", "env", "--num-envs", "0"], "every value must be an integer >= 1"),
    (["bench", "env", "--num-envs", "4,x"], "not a comma-separated list of integers"),
    (["bench", "env", "--device", "cuda:7"], "not available here"),
    (["bench", "env", "--device", "gpu"], "unknown device 'gpu'; allowed: cpu, cuda, cuda:N"),
    (["scene", "terrain", "--types", "flat,lava"], "lava"),
    (["scene", "robot", "--out", "go2.txt"], "go2.txt: the name must end in .usd or .usda or .usdc"),
    (["scene", "terrain", "--out", "terrain.obj"], "terrain.obj: the name must end in .usd or .usda or .usdc"),
    (["scene", "preview", "--out", "terrain.jpg"], "terrain.jpg: the name must end in .png"),
    (["scene", "terrain", "--proportions", "1,x"], "--proportions: '1,x' is not a comma-separated list of numbers"),
    (["bench", "train", "--surgery", "famo"], "'famo' is not one of 'none', 'pcgrad', 'cagrad'"),
    (["bench", "dist", "--task", "Z9", "--device", "cpu"], "unknown task 'Z9'"),
])  # fmt: skip
def test_bad_values_exit_2_with_one_line(args, needle):
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 2
    errors = [line for line in result.output.splitlines() if line.startswith("Error:")]
    assert len(errors) == 1 and needle in errors[0], result.output


@pytest.mark.parametrize("path", [("train",), ("eval",), ("play",), ("demo",), ("report",), ("bench", "env"),
                                  ("bench", "train"), ("bench", "dist")])  # fmt: skip
def test_scripting_options(path):
    out = CliRunner().invoke(main, [*path, "--help"]).output
    assert "--json" in out


@pytest.mark.parametrize("args", [
    ["scene", "robot", "--out", "{f}/go2.usda"],
    ["scene", "terrain", "--out", "{f}/sub/terrain.usda"],
    ["bench", "env", "--json", "{f}/bench.json"],
    ["train", "--task", "A1", "--log-root", "{f}/logs"],
    ["report", "{f}", "--out", "{f}/report"],
])  # fmt: skip
def test_an_output_place_that_cannot_be_written_is_refused_before_any_work(tmp_path, args):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder\n")
    result = CliRunner().invoke(main, [a.replace("{f}", str(blocker)) for a in args])
    assert result.exit_code == 2, result.output
    errors = [line for line in result.output.splitlines() if line.startswith("Error:")]
    assert len(errors) == 1 and f"{blocker} is a file, not a folder" in errors[0], result.output


def test_trying_an_output_place_makes_nothing(tmp_path):
    out = tmp_path / "new" / "deeper" / "terrain.usda"  # tried while parsing; the bad type is found after
    result = CliRunner().invoke(main, ["scene", "terrain", "--out", str(out), "--types", "flat,lava"])
    assert result.exit_code == 2 and "lava" in result.output
    assert list(tmp_path.iterdir()) == []  # no folder, no scratch file left behind


def test_an_os_error_mid_command_is_one_line(tmp_path, monkeypatch):
    import newton_go2.scenes.go2 as go2

    def full_disk(path, *args, **kwargs):
        raise OSError(28, "No space left on device", str(path))

    monkeypatch.setattr(go2, "write_go2_usd", full_disk)
    result = CliRunner().invoke(main, ["scene", "robot", "--out", str(tmp_path / "go2.usda")])
    assert result.exit_code == 1 and result.exception is not None and not isinstance(result.exception, OSError)
    assert result.output.strip() == f"Error: No space left on device: {tmp_path / 'go2.usda'}"
    assert list(tmp_path.iterdir()) == []  # the probe's scratch file is gone
