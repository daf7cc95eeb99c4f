"""`gmt-play motion info|convert|validate|filter`, run in-process."""

from __future__ import annotations

import argparse
import json
import pickle
import sys
from pathlib import Path

import numpy as np
import pytest

from gmt_play.motion.formats.g1_csv import read_csv_array
from gmt_play.motion.io import load_motion, save_motion
from gmt_play.motion.motion import IDX_29_TO_23, JOINT_SETS

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_motion_io import csv_table, gmt_dict, make_motion, need_shared, write_csv  # noqa: E402


def _main():
    """The real `gmt_play.cli.main`; while another command group is still missing, a parser with
    only the motion commands and the same error handling."""
    try:
        from gmt_play.cli import build_parser, main

        build_parser()  # fails while a registered command group cannot be imported yet
        return main
    except ModuleNotFoundError:
        from gmt_play.motion.cli import build_parser

        def main(argv):
            args = build_parser().parse_args(argv)
            try:
                return int(args.func(args) or 0)
            except (ValueError, FileNotFoundError, KeyError) as err:
                print(f"gmt-play: error: {err}", file=sys.stderr)
                return 2

        return main


@pytest.fixture
def cli(capsys):
    main = _main()

    def run(*argv) -> tuple[int, str, str]:
        rc = main([str(a) for a in argv])
        out, err = capsys.readouterr()
        return rc, out, err

    return run


def test_motion_cli_module_imports_only_argparse():
    import gmt_play.motion.cli as mod

    imported = {name for name, value in vars(mod).items() if isinstance(value, type(argparse))}
    assert imported == {"argparse"}


def test_info_text_and_json(cli, tmp_path):
    path = save_motion(make_motion(31, 23, fps=30.0, bodies=4), tmp_path / "clip.pkl")
    rc, out, _ = cli("motion", "info", path)
    assert rc == 0 and "gmt-pickle" in out and "g1_23dof" in out and "31 (1.00 s)" in out
    rc, out, _ = cli("motion", "info", path, "--json")
    info = json.loads(out)
    assert rc == 0 and info["fps"] == 30.0 and info["frames"] == 31 and info["dof"] == 23 and info["bodies"] == 4
    assert info["root_height"]["min"] == pytest.approx(0.79) and info["format"] == "gmt-pickle"


def test_info_csv_needs_fps(cli, tmp_path):
    path = write_csv(tmp_path / "clip.csv", csv_table(10))
    rc, _, err = cli("motion", "info", path)
    assert rc == 2 and "fps" in err and "--fps" in err and "Traceback" not in err
    rc, out, _ = cli("motion", "info", path, "--fps", 60, "--json")
    assert rc == 0 and json.loads(out)["fps"] == 60.0 and json.loads(out)["fps_source"] == "argument"


def test_info_refuses_a_malicious_pickle(cli, tmp_path):
    from hostile_pickles import Evil

    marker = tmp_path / "pwned"
    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps({**gmt_dict(), "fps": Evil(marker)}))
    rc, _, err = cli("motion", "info", path)
    assert rc == 2 and "refused" in err and not marker.exists()


def test_convert_29dof_csv_to_23dof(cli, tmp_path):
    table = csv_table(15, 29)
    src = write_csv(tmp_path / "in.csv", table)
    out = tmp_path / "out.csv"
    rc, text, _ = cli("motion", "convert", src, out, "--in-fps", 60, "--dof", 23)
    assert rc == 0 and "g1_23dof" in text
    written = read_csv_array(out)
    assert written.shape == (15, 30)
    np.testing.assert_allclose(written[:, :7], table[:, :7], atol=1e-6)
    np.testing.assert_allclose(written[:, 7:], table[:, 7 + IDX_29_TO_23], atol=1e-6)
    back = load_motion(out)  # fps comes from the sidecar convert wrote
    assert back.fps == 60.0 and back.joint_names == JOINT_SETS["g1_23dof"]


def test_convert_resamples_and_changes_format(cli, tmp_path):
    src = save_motion(make_motion(31, 23, fps=30.0), tmp_path / "clip.pkl")
    rc, _, _ = cli("motion", "convert", src, tmp_path / "clip.npz", "--fps", 60, "--dof", 29)
    m = load_motion(tmp_path / "clip.npz")
    assert rc == 0 and m.fps == 60.0 and m.num_frames == 61 and m.joint_set == "g1_29dof"
    assert m.meta["format"] == "gmt-play-npz"
    rc, _, err = cli("motion", "convert", src, tmp_path / "clip.txt")
    assert rc == 2 and ".txt" in err


