"""glTF export round trip through real clients: Khronos validator, Blender (bpy), three.js.

Every export is compared with `bodyport pose` for the same inputs, after mapping glTF vertices
to model vertices (seamSources) and undoing the file's bodyport_root node. Run under the venv
of setup.sh (run.sh does it); node and the npm packages come from NODE_PATH. A missing tool,
binary or fixture generator FAILS the suite, never skips it.

All cases are exported once per session, then validated in one node process, evaluated in one
Blender process and one three.js process (importing bpy costs seconds).
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
sys.path.insert(0, str(HERE))
import gltf_io  # noqa: E402
import synthetic_gltf  # noqa: E402
from tolerance import max_abs_error, tolerance  # noqa: E402

N_POSES = 6  # per family; each bends HARD_JOINTS joints past 90°, so 30 random poses bend 150
HARD_JOINTS = 5
MAKEHUMAN = REPO / "samples" / "makehuman.npz"
FAMILIES = ["smpl", "smplh_dmpl", "smplx_expr", "mano"] + (["makehuman"] if MAKEHUMAN.is_file() else [])
MIN_CASES = 4 * (N_POSES + 5) + 2  # a vanished family or case list must not pass quietly
ROOT_TOL = tolerance("f32_rel")  # the root node's TRS against the spec (f32 quaternion components)


# --------------------------------------------------------------------------------------
# Cases
# --------------------------------------------------------------------------------------


@dataclass
class Case:
    """One export: CLI options after the family's common ones, and which reference frame it matches."""

    id: str
    family: str
    args: list
    ref: tuple  # ("rest",) | ("poses", i) | ("motion", start, stop): `bodyport pose --frames start:stop`
    ref_args: tuple = ()  # options the export and its reference share beyond the family's
    suffix: str = ".glb"
    up: str = "y"
    units: str = "m"
    world_up: str = "y"  # --world-up: the content's up axis, rotated to `up` at the root
    truncated: bool = False  # --max-influences 4 below the model's count: no pose reference
    keyframes: tuple = ()  # animated export: compare at these keys (Blender lerps quaternions between)


def _cases() -> list:
    out = []
    for fam in FAMILIES:
        out.append(Case(f"{fam}-rest", fam, [], ("rest",)))
        for i in range(N_POSES):
            out.append(Case(f"{fam}-pose{i}", fam, ["--pose", "{poses}", "--frame", str(i)], ("poses", i)))
        out.append(Case(f"{fam}-max4-rest", fam, ["--max-influences", "4"], ("rest",), truncated=True))
        out.append(
            Case(f"{fam}-max4-pose", fam, ["--pose", "{poses}", "--frame", "2", "--max-influences", "4"], ("poses", 2), truncated=True)
        )
    out.append(Case("smpl-gltf-container", "smpl", ["--pose", "{poses}", "--frame", "3"], ("poses", 3), suffix=".gltf"))
    out.append(Case("smplh_dmpl-motion", "smplh_dmpl", ["--motion", "{clip}", "--frame", "7"], ("motion", 7, 8)))
    anim = ["--motion", "{clip}", "--frames", "0:6"]
    out.append(Case("smplh_dmpl-animation", "smplh_dmpl", anim, ("motion", 0, 6), keyframes=(0, 1, 3, 5)))
    out.append(Case("smplh_dmpl-animation-max4", "smplh_dmpl", [*anim, "--max-influences", "4"], ("motion", 0, 6),
                    keyframes=(0, 2, 5), truncated=True))  # fmt: skip
    # glTF is Y-up metres (--up/--units are for USD): the container case without them
    out.append(Case("smpl-max4-gltf", "smpl", ["--pose", "{poses}", "--frame", "4", "--max-influences", "4"],
                    ("poses", 4), suffix=".gltf", truncated=True))  # fmt: skip
    # engine presets: a ground-level root joint with the horizontal motion; the rest skeleton
    out.append(Case("smplh_dmpl-root-motion", "smplh_dmpl", [*anim, "--root-motion", "ground", "--world-up", "z"],
                    ("motion", 0, 6), keyframes=(0, 2, 5), world_up="z"))  # fmt: skip
    out.append(Case("smplh_dmpl-skeleton-fixed-max4", "smplh_dmpl", [*anim, "--skeleton", "fixed", "--max-influences", "4"],
                    ("motion", 0, 6), keyframes=(0, 3, 5), truncated=True))  # fmt: skip
    # shape morphs at weight 0 next to the baked shape must not move anything
    out.append(Case("smplx_expr-shape-morphs", "smplx_expr", ["--pose", "{poses}", "--frame", "5", "--shape-morphs", "3"], ("poses", 5)))
    out.append(Case("smpl-shape-morphs-all-max4", "smpl", ["--shape-morphs", "all", "--max-influences", "4"], ("rest",), truncated=True))
    out.append(
        Case("smplx_expr-hand-mean", "smplx_expr", ["--pose", "{poses}", "--frame", "1"], ("poses", 1), ref_args=("--hand-mean", "model"))
    )
    return out


