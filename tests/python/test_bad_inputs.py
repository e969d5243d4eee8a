"""Broken and hostile inputs: bodyport must refuse them cleanly.

Each case: non-zero exit, a message naming the file (and the key where there is one),
no panic or traceback text, and nothing left in the output folder.
"""

from __future__ import annotations

import os
import pickle
import zipfile

import numpy as np
import pytest

import bodyport_cli as cli
import fixtures

PANIC_MARKERS = ("panicked", "RUST_BACKTRACE", "Traceback", "stack backtrace")


class _RunsShell:
    """Pickled only, never loaded: its __reduce__ names os.system."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _refuse(tmp_path, model, *extra, names=()):
    """Run `bodyport pose` and check that it fails cleanly; returns stderr."""
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    args = ["pose", model, *extra, "-o", out_dir / "verts.npy", "--joints", out_dir / "joints.npy"]
    proc = cli.run(args)
    text = proc.stderr + proc.stdout
    assert proc.returncode != 0, f"bodyport accepted a bad input: {' '.join(map(str, args))}\n{text}"
    for marker in PANIC_MARKERS:
        assert marker not in text, f"panic/traceback text in the message:\n{text}"
    for name in names:
        assert str(name) in text, f"the message does not name {name!r}:\n{text}"
    assert sorted(os.listdir(out_dir)) == [], f"output left behind: {os.listdir(out_dir)}"
    return text


def _npz_with(src, dst, change):
    with np.load(src, allow_pickle=True) as z:
        d = {k: z[k] for k in z.files}
    change(d)
    with open(dst, "wb") as fh:
        np.savez(fh, **d)
    return dst


def test_pickle_naming_os_system_is_refused_not_run(bodyport, tmp_path):
    marker = tmp_path / "was_executed"
    payload = {"v_template": np.zeros((3, 3)), "f": _RunsShell(marker)}
    path = tmp_path / "evil_model.pkl"
    path.write_bytes(pickle.dumps(payload, protocol=2))
    text = _refuse(tmp_path, path, names=(path.name, "system"))
    assert not marker.exists(), "the pickle's payload ran"
    assert "posix" in text or "os" in text, f"the message should name the global's module:\n{text}"


def test_truncated_pickle_is_refused(bodyport, fx, tmp_path):
    data = fx.paths["smpl_pkl_py2"].read_bytes()
    path = tmp_path / "truncated_model.pkl"
    path.write_bytes(data[: len(data) // 2])
    _refuse(tmp_path, path, names=(path.name,))


def test_truncated_npz_is_refused(bodyport, fx, tmp_path):
    data = fx.paths["smpl_npz"].read_bytes()
    path = tmp_path / "truncated_model.npz"
    path.write_bytes(data[: len(data) // 2])
    _refuse(tmp_path, path, names=(path.name,))


def test_npz_member_cut_inside_is_refused(bodyport, fx, tmp_path):
    """A valid zip directory whose posedirs member holds fewer bytes than its header says."""
    src = fx.paths["smpl_npz"]
    path = tmp_path / "short_member.npz"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(path, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "posedirs.npy":
                data = data[: len(data) // 3]
            zout.writestr(item.filename, data)
    _refuse(tmp_path, path, names=(path.name, "posedirs"))


def test_nan_in_pose_is_refused(bodyport, fx, tmp_path):
    pose = np.zeros((2, 24, 3))
    pose[1, 5, 0] = np.nan
    pose_path = tmp_path / "nan_pose.npy"
    np.save(pose_path, pose)
    _refuse(tmp_path, fx.paths["smpl_npz"], "--pose", pose_path, names=(pose_path.name,))


def test_nan_in_betas_is_refused(bodyport, fx, tmp_path):
    _refuse(tmp_path, fx.paths["smpl_npz"], "--betas=0.5,nan", names=("betas",))


def test_model_with_a_missing_key_is_refused(bodyport, fx, tmp_path):
    path = _npz_with(fx.paths["smpl_npz"], tmp_path / "no_weights.npz", lambda d: d.pop("weights"))
    _refuse(tmp_path, path, names=(path.name, "weights"))


def test_model_with_wrong_posedirs_shape_is_refused(bodyport, fx, tmp_path):
    def change(d):
        d["posedirs"] = d["posedirs"][:, :, :200]

    path = _npz_with(fx.paths["smpl_npz"], tmp_path / "bad_posedirs.npz", change)
    _refuse(tmp_path, path, names=(path.name, "posedirs"))


def test_empty_clip_is_refused(bodyport, fx, tmp_path):
    def change(d):
        for k in ("poses", "trans", "dmpls", "marker_data"):
            d[k] = d[k][:0]

    path = _npz_with(fx.paths["clip_smplh"], tmp_path / "empty_clip.npz", change)
    _refuse(tmp_path, fx.paths["amass_smplh_model"], "--motion", path, names=(path.name, "poses"))


def test_pose_with_wrong_joint_count_is_refused(bodyport, fx, tmp_path):
    pose_path = tmp_path / "smplx_pose_for_smpl.npy"
    np.save(pose_path, np.zeros((3, 55, 3)))
    _refuse(tmp_path, fx.paths["smpl_npz"], "--pose", pose_path, names=(pose_path.name,))


def test_missing_model_file_is_refused(bodyport, tmp_path):
    path = tmp_path / "does_not_exist.npz"
    _refuse(tmp_path, path, names=(path.name,))


@pytest.mark.parametrize("style", ["py2", "py3"])
def test_pickle_with_an_unknown_global_names_it(bodyport, tmp_path, style):
    from pickle2 import Global, Reduce, dumps

    body = {"v_template": np.zeros((3, 3)), "weights": Reduce(Global("subprocess", "check_call"), (["true"],))}
    path = tmp_path / f"unknown_global_{style}.pkl"
    path.write_bytes(dumps(body, style))
    _refuse(tmp_path, path, names=(path.name, "subprocess"))


def test_fixture_pickles_do_not_trip_the_hostile_checks(fx):
    """Guard for the tests above: our own official-layout pickles use only allowed globals."""
    import pickletools

    for name in ("smpl_pkl_py2", "smpl_pkl_py3", "smplh_pkl", "mano_pkl"):
        data = fx.paths[name].read_bytes()
        globs = {a for op, a, _ in pickletools.genops(data) if op.name == "GLOBAL"}
        assert not any("os" == g.split()[0] or "posix" in g or "subprocess" in g for g in globs), name
    assert fixtures.ROOT_SENTINEL == 2**32 - 1
