"""What the playground can play: policies and motions (shipped, from dataset folders, uploaded).

Uploads are stored under `<data_dir>/uploads/<owner>/` with generated names, validated by the
motion library's readers (pickles through the restricted unpickler), and listed only to their owner.
"""

from __future__ import annotations

import hashlib
import re
import threading
import uuid
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

from gmt_play.motion.motion import Motion

MOTION_EXTS = {".npz", ".pkl", ".csv", ".npy", ".bvh"}
HUMAN_EXTS = {".npy", ".bvh"}  # human motion: retargeted on upload
POLICY_EXTS = {".onnx", ".pt", ".ts", ".jit"}
CONFIG_EXTS = {".toml", ".json"}


class UploadError(ValueError):
    """A rejected upload: the message is for the user."""

    def __init__(self, message: str, status: int = 400):
        super().__init__(message)
        self.status = status


def _slug(text: str) -> str:
    s = re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("._")
    return s[:60] or "file"


@dataclass
class MotionEntry:
    id: str
    name: str
    category: str
    source: str  # "shipped", "dataset", "uploaded"
    path: str
    fps: float
    frames: int
    duration: float
    joint_set: str
    description: str = ""
    owner: str | None = None
    quality: dict | None = None  # retarget quality of a human-motion upload (see retarget_summary)

    def public(self) -> dict:
        d = asdict(self)
        d.pop("path")
        d.pop("owner")
        return d


@dataclass
class PolicyEntry:
    id: str
    name: str
    path: str
    kind: str
    spec: str
    robot_variant: str
    has_gating: bool
    source: str  # "shipped", "uploaded", "reference"
    description: str = ""
    config: str | None = None  # policy config file, when the policy needs one
    owner: str | None = None

    def public(self) -> dict:
        d = asdict(self)
        for k in ("path", "owner", "config"):
            d.pop(k)
        return d


def retarget_summary(motion: Motion) -> dict:
    """What the page shows beside a retargeted clip: the artefacts that hurt tracking most."""
    q = dict(motion.meta.get("quality", {}))
    frames = max(int(q.get("frames", motion.num_frames)), 1)
    collide = int(q.get("self_collision_frames", -1))
    return {
        "frames": frames,
        "self_collision_percent": None if collide < 0 else round(100.0 * collide / frames, 2),
        "foot_skating_cm_s": _round(q.get("foot_skating_mean_cm_s")),
        "source_foot_skating_cm_s": _round(q.get("extra", {}).get("source_foot_skating_cm_s")),
        "joint_limit_hit_percent": round(100.0 * int(q.get("joint_limit_hit_frames", 0)) / frames, 2),
        "penetration_mm": _round(q.get("penetration_mm")),
        "position_error_mm": _round(q.get("position_error_mean_mm")),
        "source_format": motion.meta.get("human", {}).get("meta", {}).get("format"),
    }


def _round(v, digits: int = 2):
    return None if v is None else round(float(v), digits)


def user_message(err: Exception, stored: Path, filename: str) -> str:
    """An error in the page's terms: the user's file name, never a server path, and the page's own
    fields where the command line would take an option."""
    from gmt_play.motion.errors import MotionFormatError

    if isinstance(err, MotionFormatError) and err.field == "fps" and "frame rate" in err.problem:
        return (f"{filename}: the file does not store its frame rate; enter it in the fps field beside the "
                "upload and upload again (Unitree CSV data is 30 fps, g1-moves 60)")  # fmt: skip
    text = str(err)
    for p in (stored.resolve(), stored, stored.with_suffix(".npz")):
        text = text.replace(str(p), filename)
    text = re.sub(r"give it with --fps N \(fps=N in Python\)", "enter it in the fps field beside the upload", text)
    text = re.sub(r"give a policy config with --config \([^)]*\)",
                  "choose its config file (TOML/JSON, see docs/policy_config.md) in the config field and upload both",
                  text)  # fmt: skip
    return hide_paths(text)