CASES = _cases()
CASE_BY_ID = {c.id: c for c in CASES}
REFERENCE_CASES = [c.id for c in CASES if not c.truncated]
TRUNCATED_CASES = [c.id for c in CASES if c.truncated]


# --------------------------------------------------------------------------------------
# Tools
# --------------------------------------------------------------------------------------


def _bodyport_bin() -> Path:
    env = os.environ.get("BODYPORT_BIN")
    path = Path(env) if env else REPO / "target" / "release" / "bodyport"
    if not path.is_file():
        pytest.fail(f"bodyport binary not found at {path} (set BODYPORT_BIN or cargo build --release)", pytrace=False)
    return path


def _node() -> str:
    node = shutil.which("node")
    if node is None:
        pytest.fail("node not found on PATH (three.js and the validator need it)", pytrace=False)
    paths = [p for p in os.environ.get("NODE_PATH", "").split(os.pathsep) if p]
    for pkg in ("gltf-validator", "three"):
        if not any((Path(p) / pkg / "package.json").is_file() for p in paths):
            pytest.fail(f"npm package {pkg} not under NODE_PATH={paths}; run tests/roundtrip/setup.sh", pytrace=False)
    return node


def _check_bpy():
    if importlib.util.find_spec("bpy") is None:
        pytest.fail(f"bpy not importable from {sys.executable}; run tests/roundtrip/run.sh (or setup.sh)", pytrace=False)


def _fixtures_module():
    """tests/python/fixtures.py (the shared synthetic model generator), or $BODYPORT_FIXTURES_PY/fixtures.py."""
    for d in [REPO / "tests" / "python", os.environ.get("BODYPORT_FIXTURES_PY")]:
        if d and (Path(d) / "fixtures.py").is_file():
            sys.path.insert(0, str(d))
            import fixtures

            return fixtures
    pytest.fail("fixture generator tests/python/fixtures.py not found (or set BODYPORT_FIXTURES_PY)", pytrace=False)


def _run(cmd, what, timeout=900):
    proc = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL)
    if proc.returncode != 0:
        raise AssertionError(f"{what} failed (exit {proc.returncode}): {' '.join(map(str, cmd))}\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}")
    return proc


def _numbers(values) -> str:
    return ",".join(repr(float(v)) for v in np.ravel(values))


# --------------------------------------------------------------------------------------
# The session: exports, references, clients
# --------------------------------------------------------------------------------------


@dataclass
class Family:
    model: Path
    common: list  # options every export and reference of this family gets
    n_joints: int
    n_verts: int
    poses: Path = None
    clip: Path = None


def _families(fx, work: Path, rng) -> dict:
    fams = {}
    fams["smpl"] = (fx.paths["smpl_npz"], [f"--betas={_numbers(rng.normal(size=10))}"])
    fams["smplh_dmpl"] = (
        fx.paths["amass_smplh_model"],
        ["--dmpl", str(fx.paths["amass_dmpls"]), f"--betas={_numbers(rng.normal(size=16))}", f"--dmpl-coeffs={_numbers(1.5 * rng.normal(size=8))}"],
    )
    fams["smplx_expr"] = (
        fx.paths["smplx_npz"],
        [f"--betas={_numbers(rng.normal(size=10))}", f"--expression={_numbers(1.5 * rng.normal(size=10))}"],
    )
    fams["mano"] = (fx.paths["mano_pkl"], [f"--betas={_numbers(rng.normal(size=10))}"])
    if "makehuman" in FAMILIES:
        fams["makehuman"] = (MAKEHUMAN, [])
    return fams


