"""Write training/configs/data_generalist.toml: every usable clip with its source, licence, duration
and split. The held-out fifth of the g1-moves clips is J_ShortDance14_Disco, M_ShortMove13 and a
seeded choice (numpy default_rng(SEED)) of 8 more; everything else trains.

    python tools/make_generalist_manifest.py [--shared ../shared]
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "training" / "configs" / "data_generalist.toml"
FIXED_HOLDOUT = ("J_ShortDance14_Disco", "M_ShortMove13")
SEED = 20
HOLDOUT_SHARE = 0.2


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--shared", default=str(REPO.parent / "shared"))
    args = ap.parse_args()
    from gmt_play.motion.dataset import load_dataset, load_entry
    from gmt_play.retarget.formats import load_human

    shared = Path(args.shared).resolve()
    rel = lambda p: os.path.relpath(p, OUT.parent)  # noqa: E731 - paths relative to the manifest
    clips: list[dict] = []
    for e in load_dataset(REPO / "motions" / "manifest.toml"):
        m = load_entry(e)
        clips.append({"path": rel(e.path), "name": e.name, "category": "shipped", "source": "gmt-play (shipped)",
                      "licence": "Apache-2.0", "duration_s": m.duration})  # fmt: skip
    for p in sorted((shared / "data/motions/gmt").glob("*.pkl")):
        from gmt_play.motion.io import load_motion

        # GMT's squat shares its file name with the shipped one: names must be unique in a manifest.
        name = f"gmt_{p.stem}" if any(c["name"] == p.stem for c in clips) else p.stem
        clips.append({"path": rel(p), "name": name, "category": "gmt", "source": "GMT release",
                      "licence": "Apache-2.0", "duration_s": load_motion(p).duration})  # fmt: skip
    moves = sorted((shared / "data/motions/g1_moves/csv").glob("*.csv"))
    rest = [p.stem for p in moves if p.stem not in FIXED_HOLDOUT]
    n_hold = round(HOLDOUT_SHARE * len(moves)) - len(FIXED_HOLDOUT)
    chosen = set(np.random.default_rng(SEED).choice(rest, size=n_hold, replace=False).tolist())
    held = set(FIXED_HOLDOUT) | chosen
    from gmt_play.motion.io import load_motion

    for p in moves:
        clips.append({"path": rel(p), "name": p.stem, "category": "g1_moves", "fps": 60, "source": "G1 Moves",
                      "licence": "CC-BY-4.0", "duration_s": load_motion(p, fps=60).duration,
                      "split": "holdout" if p.stem in held else "train"})  # fmt: skip
    bvh = shared / "data/human/bvh_cmu/131_01.bvh"
    if bvh.exists():
        h = load_human(bvh)
        clips.append({"path": rel(bvh), "name": "cmu_131_01", "category": "human_bvh",
                      "source": "CMU Graphics Lab Motion Capture Database, subject 131 (retargeted by gmt-play)",
                      "licence": "free for research and commercial use (cite mocap.cs.cmu.edu)",
                      "duration_s": (h.positions.shape[0] - 1) / h.fps})  # fmt: skip
    mdm = shared / "data/human/mdm/toolbox_results.npy"
    if mdm.exists():
        for k in range(3):
            h = load_human(mdm, repetition=k)
            clips.append({"path": rel(mdm), "name": f"mdm_toolbox_{k}", "repetition": k, "category": "human_mdm",
                          "source": "MDM text-to-motion output (retargeted by gmt-play)", "licence": "MIT",
                          "duration_s": (h.positions.shape[0] - 1) / h.fps})  # fmt: skip
    lines = [
        "# The generalist policy's data: the shipped motions, GMT's four released clips, all 50 g1-moves",
        '# clips ("G1 Moves", CC-BY-4.0) and the human clips in ../shared, retargeted by gmt-play at',
        "# load time. Held out (never trained on): one fifth of the g1-moves clips, J_ShortDance14_Disco,",
        f"# M_ShortMove13 and a seeded choice (numpy default_rng({SEED})) of {n_hold} more.",
        "# Written by tools/make_generalist_manifest.py; paths relative to this file.",
        'name = "generalist"',
        "",
    ]
    for c in clips:
        lines.append("[[clips]]")
        for k, v in c.items():
            lines.append(f"{k} = {round(v, 2) if isinstance(v, float) else json.dumps(v) if isinstance(v, str) else v}")
        lines.append("")
    OUT.write_text("\n".join(lines))
    print(f"wrote {OUT}: {len(clips)} clips, {len(held)} held out ({', '.join(sorted(held))})")


if __name__ == "__main__":
    main()
