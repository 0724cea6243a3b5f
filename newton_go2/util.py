"""Small shared helpers: atomic file writes, JSON-lines logs (a run folder's chunks.jsonl, an
evaluation folder's timings.jsonl)."""

from __future__ import annotations

import contextlib
import gzip
import json
import os
import tempfile
from pathlib import Path


@contextlib.contextmanager
def atomic_path(path: str | Path):
    """Yield a temp file path beside ``path`` for a writer that takes a file name (USD, GIF, ONNX,
    torch); on success the temp file replaces ``path``, on failure it is removed. Readers never see
    a half-written file, and what was there before survives a failed write."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=path.suffix or ".tmp")
    os.close(fd)
    umask = os.umask(0)  # mkstemp makes the file owner-only; give it what a plain open() would
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` via a temp file + rename, so readers never see a half file."""
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(data)
    return Path(path)


def atomic_write_text(path: str | Path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode())


def atomic_write_json(path: str | Path, obj) -> Path:
    return atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True) + "\n")


def json_one_key_per_line(obj: dict) -> str:
    """A dict as JSON with one top-level key per line and each value on that line (keys sorted):
    still readable, and about half the size of ``indent=2`` for the long number lists of an
    evaluation's episode table (every file in the tree travels to each GPU call)."""
    lines = [f"  {json.dumps(k)}: {json.dumps(obj[k], sort_keys=True)}" for k in sorted(obj)]
    return "{\n" + ",\n".join(lines) + "\n}\n"


def append_jsonl(path: str | Path, row: dict) -> None:
    """Append one JSON line, written whole (one small write), so a stop between calls never leaves
    a torn record."""
    with open(path, "a") as f:
        f.write(json.dumps(row) + "\n")


def append_chunk(run_dir: Path, row: dict) -> None:
    """One line per training call in the run folder's chunks.jsonl."""
    append_jsonl(Path(run_dir) / "chunks.jsonl", row)


def jsonl_file(path: str | Path) -> Path:
    """``path``, or its gzipped copy ``<path>.gz`` where only that exists (the training logs kept
    under docs/training are gzipped)."""
    path = Path(path)
    gz = path.with_name(path.name + ".gz")
    return gz if not path.is_file() and gz.is_file() else path


def read_jsonl(path: str | Path) -> list[dict]:
    """The JSON objects of a one-object-per-line file, plain or gzipped ([] when neither exists)."""
    path = jsonl_file(path)
    if not path.is_file():
        return []
    data = path.read_bytes()
    text = gzip.decompress(data).decode() if path.suffix == ".gz" else data.decode()
    return [json.loads(ln) for ln in text.splitlines() if ln.strip()]


def read_chunks(run_dir: str | Path) -> list[dict]:
    """The chunks.jsonl rows of a run folder ([] for runs from before it existed)."""
    return read_jsonl(Path(run_dir) / "chunks.jsonl")


def iterations_done(run_dir: str | Path) -> int:
    """Iterations a run folder has logged (its progress.jsonl; 0 when it has none)."""
    return max((int(r["iteration"]) + 1 for r in read_jsonl(Path(run_dir) / "progress.jsonl")), default=0)


def run_cards(run_dir: str | Path) -> list[str]:
    """Every device a run trained on, in order: its config.json's (the first chunk's) and then each
    chunk's in chunks.jsonl, "CPU" for CPU ones; a run from before chunks.jsonl names its first only."""
    run_dir = Path(run_dir)
    try:
        cfg = json.loads((run_dir / "config.json").read_text())
    except (OSError, json.JSONDecodeError):
        cfg = {}
    rows = [cfg] + read_chunks(run_dir)
    names = [r.get("gpu") or ("CPU" if str(r.get("device", "")).startswith("cpu") else None) for r in rows]
    return list(dict.fromkeys(n for n in names if n))


def run_gpus(run_dir: str | Path) -> list[str]:
    """The GPUs among ``run_cards`` (empty for a run trained on the CPU only)."""
    return [c for c in run_cards(run_dir) if c != "CPU"]


def gpu_name(device: str) -> str | None:
    """The card's name for a ``cuda`` device (``torch.cuda.get_device_name``), None on the CPU."""
    if not str(device).startswith("cuda"):
        return None
    import torch

    return torch.cuda.get_device_name(torch.device(device))
