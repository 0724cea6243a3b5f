"""USD authoring: the Go2 robot, the terrain grid and rollouts, each written by ``write_stage``."""

from __future__ import annotations

from pathlib import Path

USD_SUFFIXES = (".usd", ".usda", ".usdc")


def write_stage(stage, path: str | Path) -> Path:
    """Write ``stage``'s root layer to ``path``, the format from the suffix (.usda text, .usdc and
    .usd crate); to a temp file beside it, then renamed, so readers never see half a file."""
    from newton_go2.util import atomic_path

    path = Path(path)
    if path.suffix not in USD_SUFFIXES:
        raise ValueError(f"path={str(path)!r}: suffix must be one of {', '.join(USD_SUFFIXES)}")
    with atomic_path(path) as tmp:
        if not stage.GetRootLayer().Export(tmp):
            raise OSError(f"USD export to {tmp} failed")
    return path
