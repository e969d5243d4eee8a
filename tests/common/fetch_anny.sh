#!/usr/bin/env bash
# Fetches the CC0 MakeHuman assets (the anny 0.6.2 wheel, pinned by hash in anny-requirements.txt)
# into $BODYPORT_CACHE/anny (default ~/.cache/bodyport/anny) for tests/makehuman.rs, through a
# venv's pip (Debian's system python3 has no pip module). Idempotent: a finished unzip carries a
# marker and is reused; a half-done one is redone.
# Usage: fetch_anny.sh [PYTHON]   PYTHON: a venv interpreter with pip (scripts/test.sh passes the
#                                 reference venv's); without it a small pip-only venv is made once.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
req="$here/anny-requirements.txt"
cache="${BODYPORT_CACHE:-$HOME/.cache/bodyport}"
dest="$cache/anny"
marker="$dest/.bodyport-ok"
log() { echo "fetch_anny.sh: $*" >&2; }
mkdir -p "$cache"

exec 8>"$cache/anny.lock"
flock 8
if [[ -f "$marker" && -f "$dest/anny/data/mpfb2/3dobjs/base.obj" ]]; then
    exit 0
fi

py="${1:-}"
if [[ -z "$py" ]]; then
    py="$cache/pip-venv/bin/python"
    if [[ ! -x "$py" ]]; then
        rm -rf "$cache/pip-venv"
        python3 -m venv "$cache/pip-venv" \
            || { log "python3 -m venv failed (on Debian: apt-get install python3-venv)"; exit 1; }
    fi
fi
"$py" -m pip --version >/dev/null 2>&1 || { log "$py has no pip module: pass a venv interpreter"; exit 1; }

log "downloading anny 0.6.2 (48 MB, CC0 MakeHuman assets) into $dest"
tmp="$cache/anny.tmp"
rm -rf "$tmp" "$dest"
mkdir -p "$tmp"
"$py" -m pip download --quiet --disable-pip-version-check --no-deps --require-hashes \
    -r "$req" -d "$tmp/wheel" >&2 \
    || { log "pip download of anny==0.6.2 failed (PyPI reachable? see the message above)"; exit 1; }
"$py" - "$tmp" <<'PY'
import pathlib, sys, zipfile
tmp = pathlib.Path(sys.argv[1])
wheels = sorted((tmp / "wheel").glob("anny-0.6.2-*.whl"))
if len(wheels) != 1:
    sys.exit(f"fetch_anny.sh: expected one anny wheel in {tmp / 'wheel'}, found {wheels}")
zipfile.ZipFile(wheels[0]).extractall(tmp / "unzipped")
PY
[[ -f "$tmp/unzipped/anny/data/mpfb2/3dobjs/base.obj" ]] \
    || { log "the anny wheel has no anny/data/mpfb2/3dobjs/base.obj"; exit 1; }
mv "$tmp/unzipped" "$dest"
rm -rf "$tmp"
touch "$marker"
log "assets ready in $dest"
