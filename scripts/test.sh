#!/usr/bin/env bash
# The test command: Python venv (cached by requirements hash), release build, all Rust tests, pytest.
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$repo"

step() { printf '\n==> %s\n' "$*"; }
die() { printf 'test.sh: %s\n' "$*" >&2; exit 1; }

req="$repo/tests/python/requirements.txt"
[[ -f "$req" ]] || die "missing $req"
command -v python3 >/dev/null || die "python3 not found (Python 3.11+ is needed for the reference tests)"
command -v cargo >/dev/null || die "cargo not found"

# 1. venv keyed by the requirements file; the marker is written only after a full install
hash="$(sha256sum "$req" | cut -c1-12)"
venv="${BODYPORT_VENV:-${BODYPORT_CACHE:-$HOME/.cache/bodyport}/venv-$hash}"
marker="$venv/.bodyport-install-ok"
if [[ ! -f "$marker" ]]; then
    step "creating Python venv $venv"
    rm -rf "$venv"
    mkdir -p "$(dirname "$venv")"
    python3 -m venv "$venv" || die "python3 -m venv failed (on Debian: apt-get install python3-venv)"
    "$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r "$req" \
        || die "pip install -r $req failed; rerun to retry (the half-installed venv is redone)"
    touch "$marker"
else
    step "reusing Python venv $venv"
fi

# 2. release build of the binary the Python tests drive
step "cargo build --release"
cargo build --release || die "cargo build --release failed"
bin="${BODYPORT_BIN:-$repo/target/release/bodyport}"

# 3. every Rust test
step "cargo test --release"
cargo test --release || die "cargo test --release failed"

# 4. the Python reference and bad-input tests
step "pytest tests/python (BODYPORT_BIN=$bin)"
BODYPORT_BIN="$bin" "$venv/bin/python" -m pytest tests/python -q --tb=short -p no:cacheprovider \
    || die "pytest tests/python failed"

# 5. the glTF round trip through the Khronos validator, Blender (bpy) and three.js
step "glTF round trip (tests/roundtrip)"
command -v node >/dev/null || die "node not found (the round trip runs three.js and gltf-validator)"
BODYPORT_BIN="$bin" bash tests/roundtrip/run.sh --tb=short || die "glTF round trip failed"

# 6. USD: usd-core validation and skinning, BakeSkinning, Blender's USD importer
step "pytest tests/usd (usd-core, Blender)"
eval "$(bash tests/roundtrip/setup.sh --env)"
BODYPORT_BIN="$bin" "$BODYPORT_RT_PYTHON" -m pytest tests/usd -q --tb=short -p no:cacheprovider \
    || die "pytest tests/usd failed"

# 7. bodyport view in headless Chromium (Debian's chromium, installed by tests/browser/setup.sh)
step "browser (tests/browser: bodyport view in headless Chromium)"
BODYPORT_BIN="$bin" bash tests/browser/run.sh || die "browser suite failed"

step "all tests passed"
