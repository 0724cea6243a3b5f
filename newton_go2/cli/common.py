"""Shared click parameter types: devices, integer lists and output paths, each refusing bad input in one line."""

from __future__ import annotations

import re
import tempfile
from pathlib import Path

import click

EPILOG = "Docs: README.md. Every command writes files atomically; long runs can be resumed."


class DeviceType(click.ParamType):
    """``cpu``, ``cuda`` or ``cuda:N`` (checked against the devices Warp sees)."""

    name = "device"

    def convert(self, value, param, ctx):
        value = str(value).strip()
        if not re.fullmatch(r"cpu|cuda(:\d+)?", value):
            self.fail(f"unknown device {value!r}; allowed: cpu, cuda, cuda:N", param, ctx)
        if value != "cpu":
            import warp as wp

            wp.config.quiet = True
            cuda = [d.alias for d in wp.get_cuda_devices()]
            want = "cuda:0" if value == "cuda" else value
            if want not in cuda:
                have = ", ".join(["cpu", *cuda])
                self.fail(f"device {value!r} is not available here; available: {have}", param, ctx)
            value = want
        return value


class IntListType(click.ParamType):
    """A comma-separated list of integers, each >= ``minimum``."""

    name = "ints"

    def __init__(self, minimum: int = 1):
        self.minimum = minimum

    def convert(self, value, param, ctx):
        if isinstance(value, (list, tuple)):
            return value
        try:
            out = [int(v) for v in str(value).split(",") if v.strip()]
        except ValueError:
            self.fail(f"{value!r} is not a comma-separated list of integers (e.g. 1024,4096)", param, ctx)
        bad = [v for v in out if v < self.minimum]
        if not out or bad:
            self.fail(f"{value!r}: every value must be an integer >= {self.minimum}", param, ctx)
        return out


class OutputPath(click.Path):
    """A file or folder to write. While the arguments are parsed, the nearest folder of it that
    exists is tried with a scratch file (nothing else is made), so a place that cannot be written
    fails in one line before an evaluation or a rollout, not after it; the writers make the rest.
    ``suffixes``: the file endings allowed (any when None)."""

    def __init__(self, *args, suffixes: tuple[str, ...] | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self.suffixes = suffixes

    def convert(self, value, param, ctx):
        path = super().convert(value, param, ctx)
        target = Path(path)
        if self.suffixes and target.suffix not in self.suffixes:
            self.fail(f"{path}: the name must end in {' or '.join(self.suffixes)}", param, ctx)
        place = target if target.is_dir() else target.parent
        existing = next(q for q in (place, *place.parents) if q.exists())  # "." or "/" at the latest
        if not existing.is_dir():
            self.fail(f"{existing} is a file, not a folder", param, ctx)
        try:
            with tempfile.TemporaryFile(dir=existing):
                pass
        except OSError as e:
            self.fail(f"cannot write in {existing}: {e.strerror or e}", param, ctx)
        return path


DEVICE = DeviceType()


def output_options(fn):
    """``--quiet`` (no progress bars or per-item lines) and ``--json`` (one JSON document on stdout
    at the end, for scripts); the command gets ``quiet`` and ``as_json`` arguments."""
    fn = click.option("--json", "as_json", is_flag=True, help="Print the result as JSON on stdout (for scripts).")(fn)
    return click.option("--quiet", "-q", is_flag=True, help="No progress bars or per-item lines.")(fn)
