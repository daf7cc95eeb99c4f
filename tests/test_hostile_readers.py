"""Hostile motion files: tiny files that declare (or build) huge sizes are refused before anything big is
allocated, with a MotionFormatError naming the file and the field; the CLIs report them and exit non-zero.

Every hostile file is generated here. Memory is measured in one child process (ru_maxrss growth per file),
so a regression shows up as a failed assertion rather than as this test run being killed.
"""

from __future__ import annotations

import io
import json
import pickle
import struct
import subprocess
import sys
import zipfile
import zlib
from pathlib import Path

import numpy as np
import numpy.lib.format as npy_format
import pytest
from hostile_pickles import ForgedArray, RangeList

from gmt_play.cli import main
from gmt_play.motion.errors import MotionFormatError
from gmt_play.motion.formats.safe_npz import read_npy_header
from gmt_play.motion.io import check_file, load_motion, save_motion
from gmt_play.motion.motion import Motion
from gmt_play.motion.validate import DEFAULT_MAX_FRAMES, Limits, limits_for_upload
from gmt_play.retarget.formats import load_human, read_humanml3d

MAX_GROWTH_MB = 200
BOMB_FRAMES = 20_000_000


# --- building hostile files -------------------------------------------------------------------------


def npy_header(shape: tuple[int, ...], descr: str = "<f8", version: tuple[int, int] = (1, 0)) -> bytes:
    buf = io.BytesIO()
    d = {"descr": descr, "fortran_order": False, "shape": shape}
    (npy_format.write_array_header_1_0 if version == (1, 0) else npy_format.write_array_header_2_0)(buf, d)
    return buf.getvalue()


def npy_bytes(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, arr)
    return buf.getvalue()


def write_zip(path: Path, members: list[tuple]) -> Path:
    """A zip written by hand, so a member can claim any uncompressed size: (name, stored bytes, claimed
    uncompressed size, method[, crc]). Sizes go in zip64 extra fields. A deflated member's CRC defaults
    to 0: it is checked only once the member is inflated to its end, which a bomb must never be."""
    out, central = bytearray(), bytearray()
    for name, data, size, method, *given in members:
        n, offset = name.encode(), len(out)
        crc = zlib.crc32(data) if method == zipfile.ZIP_STORED else (given or [0])[0]
        extra = struct.pack("<HHQQ", 1, 16, size, len(data))
        out += struct.pack("<4sHHHHHIIIHH", b"PK\x03\x04", 45, 0, method, 0, 0x21, crc, 2**32 - 1, 2**32 - 1,
                           len(n), len(extra)) + n + extra + data  # fmt: skip
        cextra = struct.pack("<HHQQQ", 1, 24, size, len(data), offset)
        central += struct.pack("<4sHHHHHHIIIHHHHHII", b"PK\x01\x02", 45, 45, 0, method, 0, 0x21, crc, 2**32 - 1,
                               2**32 - 1, len(n), len(cextra), 0, 0, 0, 0, 2**32 - 1) + n + cextra  # fmt: skip
    end = struct.pack("<4sHHHHIIH", b"PK\x05\x06", 0, 0, len(members), len(members), len(central), len(out), 0)
    path.write_bytes(bytes(out + central + end))
    return path


def stored(name: str, arr: np.ndarray) -> tuple:
    data = npy_bytes(arr)
    return (name, data, len(data), zipfile.ZIP_STORED)


def native_members() -> list[tuple]:
    """The small members of a native npz (everything but joint_pos)."""
    return [
        stored("format.npy", np.array("gmt-play-motion")),
        stored("version.npy", np.array(1)),
        stored("fps.npy", np.array(50.0)),
        stored("root_pos.npy", np.zeros((1, 3))),
        stored("root_quat_wxyz.npy", np.array([[1.0, 0, 0, 0]])),
    ]


