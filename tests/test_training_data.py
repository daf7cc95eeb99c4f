"""Training data: manifest provenance and splits, human clips retargeted (and cached), mirroring."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import shared_path

from gmt_play.motion.dataset import load_dataset
from gmt_play.motion.errors import MotionFormatError

pytest.importorskip("tensordict", reason="training extras not installed: pip install -e '.[train]'")


def _manifest(tmp_path, body: str):
    p = tmp_path / "m.toml"
    p.write_text(body)
    return p


def test_manifest_keeps_source_licence_and_split(tmp_path):
    from gmt_play.motion.dataset import load_entry

    repo_motion = Path("motions/wave.npz").resolve()
    p = _manifest(tmp_path, f'[[clips]]\npath = "{repo_motion}"\nsource = "gmt-play"\nlicence = "Apache-2.0"\n'
                             'duration_s = 5.0\nsplit = "holdout"\n')  # fmt: skip
    (entry,) = load_dataset(p)
    m = load_entry(entry)
    assert (m.meta["split"], m.meta["source"], m.meta["licence"]) == ("holdout", "gmt-play", "Apache-2.0")


@pytest.mark.parametrize(
    "line, field",
    [
        ('split = "test"', "clips[0].split"),
        ("sample = -1", "clips[0].sample"),
        ('duration_s = "long"', "clips[0].duration_s"),
    ],
)
def test_bad_manifest_fields_are_named(tmp_path, line, field):
    repo_motion = Path("motions/wave.npz").resolve()
    p = _manifest(tmp_path, f'[[clips]]\npath = "{repo_motion}"\n{line}\n')
    with pytest.raises(MotionFormatError) as err:
        load_dataset(p)
    assert field in str(err.value) and "m.toml" in str(err.value)


def test_split_holds_out_manifest_clips_and_their_mirrors(tmp_path):
    from gmt_train.run_config import load_run_config
    from gmt_train.teacher import split_data

    wave = Path("motions/wave.npz").resolve()
    squat = Path("motions/squat.npz").resolve()
    p = _manifest(tmp_path, f'[[clips]]\npath = "{wave}"\nsplit = "holdout"\n[[clips]]\npath = "{squat}"\n')
    cfg = load_run_config(None, {"data": [str(p)], "mirror": True})
    train, held = split_data(cfg)
    assert sorted(m.name for m in train) == ["squat", "squat~mirror"]
    assert [m.name for m in held] == ["wave"]


def test_human_clips_are_retargeted_once_then_read_from_the_cache(tmp_path, monkeypatch):
    mdm = shared_path("data", "human", "mdm", "toolbox_results.npy")
    from gmt_train import training_data as data

    monkeypatch.setattr(data, "CACHE", tmp_path / "cache")
    p = _manifest(tmp_path, f'[[clips]]\npath = "{mdm}"\nname = "toolbox"\nrepetition = 1\nlicence = "MIT"\n')
    (m,) = data.load_training_motions([p])
    assert m.name == "toolbox" and m.fps == data.RETARGET_FPS and m.dof == 23 and m.meta["licence"] == "MIT"
    assert len(list((tmp_path / "cache").glob("*.npz"))) == 1
    calls = []
    monkeypatch.setattr("gmt_play.retarget.retarget.retarget", lambda *a, **k: calls.append(1))
    (again,) = data.load_training_motions([p])
    assert not calls and again.num_frames == m.num_frames


def test_generalist_manifest_lists_every_clip_with_provenance_and_a_fifth_held_out():
    shared_path("data", "motions", "g1_moves", "csv")
    entries = load_dataset("training/configs/data_generalist.toml")
    moves = [e for e in entries if e.category == "g1_moves"]
    assert len(moves) == 50 and all(e.source and e.licence for e in entries)
    held = {e.name for e in moves if e.split == "holdout"}
    assert len(held) == 10 and {"J_ShortDance14_Disco", "M_ShortMove13"} <= held
    assert all(e.split == "train" for e in entries if e.category != "g1_moves")
