#!/usr/bin/env bash
# Installs the round-trip clients, cached outside the clone and keyed by the pinned files:
#   ~/.cache/bodyport/rt-venv-<hash>               Python 3.11 venv: numpy 2, scipy, pytest, usd-core, bpy (--no-deps)
#   ~/.cache/bodyport/rt-node-<hash>/node_modules  gltf-validator + three (npm ci from package-lock.json)
# Idempotent: a finished install carries a marker file and is reused; a half-built one is rebuilt.
# Usage: setup.sh          install if needed, print the two paths
#        setup.sh --env    same, but print `export` lines for eval (BODYPORT_RT_PYTHON, NODE_PATH)
#        setup.sh --check  only check the interpreters (Python 3.11, Node 18+), print nothing
# The venv's interpreter: $BODYPORT_PYTHON, else the first CPython 3.11 among python3.11, python3
# and `uv python find 3.11`. bpy 5.0.1 ships cp311 wheels only, so on Debian 13 (python3 is 3.13)
# a 3.11 interpreter must be provided; without one this fails with a message saying so.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
cache="${BODYPORT_CACHE:-$HOME/.cache/bodyport}"
mode="${1:-}"

hash_of() { cat "$@" | sha256sum | cut -c1-12; }
log() { echo "setup.sh: $*" >&2; }
die() { log "$*"; exit 1; }

# --- interpreters -------------------------------------------------------------------------
is_py311() { "$1" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' 2>/dev/null; }
python="${BODYPORT_PYTHON:-}"
if [[ -n "$python" ]]; then
    is_py311 "$python" || die "BODYPORT_PYTHON=$python is not CPython 3.11 (bpy 5.0.1 ships cp311 wheels only)"
else
    found=()
    for cand in python3.11 python3 $(command -v uv >/dev/null && uv python find 3.11 2>/dev/null); do
        command -v "$cand" >/dev/null || continue
        if is_py311 "$cand"; then python="$cand"; break; fi
        found+=("$cand = $("$cand" -c 'import sys; print(sys.version.split()[0])' 2>/dev/null || echo '?')")
    done
    [[ -n "$python" ]] || die "the round-trip suite needs CPython 3.11 (bpy 5.0.1, the Blender \
checks, ships cp311 wheels only); found: ${found[*]:-no python3}. On Debian 13 (Python 3.13) \
install a 3.11 interpreter (for example \`uv python install 3.11\`, or pyenv) and rerun with \
BODYPORT_PYTHON=/path/to/python3.11."
fi
"$python" -c 'import ensurepip, venv' 2>/dev/null \
    || die "$python has no venv/ensurepip module (on Debian: apt-get install python3-venv)"
command -v node >/dev/null && command -v npm >/dev/null \
    || die "node and npm are needed for gltf-validator and three.js (on Debian: apt-get install nodejs npm)"
node_major="$(node -p 'process.versions.node.split(".")[0]')"
((node_major >= 18)) || die "Node.js 18 or newer is needed (found $(node --version))"
[[ "$mode" == "--check" ]] && exit 0
mkdir -p "$cache"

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
