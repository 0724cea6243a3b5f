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
])  # fmt: skip
def test_bad_values_exit_2_with_one_line(args, needle):
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 2
    errors = [line for line in result.output.splitlines() if line.startswith("Error:")]
    assert len(errors) == 1 and needle in errors[0], result.output


@pytest.mark.parametrize("path", [("train",), ("eval",), ("play",), ("demo",), ("report",), ("bench", "env"),
                                  ("bench", "train")])  # fmt: skip
def test_scripting_options(path):
    out = CliRunner().invoke(main, [*path, "--help"]).output
    assert "--json" in out
