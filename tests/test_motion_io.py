"""Motion readers/writers, validation, datasets and the rule-based filter."""

from __future__ import annotations

import io
import json
import os
import pickle
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hostile_pickles import Evil, EvilOpen

from gmt_play import quat
from gmt_play.motion.dataset import DatasetEntry, load_dataset, load_dataset_motions
from gmt_play.motion.errors import MotionFormatError
from gmt_play.motion.filter import FilterConfig, filter_motion
from gmt_play.motion.formats.g1_csv import read_csv_array
from gmt_play.motion.formats.safe_pickle import safe_loads
from gmt_play.motion.io import check_file, detect_format, load_motion, save_motion
from gmt_play.motion.motion import IDX_29_TO_23, JOINT_SETS, Motion, to_dof
from gmt_play.motion.validate import Limits, motion_problems

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
MOTIONS = SHARED / "data" / "motions"


def need_shared() -> Path:
    if not MOTIONS.is_dir():
        pytest.skip(f"reference data not found at {MOTIONS} (the ../shared folder beside the checkout)")
    return MOTIONS


def make_motion(
    frames: int = 40, dof: int = 29, fps: float = 30.0, height: float = 0.79, roll: float = 0.0, bodies: int = 0
) -> Motion:
    """A smooth synthetic clip: walking forward, slowly turning, joints swinging."""
    t = np.arange(frames) / fps
    rng = np.random.default_rng(frames + dof)
    root_pos = np.stack([0.5 * t, 0.05 * np.sin(t), np.full(frames, height)], axis=1)
    q = quat.from_euler_xyz(np.full(frames, roll), 0.05 * np.sin(2 * t), 0.3 * t)
    joints = 0.3 * np.sin(t[:, None] * 2 + rng.uniform(0, 6, dof)[None])
    body_pos = body_names = None
    if bodies:
        body_pos = root_pos[:, None, :] + rng.normal(0, 0.3, (frames, bodies, 3))
        body_names = tuple(f"link_{i}" for i in range(bodies))
    joint_set = "g1_29dof" if dof == 29 else "g1_23dof"
    return Motion(fps, root_pos, q, joints, joint_set, body_pos, body_names, name="synthetic")


def gmt_dict(frames: int = 20, dof: int = 23) -> dict:
    m = make_motion(frames, dof)
    return {
        "fps": 30,
        "root_pos": m.root_pos.astype(np.float32),
        "root_rot": (0.97 * quat.wxyz_to_xyzw(m.root_quat_wxyz)).astype(np.float32),  # not unit, as in GMT's files
        "dof_pos": m.joint_pos.astype(np.float32),
    }


def write_pickle(path: Path, obj, protocol: int = 4) -> Path:
    path.write_bytes(pickle.dumps(obj, protocol=protocol))
    return path


def write_csv(path: Path, table: np.ndarray, fps: float | None = None) -> Path:
    np.savetxt(path, table, delimiter=",", fmt="%.6f")
    if fps is not None:
        path.with_name(path.name + ".json").write_text(json.dumps({"fps": fps}))
    return path


def csv_table(frames: int = 10, dof: int = 29) -> np.ndarray:
    m = make_motion(frames, dof)
    return np.concatenate([m.root_pos, quat.wxyz_to_xyzw(m.root_quat_wxyz), m.joint_pos], axis=1)


def assert_same(a: Motion, b: Motion, atol: float = 1e-9) -> None:
    assert a.fps == pytest.approx(b.fps)
    assert a.joint_set == b.joint_set
    np.testing.assert_allclose(a.root_pos, b.root_pos, atol=atol)
    np.testing.assert_allclose(a.root_quat_wxyz, b.root_quat_wxyz, atol=atol)
    np.testing.assert_allclose(a.joint_pos, b.joint_pos, atol=atol)


# -- the real files -----------------------------------------------------------------------------