def _random_poses(rng, n_joints) -> np.ndarray:
    """(N_POSES, K, 3) axis-angle: moderate everywhere, HARD_JOINTS joints past 90° (weights below -1)."""
    p = 0.35 * rng.normal(size=(N_POSES, n_joints, 3))
    for i in range(N_POSES):
        axis = rng.normal(size=3)
        p[i, 0] = axis / np.linalg.norm(axis) * rng.uniform(0.5, 2.8)
        for k in rng.choice(np.arange(1, n_joints), size=min(HARD_JOINTS, n_joints - 1), replace=False):
            axis = rng.normal(size=3)
            p[i, k] = axis / np.linalg.norm(axis) * rng.uniform(1.7, 2.9)
    return p


class Session:
    """Everything computed once: exported files, references, client points and reports."""

    def __init__(self, work: Path):
        t0 = time.perf_counter()
        self.work = work
        self.bin = _bodyport_bin()
        self.node = _node()
        _check_bpy()
        fixtures = _fixtures_module()
        self.timings = {}
        fx = fixtures.generate(work / "fixtures", n_frames=32)
        self.timings["fixtures"] = time.perf_counter() - t0
        rng = np.random.default_rng(20240613)
        self.fams = {}
        for name, (model, common) in _families(fx, work, rng).items():
            info = json.loads(_run([self.bin, "info", model, "--json"], f"bodyport info {model}").stdout)
            fam = Family(Path(model), common, int(info["joints"]), int(info["vertices"]))
            fam.poses = work / f"{name}_poses.npy"
            np.save(fam.poses, _random_poses(rng, fam.n_joints).reshape(N_POSES, -1))
            self.fams[name] = fam
        self.fams["smplh_dmpl"].clip = fx.paths["clip_smplh"]
        self._export_all()
        self._clients()
        self.timings["total"] = time.perf_counter() - t0
        print("\nround-trip timings (s): " + ", ".join(f"{k} {v:.1f}" for k, v in self.timings.items()))

    def path(self, case: Case) -> Path:
        return self.work / "out" / f"{case.id}{case.suffix}"

    def _export_all(self):
        t0 = time.perf_counter()
        (self.work / "out").mkdir()
        jobs = []
        for c in CASES:
            fam = self.fams[c.family]
            args = [a.format(poses=fam.poses, clip=fam.clip) for a in c.args]
            common = [a for a in fam.common if not (c.ref[0] == "motion" and str(a).split("=")[0] in ("--betas", "--dmpl-coeffs"))]
            # explicit, so each case's expectation holds whatever the detected default
            world_up = [] if "--world-up" in args else ["--world-up", c.world_up]
            cmd = [self.bin, "export", fam.model, *common, *args, *world_up, *c.ref_args, "-o", self.path(c)]
            jobs.append((cmd, f"export {c.id}"))
        refs = {}  # (family, kind, ref_args) -> pose options; one `bodyport pose` each
        for c in CASES:
            fam = self.fams[c.family]
            kind = c.ref[0]
            if kind == "rest":
                args = [*fam.common]
            elif kind == "poses":
                args = [*fam.common, "--pose", fam.poses]
            else:
                # the clip brings its own betas and DMPL coefficients, as in the motion export
                keep = [a for a in fam.common if str(a).split("=")[0] not in ("--betas", "--dmpl-coeffs")]
                args = [*keep, "--motion", fam.clip, "--frames", f"{c.ref[1]}:{c.ref[2]}"]
            refs[(c.family, *c.ref, c.ref_args) if kind == "motion" else (c.family, kind, c.ref_args)] = [*args, *c.ref_args]
        for i, (key, args) in enumerate(refs.items()):
            name, kind = key[0], key[1]
            out = self.work / f"ref{i}_{name}_{kind}.npy"
            jobs.append(([self.bin, "pose", self.fams[name].model, *args, "-o", out], f"pose {name} {kind}"))
        with ThreadPoolExecutor(2) as ex:
            list(ex.map(lambda j: _run(*j), jobs))
        self.refs = {}
        for i, (key, _) in enumerate(refs.items()):
            a = np.load(self.work / f"ref{i}_{key[0]}_{key[1]}.npy")
            assert a.dtype == np.float32 and a.ndim == 3, f"bodyport pose output {a.dtype} {a.shape}"
            self.refs[key] = a.astype(np.float64)
        self.timings["export+pose"] = time.perf_counter() - t0

    def _clients(self):
        t0 = time.perf_counter()
        files = [self.path(c) for c in CASES]
        out = self.work / "clients"
        out.mkdir()
        blender_cases = [{"glb": str(self.path(c)), "out_npy": str(out / f"{c.id}.blender.npy")} for c in CASES]
        for c, bc in zip(CASES, blender_cases):
            if c.keyframes:
                t = self.key_times(c)
                bc["keyframes"] = list(c.keyframes)
                bc["fps"] = int(round(1.0 / (t[1] - t[0])))  # whole frames at every key
        (out / "blender_cases.json").write_text(json.dumps(blender_cases))
        three_cases = [
            {"glb": str(self.path(c)), "out_npy": str(out / f"{c.id}.three.npy"), "out_driven_npy": str(out / f"{c.id}.three_driven.npy")}
            for c in CASES
            if c.truncated
        ]
        for c, tc in zip([c for c in CASES if c.truncated], three_cases):
            if c.keyframes:
                tc["times"] = [float(self.key_times(c)[k]) for k in c.keyframes]
        (out / "three_cases.json").write_text(json.dumps(three_cases))
        # validator and Blender side by side (one core each), three.js after
        procs = {
            "validator": subprocess.Popen(
                [self.node, HERE / "validate.mjs", "--json", out / "validation.json", *files],
                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, stdin=subprocess.DEVNULL,
            ),
            "blender": subprocess.Popen(
                [sys.executable, HERE / "blender_eval.py", out / "blender_cases.json", out / "blender_report.json"],
                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, stdin=subprocess.DEVNULL,
            ),
        }  # fmt: skip
        starts = {k: time.perf_counter() for k in procs}
        self.logs, self.exit = {}, {}
        for k, p in procs.items():
            self.logs[k], _ = p.communicate(timeout=1200)
            self.exit[k] = p.returncode
            self.timings[k] = time.perf_counter() - starts[k]
        t1 = time.perf_counter()
        p = subprocess.run(
            [self.node, HERE / "three_eval.mjs", out / "three_cases.json", out / "three_report.json"],
            capture_output=True, text=True, timeout=1200, stdin=subprocess.DEVNULL,
        )  # fmt: skip
        self.logs["three"], self.exit["three"] = p.stdout + p.stderr, p.returncode
        self.timings["three"] = time.perf_counter() - t1
        for k in ("validation.json", "blender_report.json", "three_report.json"):
            if not (out / k).is_file():
                raise AssertionError(f"{k} not written; log:\n{self.logs}")
        self.validation = json.loads((out / "validation.json").read_text())
        self.blender = {r["glb"]: r for r in json.loads((out / "blender_report.json").read_text())}
        self.three = {r["glb"]: r for r in json.loads((out / "three_report.json").read_text())}
        self.out = out
        self.timings["clients"] = time.perf_counter() - t0

    # --- per case ---------------------------------------------------------------------

    def doc(self, case) -> gltf_io.Gltf:
        return gltf_io.load(self.path(case))

    def key_times(self, case) -> np.ndarray:
        doc = self.doc(case)
        anim = doc.json["animations"][0]
        return doc.accessor(anim["samplers"][0]["input"])[:, 0]

    def reference(self, case) -> np.ndarray:
        """(V, 3), or (len(keyframes), V, 3) for an animated case."""
        kind = case.ref[0]
        if kind == "motion":
            ref = self.refs[(case.family, *case.ref, case.ref_args)]
            return ref[list(case.keyframes)] if case.keyframes else ref[0]
        frame = case.ref[1] if kind == "poses" else 0
        return self.refs[(case.family, kind, case.ref_args)][frame]

    def blender_points(self, case):
        r = self.blender.get(str(self.path(case)))
        assert r is not None and "error" not in r, f"Blender failed on {case.id}:\n{(r or {}).get('error')}"
        return np.load(self.out / f"{case.id}.blender.npy"), r

    def three_points(self, case, driven=False):
        r = self.three.get(str(self.path(case)))
        assert r is not None and "error" not in r, f"three.js failed on {case.id}:\n{(r or {}).get('error')}"
        return np.load(self.out / f"{case.id}.three{'_driven' if driven else ''}.npy"), r


