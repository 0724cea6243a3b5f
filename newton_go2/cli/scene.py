"""``newton-go2 scene ...``: USD authoring (robot, terrain) and terrain previews."""

from __future__ import annotations

import click

from newton_go2.cli.common import OutputPath
from newton_go2.scenes import USD_SUFFIXES

TRAINED_TYPES = "flat,rough,stairs,gap"


@click.group()
def scene():
    """Author USD scenes: the Go2 robot and the terrain grid.

    \b
    Examples:
      newton-go2 scene robot --out go2.usda
      newton-go2 scene terrain --types flat,rough,stairs,gap --out terrain.usda
      newton-go2 scene preview --out terrain.png
    """


@scene.command("robot")
@click.option("--out", type=OutputPath(dir_okay=False, suffixes=USD_SUFFIXES), default="go2.usda", show_default=True)
def robot_cmd(out):
    """Write the Go2 as a UsdPhysics stage (articulation, masses, revolute joints with drives, colliders).

    \b
    Example:
      newton-go2 scene robot --out go2.usda
    """
    from newton_go2.scenes.go2 import write_go2_usd

    click.echo(f"wrote {write_go2_usd(out)}")


def _terrain_options(fn):
    fn = click.option("--types", default=TRAINED_TYPES, show_default=True,
                      help="Comma-separated sub-terrain types, one column group each.")(fn)  # fmt: skip
    fn = click.option("--proportions", default=None, help="Comma-separated shares (default: equal).")(fn)
    fn = click.option("--rows", type=click.IntRange(min=1), default=10, show_default=True, help="Difficulty levels.")(fn)
    fn = click.option("--cols", type=click.IntRange(min=1), default=20, show_default=True, help="Tile columns.")(fn)
    fn = click.option("--border", type=click.FloatRange(min=0), default=20.0, show_default=True, help="[m]")(fn)
    fn = click.option("--seed", type=int, default=0, show_default=True)(fn)
    return fn


def _make_terrain(types, proportions, rows, cols, border, seed):
    from newton_go2.scenes.terrain import TerrainCfg, generate_terrain

    names = tuple(t.strip() for t in types.split(",") if t.strip())
    try:
        shares = tuple(float(p) for p in proportions.split(",")) if proportions else (1.0 / len(names),) * len(names)
    except ValueError:
        raise click.BadParameter(f"{proportions!r} is not a comma-separated list of numbers (e.g. 0.5,0.5)",
                                 param_hint="--proportions") from None  # fmt: skip
    try:
        cfg = TerrainCfg(types=names, proportions=shares, num_rows=rows, num_cols=cols, border=border, seed=seed)
    except ValueError as e:
        raise click.BadParameter(str(e)) from None
    return generate_terrain(cfg)


@scene.command("terrain")
@_terrain_options
@click.option("--out", type=OutputPath(dir_okay=False, suffixes=USD_SUFFIXES), default="terrain.usda",
              show_default=True)  # fmt: skip
def terrain_cmd(types, proportions, rows, cols, border, seed, out):
    """Write the terrain grid (rows = difficulty, columns = types) as a USD mesh.

    \b
    Example:
      newton-go2 scene terrain --types flat,rough,stairs,gap --out terrain.usda
    """
    from newton_go2.scenes.terrain_export import write_terrain_usd

    terrain = _make_terrain(types, proportions, rows, cols, border, seed)
    click.echo(f"wrote {write_terrain_usd(terrain, out)}")


@scene.command("preview")
@_terrain_options
@click.option("--out", type=OutputPath(dir_okay=False, suffixes=(".png",)), default="terrain.png", show_default=True)
def preview_cmd(types, proportions, rows, cols, border, seed, out):
    """Write a PNG picture of the terrain grid with its levels and types.

    \b
    Example:
      newton-go2 scene preview --types flat,rough,stairs,gap --out terrain.png
    """
    from newton_go2.scenes.terrain_export import write_terrain_preview

    terrain = _make_terrain(types, proportions, rows, cols, border, seed)
    click.echo(f"wrote {write_terrain_preview(terrain, out)}")
