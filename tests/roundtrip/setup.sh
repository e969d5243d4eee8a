#!/usr/bin/env bash
# Installs the round-trip clients, cached outside the clone and keyed by the pinned files:
#   ~/.cache/bodyport/rt-venv-<hash>               Python 3.11 venv: numpy 2, scipy, pytest, usd-core, bpy (--no-deps)
#   ~/.cache/bodyport/rt-node-<hash>/node_modules  gltf-validator + three (npm ci from package-lock.json)
# Idempotent: a finished install carries a marker file and is reused; a half-built one is rebuilt.
# Usage: setup.sh          install if needed, print the two paths
#        setup.sh --env    same, but print `export` lines for eval (BODYPORT_RT_PYTHON, NODE_PATH)
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
cache="${BODYPORT_CACHE:-$HOME/.cache/bodyport}"
python="${BODYPORT_PYTHON:-python3}"
mode="${1:-}"
mkdir -p "$cache"

hash_of() { cat "$@" | sha256sum | cut -c1-12; }
log() { echo "setup.sh: $*" >&2; }

venv_hash="$(hash_of "$here/requirements.txt" "$here/requirements-nodeps.txt")"
node_hash="$(hash_of "$here/package.json" "$here/package-lock.json")"
venv="$cache/rt-venv-$venv_hash"
node="$cache/rt-node-$node_hash"
marker=".bodyport-ok"

# one installer at a time (parallel test runs share the cache)
exec 9>"$cache/rt-setup.lock"
flock 9

if [[ ! -f "$venv/$marker" ]]; then
    log "building $venv"
    "$python" -c 'import sys; assert sys.version_info[:2] == (3, 11), f"bpy 5.0.1 needs Python 3.11, got {sys.version}"'
    # venvs are not relocatable: build in place; the marker is written only at the end
    rm -rf "$venv"
    "$python" -m venv "$venv"
    "$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r "$here/requirements.txt" >&2
    "$venv/bin/python" -m pip install --quiet --disable-pip-version-check --no-deps -r "$here/requirements-nodeps.txt" >&2
    # a broken wheel must fail here, not in the tests (bpy's audio-module noise is kept out of sight)
    if ! "$venv/bin/python" -c 'import numpy, scipy, pytest, pxr.Usd, bpy; assert int(numpy.__version__.split(".")[0]) >= 2' \
        >"$venv/import-check.log" 2>&1; then
        cat "$venv/import-check.log" >&2
        log "import check failed in $venv"
        exit 1
    fi
    touch "$venv/$marker"
    log "venv ready"
fi

if [[ ! -f "$node/$marker" ]]; then
    log "building $node"
    rm -rf "$node"
    mkdir -p "$node"
    cp "$here/package.json" "$here/package-lock.json" "$node/"
    npm ci --prefix "$node" --ignore-scripts --no-audit --no-fund --loglevel=error >&2
    node -e 'for (const m of ["gltf-validator", "three"]) require.resolve(m, { paths: [process.argv[1]] })' "$node" >&2
    touch "$node/$marker"
    log "node modules ready"
fi

if [[ "$mode" == "--env" ]]; then
    echo "export BODYPORT_RT_PYTHON='$venv/bin/python'"
    echo "export NODE_PATH='$node/node_modules'"
else
    echo "rt-venv: $venv"
    echo "rt-node: $node/node_modules"
fi