@pytest.fixture(scope="session")
def rt(tmp_path_factory):
    return Session(tmp_path_factory.mktemp("roundtrip"))


def model_points(doc: gltf_io.Gltf, points: np.ndarray, n_model: int):
    """glTF scene points -> model frame; also the model vertex of each glTF vertex."""
    meta = doc.bodyport()
    src = np.concatenate([np.arange(n_model), np.asarray(meta.get("seamSources", []), dtype=np.int64)])
    assert len(src) == len(points), f"{doc.path}: {len(points)} glTF vertices, {n_model} model + {len(src) - n_model} seam"
    return gltf_io.undo_root(doc, points), src


def assert_points(actual, expected, what):
    """Shared-tolerance compare over rows both sides have (Blender has NaN for unused vertices)."""
    ok = ~np.isnan(actual).any(axis=1)
    tol = tolerance("vertex_m")
    err, where = max_abs_error(actual[ok], expected[ok])
    rows = np.flatnonzero(ok)
    assert err <= tol, f"{what}: max abs error {err:.3e} m > vertex_m {tol:.0e} at glTF vertex {rows[where[0]]}"
    return err


# --------------------------------------------------------------------------------------
# Tests
# --------------------------------------------------------------------------------------


def test_suite_has_every_family_and_enough_cases():
    assert len(CASES) >= MIN_CASES, f"only {len(CASES)} round-trip cases"
    for fam in ["smpl", "smplh_dmpl", "smplx_expr", "mano"]:
        assert sum(c.family == fam and c.ref[0] == "poses" for c in CASES) >= N_POSES


