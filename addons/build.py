#!/usr/bin/env python3
"""Build the installable extension: python3 addons/build.py -> addons/dist/bodyport_blender-<version>.zip

The zip holds bodyport_blender/ (blender_manifest.toml at its top, as Blender 4.2+ extensions
need; Blender's own `blender --command extension build` makes the same layout). Deterministic:
sorted entries, fixed timestamps, no caches.
"""

from __future__ import annotations

import re
import sys
import zipfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
PACKAGE = HERE / "bodyport_blender"


def version() -> str:
    text = (PACKAGE / "blender_manifest.toml").read_text()
    found = re.search(r'^version\s*=\s*"([^"]+)"', text, re.M)
    if not found:
        raise SystemExit(f"{PACKAGE / 'blender_manifest.toml'}: no version = \"...\" line")
    return found.group(1)


def build(out_dir: Path = HERE / "dist") -> Path:
    out_dir.mkdir(parents=True, exist_ok=True)
    out = out_dir / f"bodyport_blender-{version()}.zip"
    files = sorted(p for p in PACKAGE.rglob("*") if p.is_file() and "__pycache__" not in p.parts and p.suffix != ".pyc")
    tmp = out.with_suffix(".zip.tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        for p in files:
            info = zipfile.ZipInfo(p.relative_to(PACKAGE).as_posix(), date_time=(2026, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            z.writestr(info, p.read_bytes())
    tmp.replace(out)
    return out


if __name__ == "__main__":
    print(build(Path(sys.argv[1]) if len(sys.argv) > 1 else HERE / "dist"))
