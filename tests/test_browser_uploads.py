"""Human motion uploaded in a real browser, as a user does it: the page shows progress while the file
is retargeted, shows the retarget report beside the clip, and the shipped policy tracks the clip in
the session's simulation. `gmt-play serve` runs on its built-in defaults (the shipped policies).
The page's flow is checked with one made file and one real one; every human format's upload and play
through the API is tests/test_playground_uploads.py's."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from browser_helpers import BROWSER_MARKS, POLL_MS, REPO, chromium, motion_id, playground_page, serve, text
from conftest import SHARED

from gmt_play.motion.formats.native import read_native
from gmt_play.retarget.synthetic_human import humanml3d_bytes

pytestmark = BROWSER_MARKS


def _walk(seconds: float):
    path = REPO / "motions" / "walk_forward.npz"
    m = read_native(path, np.load(path, allow_pickle=False))
    n = int(seconds * m.fps)
    return m.copy(root_pos=m.root_pos[:n], root_quat_wxyz=m.root_quat_wxyz[:n], joint_pos=m.joint_pos[:n],
                  body_pos=None, body_names=None)  # fmt: skip


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    if not (REPO / "policies" / "gmt_g1_default.onnx").exists():
        pytest.skip("the shipped default policy is absent")
    tmp = tmp_path_factory.mktemp("uploads")
    with (
        serve(tmp, "--max-sessions", "1") as (url, _),
        chromium() as browser,
        playground_page(browser, url, width=1280, height=800) as page,
    ):
        # Every text the upload status line shows, to see the progress that passed.
        page.evaluate("""() => {
            window.__statuses = [];
            const el = document.getElementById('upload-status');
            new MutationObserver(() => window.__statuses.push(el.textContent))
                .observe(el, {childList: true, characterData: true, subtree: true});
        }""")
        yield page


def _files() -> list:
    made = [
        pytest.param("walk_joints.npy", lambda: humanml3d_bytes(_walk(4.0)), "walk_joints", True, id="humanml3d"),
    ]
    shared = [("data/human/bvh_cmu/131_01.bvh", "131_01")]
    for rel, name in shared:
        path = SHARED / rel
        marks = [] if path.exists() else [pytest.mark.skip(reason=f"reference data {path} is absent")]
        made.append(pytest.param(Path(rel).name, path.read_bytes, name, False, id=name, marks=marks))
    return made


@pytest.mark.parametrize("filename, data, name, stays_up", _files())
def test_human_motion_upload_shows_progress_and_is_tracked(served, filename, data, name, stays_up):
    page = served
    page.evaluate("() => { window.__statuses = []; }")
    page.set_input_files("#motion-upload", files=[{"name": filename, "mimeType": "application/octet-stream",
                                                   "buffer": data()}])  # fmt: skip
    page.wait_for_function("document.getElementById('upload-status').textContent.startsWith('added')")
    statuses = page.evaluate("() => window.__statuses")
    assert any("%" in s for s in statuses), statuses  # progress was shown while it worked
    assert page.is_enabled("#motion-upload")  # and the upload control is back

    page.select_option("#motion-select", motion_id(page, name))
    page.wait_for_function(f"document.getElementById('motion-name').textContent === {name!r}", polling=POLL_MS)
    assert "self-collision" in text(page, "#motion-quality") and page.is_visible("#motion-quality")
    page.click("#reset")
    start = int(text(page, "#step-count") or 0)
    # The policy runs on the uploaded clip: steps advance and the tracking errors are live numbers,
    # until the clip ends or the robot falls (the status then names the reason).
    page.wait_for_function(
        "!isNaN(parseFloat(document.getElementById('err-E_mpkpe').textContent)) && ("
        f"Number(document.getElementById('step-count').textContent) > {start + 40}"
        " || /failed — \\w/.test(document.getElementById('status').textContent))",
        polling=POLL_MS,
    )
    # The run summary panel follows the run (refreshed on demand here rather than waiting for its timer).
    page.click("#summary-refresh")
    page.wait_for_function(
        f"document.getElementById('summary').textContent.startsWith({name!r})"
        " && document.getElementById('summary').textContent.includes('completion')",
        polling=POLL_MS,
    )
    if stays_up:  # the robot's own motion, retargeted back: the shipped policy tracks it upright
        assert text(page, "#status").startswith("running"), text(page, "#status")
        assert float(text(page, "#err-E_mpkpe")) < 150.0