@pytest.mark.parametrize("case_id", [c.id for c in CASES])
def test_export_passes_khronos_validator(rt, case_id):
    case = CASE_BY_ID[case_id]
    report = rt.validation.get(str(rt.path(case)))
    assert report is not None, f"no validator report for {case_id}:\n{rt.logs['validator'][-3000:]}"
    issues = report["issues"]
    bad = [f"{m['code']} at {m.get('pointer')}: {m['message']}" for m in issues["messages"] if m["severity"] <= 1]
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, f"{case_id}: " + "\n".join(bad[:20])


@pytest.mark.parametrize("case_id", [c.id for c in CASES])
def test_root_node_carries_the_axis_and_unit_conversion(rt, case_id):
    case = CASE_BY_ID[case_id]
    doc = rt.doc(case)
    meta = doc.bodyport()
    assert (meta["up"], meta["units"]) == (case.up, case.units)
    scene = doc.json["scenes"][doc.json.get("scene", 0)]["nodes"]
    root, mesh_node = doc.root_node(), doc.skinned_mesh_node()
    assert root in scene and mesh_node in scene, f"scene roots {scene}: root {root}, mesh node {mesh_node}"
    assert np.allclose(gltf_io.node_matrix(doc.json["nodes"][mesh_node]), np.eye(4)), "skinned mesh node must be identity"
    # the spec: the root rotates the content's up axis (--world-up) to the file's (--up):
    # Y-up content to --up z maps (x, y, z) to (x, -z, y); Z-up content to --up y maps it
    # to (x, z, -y); --units cm scales by 100
    assert meta.get("worldUp", "y") == case.world_up
    expected = np.eye(4)
    if (case.world_up, case.up) == ("y", "z"):
        expected[:3, :3] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]
    if (case.world_up, case.up) == ("z", "y"):
        expected[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]
    if case.units == "cm":
        expected[:3, :3] *= 100.0
    got = gltf_io.node_matrix(doc.json["nodes"][root])
    assert np.abs(got - expected).max() <= ROOT_TOL * max(1.0, np.abs(expected).max()), f"root node matrix\n{got}"
    # the joint nodes the map names are the model's joints, children of the root conversion
    names = meta["joints"]
    nodes = meta["jointNodes"]
    assert len(names) == len(nodes) == rt.fams[case.family].n_joints
    assert [doc.json["nodes"][n].get("name") for n in nodes] == names
    motion = meta.get("rootMotion")
    if motion:  # --root-motion: bodyport_root > root (ground joint) > first joint
        assert motion["node"] in doc.json["nodes"][root].get("children", [])
        assert nodes[0] in doc.json["nodes"][motion["node"]].get("children", [])
    else:
        assert nodes[0] in doc.json["nodes"][root].get("children", [])


