#!/usr/bin/env bash
# Installs what the browser suite needs, cached outside the clone:
#   /usr/bin/chromium                               Debian's chromium (apt-get, when missing)
#   ~/.cache/bodyport/browser-node-<hash>/node_modules   playwright-core (npm ci from package-lock.json;
#                                                   its browser download is never run: --ignore-scripts)
# Idempotent: a finished install carries a marker file and is reused.
# Usage: setup.sh --env   print `export` lines for eval (BODYPORT_CHROMIUM, BODYPORT_BROWSER_NODE)
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
cache="${BODYPORT_CACHE:-$HOME/.cache/bodyport}"
chromium="${BODYPORT_CHROMIUM:-/usr/bin/chromium}"
log() { echo "browser/setup.sh: $*" >&2; }
mkdir -p "$cache"

exec 9>"$cache/browser-setup.lock"
flock 9

if [[ ! -x "$chromium" ]]; then
    if [[ "$chromium" != /usr/bin/chromium ]]; then
        log "BODYPORT_CHROMIUM=$chromium is not an executable"
        exit 1
    fi
    log "installing Debian's chromium"
    sudo=""
    [[ "$(id -u)" == 0 ]] || sudo="sudo"
    $sudo apt-get update -q >&2 || { log "apt-get update failed"; exit 1; }
    DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -q chromium >&2 \
        || { log "apt-get install chromium failed"; exit 1; }
    [[ -x "$chromium" ]] || { log "chromium installed, but $chromium is missing"; exit 1; }
fi

hash="$(cat "$here/package.json" "$here/package-lock.json" | sha256sum | cut -c1-12)"
node_dir="$cache/browser-node-$hash"
if [[ ! -f "$node_dir/.bodyport-ok" ]]; then
    log "building $node_dir"
    rm -rf "$node_dir"
    mkdir -p "$node_dir"
    cp "$here/package.json" "$here/package-lock.json" "$node_dir/"
    npm ci --prefix "$node_dir" --ignore-scripts --no-audit --no-fund --loglevel=error >&2
    node -e 'require.resolve("playwright-core", { paths: [process.argv[1]] })' "$node_dir" >&2
    touch "$node_dir/.bodyport-ok"
fi

if [[ "${1:-}" == "--env" ]]; then
    echo "export BODYPORT_CHROMIUM='$chromium'"
    echo "export BODYPORT_BROWSER_NODE='$node_dir/node_modules'"
else
    echo "chromium: $chromium ($("$chromium" --version 2>/dev/null || true))"
    echo "node modules: $node_dir/node_modules"
fi
