#!/usr/bin/env bash
# Runs the glTF round-trip suite: installs the clients (setup.sh, cached), builds the release
# binary unless BODYPORT_BIN is given, then pytest under the round-trip venv.
# Usage: tests/roundtrip/run.sh [PYTEST ARGS...]
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo="$(cd "$here/../.." && pwd)"

eval "$(bash "$here/setup.sh" --env)"
if [[ -z "${BODYPORT_BIN:-}" ]]; then
    cargo build --release --quiet --manifest-path "$repo/Cargo.toml"
    export BODYPORT_BIN="$repo/target/release/bodyport"
fi
cd "$repo"
exec "$BODYPORT_RT_PYTHON" -m pytest -p no:cacheprovider -q tests/roundtrip "$@"