def deflate_zeros(prefix: bytes, zeros: int) -> bytes:
    """A raw deflate stream of `prefix` then `zeros` zero bytes, built in milliseconds: after a full flush
    the compressor starts afresh, so every further MiB of zeros compresses to the same ~1 KB block."""
    mib = 1 << 20
    c = zlib.compressobj(9, zlib.DEFLATED, -15)
    head = min(zeros, mib - len(prefix))
    parts = [c.compress(prefix + bytes(head)) + c.flush(zlib.Z_FULL_FLUSH)]
    blocks, rest = divmod(zeros - head, mib)
    if blocks:
        parts.append((c.compress(bytes(mib)) + c.flush(zlib.Z_FULL_FLUSH)) * blocks)
    parts.append(c.compress(bytes(rest)) + c.flush())
    return b"".join(parts)


def zip_bomb(path: Path) -> Path:
    """4.7 MB: joint_pos of 20 M frames x 29 joints of zeros, really deflated (4.6 GB inflated)."""
    header = npy_header((BOMB_FRAMES, 29))
    size = BOMB_FRAMES * 29 * 8
    data = deflate_zeros(header, size)
    return write_zip(path, [*native_members(), ("joint_pos.npy", data, len(header) + size, zipfile.ZIP_DEFLATED)])


def claimed_frames(path: Path, frames: int = 10**12) -> Path:
    """A header claiming 10^12 frames over a few bytes of data (the zip's sizes agree with the bytes)."""
    with zipfile.ZipFile(path, "w") as z:
        for name, data, _, _ in native_members():
            z.writestr(name, data)
        z.writestr("joint_pos.npy", npy_header((frames, 29)) + bytes(64))
    return path


def size_lie(path: Path) -> Path:
    """A real (10, 29) joint_pos whose zip entry claims 10 GB uncompressed."""
    raw = npy_bytes(np.zeros((10, 29)))
    data = zlib.compress(raw)[2:-4]  # raw deflate: no zlib header and trailer
    return write_zip(path, [*native_members(), ("joint_pos.npy", data, 10**10, zipfile.ZIP_DEFLATED, zlib.crc32(raw))])


def inflated_claim(path: Path) -> Path:
    """Header and zip agree on 1 M frames (232 MB, inside every size limit) but only 4 KB of zeros stand
    behind them: refused from the compression ratio, before 232 MB is allocated."""
    header = npy_header((DEFAULT_MAX_FRAMES, 29))
    data, crc = deflate_zeros(header, 4096), zlib.crc32(header + bytes(4096))
    claimed = len(header) + DEFAULT_MAX_FRAMES * 29 * 8
    return write_zip(path, [*native_members(), ("joint_pos.npy", data, claimed, zipfile.ZIP_DEFLATED, crc)])


def many_members(path: Path) -> Path:
    with zipfile.ZipFile(path, "w") as z:
        for i in range(2000):
            z.writestr(f"m{i}.npy", b"")
    return path


def gmt_pickle(path: Path, **fields) -> Path:
    d = {"fps": 30.0, "root_pos": np.zeros((2, 3)), "root_rot": np.tile([0, 0, 0, 1.0], (2, 1)),
         "dof_pos": np.zeros((2, 23)), **fields}  # fmt: skip
    path.write_bytes(pickle.dumps(d, protocol=4))
    return path


def range_pickle(path: Path) -> Path:
    """61 bytes: list(range(50_000_000)) through admitted globals (1.9 GB if it ran)."""
    path.write_bytes(pickle.dumps(RangeList(50_000_000), protocol=4))
    return path


def memo_bomb(path: Path) -> Path:
    """9 bytes: memo slot 2^28 (numpy-free; the C unpickler sizes its memo from it: 4 GB)."""
    path.write_bytes(b"\x80\x04Nr\xff\xff\xff\x0f.")
    return path


