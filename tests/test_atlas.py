"""`gmt-play atlas`: per-clip gating against the eval's, PCA and dominance on data with known answers,
deep links, the no-gating error, the shipped atlas, and (slow) the command end to end in chromium."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from gmt_play.evaluation.atlas import (
    ClipSteps,
    NoGatingError,
    build_atlas,
    check_gating,
    deep_link,
    dominance,
    pca_2d,
    peak_moments,
    sample_indices,
)

REPO = Path(__file__).resolve().parents[1]
POLICY = REPO / "policies" / "gmt_g1_default.onnx"
SHIPPED_ATLAS = REPO / "policies" / "gmt_g1_default.atlas"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--use-gl=swiftshader", "--enable-unsafe-swiftshader"]  # fmt: skip


def _clip(name, gating, features=None, dt=0.02):
    g = np.asarray(gating, dtype=np.float64)
    feats = {k: np.asarray(v, dtype=np.float64) for k, v in (features or {}).items()}
    return ClipSteps(name=name, time=np.arange(len(g)) * dt, gating=g, features=feats)


# --- the eval's per-clip gating -------------------------------------------------------------------


def test_atlas_mean_gating_equals_the_eval_report(tmp_path):
    """Same policy, same clips: atlas.json's gating_mean is report.json's gating_mean to 1e-6."""
    from gmt_play.evaluation.atlas_cli import run_atlas
    from gmt_play.evaluation.report import write_reports
    from gmt_play.evaluation.runner import EvalJob, EvalSetup, run_jobs
    from gmt_play.sim.options import SimOptions

    motions = [str(REPO / "motions" / "wave.npz"), str(REPO / "motions" / "squat.npz")]
    options = SimOptions(duration=1.0)
    results = run_jobs(EvalSetup(str(POLICY)), [EvalJob(i, m, options) for i, m in enumerate(motions)], progress=False)
    report = write_reports(tmp_path / "eval", results, {})
    eval_gating = {Path(c["motion"]).stem: c["gating_mean"] for c in report["clips"]}
    atlas = run_atlas(str(POLICY), motions, tmp_path / "atlas", options=options, progress=False)
    on_disk = json.loads((tmp_path / "atlas" / "atlas.json").read_text())
    assert [c["name"] for c in on_disk["clips"]] == ["wave", "squat"] and set(eval_gating) == {"wave", "squat"}
    for c in on_disk["clips"]:
        assert c["steps"] == 50 and len(c["gating_mean"]) == 4
        np.testing.assert_allclose(c["gating_mean"], eval_gating[c["name"]], atol=1e-6, rtol=0)
    # the top-share field agrees too, and the page carries every clip's deep links
    for c, r in zip(atlas["clips"], report["clips"]):
        np.testing.assert_allclose(c["gating_top_share"], r["gating_top_share"], atol=1e-4)
        assert [p["link"] for p in c["peaks"]] == [f"/?motion={c['name']}&t={p['t']:.2f}" for p in c["peaks"]]
    page = (tmp_path / "atlas" / "index.html").read_text()
    assert "href='/?motion=wave&amp;t=" in page and '<script type="application/json" id="atlas-data">' in page


def test_step_features_are_physical(tmp_path):
    """Root height near the G1's standing 0.74-0.8 m, speeds and arm activity non-negative, and the
    arms of arm_circles far busier than those of stand."""
    from gmt_play.evaluation.atlas_cli import run_atlas
    from gmt_play.sim.options import SimOptions

    motions = [str(REPO / "motions" / f"{n}.npz") for n in ("arm_circles", "stand")]
    atlas = run_atlas(str(POLICY), motions, tmp_path, options=SimOptions(duration=2.0), progress=False)
    for clip in atlas["clips"]:
        s = clip["series"]
        assert 0.6 < min(s["root_height"]) and max(s["root_height"]) < 0.9
        for key in ("root_speed", "arm_activity", "ref_root_speed", "ref_arm_activity"):
            assert all(v is not None and v >= 0 for v in s[key]), key
    circles, stand = (c["feature_mean"] for c in atlas["clips"])
    assert circles["ref_arm_activity"] > 5 * stand["ref_arm_activity"]
    assert circles["arm_activity"] > 3 * stand["arm_activity"]


# --- PCA -----------------------------------------------------------------------------------------


def test_pca_recovers_a_known_plane():
    rng = np.random.default_rng(0)
    k, n = 5, 4000
    u = np.array([1.0, -1.0, 0.0, 0.0, 0.0]) / math.sqrt(2)
    v = np.array([1.0, 1.0, -2.0, 0.0, 0.0]) / math.sqrt(6)
    a, b = rng.normal(0, 3.0, n), rng.normal(0, 1.0, n)
    mean = np.array([0.2, 0.3, 0.1, 0.25, 0.15])
    x = mean + np.outer(a, u) + np.outer(b, v) + rng.normal(0, 0.01, (n, k))
    p = pca_2d(x)
    assert abs(p.components[0] @ u) > 0.9999 and abs(p.components[1] @ v) > 0.999
    np.testing.assert_allclose(p.mean, x.mean(axis=0))
    # variance shares: 9 : 1 of the plane, a sliver of noise elsewhere
    total = 9 + 1 + k * 1e-4
    np.testing.assert_allclose(p.explained, [9 / total, 1 / total], atol=0.01)
    # the coordinates are the latent a, b up to sign
    assert abs(np.corrcoef(p.coords[:, 0], a)[0, 1]) > 0.9999 and abs(np.corrcoef(p.coords[:, 1], b)[0, 1]) > 0.999
    # against the covariance's eigenvectors (an independent route)
    w, vecs = np.linalg.eigh(np.cov(x.T))
    assert abs(vecs[:, -1] @ p.components[0]) > 0.9999 and abs(vecs[:, -2] @ p.components[1]) > 0.9999


def test_pca_separates_expert_clusters_with_a_fixed_sign():
    """Three clusters of gating vectors (each near one expert): PC1 and PC2 put them apart, and the
    same data gives the same signs."""
    rng = np.random.default_rng(1)
    centres = np.array([[0.8, 0.1, 0.1], [0.1, 0.8, 0.1], [0.1, 0.1, 0.8]])
    x = np.concatenate([c + rng.normal(0, 0.02, (300, 3)) for c in centres])
    p = pca_2d(x)
    labels = np.repeat(np.arange(3), 300)
    means = np.array([p.coords[labels == i].mean(axis=0) for i in range(3)])
    spread = max(p.coords[labels == i].std(axis=0).max() for i in range(3))
    gaps = [np.linalg.norm(means[i] - means[j]) for i in range(3) for j in range(i)]
    assert min(gaps) > 10 * spread
    assert p.explained.sum() > 0.99
    for row in p.components:
        assert row[np.argmax(np.abs(row))] > 0
    q = pca_2d(x[::-1].copy())
    np.testing.assert_allclose(q.components, p.components, atol=1e-9)


def test_pca_of_constant_or_single_step_gating_is_zero():
    p = pca_2d(np.tile([0.25, 0.75], (10, 1)))
    assert np.all(p.coords == 0) and np.all(p.explained == 0)
    assert pca_2d(np.array([[0.5, 0.5]])).coords.shape == (1, 2)


# --- dominance -----------------------------------------------------------------------------------


def _synthetic():
    # clip "walk": 10 steps, expert 0 on steps 0-6 (its weight peaks at step 4), expert 1 on 7-9
    walk = np.tile([0.6, 0.3, 0.1], (10, 1))
    walk[4] = [0.9, 0.05, 0.05]
    walk[7:] = [0.2, 0.7, 0.1]
    walk[8] = [0.1, 0.85, 0.05]
    # clip "wave": 10 steps, all expert 2, expert 1 highest (never argmax) at step 3
    wave = np.tile([0.1, 0.2, 0.7], (10, 1))
    wave[3] = [0.05, 0.45, 0.5]
    speed = {"walk": np.r_[np.full(7, 1.0), np.full(3, 0.5)], "wave": np.zeros(10)}
    arm = {"walk": np.full(10, 0.1), "wave": np.full(10, 2.0)}
    clips = [_clip(n, g, {"root_speed": speed[n], "arm_activity": arm[n]}) for n, g in (("walk", walk), ("wave", wave))]
    return clips


def test_dominance_table_on_synthetic_gating():
    clips = _synthetic()
    rows = dominance(clips, ("root_speed", "arm_activity"))
    assert [r.steps for r in rows] == [7, 3, 10]
    np.testing.assert_allclose([r.share for r in rows], [0.35, 0.15, 0.5])
    # features on the steps each expert is the argmax
    assert rows[0].feature_means == {"root_speed": 1.0, "arm_activity": pytest.approx(0.1)}
    assert rows[1].feature_means == {"root_speed": 0.5, "arm_activity": pytest.approx(0.1)}
    assert rows[2].feature_means == {"root_speed": 0.0, "arm_activity": 2.0}
    # z against the library: speed mean 0.425, arm mean 1.05
    speed = np.r_[clips[0].features["root_speed"], clips[1].features["root_speed"]]
    assert rows[0].feature_z["root_speed"] == pytest.approx((1.0 - speed.mean()) / speed.std())
    assert rows[2].feature_z["arm_activity"] > 0.9 and rows[0].feature_z["arm_activity"] < -0.9
    # weights
    g = np.concatenate([c.gating for c in clips])
    np.testing.assert_allclose([r.mean_weight for r in rows], g.mean(axis=0))
    assert rows[0].weight_when_dominant == pytest.approx(g[:7, 0].mean())
    # clips it dominates most, and where it weighs most
    assert rows[0].top_clips == [("walk", 0.7)] and rows[1].top_clips == [("walk", 0.3)]
    assert rows[2].top_clips == [("wave", 1.0)]
    assert [n for n, _ in rows[1].top_weight_clips] == ["walk", "wave"]
    # expert 2's weight rises with arm activity over all steps
    assert rows[2].correlation["arm_activity"] > 0.9 and rows[2].correlation["root_speed"] < -0.5


def test_never_dominant_expert_has_no_feature_means():
    clips = [_clip("a", np.tile([0.7, 0.2, 0.1], (5, 1)), {"root_speed": np.ones(5)})]
    rows = dominance(clips, ("root_speed",))
    assert rows[1].steps == 0 and rows[1].share == 0 and math.isnan(rows[1].feature_means["root_speed"])
    assert math.isnan(rows[1].weight_when_dominant) and rows[1].top_clips == []


def test_peak_moments_and_deep_links():
    walk, wave = _synthetic()
    peaks = peak_moments(walk)
    assert [p.time for p in peaks] == pytest.approx([4 * 0.02, 8 * 0.02, 0.0])
    assert [p.dominant for p in peaks] == [True, True, False]
    assert peaks[0].weight == pytest.approx(0.9)
    wp = peak_moments(wave)
    assert wp[1].time == pytest.approx(3 * 0.02) and not wp[1].dominant
    # expert 2 is the argmax on every step; its highest weight there is 0.7, first reached at step 0
    assert wp[2].dominant and wp[2].weight == pytest.approx(0.7) and wp[2].time == 0.0
    assert deep_link("/", "walk", 0.08) == "/?motion=walk&t=0.08"
    assert deep_link("http://127.0.0.1:8000/", "shipped/a b&c", 1.234) == (
        "http://127.0.0.1:8000/?motion=shipped%2Fa%20b%26c&t=1.23"
    )
    assert deep_link("/play?x=1", "w", 2) == "/play?x=1&motion=w&t=2.00"


def test_build_atlas_links_and_downsampling():
    clips = _synthetic()
    full = {"root_height": 0.75, "ref_root_speed": 0.0, "ref_root_height": 0.75, "ref_arm_activity": 0.0}
    for c in clips:
        c.features.update({k: np.full(c.steps, v) for k, v in full.items()})
    atlas = build_atlas(clips, "p/moe.onnx", playground_url="/pg")
    assert atlas["policy_name"] == "moe" and atlas["experts"] == 3 and atlas["steps"] == 20
    walk = atlas["clips"][0]
    assert walk["dominant"] == 0 and walk["gating_top_share"] == [0.7, 0.3, 0.0]
    assert walk["peaks"][0]["link"] == "/pg?motion=walk&t=0.08"
    assert atlas["dominance"][0]["top_clips"][0]["link"] == "/pg?motion=walk&t=0.08"
    json.dumps(atlas, allow_nan=False)  # NaN (never-dominant means) stored as null
    assert atlas["dominance"][1]["feature_means"]["root_speed"] == 0.5
    # a long clip is thinned evenly to the page's budget, a short one kept whole
    assert len(sample_indices(10, 60)) == 10
    idx = sample_indices(30000, 60)
    assert 50 <= len(idx) <= 100 and np.all(np.diff(idx) == idx[1] - idx[0])
    assert len(sample_indices(30000, 1)) <= 300


# --- a policy without gating ---------------------------------------------------------------------


def _no_gating_onnx(path: Path) -> Path:
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    from gmt_play.obs import GMT_OFFICIAL
    from gmt_play.policy.config import from_preset
    from gmt_play.policy.metadata import write_metadata

    w = numpy_helper.from_array(np.zeros((2154, 23), dtype=np.float32), "w")
    graph = helper.make_graph(
        [helper.make_node("MatMul", ["obs", "w"], ["actions"])], "plain",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, [1, 2154])],
        [helper.make_tensor_value_info("actions", TensorProto.FLOAT, [1, 23])], initializer=[w],
    )  # fmt: skip
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.save(model, str(path))
    write_metadata(path, from_preset("gmt", "gmt-official"), GMT_OFFICIAL)
    return path


def test_policy_without_gating_errors_cleanly(tmp_path, capsys):
    from gmt_play.cli import main

    pol = _no_gating_onnx(tmp_path / "plain.onnx")
    with pytest.raises(NoGatingError, match=r"plain\.onnx: the policy has no gating output \(outputs: \['actions'\]\)"):
        check_gating(str(pol))
    out = tmp_path / "atlas"
    rc = main(["atlas", "--policy", str(pol), "--motions", str(REPO / "motions" / "wave.npz"), "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and f"{pol}: the policy has no gating output" in err and "gating_output" in err
    assert not out.exists()  # nothing written, no clip run


# --- the shipped atlas ---------------------------------------------------------------------------


def test_shipped_atlas_covers_the_shipped_motions_and_is_small():
    from gmt_play.motion.dataset import load_dataset

    if not (SHIPPED_ATLAS / "atlas.json").is_file():
        pytest.fail(
            f"{SHIPPED_ATLAS}/atlas.json is missing: gmt-play atlas --policy {POLICY} --motions motions/ --out {SHIPPED_ATLAS}"
        )
    atlas = json.loads((SHIPPED_ATLAS / "atlas.json").read_text())
    assert Path(atlas["policy"]).name == POLICY.name and atlas["playground_url"] == "/"
    assert sorted(c["name"] for c in atlas["clips"]) == sorted(e.name for e in load_dataset(REPO / "motions"))
    assert atlas["not_run"] == [] and atlas["experts"] == 4
    size = sum(p.stat().st_size for p in SHIPPED_ATLAS.rglob("*") if p.is_file())
    assert size < 2 * 1024 * 1024, size
    for c in atlas["clips"]:
        assert abs(sum(c["gating_mean"]) - 1) < 1e-4 and len(c["peaks"]) == 4
        assert all(p["link"].startswith(f"/?motion={c['name']}&t=") for p in c["peaks"])


# --- end to end (slow) ---------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="no chromium on PATH (apt-get install chromium)")
def test_atlas_command_end_to_end_in_chromium(tmp_path):
    """`gmt-play atlas` with two workers over the shipped motions (2 s each), then the page in chromium:
    no script errors, every plot drawn, links in the playground's form."""
    import subprocess
    import sys

    from playwright.sync_api import sync_playwright

    out = tmp_path / "atlas"
    cmd = [sys.executable, "-m", "gmt_play.cli", "atlas", "--policy", str(POLICY), "--motions", str(REPO / "motions"),
           "--out", str(out), "--workers", "2", "--duration", "2", "--playground-url", "http://127.0.0.1:8000/"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "7 clips" in proc.stdout and "[7/7]" in proc.stderr  # progress lines
    atlas = json.loads((out / "atlas.json").read_text())
    assert len(atlas["clips"]) == 7 and all(c["steps"] == 100 for c in atlas["clips"])
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        page = browser.new_page()
        errors = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.goto((out / "index.html").as_uri())
        page.wait_for_function("window.atlasPainted > 0", timeout=20000)
        assert errors == []
        assert page.locator("#multiples canvas").count() == 7
        assert page.locator("#heatmap tbody tr").count() == 7
        # the scatter has coloured pixels; switching the colouring redraws it
        drawn = "(() => { const c = document.getElementById('pca'); const d = c.getContext('2d')" \
                ".getImageData(0, 0, c.width, c.height).data; let n = 0; for (let i = 3; i < d.length; i += 4) " \
                "if (d[i]) n++; return n; })()"  # fmt: skip
        assert page.evaluate(drawn) > 1000
        page.select_option("#colour", "ref_arm_activity")
        assert "reference arm activity" in page.locator("#legend").inner_text()
        hrefs = page.eval_on_selector_all("#heatmap a.cell", "els => els.map(e => e.getAttribute('href'))")
        assert len(hrefs) == 28 and all(h.startswith("http://127.0.0.1:8000/?motion=") and "&t=" in h for h in hrefs)
        # sorting by expert 1 orders the rows by their mean weight, largest first
        page.click("#heatmap th[data-sort='1']")
        col = page.eval_on_selector_all("#heatmap tbody tr", "rs => rs.map(r => +r.cells[2].dataset.v)")
        assert col == sorted(col, reverse=True)
        browser.close()