def test_gmt_pickles_load():
    files = sorted((need_shared() / "gmt").glob("*.pkl"))
    assert len(files) == 4
    for f in files:
        m = load_motion(f)
        t = m.num_frames
        assert t > 100 and m.joint_set == "g1_23dof" and m.joint_pos.shape == (t, 23)
        assert m.root_pos.shape == (t, 3) and m.root_quat_wxyz.shape == (t, 4)
        np.testing.assert_allclose(np.linalg.norm(m.root_quat_wxyz, axis=1), 1.0, atol=1e-12)
        assert 29.0 < m.fps < 61.0 and m.meta["format"] == "gmt-pickle"
        assert m.body_pos.shape == (t, 38, 3) and len(m.body_names) == 38
        # body 0 is the pelvis: in the world frame it coincides with the root
        assert m.body_names[0] == "pelvis"
        np.testing.assert_allclose(m.body_pos[:, 0], m.root_pos, atol=1e-6)
        assert 0.4 < m.root_pos[:, 2].min() and m.root_pos[:, 2].max() < 0.9
        assert m.meta["root_quat_norm_range"][0] < 0.999  # the files are not unit length; we normalised


def test_gmt_pickle_xyzw_order_is_converted():
    f = need_shared() / "gmt" / "walk_stand.pkl"
    raw = pickle.loads(f.read_bytes())  # trusted reference file: plain pickle to get the raw numbers
    m = load_motion(f)
    expected = quat.normalize(quat.xyzw_to_wxyz(raw["root_rot"].astype(np.float64)))
    np.testing.assert_allclose(m.root_quat_wxyz, expected, atol=1e-12)
    # standing upright: w dominates x and y once reordered
    assert np.all(np.abs(m.root_quat_wxyz[:, 1:3]).max(axis=1) < 0.2)


def test_g1_moves_csvs_load_at_60fps():
    files = sorted((need_shared() / "g1_moves" / "csv").glob("*.csv"))
    assert len(files) == 50
    for f in files:
        m = load_motion(f, fps=60)
        assert m.fps == 60.0 and m.joint_set == "g1_29dof"
        assert m.joint_pos.shape == (m.num_frames, 29) and m.root_pos.shape == (m.num_frames, 3)
        assert m.num_frames > 300 and 0.5 < np.median(m.root_pos[:, 2]) < 0.9
        assert m.meta["fps_source"] == "argument"


def test_mjlab_npz_loads_and_matches_its_csv():
    base = need_shared() / "g1_moves"
    m = load_motion(base / "B_HandsUp_mjlab.npz")
    assert detect_format(base / "B_HandsUp_mjlab.npz") == "mjlab-npz"
    assert m.fps == 60.0 and m.num_frames == 441 and m.joint_set == "g1_29dof"
    assert m.body_pos.shape == (441, 30, 3) and m.body_names[0] == "pelvis"
    np.testing.assert_allclose(m.root_pos, m.body_pos[:, 0])
    csv = load_motion(base / "csv" / "B_HandsUp.csv", fps=60)
    np.testing.assert_allclose(m.joint_pos, csv.joint_pos[:441], atol=1e-4)
    np.testing.assert_allclose(m.root_pos, csv.root_pos[:441], atol=1e-5)
    dot = np.abs(np.sum(m.root_quat_wxyz * csv.root_quat_wxyz[:441], axis=1))
    np.testing.assert_allclose(dot, 1.0, atol=1e-6)  # w,x,y,z in the npz, x,y,z,w in the CSV: same rotation


def test_real_clips_pass_the_filter():
    root = need_shared()
    clips = [load_motion(f) for f in sorted((root / "gmt").glob("*.pkl"))]
    clips += [load_motion(f, fps=60) for f in sorted((root / "g1_moves" / "csv").glob("*.csv"))]
    flagged = [(v.name, v.reasons) for v in map(filter_motion, clips) if not v.passed]
    assert flagged == []


# -- conversions and round trips ----------------------------------------------------------------


