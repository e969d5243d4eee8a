"""Model loading against NumPy: writes synthetic fixtures at the official
sizes (SMPL f64 and f32, SMPL-H, SMPL-X f32 stored and deflated), times
`np.load` of all members (median of 7, in-process, warm page cache), then
runs `cargo bench --bench load` on the very same files.

    $BODYPORT_RT_PYTHON benches/load_bench.py        # the test venv (numpy)
"""

import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests" / "python"))
import fixtures  # noqa: E402

RUNS = 7


def np_load_ms(path):
    times = []
    for _ in range(RUNS):
        t0 = time.perf_counter()
        with np.load(path, allow_pickle=True) as d:
            arrays = {k: d[k] for k in d.files}
        times.append((time.perf_counter() - t0) * 1e3)
        del arrays
    return sorted(times)[RUNS // 2]


def main():
    tmp = Path(tempfile.mkdtemp(prefix="bodyport-load-"))
    rng = np.random.default_rng(3)
    files = {}
    m = fixtures.make_model("smpl", 10, seed=3)
    files["SMPL f64, stored"] = tmp / "smpl_f64.npz"
    fixtures.write_npz(files["SMPL f64, stored"], fixtures._npz_common(m))
    files["SMPL f32, stored"] = tmp / "smpl_f32.npz"
    fixtures.write_npz(files["SMPL f32, stored"], fixtures._npz_common(m, np.float32))
    m = fixtures.make_model("smplh", 16, seed=4)
    files["SMPL-H f64, stored"] = tmp / "smplh.npz"
    fixtures.write_smplh_npz(files["SMPL-H f64, stored"], m, rng)
    m = fixtures.make_model("smplx", 300, n_expr=100, seed=8, dtype=np.float32)
    files["SMPL-X f32, stored"] = tmp / "smplx.npz"
    fixtures.write_smplx_npz(files["SMPL-X f32, stored"], m, rng, np.float32)
    files["SMPL-X f32, deflated"] = tmp / "smplx_z.npz"
    fixtures.write_smplx_npz(files["SMPL-X f32, deflated"], m, rng, np.float32, compressed=True)
    numpy_ms = {k: np_load_ms(p) for k, p in files.items()}
    out = subprocess.run(
        ["cargo", "bench", "--quiet", "--bench", "load", "--"] + [str(p) for p in files.values()],
        cwd=REPO, check=True, capture_output=True, text=True,
    ).stdout
    ours = {}
    for line in out.splitlines():
        if line.startswith("load "):
            path, rest = line[5:].split(": ", 1)
            read = float(rest.split("read_arrays ")[1].split(" ms")[0])
            load = float(rest.split("load ")[1].split(" ms")[0])
            ours[path] = (read, load)
    print("| file | MB | np.load (all members) | bodyport read_arrays | bodyport load (checked model) |")
    print("|---|---|---|---|---|")
    for k, p in files.items():
        read, load = ours[str(p)]
        mb = p.stat().st_size / 1e6
        print(f"| {k} | {mb:.1f} | {numpy_ms[k]:.0f} ms | {read:.0f} ms | {load:.0f} ms |")


if __name__ == "__main__":
    main()
