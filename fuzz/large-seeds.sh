#!/usr/bin/env bash
# Build the second corpus of large structured seeds (valid files, which
# libFuzzer then mutates) under fuzz/corpus-large/<target>/. Nothing here
# is committed: the seeds come from the repository's CC0 samples and from
# bodyport itself. Usage: bash fuzz/large-seeds.sh [PYTHON_WITH_NUMPY]
set -euo pipefail
cd "$(dirname "$0")/.."
out=fuzz/corpus-large
mkdir -p "$out"/{npy,clip,obj,pickle}
# The release build the test suites use (no second, debug build of the crate).
cargo build --release --quiet
bp=target/release/bodyport
cp samples/makehuman.npz "$out/npy/makehuman.npz"
cp samples/makehuman_walk.npz "$out/npy/makehuman_walk.npz"
cp samples/makehuman_walk.npz "$out/clip/makehuman_walk.npz"
"$bp" convert samples/makehuman.npz --compress -o "$out/npy/makehuman_deflated.npz" >/dev/null
"$bp" pose -o "$out/obj/body.obj" >/dev/null
py=${1:-python3}
if "$py" -c 'import numpy' 2>/dev/null; then
    "$py" - "$out" <<'PY'
import pickle, sys
import numpy as np
out = sys.argv[1]
d = np.load("samples/makehuman.npz")
# Without the dense corrective basis (75 MB as float32): a 10 MB pickle keeps
# every other array of the model and libFuzzer's executions fast.
arrays = {k: d[k] for k in d.files if d[k].dtype.kind in "fiub" and k != "posedirs"}
with open(f"{out}/pickle/makehuman_p2.pkl", "wb") as f:
    pickle.dump(arrays, f, protocol=2)
with open(f"{out}/pickle/makehuman_p4.pkl", "wb") as f:
    pickle.dump(arrays, f, protocol=4)
c = np.load("samples/makehuman_walk.npz")
np.savez_compressed(f"{out}/clip/walk_deflated.npz", **{k: c[k] for k in c.files})
PY
else
    echo "no numpy in $py: pickle seeds skipped (pass a Python with numpy)" >&2
    exit 1
fi
ls -la "$out"/*