BVH_HEAD = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
  JOINT Spine
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 5 0
    }
  }
}
MOTION
"""


def bvh(path: Path, frames: int, lines: int) -> Path:
    path.write_text(BVH_HEAD + f"Frames: {frames}\nFrame Time: 0.0333333\n" + "0 0 0 0 0 0 0 0 0\n" * lines)
    return path


def csv_rows(path: Path) -> Path:
    """1.2 M one-value rows (2.4 MB): more frames than the limit, counted before anything is parsed."""
    path.write_bytes(b"0\n" * 1_200_000)
    return path


def npy_claim(path: Path, shape: tuple[int, ...], descr: str, data_bytes: int) -> Path:
    path.write_bytes(npy_header(shape, descr) + bytes(data_bytes))
    return path


def mdm_forged(path: Path) -> Path:
    """An MDM results.npy (object header, pickled dict) whose motion array declares 10^9 frames."""
    d = {"motion": ForgedArray((1, 22, 3, 10**9), "<f4", b""), "text": ["walk"], "lengths": np.array([5])}
    path.write_bytes(npy_header((), "|O") + pickle.dumps(d, protocol=3))
    return path


# name: (builder, reader, reader kwargs, expected field, expected words in the problem)
CASES = {
    "zip_bomb": (zip_bomb, "load_motion", {}, "joint_pos", f"{BOMB_FRAMES} frames is absurd"),
    "claimed_frames": (claimed_frames, "load_motion", {}, "joint_pos", "1000000000000 frames is absurd"),
    "size_lie": (size_lie, "load_motion", {}, "joint_pos", "truncated or forged size"),
    "inflated_claim": (inflated_claim, "load_motion", {}, "joint_pos", "compression bomb"),
    "many_members": (many_members, "load_motion", {}, None, "2000 members"),
    "range_pickle": (range_pickle, "load_motion", {}, "pickle", "list of 50000000 items"),
    "huge_array_pickle": (
        lambda p: gmt_pickle(p, dof_pos=ForgedArray((10**9, 23), "<f8", b"")),
        "load_motion",
        {},
        "pickle",
        "array budget",
    ),  # fmt: skip
    "short_object_array": (
        lambda p: gmt_pickle(p, link_body_list=ForgedArray((10**6,), object, [0])),
        "load_motion",
        {},
        "pickle",
        "holds 1 elements, expected 1000000",
    ),  # fmt: skip
    "memo_bomb": (memo_bomb, "load_motion", {}, None, "expected a dict"),
    "bvh_frames": (
        lambda p: bvh(p, 1_000_000_000, 2),
        "parse_bvh",
        {},
        "Frames (line 17)",
        "1000000000 frames is absurd",
    ),  # fmt: skip
    "bvh_lie": (lambda p: bvh(p, 900_000, 3), "parse_bvh", {}, "Frames", "header says 900000 frames but 3"),
    "csv_rows": (csv_rows, "load_motion", {"fps": 30.0}, "rows", "more than 1000000 frames is absurd"),
    "npy_claim": (
        lambda p: npy_claim(p, (10**9, 22, 3), "<f8", 64),
        "read_humanml3d",
        {},
        "array",
        "1000000000 frames is absurd",
    ),  # fmt: skip
    "npy_truncated": (
        lambda p: npy_claim(p, (500_000, 22, 3), "<f4", 1024),
        "read_humanml3d",
        {},
        "array",
        "truncated or forged size",
    ),  # fmt: skip
    "mdm_forged": (mdm_forged, "load_human", {}, "pickle", "array budget"),
}
# load_motion finds the format from the content, so its files are named .bin (uploads get renamed)
SUFFIX = {"parse_bvh": ".bvh", "read_humanml3d": ".npy", "load_human": ".npy"}

CHILD = r"""
import json, resource, sys
from gmt_play.motion.errors import MotionFormatError
from gmt_play.motion.io import load_motion
from gmt_play.retarget.bvh import parse_bvh
from gmt_play.retarget.formats import load_human, read_humanml3d