def test_29dof_csv_to_23dof_has_gmt_joint_set_and_columns(tmp_path):
    table = csv_table(12, 29)
    src = write_csv(tmp_path / "clip.csv", table, fps=60)
    m23 = to_dof(load_motion(src), 23)
    assert m23.joint_set == "g1_23dof" and m23.joint_names == JOINT_SETS["g1_23dof"]
    assert "left_wrist_roll_joint" not in m23.joint_names
    out = save_motion(m23, tmp_path / "clip23.csv")
    written = read_csv_array(out)
    assert written.shape == (12, 30)
    np.testing.assert_allclose(written[:, :7], table[:, :7], atol=1e-6)
    np.testing.assert_allclose(written[:, 7:], table[:, 7 + IDX_29_TO_23], atol=1e-6)
    back = load_motion(out)  # fps from the sidecar the writer left
    assert back.fps == 60.0 and back.joint_set == "g1_23dof"


@pytest.mark.parametrize("suffix", [".npz", ".pkl", ".csv"])
@pytest.mark.parametrize("dof", [23, 29])
def test_round_trip(tmp_path, suffix, dof):
    m = make_motion(25, dof, fps=50.0, bodies=5 if suffix != ".csv" else 0)
    back = load_motion(save_motion(m, tmp_path / f"clip{suffix}"))
    assert_same(back, m)
    if suffix != ".csv":
        np.testing.assert_allclose(back.body_pos, m.body_pos, atol=1e-9)
        assert back.body_names == m.body_names


def test_gmt_pickle_written_like_gmt(tmp_path):
    m = make_motion(10, 23, bodies=3)
    out = save_motion(m, tmp_path / "clip.pkl")
    d = pickle.loads(out.read_bytes())
    assert set(d) == {"fps", "root_pos", "root_rot", "dof_pos", "local_body_pos", "link_body_list"}
    np.testing.assert_allclose(d["root_rot"], quat.wxyz_to_xyzw(m.root_quat_wxyz))
    # local_body_pos: relative to the root, in the root frame
    local = quat.rotate_inv(m.root_quat_wxyz[:, None], m.body_pos - m.root_pos[:, None])
    np.testing.assert_allclose(d["local_body_pos"], local, atol=1e-12)


def test_format_detected_from_content_not_extension(tmp_path):
    m = make_motion(8, 29)
    for name in ("a.pkl", "b.npz", "c.csv"):
        save_motion(m, tmp_path / name)
    renamed = {"a.pkl": "a_really.csv", "b.npz": "b_really.pkl", "c.csv": "c_really.npz"}
    for src, dst in renamed.items():
        os.replace(tmp_path / src, tmp_path / dst)
    (tmp_path / "c_really.npz.json").write_text(json.dumps({"fps": 30}))
    assert detect_format(tmp_path / "a_really.csv") == "gmt-pickle"
    assert detect_format(tmp_path / "b_really.pkl") == "gmt-play-npz"
    assert detect_format(tmp_path / "c_really.npz") == "g1-csv"
    for dst in renamed.values():
        assert_same(load_motion(tmp_path / dst), m, atol=1e-9)


def test_mjlab_layout_detected_in_a_misnamed_file(tmp_path):
    m = make_motion(6, 29, bodies=30)
    quats = np.broadcast_to(m.root_quat_wxyz[:, None], (6, 30, 4))
    with open(tmp_path / "clip.bin", "wb") as f:
        np.savez(f, fps=np.array([50.0]), joint_pos=m.joint_pos, joint_vel=np.zeros_like(m.joint_pos),
                 body_pos_w=np.concatenate([m.root_pos[:, None], m.body_pos[:, 1:]], axis=1), body_quat_w=quats)  # fmt: skip
    assert detect_format(tmp_path / "clip.bin") == "mjlab-npz"
    back = load_motion(tmp_path / "clip.bin")
    assert back.fps == 50.0 and back.body_names[0] == "pelvis" and back.meta["dropped_keys"] == ["joint_vel"]
    np.testing.assert_allclose(back.root_pos, m.root_pos)


# -- the restricted unpickler -------------------------------------------------------------------


