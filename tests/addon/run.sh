#!/usr/bin/env bash
# The Blender add-on suite: io/ unit tests and the headless-Blender acceptance tests
# (tests/addon/), under the round-trip venv (bpy 5.0.1). Builds the release binary unless
# BODYPORT_BIN is given. Usage: tests/addon/run.sh [PYTEST ARGS...]
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo="$(cd "$here/../.." && pwd)"

eval "$(bash "$repo/tests/roundtrip/setup.sh" --env)"
if [[ -z "${BODYPORT_BIN:-}" ]]; then
    cargo build --release --quiet --manifest-path "$repo/Cargo.toml"
    export BODYPORT_BIN="$repo/target/release/bodyport"
fi
cd "$repo"
exec "$BODYPORT_RT_PYTHON" -m pytest -p no:cacheprovider -q tests/addon "$@"