READERS = {"load_motion": load_motion, "parse_bvh": parse_bvh, "load_human": load_human, "read_humanml3d": read_humanml3d}
def peak_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux

out = {}
for name, reader, path, kwargs in json.loads(sys.argv[1]):
    before = peak_mb()
    try:
        READERS[reader](path, **kwargs)
        result = {"refused": False}
    except MotionFormatError as err:
        result = {"refused": True, "path": err.path, "field": err.field, "problem": err.problem}
    except BaseException as err:
        result = {"refused": False, "error": f"{type(err).__name__}: {err}"}
    result["growth_mb"] = peak_mb() - before
    out[name] = result
    print(json.dumps({name: result}), file=sys.stderr, flush=True)
print(json.dumps(out))
"""


@pytest.fixture(scope="module")
def refusals(tmp_path_factory) -> dict:
    """Build every hostile file, then read them all in one child process."""
    folder = tmp_path_factory.mktemp("hostile")
    jobs = []
    for name, (build, reader, kwargs, _, _) in CASES.items():
        path = build(folder / f"{name}{SUFFIX.get(reader, '.bin')}")
        jobs.append([name, reader, str(path), kwargs])
    run = subprocess.run([sys.executable, "-c", CHILD, json.dumps(jobs)], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, f"child died (rc {run.returncode}); last results:\n{run.stderr[-3000:]}"
    results = json.loads(run.stdout)
    for name, _, path, _ in jobs:
        results[name]["file"], results[name]["file_bytes"] = path, Path(path).stat().st_size
    return results


@pytest.mark.parametrize("name", list(CASES))
def test_hostile_file_is_refused_without_allocating(refusals, name):
    _, _, _, field, words = CASES[name]
    r = refusals[name]
    assert r["refused"], r
    assert r["path"] == r["file"] and r["field"] == field, r
    assert words in r["problem"], r
    assert r["growth_mb"] < MAX_GROWTH_MB, r


def test_hostile_files_are_small(refusals):
    """What makes them hostile: a few bytes or MB that declare gigabytes."""
    assert 4_000_000 < refusals["zip_bomb"]["file_bytes"] < 5_000_000
    assert refusals["range_pickle"]["file_bytes"] < 100 and refusals["memo_bomb"]["file_bytes"] < 16


def test_zip_bomb_is_a_real_bomb(tmp_path):
    """The bomb's member really inflates to zeros, and its entry says 4.6 GB."""
    path = zip_bomb(tmp_path / "bomb.npz")
    with zipfile.ZipFile(path) as z:
        info = z.getinfo("joint_pos.npy")
        assert info.file_size == 128 + BOMB_FRAMES * 29 * 8 and info.compress_size < 5_000_000
        with z.open(info) as member:
            head = member.read(8 << 20)  # the first 8 MB of it
    assert read_npy_header("bomb", head).shape == (BOMB_FRAMES, 29)
    assert len(head) == 8 << 20 and head[128:].count(0) == len(head) - 128


def test_check_file_reports_instead_of_raising(tmp_path):
    [problem] = check_file(claimed_frames(tmp_path / "claim.npz"))
    assert problem.field == "joint_pos" and "absurd" in problem.problem


# --- limits ------------------------------------------------------------------------------------------