@pytest.mark.parametrize("make", [Evil, EvilOpen])
@pytest.mark.parametrize("name", ["evil.pkl", "evil.npz", "evil.csv"])
def test_malicious_pickle_is_refused_and_does_not_run(tmp_path, make, name):
    marker = tmp_path / "pwned"
    payload = {**gmt_dict(), "fps": make(marker)}  # hidden inside an otherwise valid clip
    path = write_pickle(tmp_path / name, payload)
    with pytest.raises(MotionFormatError) as exc:
        load_motion(path)
    assert not marker.exists()
    assert str(path) in str(exc.value) and "refused" in str(exc.value)
    assert ("posix.system" in str(exc.value)) or ("builtins.open" in str(exc.value)) or ("io.open" in str(exc.value))
    assert check_file(path) and not marker.exists()


def test_unpickler_refuses_other_globals_and_array_bombs(tmp_path):
    eval_pickle = b"\x80\x04cbuiltins\neval\n\x8c\x0cprint('hi')\x85R."
    with pytest.raises(MotionFormatError, match="builtins.eval"):
        safe_loads(eval_pickle, "x.pkl")
    codec = b"\x80\x02c_codecs\nencode\nX\x01\x00\x00\x00aX\x06\x00\x00\x00base64\x86R."
    with pytest.raises(MotionFormatError, match="only latin1"):
        safe_loads(codec, "codec.pkl")
    # numpy.ndarray called directly would allocate whatever shape the file asks for
    bomb = b"\x80\x04cnumpy\nndarray\nJ\x00\xe4\x0bT\x85\x85R."
    with pytest.raises(MotionFormatError):
        safe_loads(bomb, "bomb.pkl")
    shell = b"\x80\x04cnumpy.core.multiarray\n_reconstruct\ncnumpy\nndarray\nJ\x00\xe4\x0bT\x85C\x01b\x87R."
    with pytest.raises(MotionFormatError, match="larger than the file limit"):
        safe_loads(shell, "shell.pkl", Limits(max_file_bytes=1 << 20))


@pytest.mark.parametrize("protocol", [2, 3, 4, 5])
def test_unpickler_reads_numpy_pickles_of_every_protocol(protocol):
    obj = {"fps": np.float64(30.0), "a": np.arange(6, dtype=np.float32).reshape(2, 3), "names": ["x", "y"], "s": {1, 2}}
    back = safe_loads(pickle.dumps(obj, protocol=protocol), "p.pkl")
    assert back["fps"] == 30.0 and back["names"] == ["x", "y"] and back["s"] == {1, 2}
    np.testing.assert_array_equal(back["a"], obj["a"])


# -- corrupt, truncated and wrong files ---------------------------------------------------------


def expect_error(path, field, match: str, **kw) -> MotionFormatError:
    with pytest.raises(MotionFormatError) as exc:
        load_motion(path, **kw)
    err = exc.value
    assert err.path == str(path), err
    assert err.field == field, err
    assert match in str(err), err
    return err