def test_validate_lists_every_problem(cli, tmp_path):
    good = save_motion(make_motion(), tmp_path / "good.npz")
    bad = tmp_path / "bad"
    bad.mkdir()
    d = gmt_dict()
    d["fps"] = 0
    d["dof_pos"][3, 1] = np.nan
    (bad / "two_problems.pkl").write_bytes(pickle.dumps(d))
    (bad / "empty.csv").write_text("")
    data = pickle.dumps(gmt_dict())
    (bad / "cut.pkl").write_bytes(data[: len(data) // 3])
    (bad / "nofps.csv").write_text("\n".join(",".join(map(str, r)) for r in csv_table(3)))
    rc, out, _ = cli("motion", "validate", good, bad)
    lines = out.strip().splitlines()
    assert rc == 1
    assert f"ok: {good}" in lines
    problems = [ln for ln in lines if ln.startswith(str(bad))]
    assert len(problems) == 5, out  # fps + dof_pos, empty, truncated, fps unknown
    assert any("two_problems.pkl: field 'fps'" in p for p in problems)
    assert any("two_problems.pkl: field 'dof_pos'" in p for p in problems)
    assert any("empty.csv" in p and "empty" in p for p in problems)
    assert any("cut.pkl" in p and "truncated" in p for p in problems)
    assert any("nofps.csv: field 'fps'" in p for p in problems)
    assert lines[-1] == "5 files checked, 5 problems in 4 files"
    rc, out, _ = cli("motion", "validate", good)
    assert rc == 0 and "1 files checked, 0 problems" in out
    rc, out, _ = cli("motion", "validate", tmp_path / "missing.pkl")
    assert rc == 1 and "no such file" in out


def test_validate_fps_for_csv(cli, tmp_path):
    path = write_csv(tmp_path / "clip.csv", csv_table(5))
    assert cli("motion", "validate", path)[0] == 1
    assert cli("motion", "validate", path, "--fps", 30)[0] == 0


def test_filter_folder_and_manifest(cli, tmp_path):
    save_motion(make_motion(60), tmp_path / "ok.npz")
    save_motion(make_motion(60, height=0.2), tmp_path / "low.npz")
    save_motion(make_motion(60, roll=1.5), tmp_path / "rolled.pkl")
    rc, out, _ = cli("motion", "filter", tmp_path)
    assert rc == 0 and "PASS ok" in out and "FLAG low" in out and "FLAG rolled" in out and "2 of 3 clips flagged" in out
    rc, out, _ = cli("motion", "filter", tmp_path, "--json")
    res = json.loads(out)
    verdicts = {c["name"]: c for c in res["clips"]}
    assert res["flagged"] == 2 and verdicts["ok"]["passed"] and not verdicts["low"]["passed"]
    assert any("too low" in r for r in verdicts["low"]["reasons"]) and any(
        "roll" in r for r in verdicts["rolled"]["reasons"]
    )
    assert cli("motion", "filter", tmp_path, "--strict")[0] == 1
    rc, out, _ = cli("motion", "filter", tmp_path / "low.npz", "--min-height", 0.1, "--max-rise", 1, "--strict")
    assert rc == 0 and "PASS low" in out
    (tmp_path / "set.toml").write_text('[[clips]]\npath = "ok.npz"\nname = "fine"\n')
    rc, out, _ = cli("motion", "filter", tmp_path / "set.toml", "--strict")
    assert rc == 0 and "PASS fine" in out


def test_filter_reports_unreadable_files(cli, tmp_path):
    (tmp_path / "broken.pkl").write_bytes(b"\x80\x04garbage")
    rc, out, _ = cli("motion", "filter", tmp_path)
    assert rc == 1 and "ERROR" in out and "broken.pkl" in out


def test_validate_and_filter_the_reference_data(cli):
    root = need_shared()
    rc, out, _ = cli("motion", "validate", root / "gmt", root / "g1_moves" / "B_HandsUp_mjlab.npz")
    assert rc == 0 and "5 files checked, 0 problems" in out
    rc, out, _ = cli("motion", "validate", root / "g1_moves" / "csv", "--fps", 60)
    assert rc == 0 and "50 files checked, 0 problems" in out
    rc, out, _ = cli("motion", "filter", root / "gmt", "--json")
    assert rc == 0 and json.loads(out)["flagged"] == 0
    rc, out, _ = cli("motion", "info", root / "gmt" / "squat.pkl", "--json")
    assert json.loads(out)["fps"] == pytest.approx(60.0, abs=1e-3)
