"""The ``newton-go2`` command line: thin wiring of the package's parts (parse, call, print)."""

from __future__ import annotations

import click

from newton_go2.cli.common import EPILOG


class _Main(click.Group):
    """The command group; an OSError that reaches it (a disk that fills, a folder removed mid-run)
    ends in one line naming the file, as click's own errors do, not in a traceback."""

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except OSError as e:
            where = f": {e.filename}" if e.filename else ""
            raise click.ClickException(f"{e.strerror or e}{where}") from None


@click.group(cls=_Main, context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100},
             epilog=EPILOG)  # fmt: skip
@click.version_option(package_name="newton-go2")
def main():
    """Multi-task Go2 locomotion benchmark on NVIDIA Newton + Warp.

    \b
    Examples:
      newton-go2 bench env --num-envs 4 --device cpu
      newton-go2 tasks
      newton-go2 train --task B1 --num-envs 1024 --max-iterations 1500 --device cuda:0
      newton-go2 eval --checkpoint logs/B1/<run> --task A1,A2,B1,B2,C2 --episodes 1024 --device cuda:0 --out results/
      newton-go2 play --checkpoint logs/B1/<run> --task B1 --out rollouts/b1
      newton-go2 demo                         (the shipped pretrained policies on every task)
      newton-go2 scene robot --out go2.usda
      newton-go2 report results/ --out results/report
    """


def _register():
    from newton_go2.cli.bench import bench
    from newton_go2.cli.demo import demo
    from newton_go2.cli.eval import eval_cmd
    from newton_go2.cli.play import play
    from newton_go2.cli.report import report
    from newton_go2.cli.scene import scene
    from newton_go2.cli.train import tasks_cmd, train_cmd

    for command in (demo, tasks_cmd, train_cmd, eval_cmd, play, bench, scene, report):
        main.add_command(command)


_register()