def test_limits_defaults_env_and_upload(monkeypatch):
    limits = Limits()
    assert limits.frames() == 1_000_000 and limits.file_bytes() == 1 << 30
    assert limits.array_bytes() == 2 << 30 and limits.pickle_items() == 2_000_000
    assert Limits(max_file_bytes=1 << 20).array_bytes() == 8 << 20  # 8x the file limit under the cap
    monkeypatch.setenv("GMT_PLAY_MAX_MOTION_FRAMES", "500")
    monkeypatch.setenv("GMT_PLAY_MAX_MOTION_ARRAY_BYTES", "1000000")
    assert Limits().frames() == 500 and Limits().array_bytes() == 1_000_000
    assert Limits(max_frames=7).frames() == 7
    monkeypatch.delenv("GMT_PLAY_MAX_MOTION_FRAMES")
    monkeypatch.delenv("GMT_PLAY_MAX_MOTION_ARRAY_BYTES")
    up = limits_for_upload(50 << 20)
    assert up.file_bytes() == 50 << 20 and up.array_bytes() == 400 << 20
    assert up.frames() == (50 << 20) // 60 and up.pickle_items() == 2_000_000
    assert limits_for_upload(1 << 40).file_bytes() == 1 << 30  # never looser than the defaults
    with pytest.raises(ValueError):
        limits_for_upload(0)


def test_upload_limits_refuse_what_default_limits_allow(tmp_path):
    """A clip inside the default limits but over an upload's: refused from the header alone."""
    path = claimed_frames(tmp_path / "long.npz", frames=900_000)
    with pytest.raises(MotionFormatError, match="900000 frames is absurd") as err:
        load_motion(path, limits=limits_for_upload(10 << 20))
    assert err.value.field == "joint_pos"


def test_real_files_still_load(tmp_path):
    t = 40
    m = Motion(50.0, np.zeros((t, 3)) + [0, 0, 0.79], np.tile([1.0, 0, 0, 0], (t, 1)), np.zeros((t, 29)), "g1_29dof")
    for path in (save_motion(m, tmp_path / "a.npz"), save_motion(m, tmp_path / "a.pkl")):
        assert load_motion(path).num_frames == t
    compressed = tmp_path / "c.npz"
    with np.load(tmp_path / "a.npz") as npz, open(compressed, "wb") as f:
        np.savez_compressed(f, **{k: npz[k] for k in npz.files})  # a still clip: zeros compress ~100x
    assert load_motion(compressed).num_frames == t
    for protocol in (2, 3, 5):
        (tmp_path / "p.pkl").write_bytes(pickle.dumps(pickle.loads((tmp_path / "a.pkl").read_bytes()), protocol))
        assert load_motion(tmp_path / "p.pkl").num_frames == t


# --- .npy versions -----------------------------------------------------------------------------------


@pytest.mark.parametrize("version", [(1, 0), (2, 0), (3, 0)])
def test_every_npy_version_reads(tmp_path, version):
    rng = np.random.default_rng(0)
    arr = rng.normal(size=(12, 22, 3))
    path = tmp_path / f"v{version[0]}.npy"
    with open(path, "wb") as f:
        npy_format.write_array(f, arr, version=version)
    header = read_npy_header(path)
    assert header.version == version and header.shape == (12, 22, 3) and header.dtype == np.float64
    assert header.data_offset + header.nbytes == path.stat().st_size
    human = load_human(path)
    assert human.meta["format"] == "humanml3d" and human.num_frames == 12
    np.testing.assert_allclose(read_humanml3d(path).positions, human.positions)


def test_unknown_npy_version_is_refused(tmp_path):
    path = tmp_path / "v9.npy"
    path.write_bytes(b"\x93NUMPY\x09\x00" + bytes(64))
    with pytest.raises(MotionFormatError, match="format version 9.0"):
        read_npy_header(path)


# --- command lines -----------------------------------------------------------------------------------