def test_truncated_pickle(tmp_path):
    data = pickle.dumps(gmt_dict(), protocol=4)
    path = tmp_path / "cut.pkl"
    path.write_bytes(data[: len(data) // 2])
    expect_error(path, None, "truncated")


def test_truncated_and_corrupt_npz(tmp_path):
    good = save_motion(make_motion(30, 29), tmp_path / "good.npz").read_bytes()
    cut = tmp_path / "cut.npz"
    cut.write_bytes(good[: len(good) // 2])  # the central directory at the end is gone
    expect_error(cut, None, "npz")
    # Damage a member's data but keep the zip directory: the failure comes on reading that member.
    buf = io.BytesIO()
    with zipfile.ZipFile(io.BytesIO(good)) as src, zipfile.ZipFile(buf, "w") as dst:
        for item in src.infolist():
            dst.writestr(item, src.read(item))
    raw = bytearray(buf.getvalue())
    at = raw.find(b"joint_pos.npy") + 200
    raw[at : at + 64] = b"\xff" * 64
    bad = tmp_path / "bad.npz"
    bad.write_bytes(bytes(raw))
    with pytest.raises(MotionFormatError, match="npz"):
        load_motion(bad)


def test_empty_files(tmp_path):
    for name in ("empty.pkl", "empty.npz", "empty.csv"):
        (tmp_path / name).write_bytes(b"")
        expect_error(tmp_path / name, None, "empty", fps=30)
    (tmp_path / "blank.csv").write_text("\n\n  \n")
    expect_error(tmp_path / "blank.csv", None, "empty", fps=30)


def test_csv_bad_rows(tmp_path):
    lines = [",".join(f"{v:.5f}" for v in row) for row in csv_table(5, 29)]
    ragged = tmp_path / "ragged.csv"
    ragged.write_text("\n".join(lines[:2] + [lines[2].rsplit(",", 1)[0]] + lines[3:]) + "\n")
    expect_error(ragged, "row 3", "35 columns", fps=30)
    word = tmp_path / "word.csv"
    word.write_text("\n".join([lines[0], lines[1].replace(lines[1].split(",")[4], "oops", 1)] + lines[2:]) + "\n")
    expect_error(word, "row 2", "'oops' is not a number", fps=30)
    header = tmp_path / "header.csv"
    header.write_text("x,y,z\n" + "\n".join(lines) + "\n")
    expect_error(header, "row 1", "no header", fps=30)
    truncated = tmp_path / "truncated.csv"
    text = "\n".join(lines)
    truncated.write_text(text[: len(text) - 40])  # last row cut mid-way
    expect_error(truncated, "row 5", "columns", fps=30)


def test_csv_nan_and_zero_quaternion(tmp_path):
    table = csv_table(6, 29)
    nan = table.copy()
    nan[3, 10] = np.nan
    expect_error(
        write_csv(tmp_path / "nan.csv", nan),
        "joints (columns 7+)",
        "NaN or inf (expected finite numbers): 1 value, first at frame 3",
        fps=30,
    )
    zero = table.copy()
    zero[2, 3:7] = 0.0
    expect_error(
        write_csv(tmp_path / "zero.csv", zero), "root_quat (columns 3-6, x,y,z,w)", "norm zero at frame 2", fps=30
    )
    far = table.copy()
    far[1, 3:7] *= 3.0
    expect_error(write_csv(tmp_path / "far.csv", far), "root_quat (columns 3-6, x,y,z,w)", "at frame 1", fps=30)
    near = table.copy()
    near[:, 3:7] *= 0.95
    m = load_motion(write_csv(tmp_path / "near.csv", near), fps=30)
    np.testing.assert_allclose(np.linalg.norm(m.root_quat_wxyz, axis=1), 1.0)


def test_25_joints_fit_no_joint_set(tmp_path):
    path = write_csv(tmp_path / "j25.csv", np.zeros((4, 7 + 25)) + np.array([0, 0, 0.8, 0, 0, 0, 1] + [0] * 25))
    expect_error(path, "columns", "25 joints fit no known joint set", fps=30)
    d = gmt_dict(dof=23)
    d["dof_pos"] = np.zeros((20, 25))
    expect_error(write_pickle(tmp_path / "j25.pkl", d), "dof_pos", "25 joints fit no known joint set")


def test_pickle_field_errors(tmp_path):
    d = gmt_dict()
    del d["root_rot"]
    expect_error(write_pickle(tmp_path / "missing.pkl", d), "root_rot", "missing")
    d = gmt_dict()
    d["dof_pos"] = d["dof_pos"][:-3]
    expect_error(write_pickle(tmp_path / "frames.pkl", d), "dof_pos", "17 frames but root_pos has 20")
    d = gmt_dict()
    d["fps"] = 0
    expect_error(write_pickle(tmp_path / "fps0.pkl", d), "fps", "> 0")
    d["fps"] = 1e6
    expect_error(write_pickle(tmp_path / "fps_big.pkl", d), "fps", "absurd")
    d = gmt_dict()
    d["root_rot"] = d["root_rot"][:, :3]
    expect_error(write_pickle(tmp_path / "rot3.pkl", d), "root_rot", "(T, 4)")
    d = gmt_dict()
    d["root_pos"] = np.array(["a"] * 60).reshape(20, 3)
    expect_error(write_pickle(tmp_path / "strings.pkl", d), "root_pos", "expected numbers")
    expect_error(write_pickle(tmp_path / "list.pkl", [1, 2, 3]), None, "expected a dict")
    d = gmt_dict()
    d["local_body_pos"] = np.zeros((20, 4, 3))
    expect_error(write_pickle(tmp_path / "nolinks.pkl", d), "link_body_list", "expected 4 body names")


def test_csv_fps_unknown_says_how_to_give_it(tmp_path):
    path = write_csv(tmp_path / "clip.csv", csv_table(5))
    err = expect_error(path, "fps", "unknown")
    assert "--fps" in str(err) and "clip.csv.json" in str(err)
    (tmp_path / "clip.json").write_text(json.dumps({"fps": 25}))  # <stem>.json works too
    assert load_motion(path).fps == 25.0
    (tmp_path / "clip.csv.json").write_text(json.dumps({"fps": 60}))  # <file>.json wins
    assert load_motion(path).fps == 60.0
    assert load_motion(path, fps=30).fps == 30.0  # explicit beats both
    (tmp_path / "clip.csv.json").write_text("{nope")
    with pytest.raises(MotionFormatError, match="not valid JSON"):
        load_motion(path)


def test_unknown_npz_and_binary(tmp_path):
    with open(tmp_path / "other.npz", "wb") as f:
        np.savez(f, weights=np.zeros(3))
    expect_error(tmp_path / "other.npz", None, "matches no known layout")
    np.save(tmp_path / "arr.npy", np.zeros(3))
    expect_error(tmp_path / "arr.npy", None, ".npy")
    (tmp_path / "blob.csv").write_bytes(b"\x01\x02\x00\x03" * 10)
    expect_error(tmp_path / "blob.csv", None, "binary")


def test_size_and_frame_limits(tmp_path):
    path = save_motion(make_motion(30, 29), tmp_path / "clip.npz")
    with pytest.raises(MotionFormatError, match="limit"):
        load_motion(path, limits=Limits(max_file_bytes=100))
    with pytest.raises(MotionFormatError, match="absurd"):
        load_motion(path, limits=Limits(max_frames=10))


def test_check_file_lists_every_problem(tmp_path):
    d = gmt_dict()
    d["fps"] = -1
    d["dof_pos"][4, 2] = np.nan
    d["root_rot"][7] = 0.0
    problems = check_file(write_pickle(tmp_path / "bad.pkl", d))
    assert {p.field for p in problems} == {"fps", "dof_pos", "root_rot"}  # named as the file names them
    # a CSV without fps: the missing fps *and* the bad rows' content are both reported
    table = csv_table(5)
    table[1, 0] = np.inf
    problems = check_file(write_csv(tmp_path / "nofps.csv", table))
    assert [p.field for p in problems] == ["fps", "root_pos (columns 0-2)"]
    assert check_file(save_motion(make_motion(), tmp_path / "ok.npz")) == []


def test_motion_problems_on_a_hand_built_motion():
    m = make_motion(10, 29)
    bad = m.copy(joint_pos=m.joint_pos[:, :23], body_pos=np.zeros((10, 2, 3)), body_names=("a",))
    fields = {p.field for p in motion_problems(bad, "mem")}
    assert fields == {"joint_set", "body_names"}


# -- datasets -----------------------------------------------------------------------------------


def build_tree(root: Path) -> None:
    (root / "walk").mkdir(parents=True)
    (root / "dance").mkdir()
    (root / ".hidden").mkdir()
    save_motion(make_motion(20, 23), root / "walk" / "a.pkl")
    save_motion(make_motion(20, 29, fps=60), root / "dance" / "b.csv")  # writes b.csv.json
    save_motion(make_motion(20, 29), root / "top.npz")
    save_motion(make_motion(20, 29), root / ".hidden" / "skip.npz")


def test_dataset_folder(tmp_path):
    build_tree(tmp_path)
    entries = load_dataset(tmp_path)
    assert [(e.name, e.category, e.weight) for e in entries] == [
        ("dance/b", "dance", 1.0),
        ("top", "", 1.0),
        ("walk/a", "walk", 1.0),
    ]
    motions = load_dataset_motions(tmp_path)
    assert [m.fps for m in motions] == [60.0, 30.0, 30.0]
    assert motions[0].meta["category"] == "dance"


def test_dataset_toml_manifest(tmp_path):
    build_tree(tmp_path / "data")
    (tmp_path / "bare.csv").write_text(Path(save_motion(make_motion(10), tmp_path / "tmp.csv")).read_text())
    (tmp_path / "set.toml").write_text(
        """
fps = 30
category = "misc"
[[clips]]
path = "data/walk/a.pkl"
name = "walker"
weight = 2.5
category = "loco"
[[clips]]
path = "bare.csv"
[[clips]]
path = "data/dance"
weight = 0.5
fps = 60
"""
    )
    entries = load_dataset(tmp_path / "set.toml")
    assert entries[0] == DatasetEntry(tmp_path / "data/walk/a.pkl", "walker", 2.5, "loco", 30.0)
    assert (entries[1].name, entries[1].category, entries[1].fps, entries[1].weight) == ("bare", "misc", 30.0, 1.0)
    assert (entries[2].name, entries[2].weight, entries[2].fps, entries[2].category) == ("b", 0.5, 60.0, "misc")
    motions = load_dataset_motions(tmp_path / "set.toml")
    assert [m.name for m in motions] == ["walker", "bare", "b"] and motions[0].meta["weight"] == 2.5


def test_dataset_json_manifest_and_errors(tmp_path):
    build_tree(tmp_path)
    (tmp_path / "m.json").write_text(json.dumps({"clips": ["walk/a.pkl", {"path": "top.npz", "weight": 3}]}))
    entries = load_dataset(tmp_path / "m.json")
    assert [(e.name, e.weight) for e in entries] == [("a", 1.0), ("top", 3.0)]
    cases = {
        '{"clips": [{"path": "top.npz", "wieght": 2}]}': ("clips[0].wieght", "unknown key"),
        '{"clips": [{"path": "nope.pkl"}]}': ("clips[0].path", "does not exist"),
        '{"clips": [{"path": "top.npz", "weight": -1}]}': ("clips[0].weight", ">= 0"),
        '{"clips": [{"path": "top.npz", "fps": 0}]}': ("clips[0].fps", "> 0"),
        '{"clips": [{"name": "x"}]}': ("clips[0].path", "missing"),
        '{"clip": []}': ("clip", "unknown key"),
        "{broken": (None, "not a valid JSON"),
    }
    for text, (field, match) in cases.items():
        (tmp_path / "bad.json").write_text(text)
        with pytest.raises(MotionFormatError) as exc:
            load_dataset(tmp_path / "bad.json")
        assert exc.value.field == field and match in str(exc.value), exc.value


# -- the rule-based filter ----------------------------------------------------------------------


def test_filter_passes_a_normal_clip_and_flags_bad_ones():
    ok = filter_motion(make_motion(60))
    assert ok.passed and ok.reasons == [] and ok.stats["max_abs_roll"] < 0.1
    low = filter_motion(make_motion(60, height=0.2))
    assert not low.passed and any("too low" in r for r in low.reasons)
    rolled = filter_motion(make_motion(60, roll=1.5))
    assert not rolled.passed and any("roll" in r for r in rolled.reasons)
    m = make_motion(60)
    z = m.root_pos.copy()
    z[25:35, 2] += 0.45  # a jump
    jump = filter_motion(m.copy(root_pos=z))
    assert any("jumping" in r for r in jump.reasons) and any("too high" in r for r in jump.reasons)
    assert filter_motion(make_motion(60, height=0.2), FilterConfig(min_root_height=0.1, max_rise=1.0)).passed
