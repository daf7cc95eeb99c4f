"""torch is an optional extra: the runtime, the playground's server and the ONNX path never import it,
and a TorchScript policy without torch fails with an error that names the file and the extra.

Each check runs in a fresh interpreter whose import system refuses torch (as if it were not
installed) and records every attempt, so an import that a `try/except ImportError` would swallow
still fails the test."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

# Prepended to every child script: a meta-path finder that refuses torch and records who asked.
BLOCK_TORCH = textwrap.dedent(
    """
    import sys, traceback

    ATTEMPTS = []

    class _NoTorch:
        def find_spec(self, name, path=None, target=None):
            if name == "torch" or name.startswith("torch."):
                frames = [f for f in traceback.extract_stack() if not f.filename.startswith("<frozen")]
                ATTEMPTS.append({"module": name, "stack": "".join(traceback.format_list(frames[-10:]))})
                raise ModuleNotFoundError(f"No module named {name!r} (torch is blocked in this check)", name=name)
            return None

    sys.meta_path.insert(0, _NoTorch())
    """
)


def run_without_torch(body: str, timeout: float = 300) -> dict:
    """Run `body` with torch blocked; it sets `RESULT` (a dict), returned with the torch attempts."""
    script = (
        BLOCK_TORCH
        + textwrap.dedent(body)
        + textwrap.dedent(
            """
        import json
        RESULT["torch_attempts"] = ATTEMPTS
        RESULT["torch_loaded"] = "torch" in sys.modules
        print("RESULT=" + json.dumps(RESULT))
        """
        )
    )
    proc = subprocess.run(
        [sys.executable, "-c", script], cwd=REPO, capture_output=True, text=True, timeout=timeout, check=False
    )
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT=")]
    assert proc.returncode == 0 and lines, f"child failed (rc {proc.returncode}):\n{proc.stdout}\n{proc.stderr}"
    return json.loads(lines[-1][len("RESULT=") :])


def _no_torch(result: dict) -> None:
    attempts = result["torch_attempts"]
    first = attempts[0]["stack"] if attempts else ""
    assert not attempts, f"torch imported {len(attempts)} times; first from:\n{first}"
    assert not result["torch_loaded"]


def test_every_gmt_play_module_and_the_onnx_policy_run_without_torch():
    result = run_without_torch(
        """
        import importlib, pkgutil
        import numpy as np
        import gmt_play
        from gmt_play.cli import build_parser

        modules = sorted(m.name for m in pkgutil.walk_packages(gmt_play.__path__, "gmt_play."))
        for name in modules:
            importlib.import_module(name)
        build_parser()  # registers every command group, as `gmt-play serve` does

        from gmt_play.policy.load import load_policy

        loaded = load_policy("policies/gmt_g1_default.onnx")
        out = loaded.policy(np.zeros(loaded.policy.input_size, dtype=np.float32))
        RESULT = {"modules": modules, "actions": int(out.actions.shape[-1]), "na": loaded.num_actions}
        """
    )
    _no_torch(result)
    for name in ("gmt_play.server.app", "gmt_play.server.session", "gmt_play.sim.loop", "gmt_play.policy.load"):
        assert name in result["modules"]
    assert result["actions"] == result["na"] == 23


def _torchscript_file(path: Path) -> Path:
    """A real TorchScript archive where torch is installed, else a zip archive as TorchScript writes
    (the loader tells TorchScript from ONNX by the zip header, before it reads anything)."""
    try:
        import torch
    except ImportError:
        with zipfile.ZipFile(path, "w") as z:
            z.writestr("policy/data.pkl", b"")
        return path
    torch.jit.save(torch.jit.script(torch.nn.Linear(4, 2)), str(path))
    return path


def test_torchscript_policy_without_torch_names_the_file_and_the_extra(tmp_path):
    policy = _torchscript_file(tmp_path / "student.pt")
    result = run_without_torch(
        f"""
        import contextlib, io
        from gmt_play.cli import main
        from gmt_play.policy.load import load_policy
        from gmt_play.policy.torchscript_policy import TorchUnavailableError

        RESULT = {{}}
        try:
            load_policy({str(policy)!r}, config="gmt")
        except TorchUnavailableError as err:
            RESULT["error"] = str(err)
            RESULT["is_value_error"] = isinstance(err, ValueError)
        err_out = io.StringIO()
        with contextlib.redirect_stderr(err_out):
            RESULT["cli_rc"] = main(["play", "--policy", {str(policy)!r}, "--config", "gmt"])
        RESULT["cli_stderr"] = err_out.getvalue()
        """
    )
    assert "error" in result, "loading a TorchScript policy without torch did not raise TorchUnavailableError"
    assert result["is_value_error"]  # the CLI, the catalog and uploads report ValueErrors as they are
    for text in (result["error"], result["cli_stderr"]):
        assert str(policy) in text
        assert "pip install 'gmt-play[torch]'" in text
    assert result["cli_rc"] == 2
    # The refusal is the check's own blocker: torch was asked for exactly where the policy needs it.
    assert {a["module"] for a in result["torch_attempts"]} == {"torch"}
    assert all("torchscript_policy.py" in a["stack"] for a in result["torch_attempts"])


def test_gmt_train_without_torch_says_which_extra_to_install(tmp_path):
    config = tmp_path / "tiny.toml"
    config.write_text(f'name = "tiny"\nout_dir = {str(tmp_path / "runs")!r}\n')
    result = run_without_torch(
        f"""
        import contextlib, io
        from gmt_train.cli import main

        RESULT = {{}}
        err_out = io.StringIO()
        with contextlib.redirect_stderr(err_out):
            RESULT["rc"] = main(["teacher", "--config", {str(config)!r}, "--iterations", "1"])
        RESULT["stderr"] = err_out.getvalue()
        """
    )
    assert result["rc"] == 2
    assert "`gmt-train teacher` needs torch" in result["stderr"]
    assert "pip install -e '.[train]'" in result["stderr"]
    assert "Traceback" not in result["stderr"]
    assert not (tmp_path / "runs").exists()  # nothing written before the refusal