def test_validate_reports_every_file_and_fails(tmp_path, capsys, monkeypatch):
    good = save_motion(
        Motion(50.0, np.zeros((5, 3)), np.tile([1.0, 0, 0, 0], (5, 1)), np.zeros((5, 23)), "g1_23dof"),
        tmp_path / "good.npz",
    )
    claim, bomb = claimed_frames(tmp_path / "claim.npz"), zip_bomb(tmp_path / "bomb.npz")
    weird = save_motion(load_motion(good), tmp_path / "weird.npz")
    import gmt_play.motion.io as motion_io

    real_check = motion_io.check_file

    def check(path, **kw):  # one file fails in a way no reader foresaw
        if Path(path) == weird:
            raise RuntimeError("disk on fire")
        return real_check(path, **kw)

    monkeypatch.setattr(motion_io, "check_file", check)
    rc = main(["motion", "validate", str(claim), str(bomb), str(weird), str(good)])
    out, err = capsys.readouterr()
    assert rc == 1 and "Traceback" not in out + err
    lines = out.splitlines()
    assert f"ok: {good}" in lines
    assert any(ln.startswith(f"{claim}: field 'joint_pos'") and "absurd" in ln for ln in lines), out
    assert any(ln.startswith(f"{bomb}: field 'joint_pos'") and "absurd" in ln for ln in lines), out
    assert any(ln.startswith(str(weird)) and "RuntimeError: disk on fire" in ln for ln in lines), out
    assert lines[-1] == "4 files checked, 3 problems in 3 files"


def _fake_results(motions):
    from gmt_play.evaluation.runner import ClipResult

    ok = {"success": 1.0, "completion": 1.0, "E_mpkpe": 30.0, "E_mpjpe": 0.05, "steps": 50}
    return [
        ClipResult(0, motions[0], "", ok),
        ClipResult(
            1,
            motions[1],
            "",
            {"success": 0.0, "completion": 0.0, "reason": "error: x", "steps": 0},
            error="could not load: absurd",
        ),  # fmt: skip
    ]


def test_eval_exits_nonzero_when_a_clip_failed(tmp_path, capsys, monkeypatch):
    import gmt_play.evaluation.runner as runner

    monkeypatch.setattr(runner, "run_jobs", lambda setup, jobs, workers=1: _fake_results([j.motion for j in jobs]))
    out = tmp_path / "eval"
    rc = main(["eval", "--policy", "p.onnx", "--motions", "good.npz", "bad.npz", "--out", str(out)])
    _, err = capsys.readouterr()
    assert rc == 1 and "bad.npz: could not load: absurd" in err and "1 of 2 runs failed" in err
    report = json.loads((out / "report.json").read_text())
    assert [c["motion"] for c in report["clips"]] == ["good.npz", "bad.npz"]  # still written for the rest


def test_eval_job_records_a_load_failure(tmp_path, monkeypatch):
    from runtime_helpers import FnPolicy

    from gmt_play.evaluation import runner
    from gmt_play.obs import GMT_OFFICIAL
    from gmt_play.policy.config import from_preset
    from gmt_play.policy.load import LoadedPolicy
    from gmt_play.sim.options import SimOptions

    loaded = LoadedPolicy(FnPolicy(lambda obs, t: np.zeros(23), 2154), from_preset("gmt", "gmt-official"),
                          GMT_OFFICIAL, "config")  # fmt: skip
    monkeypatch.setattr(runner, "_WORKER", {"setup": runner.EvalSetup("p"), "loaded": loaded, "robot_xml": None})
    result = runner.run_job(runner.EvalJob(0, str(claimed_frames(tmp_path / "claim.npz")), SimOptions()))
    assert result.error.startswith("could not load:") and "absurd" in result.error
    assert result.summary["success"] == 0.0


def test_retarget_refuses_a_missing_output_folder(tmp_path, capsys):
    src = tmp_path / "clip.npy"
    np.save(src, np.zeros((3, 22, 3)))
    out = tmp_path / "missing" / "dir" / "x.npz"
    rc = main(["retarget", str(src), "--out", str(out)])
    _, err = capsys.readouterr()
    assert rc == 2 and f"folder {out.parent} does not exist" in err
    assert not (tmp_path / "missing").exists()
    (tmp_path / "report").write_text("")
    rc = main(["retarget", str(src), "--out", str(tmp_path / "x.npz"), "--report", str(tmp_path / "report" / "q.json")])
    assert rc == 2 and "is not a folder" in capsys.readouterr().err
