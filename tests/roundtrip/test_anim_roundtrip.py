"""Animated glTF export round trip (issue 5): every output frame in Blender, three.js at the same keys.

Each animated export (`bodyport export --motion CLIP ...`) is compared with `bodyport pose` for
the same clip, rate and frames:
- Blender (full influence sets) at every key of the 30-fps cases, at a subset of the long one,
  with shape-key slider ranges widened; one case again WITHOUT widening, which must miss.
- three.js on `--max-influences 4` copies. Truncation changes the skinning, so `bodyport pose` is
  no reference there; the reference is a NumPy evaluation of the same file (node TRS from the
  animation at the key, morph weights from the weight track, glTF skinning), and that evaluator
  is itself checked against `bodyport pose` on the full-influence exports. three.js runs twice:
  morph weights from the file's track, and correctives recomputed by
  docs/three-corrective-driver.js from the bone quaternions. One truncated file also goes
  through Blender, so three.js is compared with a second client, not only with NumPy.
- Every export passes the Khronos validator with 0 errors and 0 warnings.
- A two-clip export has two named animations; the second one round-trips too.

Blender and three.js each run once for all cases (one process each, side by side), then the
validator. A missing tool FAILS the suite, never skips it.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import gltf_io  # noqa: E402
from test_gltf_roundtrip import _bodyport_bin, _check_bpy, _fixtures_module, _node, _numbers, _run  # noqa: E402
from test_gltf_roundtrip import assert_points, model_points  # noqa: E402
from tolerance import max_abs_error, tolerance  # noqa: E402

SOURCE_FRAMES = 240  # AMASS fixture clips: 2 s at 120 fps
MISS = 10.0  # a comparison that must fail misses by more than MISS × vertex_m
WEIGHT_TOL = tolerance("morph_weight")  # f32 weights against R − I of f32 quaternions
LARGE_ROTATION_FRAMES = 31  # 1 s at 30 fps, not resampled
WORST = {}  # comparison -> largest error over its keys, printed at the end of the session (-s)


# --------------------------------------------------------------------------------------
# Cases
# --------------------------------------------------------------------------------------


@dataclass
class Clip:
    """One animation of an export and the `bodyport pose` options that reproduce it."""

    motion: str  # fixture path key, or "large_rotation" (written by this suite)
    keys: object = None  # key indices to compare (None: every key)
    pose_betas_from: str = None  # the export bakes this clip's betas (multi-clip exports)


@dataclass
class AnimCase:
    id: str
    model: str  # fixture path key
    dmpl: bool
    clips: list  # Clip per animation, in --motion order
    args: list  # export and pose options (rate, frames)
    blender_fps: int  # scene rate: keys land on whole frames (or subframes, see blender_eval.py)
    rate: float  # output frame rate: key k is at k / rate
    max4: bool = True  # also export a --max-influences 4 copy for three.js
    blender_max4: bool = False  # ... and evaluate that copy in Blender too
    unwidened: bool = False  # Blender again, with the importer's slider ranges kept
    source_frames: int = SOURCE_FRAMES
    blender_anims: tuple = (0,)  # which animations Blender evaluates
    three_anim: int = 0  # which animation three.js evaluates


NATIVE_KEYS = tuple(range(0, 120, 8)) + (119,)
TWO_CLIP_KEYS = (0, 9, 19, 29)

CASES = [
    AnimCase("smplh_dmpl-120to30fps", "amass_smplh_model", True, [Clip("clip_smplh")], ["--fps", "30"], 30, 30.0, blender_max4=True),
    AnimCase("smplx_expr-120to30fps", "smplx_npz", False, [Clip("clip_smplx")], ["--fps", "30"], 30, 30.0),
    # not resampled: the clip's own 120.00004577 fps, keys between Blender's whole frames
    AnimCase("smplh_dmpl-native-120fps", "amass_smplh_model", True, [Clip("clip_smplh", NATIVE_KEYS)], ["--frames", "0:120"], 120, 120.00004577636719),
    # rest pose at the first key, then joints turned up to 166°: correctives down to −1.9
    AnimCase("smplh-large-rotation", "amass_smplh_model", False, [Clip("large_rotation")], [], 30, 30.0, unwidened=True,
             source_frames=LARGE_ROTATION_FRAMES),  # fmt: skip
    AnimCase(
        "smplh_dmpl-two-clips", "amass_smplh_model", True,
        [Clip("clip_smplh", TWO_CLIP_KEYS), Clip("clip_smplh_bytes", TWO_CLIP_KEYS, pose_betas_from="clip_smplh")],
        ["--fps", "30", "--frames", "0:30"], 30, 30.0, blender_anims=(0, 1), three_anim=1,
    ),  # fmt: skip
]
CASE_BY_ID = {c.id: c for c in CASES}
MAX4_CASES = [c.id for c in CASES if c.max4]
CLIP_REFS = [(c.id, a) for c in CASES for a in range(len(c.clips))]


def _large_rotation_clip(path: Path, betas) -> None:
    """AMASS SMPL-H clip at 30 fps: rest at frame 0, then three joints turn far, linearly."""
    n = LARGE_ROTATION_FRAMES
    ramp = np.linspace(0.0, 1.0, n)[:, None]
    poses = np.zeros((n, 52, 3))
    for joint, axis, angle in [(18, (0.0, 1.0, 0.3), 2.6), (5, (1.0, 0.0, 0.0), 2.7), (16, (0.3, -0.5, 0.8), 2.9)]:
        poses[:, joint] = ramp * angle * np.asarray(axis) / np.linalg.norm(axis)
    trans = np.concatenate([np.zeros((n, 2)), 0.1 * ramp], axis=1)
    np.savez(
        path, poses=poses.reshape(n, -1), trans=trans, betas=np.asarray(betas), dmpls=np.zeros((n, 8)),
        mocap_framerate=np.array(30.0), gender=np.array("male"),
    )  # fmt: skip


# --------------------------------------------------------------------------------------
# NumPy evaluation of a glTF file at an animation key
# --------------------------------------------------------------------------------------


class GltfEval:
    """Skinned, morphed vertex positions of a bodyport glTF at a key of one of its animations.

    glTF 2.0 semantics only: local TRS (animated channels at key k replace the node's values;
    LINEAR keys are exact at key times), global = parent · local, joint matrix = global(joint) ·
    inverseBind (the skinned mesh node is the identity at the scene root), morphs before
    skinning, every JOINTS_n/WEIGHTS_n set.
    """

    def __init__(self, doc: gltf_io.Gltf):
        self.doc = doc
        js = doc.json
        nodes = js["nodes"]
        self.parent = np.full(len(nodes), -1)
        for i, n in enumerate(nodes):
            for c in n.get("children", []):
                self.parent[c] = i
        self.order = []  # parents before children
        todo = list(js["scenes"][js.get("scene", 0)]["nodes"])
        while todo:
            i = todo.pop(0)
            self.order.append(i)
            todo.extend(nodes[i].get("children", []))
        mesh_node = doc.skinned_mesh_node()
        if not np.allclose(gltf_io.node_matrix(nodes[mesh_node]), np.eye(4)) or self.parent[mesh_node] != -1:
            raise ValueError(f"{doc.path}: the skinned mesh node must be an identity scene root")
        skin = js["skins"][nodes[mesh_node]["skin"]]
        self.joints = list(skin["joints"])
        self.ibm = doc.accessor(skin["inverseBindMatrices"]).reshape(-1, 4, 4).transpose(0, 2, 1)
        prim = doc.primitive()
        attrs = prim["attributes"]
        self.position = doc.accessor(attrs["POSITION"])
        n_v = len(self.position)
        self.skin_w = np.zeros((n_v, len(self.joints)))
        s = 0
        while f"JOINTS_{s}" in attrs:
            j = doc.accessor(attrs[f"JOINTS_{s}"])
            w = doc.accessor(attrs[f"WEIGHTS_{s}"])
            np.add.at(self.skin_w, (np.repeat(np.arange(n_v), j.shape[1]), j.ravel()), w.ravel())
            s += 1
        self.influence_sets = s
        rows, cols, vals = [], [], []
        for t, target in enumerate(prim.get("targets", [])):
            d = doc.accessor(target["POSITION"]).ravel()
            nz = np.flatnonzero(d)
            rows.append(nz)
            cols.append(np.full(len(nz), t))
            vals.append(d[nz])
        self.n_targets = len(prim.get("targets", []))
        self.morph = scipy.sparse.csr_matrix(
            (np.concatenate(vals or [[]]), (np.concatenate(rows or [[]]).astype(np.int64), np.concatenate(cols or [[]]).astype(np.int64))),
            shape=(3 * n_v, self.n_targets),
        )  # fmt: skip
        self.mesh_node = mesh_node
        self._tracks = {}

    def tracks(self, anim_index: int) -> dict:
        """(node, path) -> (times, outputs (keys, n)) of one animation."""
        if anim_index not in self._tracks:
            anim = self.doc.json["animations"][anim_index]
            out = {}
            for ch in anim["channels"]:
                sampler = anim["samplers"][ch["sampler"]]
                if sampler.get("interpolation", "LINEAR") != "LINEAR":
                    raise ValueError(f"{self.doc.path}: sampler {ch['sampler']} is {sampler['interpolation']}, not LINEAR")
                t = self.doc.accessor(sampler["input"])[:, 0]
                v = self.doc.accessor(sampler["output"])
                out[(ch["target"]["node"], ch["target"]["path"])] = (t, v.reshape(len(t), -1))
            self._tracks[anim_index] = out
        return self._tracks[anim_index]

    def weights_at(self, anim_index: int, k: int) -> np.ndarray:
        track = self.tracks(anim_index).get((self.mesh_node, "weights"))
        return track[1][k].copy() if track is not None else self.doc.default_weights()

    def rotation_at(self, anim_index: int, k: int, node: int) -> np.ndarray:
        track = self.tracks(anim_index).get((node, "rotation"))
        return track[1][k] if track is not None else np.asarray(self.doc.json["nodes"][node].get("rotation", [0, 0, 0, 1]), float)

    def points(self, anim_index: int, k: int, weights=None) -> np.ndarray:
        """(V, 3) glTF scene positions at key k (weights: override the morph weights)."""
        nodes = self.doc.json["nodes"]
        tracks = self.tracks(anim_index)
        world = {}
        for i in self.order:
            n = dict(nodes[i])
            animated = {p: list(tracks[(i, p)][1][k]) for p in ("translation", "rotation", "scale") if (i, p) in tracks}
            if animated and "matrix" in n:
                raise ValueError(f"{self.doc.path}: node {i} has a matrix and an animation")
            n.update(animated)
            local = gltf_io.node_matrix(n)
            world[i] = local if self.parent[i] < 0 else world[self.parent[i]] @ local
        g = np.stack([world[j] @ ibm for j, ibm in zip(self.joints, self.ibm)])
        w = self.weights_at(anim_index, k) if weights is None else weights
        p = self.position + (self.morph @ w).reshape(-1, 3)
        m = (self.skin_w @ g.reshape(len(self.joints), 16)).reshape(-1, 4, 4)
        return np.einsum("vij,vj->vi", m[:, :3, :3], p) + m[:, :3, 3]


def corrective_weights_from_rotations(ev: GltfEval, anim_index: int, k: int) -> tuple:
    """(target indices, R − I entries of the joints' quaternions at key k) per the corrective map."""
    meta = ev.doc.bodyport()
    nodes = meta["jointNodes"]
    targets, values, rot = [], [], {}
    for e in meta["correctives"]["targets"]:
        if e["joint"] not in rot:
            rot[e["joint"]] = gltf_io.quat_to_matrix(ev.rotation_at(anim_index, k, nodes[e["joint"]]))
        r = rot[e["joint"]]
        targets.append(e["target"])
        values.append(r[e["row"], e["col"]] - (1.0 if e["row"] == e["col"] else 0.0))
    return np.asarray(targets, dtype=np.int64), np.asarray(values)


# --------------------------------------------------------------------------------------
# The session
# --------------------------------------------------------------------------------------


class AnimSession:
    """Exports, references and client outputs, computed once."""

    def __init__(self, work: Path):
        t0 = time.perf_counter()
        self.work = work
        self.bin = _bodyport_bin()
        self.node = _node()
        _check_bpy()
        self.timings = {}
        fx = _fixtures_module().generate(work / "fixtures", n_frames=SOURCE_FRAMES)
        self.fx = fx
        self.paths = dict(fx.paths)
        self.paths["large_rotation"] = work / "large_rotation_poses.npz"
        _large_rotation_clip(self.paths["large_rotation"], fx.clips["clip_smplh"]["betas"])
        self.timings["fixtures"] = time.perf_counter() - t0
        self._export()
        self._clients()
        self.timings["total"] = time.perf_counter() - t0
        print("\nanimation round-trip timings (s): " + ", ".join(f"{k} {v:.1f}" for k, v in self.timings.items()))

    # --- files ----------------------------------------------------------------------------

    def path(self, case: AnimCase, max4=False) -> Path:
        return self.work / "out" / f"{case.id}{'-max4' if max4 else ''}.glb"

    def model_args(self, case: AnimCase) -> list:
        args = [self.paths[case.model]]
        return args + (["--dmpl", self.paths["amass_dmpls"]] if case.dmpl else [])

    def _export(self):
        t0 = time.perf_counter()
        (self.work / "out").mkdir()
        jobs = []
        for c in CASES:
            motions = [a for clip in c.clips for a in ("--motion", self.paths[clip.motion])]
            base = [self.bin, "export", *self.model_args(c), *motions, *c.args]
            jobs.append(([*base, "-o", self.path(c)], f"export {c.id}"))
            if c.max4:
                jobs.append(([*base, "--max-influences", "4", "-o", self.path(c, True)], f"export {c.id} max4"))
        self.ref_paths = {}
        for cid, a in CLIP_REFS:
            c = CASE_BY_ID[cid]
            clip = c.clips[a]
            extra = []
            if clip.pose_betas_from:
                extra = [f"--betas={_numbers(self.fx.clips[clip.pose_betas_from]['betas'])}"]
            out = self.work / f"ref-{cid}-{a}.npy"
            self.ref_paths[(cid, a)] = out
            cmd = [self.bin, "pose", *self.model_args(c), "--motion", self.paths[clip.motion], *c.args, *extra, "-o", out]
            jobs.append((cmd, f"pose {cid} animation {a}"))
        with ThreadPoolExecutor(2) as ex:
            logs = list(ex.map(lambda j: _run(*j).stderr, jobs))
        self.export_logs = {what: log for (_, what), log in zip(jobs, logs)}
        self.refs = {}
        for key, out in self.ref_paths.items():
            r = np.load(out)
            assert r.dtype == np.float32 and r.ndim == 3, f"bodyport pose output {r.dtype} {r.shape}"
            self.refs[key] = r.astype(np.float64)
        self.docs = {}
        for c in CASES:
            self.docs[(c.id, False)] = gltf_io.load(self.path(c))
            if c.max4:
                self.docs[(c.id, True)] = gltf_io.load(self.path(c, True))
        self.timings["export+pose"] = time.perf_counter() - t0

    def keys(self, case: AnimCase, anim: int) -> list:
        k = case.clips[anim].keys
        return list(range(len(self.times(case, anim)))) if k is None else list(k)

    def times(self, case: AnimCase, anim: int, max4=False) -> np.ndarray:
        doc = self.docs[(case.id, max4)]
        an = doc.json["animations"][anim]
        return doc.accessor(an["samplers"][an["channels"][0]["sampler"]]["input"])[:, 0]

    # --- clients ----------------------------------------------------------------------------

    def _clients(self):
        t0 = time.perf_counter()
        out = self.work / "clients"
        out.mkdir()
        self.out = out
        blender, three = [], []
        self.blender_npy, self.three_npy = {}, {}
        for c in CASES:
            runs = [(False, a, True) for a in c.blender_anims]
            runs += [(True, 0, True)] if c.blender_max4 else []
            runs += [(False, 0, False)] if c.unwidened else []
            for max4, a, widen in runs:
                key = (c.id, max4, a, widen)
                npy = out / f"{c.id}{'-max4' if max4 else ''}-a{a}{'' if widen else '-unwidened'}.blender.npy"
                self.blender_npy[key] = npy
                blender.append({"glb": str(self.path(c, max4)), "out_npy": str(npy), "keyframes": self.keys(c, a),
                                "animation": a, "fps": c.blender_fps, "widen_sliders": widen, "id": "/".join(map(str, key))})  # fmt: skip
            if c.max4:
                a = c.three_anim
                t = self.times(c, a, max4=True)
                npy, drv = out / f"{c.id}-a{a}.three.npy", out / f"{c.id}-a{a}.three_driven.npy"
                self.three_npy[c.id] = (npy, drv)
                three.append({"glb": str(self.path(c, True)), "out_npy": str(npy), "out_driven_npy": str(drv),
                              "times": [float(t[k]) for k in self.keys(c, a)], "animation": a})  # fmt: skip
        (out / "blender_cases.json").write_text(json.dumps(blender))
        (out / "three_cases.json").write_text(json.dumps(three))
        self.blender_cases = blender
        # Blender, three.js and the validator at once: single-threaded each, they share the 2 cores
        files = [self.path(c) for c in CASES] + [self.path(c, True) for c in CASES if c.max4]
        self.logs, self.exit = {}, {}
        self._run_parallel({
            "blender": [sys.executable, HERE / "blender_eval.py", out / "blender_cases.json", out / "blender_report.json"],
            "three": [self.node, HERE / "three_eval.mjs", out / "three_cases.json", out / "three_report.json"],
            "validator": [self.node, HERE / "validate.mjs", "--json", out / "validation.json", *files],
        })  # fmt: skip
        for k in ("validation.json", "blender_report.json", "three_report.json"):
            if not (out / k).is_file():
                raise AssertionError(f"{k} not written; logs:\n" + "\n".join(f"--- {n}\n{v[-4000:]}" for n, v in self.logs.items()))
        self.validation = json.loads((out / "validation.json").read_text())
        reports = json.loads((out / "blender_report.json").read_text())
        self.blender = {bc["id"]: r for bc, r in zip(blender, reports)}
        self.three = {r["glb"]: r for r in json.loads((out / "three_report.json").read_text())}
        self.timings["clients"] = time.perf_counter() - t0

    def _run_parallel(self, procs: dict):
        started = {}
        for k, cmd in procs.items():
            p = subprocess.Popen([str(c) for c in cmd], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, stdin=subprocess.DEVNULL)
            started[k] = (p, time.perf_counter())
        for k, (p, t) in started.items():
            self.logs[k], _ = p.communicate(timeout=1200)
            self.exit[k] = p.returncode
            self.timings[k] = time.perf_counter() - t

    # --- results ----------------------------------------------------------------------------

    def blender_points(self, case: AnimCase, max4=False, anim=0, widen=True):
        key = (case.id, max4, anim, widen)
        r = self.blender.get("/".join(map(str, key)))
        assert r is not None and "error" not in r, f"Blender failed on {key}:\n{(r or {}).get('error')}\n{self.logs['blender'][-3000:]}"
        return np.load(self.blender_npy[key]), r

    def three_points(self, case: AnimCase, driven=False):
        r = self.three.get(str(self.path(case, True)))
        assert r is not None and "error" not in r, f"three.js failed on {case.id}:\n{(r or {}).get('error')}"
        return np.load(self.three_npy[case.id][1 if driven else 0]), r

    def evaluator(self, case: AnimCase, max4=False) -> GltfEval:
        key = ("eval", case.id, max4)
        if key not in self.docs:
            self.docs[key] = GltfEval(self.docs[(case.id, max4)])
        return self.docs[key]


@pytest.fixture(scope="session")
def anim(tmp_path_factory):
    yield AnimSession(tmp_path_factory.mktemp("anim_roundtrip"))
    print("\nanimation round-trip worst errors (m):\n" + "\n".join(f"  {v:.2e}  {k}" for k, v in WORST.items()))


def _note(what: str, err: float) -> float:
    WORST[what] = max(WORST.get(what, 0.0), err)
    return err


def _ref_frames(anim: AnimSession, case: AnimCase, a: int, keys) -> np.ndarray:
    return anim.refs[(case.id, a)][list(keys)]


def _compare_keys(doc, pts, ref, keys, what, check_dropped=None):
    """Every key within vertex_m of the reference (pts (K, N, 3) glTF scene, ref (K, V, 3) model)."""
    n = doc.bodyport()["modelVertices"]
    assert pts.shape[0] == ref.shape[0] == len(keys), f"{what}: {pts.shape[0]} evaluated keys, {ref.shape[0]} reference frames"
    worst = 0.0
    for i, k in enumerate(keys):
        mp, src = model_points(doc, pts[i], n)
        if check_dropped is not None:
            assert int(np.isnan(mp).any(1).sum()) == check_dropped
        worst = max(worst, _note(what, assert_points(mp, ref[i][src], f"{what} (key {k})")))
    return worst


# --------------------------------------------------------------------------------------
# The case list and the files themselves
# --------------------------------------------------------------------------------------


def test_cases_cover_the_issue():
    by = {c.id: c for c in CASES}
    resampled = [c for c in CASES if "--fps" in c.args and c.source_frames >= 120]
    assert any(c.dmpl and "smplh" in c.model for c in resampled), "SMPL-H + DMPL clip resampled 120 → 30 fps"
    assert any(c.model == "smplx_npz" for c in resampled), "SMPL-X + expression clip resampled 120 → 30 fps"
    assert any("--fps" not in c.args and c.source_frames >= 120 for c in CASES), "a clip at its own rate"
    assert any(c.unwidened for c in CASES), "a case that shows the slider widening matters"
    assert any(len(c.clips) == 2 and 1 in c.blender_anims and c.three_anim == 1 for c in CASES), "a two-clip export"
    assert all(c.max4 for c in by.values()), "every case also goes through three.js"


@pytest.mark.parametrize("case_id", [c.id for c in CASES])
def test_animations_have_one_linear_key_per_output_frame_from_zero(anim, case_id):
    case = CASE_BY_ID[case_id]
    for max4 in (False, True) if case.max4 else (False,):
        doc = anim.docs[(case_id, max4)]
        anims = doc.json.get("animations", [])
        names = [Path(anim.paths[c.motion]).name.removesuffix(".npz") for c in case.clips]
        assert [a.get("name") for a in anims] == names, "one animation per --motion, named after the clip"
        meta = doc.bodyport()
        root = meta["jointNodes"][0]
        for a, an in enumerate(anims):
            ref = anim.refs[(case_id, a)]
            channels = {(ch["target"]["node"], ch["target"]["path"]): an["samplers"][ch["sampler"]] for ch in an["channels"]}
            assert all(s.get("interpolation", "LINEAR") == "LINEAR" for s in channels.values())
            assert {(n, "rotation") for n in meta["jointNodes"]} <= set(channels), "a rotation track for every joint"
            assert (root, "translation") in channels, "root translation track"
            assert (doc.skinned_mesh_node(), "weights") in channels, "morph-weight track"
            t = anim.times(case, a, max4)
            assert len(t) == ref.shape[0], f"animation {a}: {len(t)} keys, `bodyport pose` gives {ref.shape[0]} frames"
            assert t[0] == 0.0, "animation times start at 0"
            err = np.abs(t - np.arange(len(t)) / case.rate).max()
            assert err < tolerance("f32_rel") * max(1.0, t[-1]), f"animation {a}: key times are not k / {case.rate} (off by {err:.2e} s)"
            for s in channels.values():
                assert doc.accessor(s["input"])[:, 0].tolist() == t.tolist(), "every channel keys the same times"


@pytest.mark.parametrize("path_id", [f"{c.id}{m}" for c in CASES for m in ("", "-max4")])
def test_animated_export_passes_khronos_validator(anim, path_id):
    path = anim.work / "out" / f"{path_id}.glb"
    report = anim.validation.get(str(path))
    assert report is not None, f"no validator report for {path_id}:\n{anim.logs['validator'][-3000:]}"
    issues = report["issues"]
    bad = [f"{m['code']} at {m.get('pointer')}: {m['message']}" for m in issues["messages"] if m["severity"] <= 1]
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, f"{path_id}: " + "\n".join(bad[:20])
    assert report["info"]["animationCount"] == len(CASE_BY_ID[path_id.removesuffix("-max4")].clips)
    n = report["info"]["maxInfluences"]
    assert n == 4 if path_id.endswith("-max4") else n > 4, f"maxInfluences {n}"


@pytest.mark.parametrize("case_id", [c.id for c in CASES])
def test_file_corrective_weights_are_r_minus_i_of_the_file_quaternions(anim, case_id):
    # what the three.js driver relies on, checked on the file itself at every key
    case = CASE_BY_ID[case_id]
    ev = anim.evaluator(case)
    assert ev.doc.bodyport()["correctives"]["targets"], "SMPL-family exports carry correctives"
    for a in range(len(case.clips)):
        worst = 0.0
        for k in range(len(anim.times(case, a))):
            targets, expected = corrective_weights_from_rotations(ev, a, k)
            worst = max(worst, float(np.abs(ev.weights_at(a, k)[targets] - expected).max()))
        assert worst < WEIGHT_TOL, f"animation {a}: weight track differs from R − I of the rotation track by {worst:.2e}"


def test_two_clip_export_animates_each_clip_with_its_own_coefficients(anim):
    # the second animation is a different clip: it must not repeat the first one's keys
    case = CASE_BY_ID["smplh_dmpl-two-clips"]
    ev = anim.evaluator(case)
    w0 = np.stack([ev.weights_at(0, k) for k in TWO_CLIP_KEYS])
    w1 = np.stack([ev.weights_at(1, k) for k in TWO_CLIP_KEYS])
    assert np.abs(w0 - w1).max() > tolerance("significant_m")
    r0, r1 = (_ref_frames(anim, case, a, TWO_CLIP_KEYS) for a in (0, 1))
    assert np.abs(r0 - r1).max() > tolerance("significant_m"), "the two clips' references must differ, or animation 1 proves nothing"
    log = anim.export_logs[f"export {case.id}"]
    assert "different betas" in log, f"the clips' betas differ: the export should say which shape it baked:\n{log}"


@pytest.mark.parametrize(
    "case_id,key,clip_key,frame_of_key",
    [("smplx_expr-120to30fps", "expression_targets", "expression", lambda k: 4 * k),  # 30 fps from exactly 120
     ("smplh_dmpl-native-120fps", "dmpl", "dmpls", lambda k: k)],
)  # fmt: skip
def test_coefficient_weights_and_joint_tracks_follow_the_clip(anim, case_id, key, clip_key, frame_of_key):
    # the pose reference comes from bodyport too: check the animated coefficients against the clip itself
    case = CASE_BY_ID[case_id]
    ev = anim.evaluator(case)
    meta = ev.doc.bodyport()
    entries = meta[key]["targets"] if isinstance(meta[key], dict) else meta[key]
    coeffs = np.asarray(anim.fx.clips[case.clips[0].motion][clip_key])
    assert len(entries) >= coeffs.shape[1], f"{len(entries)} {key} targets for {coeffs.shape[1]} clip coefficients"
    worst = 0.0
    for k in range(len(anim.times(case, 0))):
        w = ev.weights_at(0, k)
        want = np.zeros(len(entries))
        want[: coeffs.shape[1]] = coeffs[frame_of_key(k)]
        got = np.array([w[e["target"]] for e in sorted(entries, key=lambda e: e["component"])])
        worst = max(worst, float(np.abs(got - want).max()))
    assert worst < WEIGHT_TOL, f"{case_id}: {key} weights differ from the clip's {clip_key} by {worst:.2e}"
    # the coefficients move the joints: more than the root carries a translation track
    moved = [n for (n, p) in ev.tracks(0) if p == "translation" and n != meta["jointNodes"][0]]
    assert moved, "joints moved by the per-frame coefficients need translation tracks"


def test_large_rotation_clip_drives_correctives_outside_unit_range_from_zero(anim):
    # the importer widens a shape key's slider range from its first key only: here every
    # corrective starts at 0, so any value below 0 later is outside the range it gets
    case = CASE_BY_ID["smplh-large-rotation"]
    ev = anim.evaluator(case)
    targets = np.asarray([e["target"] for e in ev.doc.bodyport()["correctives"]["targets"]])
    first = ev.weights_at(0, 0)[targets]
    track = np.stack([ev.weights_at(0, k)[targets] for k in range(LARGE_ROTATION_FRAMES)])
    assert np.abs(first).max() == 0.0, "the clip starts at the rest pose"
    assert track.min() < -1.5, f"most negative corrective weight {track.min():.3f}"


# --------------------------------------------------------------------------------------
# Blender
# --------------------------------------------------------------------------------------


BLENDER_RUNS = [(c.id, a) for c in CASES for a in c.blender_anims]


@pytest.mark.parametrize("case_id,a", BLENDER_RUNS)
def test_blender_matches_bodyport_pose_at_every_compared_key(anim, case_id, a):
    case = CASE_BY_ID[case_id]
    doc = anim.docs[(case_id, False)]
    pts, info = anim.blender_points(case, anim=a)
    keys = anim.keys(case, a)
    if case.clips[a].keys is None:
        assert len(keys) == len(anim.times(case, a)) >= 31, "30-fps cases: every output frame"
    assert info["animation"] == a and info["activated_blocks"] >= 2, info  # armature + shape keys
    assert info["max_key_value_minus_track"] <= WEIGHT_TOL, info
    _compare_keys(doc, pts, _ref_frames(anim, case, a, keys), keys, f"{case_id} animation {a}: Blender vs bodyport pose",
                  check_dropped=info["dropped_vertices"])  # fmt: skip


def test_blender_without_slider_widening_clamps_the_correctives_and_misses(anim):
    case = CASE_BY_ID["smplh-large-rotation"]
    doc = anim.docs[(case.id, False)]
    pts, info = anim.blender_points(case, widen=False)
    assert not info["widened"]
    assert [0.0, 1.0] in info["import_slider_ranges"], f"importer ranges {info['import_slider_ranges']}"
    assert info["max_key_value_minus_track"] > 0.5, "the importer's ranges should clamp the negative correctives"
    keys = anim.keys(case, 0)
    ref = _ref_frames(anim, case, 0, keys)
    n = doc.bodyport()["modelVertices"]
    errs = []
    for i in range(len(keys)):
        mp, src = model_points(doc, pts[i], n)
        ok = ~np.isnan(mp).any(1)
        errs.append(max_abs_error(mp[ok], ref[i][src][ok])[0])
    assert errs[0] <= tolerance("vertex_m"), "the first key (rest) is unaffected"
    _note(f"{case.id}: Blender WITHOUT slider widening vs bodyport pose (must miss)", max(errs))
    assert max(errs) > MISS * tolerance("vertex_m"), f"clamped evaluation misses by only {max(errs):.2e} m"


# --------------------------------------------------------------------------------------
# three.js on the 4-influence copies
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("case_id,a", CLIP_REFS)
def test_numpy_evaluation_of_the_file_matches_bodyport_pose(anim, case_id, a):
    # the reference the truncated files are compared with must itself agree with bodyport pose
    case = CASE_BY_ID[case_id]
    ev = anim.evaluator(case)
    assert ev.influence_sets == 2, "the full export carries JOINTS_1/WEIGHTS_1"
    keys = anim.keys(case, a)
    pts = np.stack([ev.points(a, k) for k in keys])
    _compare_keys(ev.doc, pts, _ref_frames(anim, case, a, keys), keys, f"{case_id} animation {a}: NumPy vs bodyport pose")


def _numpy_keys(anim, case, max4=True):
    ev = anim.evaluator(case, max4)
    assert ev.influence_sets == (1 if max4 else 2)
    a = case.three_anim
    keys = anim.keys(case, a)
    return ev, keys, np.stack([ev.points(a, k) for k in keys])


def _compare_points(doc, actual, expected, keys, what):
    n = doc.bodyport()["modelVertices"]
    assert actual.shape == expected.shape, f"{what}: shape {actual.shape} vs {expected.shape}"
    for i, k in enumerate(keys):
        got = model_points(doc, actual[i], n)[0]
        assert not np.isnan(got).any(), f"{what}: NaN at key {k}"
        exp = model_points(doc, expected[i], n)[0]
        _note(what, assert_points(got, exp, f"{what} (key {k})"))


@pytest.mark.parametrize("case_id", MAX4_CASES)
def test_three_matches_numpy_on_four_influence_export_with_file_weights(anim, case_id):
    case = CASE_BY_ID[case_id]
    ev, keys, ref = _numpy_keys(anim, case)
    pts, info = anim.three_points(case)
    assert info["animation"] == case.three_anim
    assert info["clip"] == ev.doc.json["animations"][case.three_anim]["name"]
    _compare_points(ev.doc, pts, ref, keys, f"{case_id} animation {case.three_anim}: three.js (file weights) vs NumPy")


@pytest.mark.parametrize("case_id", MAX4_CASES)
def test_three_matches_numpy_with_correctives_driven_from_bone_quaternions(anim, case_id):
    case = CASE_BY_ID[case_id]
    ev, keys, ref = _numpy_keys(anim, case)
    pts, info = anim.three_points(case, driven=True)
    assert info["driven_targets"] == len(ev.doc.bodyport()["correctives"]["targets"]) > 0
    assert info["max_driven_minus_file_weight"] < WEIGHT_TOL, info
    _compare_points(ev.doc, pts, ref, keys, f"{case_id} animation {case.three_anim}: three.js (driven) vs NumPy")


def test_zeroed_correctives_would_miss_so_the_driven_run_computed_them(anim):
    # three_eval.mjs zeroes the file's corrective weights before the driver runs; here the
    # NumPy evaluation with them zeroed misses: a driver that left them would fail above
    case = CASE_BY_ID["smplh-large-rotation"]
    ev, keys, ref = _numpy_keys(anim, case)
    a, k = case.three_anim, keys[-1]
    w = ev.weights_at(a, k)
    w[[e["target"] for e in ev.doc.bodyport()["correctives"]["targets"]]] = 0.0
    assert max_abs_error(ev.points(a, k, weights=w), ref[-1])[0] > MISS * tolerance("vertex_m")


def test_three_matches_blender_on_a_four_influence_export(anim):
    case = next(c for c in CASES if c.blender_max4)
    doc = anim.docs[(case.id, True)]
    b, info = anim.blender_points(case, max4=True)
    t, _ = anim.three_points(case)
    assert case.three_anim == 0 and b.shape == t.shape
    keys = anim.keys(case, 0)
    n = doc.bodyport()["modelVertices"]
    for i, k in enumerate(keys):
        bm = model_points(doc, b[i], n)[0]
        tm = model_points(doc, t[i], n)[0]
        _note(f"{case.id}: three.js vs Blender", assert_points(tm, np.where(np.isnan(bm), tm, bm), f"{case.id}: three.js vs Blender (key {k})"))
    # and truncation does change the skinning: bodyport pose is no reference here
    ref = _ref_frames(anim, case, 0, keys)
    mp, src = model_points(doc, t[len(keys) // 2], n)
    assert max_abs_error(mp, ref[len(keys) // 2][src])[0] > MISS * tolerance("vertex_m")
