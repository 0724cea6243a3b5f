"""Build the GPU machine's Warp kernel cache HERE, on the CPU machine, ahead of time.

A fresh GPU machine compiles every kernel on first use (150-230 s of device time seen). Warp's
NVRTC runs without a GPU, so this script runs the training and evaluation code paths on the CPU
with the GPU stack's own Warp (the machine's cache is keyed by Warp's version and each module's
hash), then compiles every module they loaded for sm_90 (H100 and H200) and packs the cubins (with
their .meta) as .gpu/kcache/kcache.tar.xz.part-aa, where scripts/gpu/prepare.sh packs a kernel cache
with the stack (the GPU's driver is older than Warp's toolkit, so Warp loads cubins there, not PTX). Modules whose kernels the CPU path builds differently
(a few mujoco_warp factories pick other kernels on CUDA) are not covered: those still compile there.

  PYTHONPATH=<warp-lang of the GPU stack's version, whole wheel: the stack lacks the CPU compiler> \
    python3 scripts/gpu/kcache_aot.py CACHE_DIR     (then: bash scripts/gpu/prepare.sh)
"""

import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import warp as wp

ARCH = 90  # H100 and H200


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


def compile_for_gpu(cache: Path) -> tuple[int, int]:
    from warp._src.context import user_modules

    done = failed = 0
    for name, module in list(user_modules.items()):
        if not module.execs:  # never loaded on the code paths above: not needed there either
            continue
        try:
            wp.compile_aot_module(module, arch=ARCH, module_dir=None, use_ptx=False)
            done += 1
        except Exception as e:  # one module's failure must not cost the others
            failed += 1
            print(f"  {name}: {type(e).__name__}: {str(e)[:120]}")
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
        subprocess.run(f"tar cf - -C {tmp} {wp.__version__} | xz -T0 -6 > {part}", shell=True, check=True)
        return part.stat().st_size


if __name__ == "__main__":
    cache = Path(sys.argv[1]).resolve()
    shutil.rmtree(cache, ignore_errors=True)
    cache.mkdir(parents=True)
    wp.config.kernel_cache_dir = str(cache)
    wp.config.quiet = True
    wp.init()
    t0 = time.time()
    with tempfile.TemporaryDirectory() as work:
        run_code_paths(Path(work))
    t1 = time.time()
    done, failed = compile_for_gpu(cache)
    n = len(list(cache.rglob(f"*.sm{ARCH}.cubin")))
    print(f"warp {wp.__version__}: CPU code paths {t1 - t0:.0f} s; {done} modules compiled for sm_{ARCH} "
          f"({failed} failed) in {time.time() - t1:.0f} s; {n} cubins in {cache}")
    size = pack(cache, Path(".gpu/kcache"))
    print(f"packed: .gpu/kcache/kcache.tar.xz.part-aa ({size / 1e6:.1f} MB)")
