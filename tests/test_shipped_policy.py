"""The default policy in policies/: it loads with no flags, is small, has a model card, is the
playground's default, and tracks a shipped motion in sim-to-sim without falling."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
POLICIES = sorted(p for p in (REPO / "policies").iterdir() if p.suffix in (".onnx", ".pt"))


def test_a_trained_policy_ships_with_its_model_card():
    assert POLICIES, "policies/ holds no trained policy"
    for p in POLICIES:
        assert p.stat().st_size < 20e6, f"{p.name}: {p.stat().st_size / 1e6:.1f} MB (limit 20 MB)"
        card = p.with_suffix(".md")
        assert card.exists(), f"{p.name} has no model card {card.name}"
        text = card.read_text()
        for needed in ("## Data", "## Training", "## Sim-to-sim evaluation", "## Gating behaviour",
                       "## Known failure modes", "G1 Moves", "CC-BY-4.0"):  # fmt: skip
            assert needed in text, f"{card.name}: no {needed!r}"


@pytest.mark.parametrize("policy", POLICIES, ids=[p.name for p in POLICIES])
def test_shipped_policy_runs_a_shipped_motion_without_falling(policy):
    from gmt_play.sim.setup import make_simulator, prepare

    setup = prepare(str(policy), str(REPO / "motions" / "stand.npz"))
    assert setup.loaded.kind == "gmt-play" and setup.loaded.spec.name == "gmt-play"
    ep = make_simulator(setup).run()
    assert not ep.failed, ep.reason
    gating = ep.stack("gating")
    np.testing.assert_allclose(gating.sum(axis=1), 1.0, atol=1e-5)


def test_the_playground_defaults_to_the_named_default_policy(tmp_path):
    from gmt_play.server.catalog import Catalog
    from gmt_play.server.config import ServeConfig

    name = ServeConfig().default_policy
    shipped = REPO / "policies" / f"{name}.onnx"
    assert shipped in POLICIES, f"policies/ has no {shipped.name}"
    catalog = Catalog(REPO / "policies", [REPO / "motions"], tmp_path / "data", default_policy=name)
    default = catalog.default_policy()
    assert default is not None and Path(default.path) == shipped
    # The name wins over the folder's order (a policy sorted before it stays a choice, not the default).
    folder = tmp_path / "policies"
    folder.mkdir()
    for stem in ("a_sorted_first", name):
        (folder / f"{stem}.onnx").write_bytes(shipped.read_bytes())
    assert Catalog(folder, [], tmp_path / "d1", default_policy=name).default_policy().name == name  # type: ignore[union-attr]
    assert Catalog(folder, [], tmp_path / "d2").default_policy().name == "a_sorted_first"  # type: ignore[union-attr]