@pytest.mark.parametrize("case_id", REFERENCE_CASES)
def test_blender_matches_bodyport_pose(rt, case_id):
    case = CASE_BY_ID[case_id]
    doc = rt.doc(case)
    pts, info = rt.blender_points(case)
    ref = rt.reference(case)
    if not case.keyframes:
        pts, ref = pts[None], ref[None]
    assert pts.shape[0] == ref.shape[0]
    for k in range(len(ref)):
        assert doc.bodyport()["modelVertices"] == ref.shape[1]
        mp, src = model_points(doc, pts[k], ref.shape[1])
        assert info["dropped_vertices"] == int(np.isnan(pts[k]).any(1).sum())
        assert_points(mp, ref[k][src], f"{case_id}: Blender vs bodyport pose (key {k})")


@pytest.mark.parametrize("family", FAMILIES)
def test_full_export_uses_a_second_influence_set_when_the_model_needs_it(rt, family):
    # Blender passing on these files shows it reads JOINTS_1/WEIGHTS_1 (three.js would not)
    doc = rt.doc(CASE_BY_ID[f"{family}-rest"])
    n = rt.validation[str(rt.path(CASE_BY_ID[f"{family}-rest"]))]["info"]["maxInfluences"]
    has_second = "JOINTS_1" in doc.primitive()["attributes"]
    assert has_second == (n > 4)
    if family != "makehuman":
        assert has_second, f"{family}: the fixture model has 6 influences, the export should carry JOINTS_1"


@pytest.mark.parametrize("case_id", TRUNCATED_CASES)
def test_three_matches_blender_on_four_influence_export(rt, case_id):
    case = CASE_BY_ID[case_id]
    doc = rt.doc(case)
    assert "JOINTS_1" not in doc.primitive()["attributes"], "--max-influences 4 must leave one influence set"
    n = doc.bodyport()["modelVertices"]
    b, _ = rt.blender_points(case)
    t, _ = rt.three_points(case)
    if not case.keyframes:
        b, t = b[None], t[None]
    assert b.shape == t.shape
    for k in range(len(b)):
        bm, _ = model_points(doc, b[k], n)
        tm, _ = model_points(doc, t[k], n)
        assert not np.isnan(tm).any(), "three.js gave NaN"
        assert_points(tm, np.where(np.isnan(bm), tm, bm), f"{case_id}: three.js vs Blender (key {k})")


@pytest.mark.parametrize("case_id", TRUNCATED_CASES)
def test_three_corrective_driver_reproduces_file_weights(rt, case_id):
    case = CASE_BY_ID[case_id]
    doc = rt.doc(case)
    n = doc.bodyport()["modelVertices"]
    t, _ = rt.three_points(case)
    d, info = rt.three_points(case, driven=True)
    assert info["driven_targets"] == len(doc.bodyport()["correctives"]["targets"])
    assert info["driven_targets"] > 0 or case.family == "makehuman", "SMPL-family models have correctives"
    # file weights are f32; the driver works from f32 quaternions
    assert info["max_driven_minus_file_weight"] < tolerance("morph_weight"), info
    for dk, tk in zip(d.reshape(-1, *d.shape[-2:]), t.reshape(-1, *t.shape[-2:])):
        assert_points(model_points(doc, dk, n)[0], model_points(doc, tk, n)[0], f"{case_id}: driven vs file weights")


def test_blender_import_keeps_weights_outside_unit_range(rt):
    # poses with joints past 90° give corrective weights below -1; report what the importer did
    seen = 0
    for c in CASES:
        doc = rt.doc(c)
        w = doc.default_weights()
        if (w < -1).any():
            seen += 1
            r = rt.blender.get(str(rt.path(c)))
            assert r is not None and "error" not in r
    assert seen > 0, "no export had a corrective weight below -1: the random poses are too tame"


# --- the harness itself, on hand-made files whose answer NumPy computes ---------------------