def hide_paths(text: str) -> str:
    """Anything shaped like an absolute path is the server's business, not the user's: a file's own
    name is kept, its folders go."""
    return re.sub(r"(?<![\w.])/(?:[\w.-]+/)+([\w.-]*)", lambda m: m.group(1) or "<folder>", text)


def unrunnable_reason(kind: str) -> str | None:
    """Why the playground cannot run a policy of this kind (None: it can)."""
    if kind == "mjlab":
        return ("this is an mjlab tracking policy: it tracks the one motion baked into it, and the playground "
                "runs policies that take any motion as input (gmt-play/GMT-style); try it with gmt-play play")  # fmt: skip
    return None


def _id(prefix: str, key: str) -> str:
    return prefix + hashlib.sha1(key.encode()).hexdigest()[:10]


class Catalog:
    def __init__(self, policies_dir: Path, motions_dirs: list[Path], data_dir: Path, csv_fps: float | None = None):
        self.policies_dir = Path(policies_dir)
        self.motions_dirs = [Path(p) for p in motions_dirs]
        self.data_dir = Path(data_dir)
        self.upload_dir = self.data_dir / "uploads"
        self.csv_fps = csv_fps
        self.motions: dict[str, MotionEntry] = {}
        self.policies: dict[str, PolicyEntry] = {}
        self.errors: list[str] = []  # files that could not be listed, with the reason
        self._cache: dict[str, Motion] = {}
        self._lock = threading.RLock()
        self.refresh()

    # -- scanning --------------------------------------------------------------------------------

    def refresh(self) -> None:
        from gmt_play.motion.dataset import load_dataset

        with self._lock:
            self.motions = {k: v for k, v in self.motions.items() if v.source == "uploaded"}
            for folder in self.motions_dirs:
                if not folder.exists():
                    self.errors.append(f"{folder}: motions folder not found")
                    continue
                manifest = folder / "manifest.toml"
                source = (
                    "shipped"
                    if (folder / "manifest.toml").exists()
                    and folder.resolve().parent == Path(__file__).resolve().parents[2]
                    else "dataset"
                )
                try:
                    entries = load_dataset(manifest if manifest.exists() else folder)
                except ValueError as err:
                    self.errors.append(str(err))
                    continue
                for e in entries:
                    self._add_motion(Path(e.path), e.name, e.category or folder.name, source, e.fps)
            self.policies = {k: v for k, v in self.policies.items() if v.source == "uploaded"}
            if self.policies_dir.exists():
                for p in sorted(self.policies_dir.iterdir()):
                    if p.suffix in POLICY_EXTS:
                        self._add_policy(p, "shipped", owner=None)

    def _add_motion(self, path: Path, name: str, category: str, source: str, fps=None, owner=None, desc=None):
        from gmt_play.motion.io import load_motion

        try:
            m = load_motion(path, fps=fps or self.csv_fps, name=name)
        except (ValueError, OSError) as err:
            self.errors.append(str(err))
            return None
        entry = MotionEntry(
            id=_id("m", f"{owner}:{path.resolve()}"), name=name, category=category, source=source, path=str(path),
            fps=float(m.fps), frames=m.num_frames, duration=float(m.duration), joint_set=m.joint_set,
            description=desc if desc is not None else m.description, owner=owner,
        )  # fmt: skip
        self.motions[entry.id] = entry
        self._cache[entry.id] = m
        return entry

    def _add_policy(self, path: Path, source: str, owner: str | None, config: str | None = None,
                    name: str | None = None) -> PolicyEntry:  # fmt: skip
        from gmt_play.policy.load import load_policy

        sidecar = next((str(path.with_suffix(e)) for e in CONFIG_EXTS if path.with_suffix(e).exists()), None)
        config = config or sidecar
        loaded = load_policy(path, config=config)
        if source == "uploaded":
            reason = unrunnable_reason(loaded.kind)
            if reason is not None:
                raise ValueError(f"{path.name}: {reason}")
        card = path.with_suffix(".md")
        desc = card.read_text().strip().splitlines()[0].lstrip("# ") if card.exists() else ""
        has_gating = bool(getattr(loaded.policy, "gating_name", None)) or bool(loaded.config.gating_output)
        entry = PolicyEntry(
            id=_id("p", f"{owner}:{path.resolve()}"), name=name or path.stem, path=str(path), kind=loaded.kind,
            spec=loaded.spec.name, robot_variant=loaded.config.robot_variant, has_gating=has_gating,
            source=source, description=desc, config=config, owner=owner,
        )  # fmt: skip
        self.policies[entry.id] = entry
        return entry

    def add_policy_file(self, path: str | Path, config: str | None = None, source: str = "reference") -> PolicyEntry:
        with self._lock:
            return self._add_policy(Path(path), source, owner=None, config=config)

    # -- queries ---------------------------------------------------------------------------------

    def visible(self, entry, owner: str | None) -> bool:
        return entry.owner is None or entry.owner == owner

    def list_motions(self, owner: str | None, q: str = "", category: str = "") -> list[MotionEntry]:
        q = q.lower().strip()
        with self._lock:
            out = [
                m for m in self.motions.values()
                if self.visible(m, owner) and (not q or q in m.name.lower() or q in m.description.lower())
                and (not category or m.category == category)
            ]  # fmt: skip
        # Shipped first, in manifest order; then uploads; then dataset folders.
        return sorted(out, key=lambda m: {"shipped": 0, "uploaded": 1}.get(m.source, 2))

    def get_motion(self, motion_id: str, owner: str | None) -> tuple[MotionEntry, Motion]:
        with self._lock:
            e = self.motions.get(motion_id)
            if e is None or not self.visible(e, owner):
                raise KeyError(f"no motion {motion_id!r}")
            return e, self._cache[motion_id]

    def list_policies(self, owner: str | None) -> list[PolicyEntry]:
        with self._lock:
            return [p for p in self.policies.values() if self.visible(p, owner)]

    def get_policy(self, policy_id: str, owner: str | None) -> PolicyEntry:
        with self._lock:
            e = self.policies.get(policy_id)
            if e is None or not self.visible(e, owner):
                raise KeyError(f"no policy {policy_id!r}")
            return e

    def default_policy(self) -> PolicyEntry | None:
        shipped = [p for p in self.policies.values() if p.source == "shipped"]
        return shipped[0] if shipped else None

    # -- uploads ---------------------------------------------------------------------------------

    def _owner_dir(self, owner: str) -> Path:
        if not re.fullmatch(r"[0-9a-f]{32}", owner):
            raise UploadError("uploads need a session")
        d = (self.upload_dir / owner).resolve()
        d.mkdir(parents=True, exist_ok=True)
        return d

    def _store(self, owner: str, filename: str, data: bytes, allowed: set[str], limit: int, sub: str = "") -> Path:
        ext = Path(filename or "").suffix.lower()
        if ext not in allowed:
            raise UploadError(
                f"{filename!r}: unsupported file type {ext or '(none)'}; expected one of {sorted(allowed)}"
            )
        if len(data) == 0:
            raise UploadError(f"{filename!r}: the file is empty")
        if len(data) > limit:
            raise UploadError(
                f"{filename!r}: {len(data) / 1e6:.1f} MB is over the upload limit of {limit / 1e6:.1f} MB", 413
            )
        folder = self._owner_dir(owner) / sub if sub else self._owner_dir(owner)
        folder.mkdir(parents=True, exist_ok=True)
        # A generated name: the user's name is kept only as a sanitised prefix.
        path = folder / f"{_slug(Path(filename).stem)}-{uuid.uuid4().hex[:8]}{ext}"
        path.write_bytes(data)
        return path

    def upload_motion(
        self, owner: str, filename: str, data: bytes, limit: int, fps: float | None = None,
        progress: Callable[[str, float], None] | None = None,
    ) -> MotionEntry:  # fmt: skip
        """Store, read and list an upload. Human motion (.npy, .bvh) is retarget to the G1 here and
        stored as a native .npz, so every later reader (session processes included) sees a G1 motion."""
        report = progress or (lambda phase, fraction: None)
        report("reading", 0.0)
        path = self._store(owner, filename, data, MOTION_EXTS, limit)
        name = _slug(Path(filename).stem)
        quality = None
        try:
            if path.suffix in HUMAN_EXTS:
                motion = self._retarget_upload(path, fps, report)
                quality = retarget_summary(motion)
                stored = path.with_suffix(".npz")
                from gmt_play.motion.io import save_motion

                report("saving", 0.97)
                save_motion(motion.copy(name=name), stored)
                path.unlink()
                path = stored
            else:
                from gmt_play.motion.io import load_motion

                motion = load_motion(path, fps=fps)
        except (ValueError, OSError, TypeError) as err:
            path.unlink(missing_ok=True)
            path.with_suffix(".npz").unlink(missing_ok=True)
            raise UploadError(user_message(err, path, filename)) from None
        with self._lock:
            e = MotionEntry(
                id=_id("m", f"{owner}:{path}"), name=name, category="uploaded", source="uploaded", path=str(path),
                fps=float(motion.fps), frames=motion.num_frames, duration=float(motion.duration),
                joint_set=motion.joint_set, description=motion.description, owner=owner, quality=quality,
            )  # fmt: skip
            self.motions[e.id] = e
            self._cache[e.id] = motion.copy(name=name)
        return e

    @staticmethod
    def _retarget_upload(path: Path, fps: float | None, report: Callable[[str, float], None]) -> Motion:
        from gmt_play.retarget.readers import detect_human_format, load_human
        from gmt_play.retarget.retarget import retarget

        # Only the frame rate can come from the page; it applies where the file does not store one.
        options = {"fps": fps} if fps and detect_human_format(path) == "humanml3d" else {}
        human = load_human(path, **options)
        motion, _ = retarget(human, progress=lambda phase, f: report(phase, 0.02 + 0.95 * f))
        return motion

    def delete_motion(self, motion_id: str, owner: str) -> None:
        with self._lock:
            e = self.motions.get(motion_id)
            if e is None or e.owner != owner:
                raise KeyError(f"no uploaded motion {motion_id!r} of this session")
            Path(e.path).unlink(missing_ok=True)
            del self.motions[motion_id]
            self._cache.pop(motion_id, None)

    def upload_policy(self, owner: str, filename: str, data: bytes, limit: int,
                      config_name: str | None = None, config_data: bytes | None = None) -> PolicyEntry:  # fmt: skip
        path = self._store(owner, filename, data, POLICY_EXTS, limit, sub="policies")
        config = None
        try:
            if config_data is not None:
                config = str(
                    self._store(owner, config_name or "config.toml", config_data, CONFIG_EXTS, limit, sub="policies")
                )
            with self._lock:
                return self._add_policy(path, "uploaded", owner=owner, config=config, name=_slug(Path(filename).stem))
        except (ValueError, OSError, KeyError) as err:
            path.unlink(missing_ok=True)
            if config:
                Path(config).unlink(missing_ok=True)
            raise UploadError(user_message(err, path, filename)) from None

    def forget_owner(self, owner: str) -> None:
        """Drop a closed session's uploads from the lists and the disk."""
        import shutil

        with self._lock:
            for store in (self.motions, self.policies):
                for k in [k for k, v in store.items() if v.owner == owner]:
                    del store[k]
            if re.fullmatch(r"[0-9a-f]{32}", owner):
                shutil.rmtree(self.upload_dir / owner, ignore_errors=True)
