"""Acceptance tests of the Blender add-on (issues 9 and 11), headless bpy 5.0.1, against `bodyport pose`.

Three Blender processes for the whole suite (importing bpy costs seconds):
- "zip": the add-on installed from the built zip and enabled; every family's export imported;
- "main": the add-on from addons/ on sys.path: live correctives, set_shape, load_clip,
  FBX presets, the slider-range repair; saves a .blend;
- "reopen": that .blend opened in a fresh process without the add-on, script auto-run off.
Each process runs a task list (blender_worker.py) and saves evaluated points; the tests here
compare them at the shared tolerance. A missing tool fails the suite, never skips it.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
from test_gltf_roundtrip import _bodyport_bin, _check_bpy, _fixtures_module, _numbers, _run  # noqa: E402
from tolerance import max_abs_error, tolerance  # noqa: E402

MAKEHUMAN = REPO / "samples" / "makehuman.npz"
MISS = 10.0  # a comparison that must fail misses by more than MISS × vertex_m
N_POSES = 2
FBX_FRAMES = (0, 10)  # every 10th frame of an 11-frame clip
CLIP_CASES = {  # id -> (model key, dmpl, clip key, fps or None, frames); grouped by model (one import each)
    "smplx_expr-120to30": ("smplx_npz_v10", False, "clip_smplx", 30.0, (0, 6)),
    "smplh_dmpl-120to30": ("amass_smplh_model", True, "clip_smplh", 30.0, (0, 6)),
    "smplh_dmpl-native": ("amass_smplh_model", True, "clip_smplh", None, (0, 6)),
    "smplh_dmpl-29.97": ("amass_smplh_model", True, "clip_smplh", 29.97, (0, 6)),
}
# preset -> (armature world scale after re-import, the file's UnitScaleFactor: cm per unit)
FBX_PRESETS = {"unreal": (1.0, 1.0), "unity": (1.0, 100.0), "blender": (1.0, 1.0)}
MANO_BASIS = 135  # not a tolerance: the synthetic MANO's 15 × 9 pose features, its full rank
BIG_FACTOR = 4.0  # not a tolerance: test 9 scales one basis row by this (a power of two: exact)
WALK_BASIS, WALK_FRAMES = 32, 6  # not a tolerance: the sample's basis size and clip frames


class Suite:
    def __init__(self, work: Path):
        t0 = time.perf_counter()
        self.work = work
        self.bin = _bodyport_bin()
        _check_bpy()
        fx = _fixtures_module().generate(work / "fixtures", n_frames=48)
        self.p = fx.paths
        self.timings = {"fixtures": time.perf_counter() - t0}
        self.rng = np.random.default_rng(9)
        self.zip = Path(_run([sys.executable, REPO / "addons" / "build.py", work / "dist"], "addons/build.py").stdout.strip())
        self.refs = {}
        self._prepare()
        self.timings["prepare"] = time.perf_counter() - t0
        self._blender()
        self.timings["total"] = time.perf_counter() - t0
        print("\naddon suite timings (s): " + ", ".join(f"{k} {v:.1f}" for k, v in self.timings.items()))

    def out(self, name):
        return str(self.work / name)

    def pose_ref(self, key, model, args):
        """`bodyport pose MODEL ARGS` -> (frames, V, 3) vertices and (frames, K, 3) joints."""
        self.jobs.append(([self.bin, "pose", model, *args, "-o", self.out(f"{key}.ref.npy"), "--joints", self.out(f"{key}.refj.npy")], key))
        self.refs[key] = (self.out(f"{key}.ref.npy"), self.out(f"{key}.refj.npy"))

    def ref(self, key):
        v, j = self.refs[key]
        return np.load(v).astype(np.float64), np.load(j).astype(np.float64)

    def _prepare(self):
        p, b = self.p, self.bin
        dm = ["--dmpl", str(p["amass_dmpls"])]
        self.jobs = []
        # 1: every family's export
        self.family = {
            "smpl": (p["smpl_npz"], []),
            "smplh_dmpl": (p["amass_smplh_model"], dm),
            "smplx_expr": (p["smplx_npz_v10"], ["--expression-morphs", "all", "--expression=0.5,-0.3"]),
            "mano": (p["mano_pkl"], []),
            "makehuman": (MAKEHUMAN, []),
        }
        for fam, (model, args) in self.family.items():
            self.jobs.append(([b, "export", model, *args, "-o", self.out(f"{fam}.glb")], f"export {fam}"))
            self.pose_ref(f"rest-{fam}", model, [a for a in args if a not in ("--expression-morphs", "all")])
        # 2/3: poses on SMPL-X (486 correctives)
        self.k_smplx = 55
        poses = 0.4 * self.rng.normal(size=(N_POSES, self.k_smplx, 3))
        poses[:, 18] = [1.9, 0.3, -0.4]  # an elbow far past 90°: corrective weights near -2
        self.trans = [0.1, -0.05, 0.2]
        for i in range(N_POSES):
            np.save(self.out(f"pose{i}.npy"), poses[i].reshape(1, -1))
            self.pose_ref(f"pose{i}", p["smplx_npz_v10"], ["--pose", self.out(f"pose{i}.npy"), f"--trans={_numbers(self.trans)}"])
        # 4: shape and expression, then a pose
        self.betas = 1.5 * self.rng.normal(size=10)
        self.expr = 1.5 * self.rng.normal(size=10)
        self.pose_ref("shape", p["smplx_npz_v10"], [f"--betas={_numbers(self.betas)}", f"--expression={_numbers(self.expr)}",
                                                    "--pose", self.out("pose1.npy"), f"--trans={_numbers(self.trans)}"])  # fmt: skip
        # 5: clips
        for cid, (model, dmpl, clip, fps, (a, z)) in CLIP_CASES.items():
            args = ["--motion", p[clip], "--frames", f"{a}:{z}", *(dm if dmpl else []), *([f"--fps={fps!r}"] if fps else [])]
            self.pose_ref(f"clip-{cid}", p[model], args)
        # 6: FBX from a 30 fps clip
        self.pose_ref("fbx", p["amass_smplh_model"], ["--motion", p["clip_smplh"], "--fps", "30", "--frames", "0:11", *dm])
        # 7: an animated export for the slider test
        self.jobs.append(([b, "export", p["amass_smplh_model"], *dm, "--motion", p["clip_smplh"], "--fps", "30", "--frames", "0:8",
                           "-o", self.out("anim.glb")], "export anim"))  # fmt: skip
        self.pose_ref("anim", p["amass_smplh_model"], [*dm, "--motion", p["clip_smplh"], "--fps", "30", "--frames", "0:8"])
        ntsc = ["--motion", p["clip_smplh"], "--fps=29.97", "--frames", "0:4"]
        self.jobs.append(([b, "export", p["amass_smplh_model"], *dm, *ntsc, "-o", self.out("anim2997.glb")], "export 29.97"))
        self.pose_ref("anim2997", p["amass_smplh_model"], [*dm, *ntsc])
        # 8 (issue 11): corrective-basis avatars. MANO with a basis at its full rank is the full
        # correctives (so `bodyport pose` is the reference); the sample walking with a truncated
        # basis carries bodyport's own weight track to play against the live drivers
        self.jobs.append(([b, "export", p["mano_pkl"], "--corrective-basis", str(MANO_BASIS), "-o", self.out("mano_basis.glb")],
                          "export mano basis"))  # fmt: skip
        self.mano_trans = [0.02, -0.01, 0.03]
        for i in range(N_POSES):
            np.save(self.out(f"mano_pose{i}.npy"), 0.6 * self.rng.normal(size=(1, 16 * 3)))
            self.pose_ref(f"mano{i}", p["mano_pkl"], ["--pose", self.out(f"mano_pose{i}.npy"), f"--trans={_numbers(self.mano_trans)}"])
        self.jobs.append(([b, "export", "--motion", REPO / "samples" / "makehuman_walk.npz", "--frames", f"0:{WALK_FRAMES}",
                           "--corrective-basis", str(WALK_BASIS), "-o", self.out("walk_basis.glb")], "export walk basis"))  # fmt: skip
        with ThreadPoolExecutor(2) as ex:
            list(ex.map(lambda j: _run(*j), self.jobs))
        # 9: a basis weight beyond Blender's ±10 slider limit (a copy of the MANO basis file with
        # one row of A ×4 and its target's deltas ÷4: the same mesh for every pose), posed where
        # that weight is largest; the reference is the model itself
        self.jobs = []
        self.big = _scale_basis_row(self.out("mano_basis.glb"), self.out("mano_basis_x4.glb"), BIG_FACTOR)
        np.save(self.out("mano_extreme.npy"), self.big["pose"].reshape(1, -1))
        self.pose_ref("mano_extreme", p["mano_pkl"], ["--pose", self.out("mano_extreme.npy")])
        for j in self.jobs:
            _run(*j)

    def _tasks_zip(self):
        tasks = []
        for fam in self.family:
            tasks += [{"op": "reset"}, {"op": "import", "id": fam, "path": self.out(f"{fam}.glb")},
                      {"op": "eval", "id": fam, "out": self.out(f"zip-{fam}.npy")}]  # fmt: skip
        tasks.append({"op": "operators", "path": self.out("smpl.glb")})
        return {"addon": "zip", "zip": str(self.zip), "user_dir": self.out("blender_user"), "tasks": tasks}

    def _tasks_main(self):
        p = self.p
        joints = json.loads(_run([self.bin, "info", p["smplx_npz_v10"], "--json"], "info").stdout)["joint_names"]
        self.smplx_joints = joints
        t = [{"op": "reset"}, {"op": "import", "id": "x", "path": str(p["smplx_npz_v10"])}, {"op": "drivers", "id": "x"}]
        for i in range(N_POSES):
            pose = self.out(f"pose{i}.npy")
            t += [
                {"op": "set_pose", "id": "x", "pose": pose, "trans": self.trans}, {"op": "eval", "id": "x", "out": self.out(f"live-set{i}.npy")},
                {"op": "live", "id": "x", "on": False}, {"op": "eval", "id": "x", "out": self.out(f"off{i}.npy")},
                {"op": "live", "id": "x", "on": True}, {"op": "hand_pose", "id": "x", "pose": pose, "trans": self.trans, "joints": joints},
                {"op": "eval", "id": "x", "out": self.out(f"live-hand{i}.npy")},
            ]  # fmt: skip
        t += [{"op": "save", "path": self.out("avatar.blend")}]
        t += [{"op": "set_shape", "id": "x", "betas": self.betas.tolist(), "expression": self.expr.tolist()},
              {"op": "set_pose", "id": "x", "pose": self.out("pose1.npy"), "trans": self.trans},
              {"op": "eval", "id": "x", "out": self.out("shape.npy")}]  # fmt: skip
        current = None
        for cid, (model, dmpl, clip, fps, (a, z)) in CLIP_CASES.items():
            if model != current:  # one avatar takes several clips: load_clip replaces the keys
                t += [{"op": "reset"}, {"op": "import", "id": model, "path": str(p[model]), "dmpl": str(p["amass_dmpls"]) if dmpl else None}]
                current = model
            t += [{"op": "load_clip", "id": model, "clip": str(p[clip]), "fps": fps, "frames": [a, z],
                   "head": "head", "feet": ["left_foot", "right_foot"]},
                  {"op": "eval", "id": model, "frames": list(range(z - a)), "out": self.out(f"clip-{cid}.npy")}]  # fmt: skip
        assert current == "amass_smplh_model"  # the FBX avatar is the last clip case's
        t += [{"op": "load_clip", "id": "amass_smplh_model", "clip": str(p["clip_smplh"]), "fps": 30.0, "frames": [0, 11], "world_up": "y"}]  # fmt: skip
        for preset in FBX_PRESETS:
            t += [{"op": "export_fbx", "id": "amass_smplh_model", "path": self.out(f"{preset}.fbx"), "preset": preset}]
        for preset in FBX_PRESETS:
            t += [{"op": "import_fbx", "path": self.out(f"{preset}.fbx"), "frames": list(FBX_FRAMES), 
                   "n_verts": 6890, "out": self.out(f"fbx-{preset}.npy")}]  # fmt: skip
        t += [{"op": "plain_import", "id": "plain", "path": self.out("anim.glb"), "fps": 30},
              {"op": "eval", "id": "plain", "frames": list(range(8)), "out": self.out("plain.npy")},
              {"op": "reset"}, {"op": "import", "id": "rep", "path": self.out("anim.glb"), "live": False},
              {"op": "eval", "id": "rep", "frames": list(range(8)), "out": self.out("repaired.npy")},
              {"op": "reset"}, {"op": "import", "id": "ntsc", "path": self.out("anim2997.glb")},
              {"op": "eval", "id": "ntsc", "frames": list(range(4)), "out": self.out("anim2997.npy")}]  # fmt: skip
        t += self._tasks_basis()
        for step in t:
            if step.get("op") == "eval" and step["id"] == "plain":
                step["frames"] = [f - 1 for f in range(8)]  # plain import keys from frame 0, frame_start is 1
        return {"addon": str(REPO / "addons"), "tasks": t}

    def _tasks_basis(self):
        """Issue 11: basis avatars posed by set_pose, by hand and by a clip; saved for reopen."""
        p, t = self.p, []
        self.mano_joints = json.loads(_run([self.bin, "info", p["mano_pkl"], "--json"], "info").stdout)["joint_names"]
        t += [{"op": "reset"}, {"op": "import", "id": "mb", "path": self.out("mano_basis.glb")}, {"op": "drivers", "id": "mb"}]
        for i in range(N_POSES):
            pose = self.out(f"mano_pose{i}.npy")
            t += [
                {"op": "set_pose", "id": "mb", "pose": pose, "trans": self.mano_trans}, {"op": "eval", "id": "mb", "out": self.out(f"mb-set{i}.npy")},
                {"op": "live", "id": "mb", "on": False}, {"op": "drivers", "id": "mb"}, {"op": "eval", "id": "mb", "out": self.out(f"mb-off{i}.npy")},
                {"op": "live", "id": "mb", "on": True},
                {"op": "hand_pose", "id": "mb", "pose": pose, "trans": self.mano_trans, "joints": self.mano_joints},
                {"op": "eval", "id": "mb", "out": self.out(f"mb-hand{i}.npy")},
            ]  # fmt: skip
        t += [{"op": "save", "path": self.out("mano_basis.blend")}]
        frames = list(range(WALK_FRAMES))
        t += [{"op": "reset"}, {"op": "import", "id": "wk", "path": self.out("walk_basis.glb"), "live": False},
              {"op": "eval", "id": "wk", "frames": frames, "out": self.out("walk-keyed.npy")},
              {"op": "live", "id": "wk", "on": True}, {"op": "drivers", "id": "wk"},
              {"op": "eval", "id": "wk", "frames": frames, "out": self.out("walk-live.npy")}]  # fmt: skip
        t += [{"op": "reset"}, {"op": "import", "id": "big", "path": self.out("mano_basis_x4.glb")},
              {"op": "set_pose", "id": "big", "pose": self.out("mano_extreme.npy")},
              {"op": "eval", "id": "big", "out": self.out("big-live.npy")},
              {"op": "live", "id": "big", "on": False}, {"op": "eval", "id": "big", "out": self.out("big-off.npy")}]  # fmt: skip
        return t

    def _tasks_reopen(self):
        return {"addon": "none", "tasks": [
            {"op": "open", "path": self.out("avatar.blend"), "id": "x", "arm": self.arm_name},
            {"op": "drivers", "id": "x"},
            {"op": "hand_pose", "id": "x", "pose": self.out("pose0.npy"), "trans": self.trans, "joints": self.smplx_joints},
            {"op": "eval", "id": "x", "n_verts": 10475, "out": self.out("reopen0.npy")},
            {"op": "open", "path": self.out("mano_basis.blend"), "id": "mb", "arm": self.mano_arm},
            {"op": "drivers", "id": "mb"},
            {"op": "hand_pose", "id": "mb", "pose": self.out("mano_pose0.npy"), "trans": self.mano_trans, "joints": self.mano_joints},
            {"op": "eval", "id": "mb", "n_verts": 778, "out": self.out("reopen-mb0.npy")},
        ]}  # fmt: skip

    def _run_worker(self, name, spec):
        path = self.work / f"{name}.tasks.json"
        path.write_text(json.dumps(spec))
        rep = self.work / f"{name}.report.json"
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, HERE / "blender_worker.py", path, rep], capture_output=True, text=True,
                              stdin=subprocess.DEVNULL, timeout=1200)  # fmt: skip
        self.timings[name] = time.perf_counter() - t0
        report = json.loads(rep.read_text()) if rep.is_file() else {"error": proc.stderr[-4000:]}
        report["log"] = (proc.stdout + proc.stderr)[-3000:]
        report["exit"] = proc.returncode
        return report

    def _blender(self):
        main_spec = self._tasks_main()
        with ThreadPoolExecutor(2) as ex:
            zf = ex.submit(self._run_worker, "zip", self._tasks_zip())
            mf = ex.submit(self._run_worker, "main", main_spec)
            self.reports = {"zip": zf.result(), "main": mf.result()}
        main = self.reports["main"]
        self.arm_name = next((r["arm"] for r in main.get("tasks", []) if r["op"] == "import"), None)
        self.mano_arm = next((r["arm"] for r in main.get("tasks", []) if r["op"] == "import" and r["id"] == "mb"), None)
        ok = self.arm_name and self.mano_arm
        self.reports["reopen"] = self._run_worker("reopen", self._tasks_reopen()) if ok else {"error": "main failed"}

    def report(self, name):
        r = self.reports[name]
        assert "error" not in r and r["exit"] == 0, f"Blender process {name!r} failed:\n{r.get('error')}\n{r.get('log')}"
        return r

    def task(self, name, op, n=0):
        return [t for t in self.report(name)["tasks"] if t["op"] == op][n]

    def load(self, name):
        return np.load(self.out(name))


@pytest.fixture(scope="session")
def s(tmp_path_factory):
    return Suite(tmp_path_factory.mktemp("addon"))


def _close(actual, expected, what, key="vertex_m"):
    err, where = max_abs_error(actual, expected)
    tol = tolerance(key)
    assert err <= tol, f"{what}: max error {err:.3e} m > {key} {tol:.0e} at {where}"
    return err


# 1 -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("fam", ["smpl", "smplh_dmpl", "smplx_expr", "mano", "makehuman"])
def test_zip_installed_addon_imports_every_family(s, fam):
    r = s.report("zip")
    assert r["addon"] == "bl_ext.user_default.bodyport_blender" and "extensions" in r["addon_file"], r["addon_file"]
    imp = [t for t in r["tasks"] if t["op"] == "import"][list(s.family).index(fam)]
    info = json.loads(_run([s.bin, "info", s.family[fam][0], "--json"], "info").stdout)
    assert sorted(imp["bones"]) == sorted(info["joint_names"]), "bones are named after the model's joints"
    assert imp["mesh_parent"] == imp["arm"] and imp["has_map"]
    ref, _ = s.ref(f"rest-{fam}")
    _close(s.load(f"zip-{fam}.npy")[0], ref[0], f"{fam} rest pose after import")


def test_zip_installed_operators_and_panel(s):
    r = s.task("zip", "operators")
    assert r["import"] == ["FINISHED"] and r["active"] and r["live_off"] == ["FINISHED"], r
    assert r["live_flag"] is False and r["menu"], r


# 2 -----------------------------------------------------------------------------------------


def test_corrective_drivers_are_simple_expressions(s):
    d = s.task("main", "drivers")
    assert d["count"] == 486 and d["simple"] == 486 and d["valid"] == 486, d
    assert d["max_len"] < 256


@pytest.mark.parametrize("i", range(N_POSES))
def test_live_correctives_follow_set_pose_and_hand_edits(s, i):
    ref, _ = s.ref(f"pose{i}")
    live = _close(s.load(f"live-set{i}.npy")[0], ref[0], f"pose {i} via set_pose")
    _close(s.load(f"live-hand{i}.npy")[0], ref[0], f"pose {i} typed into the pose bones")
    off = s.load(f"off{i}.npy")[0]
    err_off, _ = max_abs_error(off, ref[0])
    assert err_off > MISS * tolerance("vertex_m"), f"correctives off should miss, error {err_off:.2e}"
    # off, the error is exactly the corrective displacement: live − off
    disp = s.load(f"live-set{i}.npy")[0] - off
    _close(ref[0] - off, disp, "error with correctives off vs the corrective displacement")
    print(f"pose {i}: live {live:.2e} m, correctives off {err_off:.2e} m")


# 3 -----------------------------------------------------------------------------------------


def test_saved_blend_stays_exact_without_the_addon_and_auto_run_off(s):
    r = s.report("reopen")
    opened = s.task("reopen", "open")
    assert opened["addon_modules"] == [] and opened["auto_exec"] is False, opened
    d = s.task("reopen", "drivers")
    assert d["count"] == 486 and d["simple"] == 486 and d["valid"] == 486, d
    ref, _ = s.ref("pose0")
    _close(s.load("reopen0.npy")[0], ref[0], "reopened .blend posed by hand")
    assert r["addon"] is None


# 4 -----------------------------------------------------------------------------------------


def test_set_shape_moves_the_mesh_and_the_joints(s):
    ref, refj = s.ref("shape")
    _close(s.load("shape.npy")[0], ref[0], "set_shape + set_pose vertices")
    _close(s.load("shape.joints.npy")[0], refj[0], "set_shape + set_pose joints", key="joint_m")


# 5 -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("cid", list(CLIP_CASES))
def test_load_clip_every_frame_matches_bodyport_pose(s, cid):
    ref, refj = s.ref(f"clip-{cid}")
    got = s.load(f"clip-{cid}.npy")
    assert got.shape == ref.shape, (got.shape, ref.shape)
    _close(got, ref, f"{cid} vertices, every frame")
    _close(s.load(f"clip-{cid}.joints.npy"), refj, f"{cid} joints, every frame", key="joint_m")
    info = [t for t in s.report("main")["tasks"] if t["op"] == "load_clip"][list(CLIP_CASES).index(cid)]
    fps = CLIP_CASES[cid][3] or 120.0
    assert abs(info["fps"] / info["fps_base"] - fps) < tolerance("f32_rel") * fps, info
    assert info["frame_range"][1] - info["frame_range"][0] + 1 == ref.shape[0]
    # AMASS content stands along +Z: the avatar is turned upright in Blender, head above feet
    assert info["world_up"] == "z" and info["head_z"] > max(info["feet_z"]) + 0.5 * info["height_z"], info
    if cid.endswith("29.97"):
        assert info["fps"] == 30 and info["fps_base"] != 1.0


# 6 -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("preset", list(FBX_PRESETS))
def test_fbx_preset_reimports_within_1e4(s, preset):
    info = [t for t in s.report("main")["tasks"] if t["op"] == "import_fbx"][list(FBX_PRESETS).index(preset)]
    joints = json.loads(_run([s.bin, "info", s.p["amass_smplh_model"], "--json"], "info").stdout)["joint_names"]
    assert sorted(info["bones"]) == sorted(joints), "no leaf bones, the model's joint names"
    assert abs(info["fps"] - 30.0) < tolerance("f32_rel"), info
    assert info["key_range"][1] - info["key_range"][0] == 10, info
    assert np.allclose(info["arm_scale"], FBX_PRESETS[preset][0]), info
    assert info["unit_scale_factor"] == FBX_PRESETS[preset][1], info
    ref, _ = s.ref("fbx")
    got = s.load(f"fbx-{preset}.npy")
    err = _close(got, ref[list(FBX_FRAMES)], f"FBX {preset} re-import, frames {FBX_FRAMES}", key="fbx_vertex_m")
    print(f"fbx {preset}: max error {err:.2e} m, armature scale {info['arm_scale']}")


# 7 -----------------------------------------------------------------------------------------


def test_slider_ranges_repaired_where_a_plain_import_clamps(s):
    ref, _ = s.ref("anim")
    plain, _ = max_abs_error(s.load("plain.npy"), ref)
    assert plain > MISS * tolerance("vertex_m"), f"the plain import should be off (clamped sliders), error {plain:.2e}"
    _close(s.load("repaired.npy"), ref, "import_avatar of the same animated file")
    print(f"plain import {plain:.3e} m")


def test_animated_import_at_a_fractional_rate_keys_every_frame(s):
    imp = next(t for t in s.report("main")["tasks"] if t["op"] == "import" and t["id"] == "ntsc")
    assert imp["fps"] == 30 and abs(30 / imp["fps_base"] - 29.97) < tolerance("f32_rel") and imp["frame_range"] == [0, 3], imp
    ref, _ = s.ref("anim2997")
    _close(s.load("anim2997.npy"), ref, "import_avatar of a 29.97 fps export, every frame")


# issue 14 point 4: expression morphs as an option of their own ------------------------------


@pytest.mark.parametrize("opt,count", [("none", 0), ("3", 3), ("all", 10)])
def test_export_expression_morphs_option_counts(s, opt, count, tmp_path):
    from bodyport_blender.io import bodymap, gltf

    out = tmp_path / f"e{opt}.glb"
    _run([s.bin, "export", s.p["smplx_npz_v10"], "--expression-morphs", opt, "--expression=0.4", "-o", out], "export")
    m = bodymap.read(gltf.load(out))
    names = [n for n in m.target_names if n.startswith("expression_")]
    assert names == [f"expression_{c:03}" for c in range(count)]
    assert len(m.correctives) == 486 and m.components("shape") == 0
    assert m.baked["expression"][0] == 0.4, "the given expression stays baked; targets are relative to it"
    for t in m.coeff_targets["expression"]:
        assert t.joint_offsets.shape == (55, 3) and np.abs(t.joint_offsets).max() > 0


def test_export_expression_morphs_refused_without_expression_components(s, tmp_path):
    proc = subprocess.run([str(s.bin), "export", str(s.p["smpl_npz"]), "--expression-morphs", "2", "-o", str(tmp_path / "x.glb")],
                          capture_output=True, text=True)  # fmt: skip
    assert proc.returncode != 0 and "expression components" in proc.stderr, proc.stderr
    assert not (tmp_path / "x.glb").exists()


# 8 (issue 11): live corrective-basis weights ------------------------------------------------


def _network_size(s, glb):
    from bodyport_blender.io import bodymap, drivers, gltf

    m = bodymap.read(gltf.load(glb))
    net = drivers.basis_network(m.basis.matrix, m.basis.feature_joints)
    return m, len(net), sum(isinstance(d.prop, str) for d in net)


def _check_network(d, n, n_props):
    assert d["count"] == n and d["simple"] == n and d["valid"] == n, d
    assert d["max_len"] < 256 and len(d["props"]) == n_props, d


def test_basis_avatar_is_driven_by_a_network_of_simple_expressions(s):
    m, n, n_props = _network_size(s, s.out("mano_basis.glb"))
    assert m.basis is not None and len(m.basis.targets) == MANO_BASIS
    assert m.basis.error["maxMetres"] < tolerance("f32_corrective_m"), "a basis at full rank is the full correctives"
    mb = [t for t in s.report("main")["tasks"] if t["op"] == "drivers"][1:4]  # live, then off after each pose
    _check_network(mb[0], n, n_props)
    assert mb[1]["count"] == 0 and mb[1]["props"] == [], "live off removes every driver and property"
    print(f"MANO basis of {MANO_BASIS}: {n} drivers ({n_props} properties)")


@pytest.mark.parametrize("i", range(N_POSES))
def test_basis_weights_follow_set_pose_and_hand_edits(s, i):
    ref, _ = s.ref(f"mano{i}")
    live = _close(s.load(f"mb-set{i}.npy")[0], ref[0], f"MANO basis pose {i} via set_pose")
    _close(s.load(f"mb-hand{i}.npy")[0], ref[0], f"MANO basis pose {i} typed into the pose bones")
    err_off, _ = max_abs_error(s.load(f"mb-off{i}.npy")[0], ref[0])
    assert err_off > MISS * tolerance("vertex_m"), f"basis weights off should miss, error {err_off:.2e}"
    print(f"MANO basis pose {i}: live {live:.2e} m, off {err_off:.2e} m")


def test_basis_weights_follow_a_clip_as_bodyports_weight_track(s):
    """The sample walking with a 32-target basis: the live drivers, fed only by the bone
    animation, give the mesh that the file's keyed weights (bodyport's Rust rig) give."""
    _, n, n_props = _network_size(s, s.out("walk_basis.glb"))
    _check_network([t for t in s.report("main")["tasks"] if t["op"] == "drivers"][-1], n, n_props)
    keyed, live = s.load("walk-keyed.npy"), s.load("walk-live.npy")
    assert keyed.shape == live.shape and keyed.shape[0] == WALK_FRAMES
    err = _close(live, keyed, "walking sample, live basis drivers vs the keyed weight track, every frame")
    moved, _ = max_abs_error(keyed[-1], keyed[0])
    assert moved > MISS * tolerance("vertex_m"), "the clip should move the avatar"
    print(f"walking sample, basis {WALK_BASIS}: {n} drivers, live vs keyed {err:.2e} m")


def test_saved_basis_blend_stays_live_without_the_addon(s):
    _, n, n_props = _network_size(s, s.out("mano_basis.glb"))
    _check_network([t for t in s.report("reopen")["tasks"] if t["op"] == "drivers"][1], n, n_props)
    ref, _ = s.ref("mano0")
    _close(s.load("reopen-mb0.npy")[0], ref[0], "reopened MANO basis .blend posed by hand, no add-on")


# 9 (issue 11): a basis weight beyond Blender's slider limit -----------------------------------


def _scale_basis_row(src, dst, factor):
    """Copy the basis .glb `src` to `dst` with the row of A whose weight range is widest ×factor
    and that row's morph target deltas ÷factor (float32 ÷ a power of two: exact), so every pose
    gives the same mesh. Returns the row, its target, the weight's largest value in the copy, the
    largest delta length (metres per unit weight) and the axis-angle pose (K, 3) reaching it."""
    import struct

    from bodyport_blender.io import rig
    from scipy.spatial.transform import Rotation

    data = Path(src).read_bytes()
    n_json = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20 : 20 + n_json])
    bin_chunk = bytearray(data[20 + n_json :])  # chunk header (length, type) + payload
    mesh = next(m for m in doc["meshes"] if "bodyport" in m.get("extras", {}))
    basis = mesh["extras"]["bodyport"]["correctives"]["basis"]
    targets, joints = basis["targets"], basis["featureJoints"]
    a = np.asarray(basis["matrix"], dtype=np.float64).reshape(len(targets), -1)
    lo, hi = rig.basis_weight_range(a)
    row = int(np.argmax(np.maximum(-lo, hi)))
    sign = 1.0 if hi[row] >= -lo[row] else -1.0
    scaled = a.copy()
    scaled[row] *= factor
    basis["matrix"] = scaled.tolist() if isinstance(basis["matrix"][0], list) else scaled.reshape(-1).tolist()
    longest = 0.0
    for prim in mesh["primitives"]:
        for attr, acc_index in prim["targets"][targets[row]].items():
            acc = doc["accessors"][acc_index]
            view = doc["bufferViews"][acc["bufferView"]]
            assert acc["componentType"] == 5126 and acc["type"] == "VEC3" and "sparse" not in acc, acc
            assert view.get("byteStride", 12) == 12, view
            at = 8 + view.get("byteOffset", 0) + acc.get("byteOffset", 0)
            d = np.frombuffer(bin_chunk, dtype="<f4", count=3 * acc["count"], offset=at).reshape(-1, 3)
            if attr == "POSITION":
                longest = max(longest, float(np.linalg.norm(d.astype(np.float64), axis=1).max()))
            bin_chunk[at : at + d.nbytes] = (d / np.float32(factor)).astype("<f4").tobytes()
            for key in ("min", "max"):
                if key in acc:
                    acc[key] = [v / factor for v in acc[key]]
    text = json.dumps(doc, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)
    out = struct.pack("<III", 0x46546C67, 2, 12 + 8 + len(text) + len(bin_chunk))
    out += struct.pack("<II", len(text), 0x4E4F534A) + text + bytes(bin_chunk)
    Path(dst).write_bytes(out)
    rots = rig.basis_extreme_rotations(a, row, sign)
    pose = np.zeros((max(joints) + 1, 3))
    pose[joints] = Rotation.from_matrix(rots).as_rotvec()
    peak = float(factor * (hi[row] if sign > 0 else -lo[row]))
    return {"row": row, "target": targets[row], "peak": peak, "longest": longest, "pose": pose}


def test_basis_weight_beyond_the_slider_limit_is_scaled_not_clamped(s):
    """A basis weight that reaches 4 × 6 > 10 on some pose: the add-on stores that shape key 4×
    larger and drives it with w / 4, so the live mesh at that pose is still the model's."""
    big, limit = s.big, 10.0
    clamped_miss = (big["peak"] - limit) * big["longest"]
    assert big["peak"] > limit and clamped_miss > MISS * tolerance("vertex_m"), big
    imp = [t for t in s.report("main")["tasks"] if t["op"] == "import" and t["id"] == "big"][0]
    assert imp["basis_scale"] == {str(big["target"]): BIG_FACTOR}, imp["basis_scale"]
    assert all(lo >= -limit and hi <= limit for lo, hi in imp["slider_ranges"]), imp["slider_ranges"]
    ref, _ = s.ref("mano_extreme")
    err = _close(s.load("big-live.npy")[0], ref[0], f"MANO basis weight {big['peak']:.1f} (row {big['row']}) posed live")
    off, _ = max_abs_error(s.load("big-off.npy")[0], ref[0])
    assert off > MISS * tolerance("vertex_m"), f"basis weights off should miss at the extreme pose, error {off:.2e}"
    print(f"basis weight {big['peak']:.2f} stored ×{BIG_FACTOR:g}: live {err:.2e} m; clamped at ±10 it would miss by {clamped_miss:.2e} m")