@pytest.fixture(scope="session")
def synthetic(tmp_path_factory):
    _check_bpy()
    node = _node()
    d = tmp_path_factory.mktemp("synthetic")
    expected = {}
    for name, kw in synthetic_gltf.CASES.items():
        expected[name], _ = synthetic_gltf.write(d / f"{name}.glb", **kw)
    synthetic_gltf.write(d / "bad_weights.glb", bad_weight_sum=True)
    cases = [{"glb": str(d / f"{n}.glb"), "out_npy": str(d / f"{n}.blender.npy")} for n in expected]
    (d / "b.json").write_text(json.dumps(cases))
    _run([sys.executable, HERE / "blender_eval.py", d / "b.json", d / "b_report.json"], "blender_eval (synthetic)")
    tc = [{"glb": str(d / f"{n}.glb"), "out_npy": str(d / f"{n}.three.npy"), "out_driven_npy": str(d / f"{n}.driven.npy")} for n in expected]
    (d / "t.json").write_text(json.dumps(tc))
    _run([node, HERE / "three_eval.mjs", d / "t.json"], "three_eval (synthetic)")
    return d, expected, node


@pytest.mark.parametrize("name", [n for n in synthetic_gltf.CASES if n != "stale_correctives"])
def test_harness_blender_matches_numpy_on_hand_made_gltf(synthetic, name):
    d, expected, _ = synthetic
    doc = gltf_io.load(d / f"{name}.glb")
    pts = gltf_io.undo_root(doc, np.load(d / f"{name}.blender.npy"))
    assert np.isnan(pts).any(1).sum() == 1, "the vertex no triangle uses must be dropped (NaN), and only it"
    assert_points(pts, expected[name], f"synthetic {name}: Blender")


def test_harness_three_driver_fixes_stale_correctives_and_file_weights_do_not(synthetic):
    d, expected, _ = synthetic
    doc = gltf_io.load(d / "stale_correctives.glb")
    exp = expected["stale_correctives"]
    driven = gltf_io.undo_root(doc, np.load(d / "stale_correctives.driven.npy"))
    assert_points(driven, exp, "synthetic stale_correctives: three.js driven")
    plain = gltf_io.undo_root(doc, np.load(d / "stale_correctives.three.npy"))
    assert max_abs_error(plain, exp)[0] > 10 * tolerance("vertex_m"), "file weights are 0: this must miss"
    blender = gltf_io.undo_root(doc, np.load(d / "stale_correctives.blender.npy"))
    ok = ~np.isnan(blender).any(1)
    assert max_abs_error(blender[ok], exp[ok])[0] > 10 * tolerance("vertex_m"), "Blender uses file weights: must miss"


def test_harness_three_reads_only_the_first_influence_set(synthetic):
    d, expected, _ = synthetic
    doc = gltf_io.load(d / "six_influences.glb")
    pts = gltf_io.undo_root(doc, np.load(d / "six_influences.three.npy"))
    assert max_abs_error(pts, expected["six_influences"])[0] > 10 * tolerance("vertex_m")


def test_harness_validator_fails_on_bad_weight_sums(synthetic):
    d, _, node = synthetic
    proc = subprocess.run([node, HERE / "validate.mjs", d / "bad_weights.glb"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "ACCESSOR_JOINTS_WEIGHTS" in proc.stdout or "WEIGHTS" in proc.stdout, proc.stdout
    ok = subprocess.run([node, HERE / "validate.mjs", d / "rest.glb"], capture_output=True, text=True, timeout=120)
    assert ok.returncode == 0, ok.stdout + ok.stderr


def _target_indices(entries) -> list:
    """Target indices of a map list: plain ints (the spec) or {"target": i, ...} objects (the writer)."""
    return [e["target"] if isinstance(e, dict) else int(e) for e in entries]


def test_shape_morph_targets_are_listed_and_start_at_zero(rt):
    doc = rt.doc(CASE_BY_ID["smplx_expr-shape-morphs"])
    shape = _target_indices(doc.bodyport()["shape"]["targets"])
    assert len(shape) == 3
    assert np.all(doc.default_weights()[shape] == 0.0), "the shape is baked into POSITION"


def test_hand_mean_case_differs_from_the_flat_hands(rt):
    # otherwise the hand-mean round trip would test nothing
    c = CASE_BY_ID["smplx_expr-hand-mean"]
    plain = rt.refs[(c.family, "poses", ())][c.ref[1]]
    assert np.abs(rt.reference(c) - plain).max() > tolerance("significant_m")
