#!/usr/bin/env bash
# Run HERE (the CPU machine) once per checkout, before the GPU calls: copies the packed GPU stack
# (shared/gpu) and the pure-Python packages it lacks (newton-usd-schemas, pyvers, cloudpickle:
# newton's USD importer and tensordict need them) into the ignored folder .gpu/.
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
mkdir -p .gpu/extra
cp -rn ../shared/gpu/p1 ../shared/gpu/p2 ../shared/gpu/p3 .gpu/ 2>/dev/null || true
grep -qx '/.gpu/' .git/info/exclude || echo /.gpu/ >> .git/info/exclude
for pkg in newton_usd_schemas pyvers cloudpickle; do
  src=$(python3 -c "import $pkg, os; print(os.path.dirname($pkg.__file__))")
  rm -rf ".gpu/extra/$pkg" && cp -r "$src" .gpu/extra/
done
du -sh .gpu/*
