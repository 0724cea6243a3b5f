"""Build the GPU machine's Warp kernel cache HERE, on the CPU machine, ahead of time.

A fresh GPU machine compiles every kernel on first use (150-230 s of device time seen). Warp's
NVRTC runs without a GPU, so this script runs the training and evaluation code paths on the CPU
with the GPU stack's own Warp (the machine's cache is keyed by Warp's version and each module's
hash), then compiles every module they loaded for sm_90 (H100 and H200) and packs the cubins (with
their .meta) as .gpu/kcache/kcache.tar.xz.part-aa, where scripts/gpu/prepare.sh packs a kernel cache
with the stack (the GPU's driver is older than Warp's toolkit, so Warp loads cubins there, not PTX).
A module's hash depends on the block size it is launched with; on the CPU every launch runs with 1,
so the launches are watched for the block size they ask for, which is what CUDA would use. Modules
the CPU path builds differently (a few mujoco_warp factories pick other kernels on CUDA) still
compile there. (Two runs of each code path in fresh processes hashed every module alike.)

  pip download warp-lang==1.19.0 --no-deps -d /tmp/wl && rm -rf /tmp/w119 && python3 -m zipfile -e /tmp/wl/*.whl /tmp/w119
  PYTHONPATH=/tmp/w119 python3 scripts/gpu/kcache_aot.py        (then: bash scripts/gpu/prepare.sh)
(the GPU stack's Warp version, as the whole wheel: the stack's copy leaves out the CPU compiler).
"""

import re
import shutil
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import warp as wp

ARCH = 90  # H100 and H200
CUDA_DEFAULT_BLOCK_DIM = 256  # what wp.launch uses on CUDA when no block_dim is given


def watch_launches() -> dict:
    """Wrap wp.launch and wp.launch_tiled: {module: block sizes CUDA would load it with}."""
    asked: dict = {}

    def wrap(launch):
        def watched(kernel, *args, **kwargs):
            result = launch(kernel, *args, **kwargs)
            if kernel.module.execs:  # a launch of no threads loads nothing, here or there
                block_dim = kwargs.get("block_dim")
                asked.setdefault(kernel.module, set()).add(int(block_dim) if block_dim and block_dim > 0
                                                           else CUDA_DEFAULT_BLOCK_DIM)  # fmt: skip
            return result
        return watched

    wp.launch, wp.launch_tiled = wrap(wp.launch), wrap(wp.launch_tiled)
    return asked


def run_code_paths(work: Path) -> None:
    from newton_go2.cli import main

    def cli(*args: str) -> None:
        try:
            main(list(args), standalone_mode=False)
        except SystemExit as e:  # click's own exits; a failure here is a failure of the script
            if e.code:
                raise

    logs = work / "logs"
    teachers = ",".join(f"{t}=newton_go2/pretrained/{t}_s0.pt" for t in ("A2", "B1", "B2", "C2"))
    cli("train", "--task", "MTL", "--num-envs", "8", "--max-iterations", "1", "--device", "cpu",
        "--log-root", str(logs), "--run-name", "distill", "--schedule", "auto-uncapped", "--distill-from", teachers)
    cli("train", "--task", "B1", "--num-envs", "4", "--max-iterations", "1", "--device", "cpu",
        "--log-root", str(logs), "--run-name", "ppo")
    cli("eval", "--checkpoint", "newton_go2/pretrained/C2_s0.pt", "--policy-name", "C2", "--task", "C2",
        "--episodes", "4", "--num-envs", "4", "--episode-length-s", "1", "--device", "cpu",
        "--out", str(work / "eval"))


def compile_for_gpu(asked: dict) -> tuple[int, int]:
    from warp._src.context import user_modules

    for module in user_modules.values():  # loaded by other ways than the two launches (recorded commands)
        if module.execs and module not in asked:
            asked[module] = {CUDA_DEFAULT_BLOCK_DIM}
    done = failed = 0
    for module, block_dims in asked.items():
        for block_dim in sorted(block_dims):
            try:  # wp.compile_aot_module takes no block size: its own step, with the load's options
                module._compile(None, None, output_arch=ARCH, use_ptx=False,
                                options=module.resolve_options(wp.config, block_dim=block_dim))  # fmt: skip
                done += 1
            except Exception as e:  # one module's failure must not cost the others
                failed += 1
                print(f"  {module.name} (block_dim {block_dim}): {type(e).__name__}: {str(e)[:120]}")
    return done, failed


def pack(cache: Path, out: Path) -> int:
    """The CUDA half of the cache, as the GPU machine's restore-cache step unpacks it: <version>/<module>/."""
    with tempfile.TemporaryDirectory() as tmp:
        top = Path(tmp) / wp.__version__
        for cubin in cache.rglob(f"*.sm{ARCH}.cubin"):
            module_dir = top / cubin.parent.name
            module_dir.mkdir(parents=True, exist_ok=True)
            for f in [cubin, *cubin.parent.glob("*.meta")]:
                shutil.copy2(f, module_dir)
        out.mkdir(parents=True, exist_ok=True)
        for old in out.glob("kcache.tar.xz.part-*"):
            old.unlink()
        part = out / "kcache.tar.xz.part-aa"
        with tarfile.open(part, "w:xz") as tar:
            tar.add(top, arcname=wp.__version__)
        return part.stat().st_size


def gpu_warp_version() -> str:
    readme = Path(__file__).resolve().parents[2] / "../shared/gpu/README.md"
    found = re.search(r"warp (\d+\.\d+\.\d+)", readme.read_text()) if readme.exists() else None
    return found.group(1) if found else "1.19.0"  # the stack staged since 2026-12-12


if __name__ == "__main__":
    want = gpu_warp_version()
    if wp.__version__ != want:  # another version's cache is keyed apart there: it would never be read
        sys.exit(f"warp {wp.__version__} is on the path; the GPU stack has warp {want}: put its whole wheel "
                 f"first on PYTHONPATH (see this script's docstring)")
    if not (Path(wp.__file__).parent / "bin" / "warp-clang.so").exists():  # a GPU stack's copy: no CPU compiler
        sys.exit(f"{Path(wp.__file__).parent} has no bin/warp-clang.so (the CPU code paths need it): "
                 f"unpack the whole warp-lang {want} wheel there (see this script's docstring)")
    cache = Path(tempfile.mkdtemp(prefix="ng2_kcache_"))
    wp.config.kernel_cache_dir = str(cache)
    wp.config.quiet = True
    wp.init()
    t0 = time.time()
    asked = watch_launches()
    with tempfile.TemporaryDirectory() as work:
        run_code_paths(Path(work))
    t1 = time.time()
    done, failed = compile_for_gpu(asked)
    n = len(list(cache.rglob(f"*.sm{ARCH}.cubin")))
    print(f"warp {wp.__version__}: CPU code paths {t1 - t0:.0f} s; {done} module variants compiled for sm_{ARCH} "
          f"({failed} failed) in {time.time() - t1:.0f} s; {n} cubins")
    size = pack(cache, Path(".gpu/kcache"))
    shutil.rmtree(cache)
    print(f"packed: .gpu/kcache/kcache.tar.xz.part-aa ({size / 1e6:.1f} MB)")
