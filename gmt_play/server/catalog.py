"""What the playground can play: policies and motions (shipped, from dataset folders, uploaded).

Uploads are stored under `<data_dir>/uploads/<owner>/` with generated names, validated by the
motion library's readers (pickles through the restricted unpickler), and listed only to their owner.
A session holds at most `max_uploads` uploads and `max_upload_frames` frames of uploaded motion;
everything it uploaded (files, list entries, the loaded clips) goes with it.

An uploaded policy config may name only built-in names or files uploaded with it: a name that is
neither is refused with the same message whether or not such a path exists on the server, and is
never opened.
"""

from __future__ import annotations

import hashlib
import json
import re
import shutil
import sys
import threading
import uuid
import xml.etree.ElementTree as ET
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path

from gmt_play.motion.motion import Motion

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

MOTION_EXTS = {".npz", ".pkl", ".csv", ".npy", ".bvh"}
HUMAN_EXTS = {".npy", ".bvh"}  # human motion: retargeted on upload
POLICY_EXTS = {".onnx", ".pt", ".ts", ".jit"}
CONFIG_EXTS = {".toml", ".json"}
# Files a policy config may name (observation spec, robot MJCF) and the assets an MJCF may name.
EXTRA_EXTS = {".toml", ".json", ".xml", ".stl", ".obj", ".msh", ".png"}
MAX_EXTRA_FILES = 64
SESSION_ID = re.compile(r"[0-9a-f]{32}")
ATLAS_SUFFIX = ".atlas"  # <policies>/<policy name>.atlas/: the policy's expert atlas (static pages), no policy
STORED_CONFIG = "_config.json"  # a name no upload can take: stored names never start with "_"
# MJCF attributes that name files, and the compiler's folder attributes that would move them.
MJCF_FILE_ATTRS = ("file", "filename")
MJCF_DIR_ATTRS = ("meshdir", "texturedir", "assetdir")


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
        # Which config it runs with, by file name only (the page shows it; paths stay on the server).
        d["config_name"] = Path(self.config).name if self.config else "from the file's metadata"
        return d


def policy_files(folder: Path) -> list[tuple[Path, str | None, str | None]]:
    """(policy file, config, name) for every policy in `folder`: its own files (a config beside one
    is found by its stem when the policy loads) and its sub-folders that hold exactly one policy file,
    with a policy config (.toml / .json) beside it when there is one — a trainer's export folder
    dropped in as it is. A sub-folder is listed under its own name."""
    out: list[tuple[Path, str | None, str | None]] = []
    for p in sorted(folder.iterdir()):
        if p.is_file() and p.suffix in POLICY_EXTS:
            out.append((p, None, None))
        elif p.is_dir() and not p.name.startswith(".") and not p.name.endswith(ATLAS_SUFFIX):
            files = [f for f in sorted(p.iterdir()) if f.is_file()]
            policies = [f for f in files if f.suffix in POLICY_EXTS]
            if len(policies) != 1:
                continue
            configs = [f for f in files if f.suffix in CONFIG_EXTS]
            same_stem = [f for f in configs if f.stem == policies[0].stem]
            config = (same_stem or configs)[0] if len(same_stem) == 1 or len(configs) == 1 else None
            out.append((policies[0], None if config is None else str(config), p.name))
    return out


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


@dataclass
class Skipped:
    """A file (or folder) the catalog could not list, and why."""

    kind: str  # "motion", "motions folder", "policy"
    path: str
    reason: str

    def public(self) -> dict:
        """File name only: the server's folders are not the user's business."""
        return {"kind": self.kind, "file": Path(self.path).name, "reason": hide_paths(self.reason)}

    def __str__(self) -> str:
        return self.reason if self.path in self.reason else f"{self.path}: {self.reason}"


def upload_limits(upload_limit_bytes: int):
    """The motion readers' limits for an upload: header claims past them are refused before allocating."""
    from gmt_play.motion import validate

    return validate.limits_for_upload(upload_limit_bytes)


def _spec_error(source: str) -> UploadError:
    from gmt_play.obs.builtin import BUILTIN_SPECS

    return UploadError(
        f"{source}: spec: expected a built-in spec name ({', '.join(sorted(BUILTIN_SPECS))}) "
        "or a file uploaded with the config"
    )


def _robot_xml_error(source: str) -> UploadError:
    return UploadError(f"{source}: robot_xml: expected the name of a robot MJCF (.xml) uploaded with the config")


def parse_config_upload(name: str, data: bytes) -> dict:
    """An uploaded policy config as a dict, without reading anything it names."""
    try:
        text = data.decode("utf-8")
        d = json.loads(text) if name.lower().endswith(".json") else tomllib.loads(text)
    except (UnicodeDecodeError, json.JSONDecodeError, tomllib.TOMLDecodeError) as err:
        kind = "JSON" if name.lower().endswith(".json") else "TOML"
        raise UploadError(f"{name}: not valid {kind}: {err}") from None
    if not isinstance(d, dict):
        raise UploadError(f"{name}: expected a table of settings, got {type(d).__name__}")
    return d


def confine_config(d: dict, source: str, files: dict[str, Path]) -> dict:
    """The config with every file-valued field pointing at a file uploaded with it (`files`: the
    names the user gave -> where they are stored); any other path is refused unopened."""
    from gmt_play.obs.builtin import BUILTIN_SPECS

    out = dict(d)
    spec = d.get("spec")
    if "spec" in d and not isinstance(spec, dict):  # a table is an inline spec: nothing to open
        if not isinstance(spec, str):
            raise _spec_error(source)
        if spec not in BUILTIN_SPECS:
            stored = files.get(spec)
            if stored is None or stored.suffix.lower() not in CONFIG_EXTS:
                raise _spec_error(source)
            out["spec"] = str(stored)
    if d.get("robot_xml") is not None:
        stored = files.get(d["robot_xml"]) if isinstance(d["robot_xml"], str) else None
        if stored is None or stored.suffix.lower() != ".xml":
            raise _robot_xml_error(source)
        out["robot_xml"] = str(stored)
    return out


def config_gate(source: str, allowed: set[str]) -> Callable:
    """A `load_policy` check: the config finally used (the uploaded one, or the one in the policy
    file's own metadata) names built-in specs or the stored upload files only."""
    from gmt_play.obs.builtin import BUILTIN_SPECS

    def check(cfg) -> None:
        if cfg.spec_inline is None and cfg.spec not in BUILTIN_SPECS and cfg.spec not in allowed:
            raise _spec_error(source)
        if cfg.robot_xml is not None and cfg.robot_xml not in allowed:
            raise _robot_xml_error(source)

    return check


def check_mjcf(path: Path, files: dict[str, Path], seen: set[Path] | None = None) -> None:
    """An uploaded robot MJCF may name (include, mesh, texture, ...) only files uploaded with it, by
    their bare names, from its own folder: MuJoCo would open anything else."""
    seen = set() if seen is None else seen
    if path in seen:
        return
    seen.add(path)
    stored = {p.name for p in files.values()}
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, ValueError) as err:
        raise UploadError(f"{path.name}: not a valid MJCF (XML) file: {err}") from None
    for el in root.iter():
        for attr in MJCF_DIR_ATTRS:
            if el.get(attr, ".").strip() not in ("", ".", "./"):
                raise UploadError(f"{path.name}: <{el.tag} {attr}=...>: asset folders are not supported in an "
                                  "upload; name the files uploaded with the config directly")  # fmt: skip
        for attr in MJCF_FILE_ATTRS:
            name = el.get(attr)
            if name is None:
                continue
            if name not in stored:
                raise UploadError(f"{path.name}: <{el.tag} {attr}={name!r}>: expected the name of a file "
                                  "uploaded with the config")  # fmt: skip
            if el.tag == "include":
                check_mjcf(path.parent / name, files, seen)


class Catalog:
    def __init__(self, policies_dir: Path, motions_dirs: list[Path], data_dir: Path, csv_fps: float | None = None,
                 *, max_uploads: int = 20, max_upload_frames: int = 2_000_000,
                 default_policy: str | None = None):  # fmt: skip
        self.policies_dir = Path(policies_dir)
        self.motions_dirs = [Path(p) for p in motions_dirs]
        self.data_dir = Path(data_dir)
        self.upload_dir = self.data_dir / "uploads"
        self.csv_fps = csv_fps
        self.default_policy_name = default_policy
        self.max_uploads, self.max_upload_frames = int(max_uploads), int(max_upload_frames)
        self.motions: dict[str, MotionEntry] = {}
        self.policies: dict[str, PolicyEntry] = {}
        self.skipped: list[Skipped] = []  # files that could not be listed, with the reason
        self._cache: dict[str, Motion] = {}
        self._pending: dict[str, int] = {}  # uploads in progress per owner: they count against the quota
        self._lock = threading.RLock()
        self.refresh()

    @property
    def errors(self) -> list[str]:
        return [str(s) for s in self.skipped]

    # -- scanning --------------------------------------------------------------------------------

    def refresh(self) -> None:
        from gmt_play.motion.dataset import load_dataset

        with self._lock:
            self.skipped = []
            self.motions = {k: v for k, v in self.motions.items() if v.source == "uploaded"}
            for folder in self.motions_dirs:
                if not folder.exists():
                    self.skipped.append(Skipped("motions folder", str(folder), "motions folder not found"))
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
                    self.skipped.append(Skipped("motions folder", str(folder), str(err)))
                    continue
                for e in entries:
                    self._add_motion(Path(e.path), e.name, e.category or folder.name, source, e.fps)
            self.policies = {k: v for k, v in self.policies.items() if v.source == "uploaded"}
            if self.policies_dir.exists():
                for p, config, name in policy_files(self.policies_dir):
                    try:
                        self._add_policy(p, "shipped", owner=None, config=config, name=name)
                    except (ValueError, OSError, KeyError) as err:  # one broken file never stops the server
                        self.skipped.append(Skipped("policy", str(p), str(err)))

    def remove_orphaned_uploads(self) -> list[str]:
        """Delete upload folders of sessions that no longer exist (a server that crashed left them):
        at start no session exists. Only `<uploads>/<session id>` folders go, nothing else."""
        removed = []
        if not self.upload_dir.is_dir():
            return removed
        for p in sorted(self.upload_dir.iterdir()):
            if SESSION_ID.fullmatch(p.name) and p.is_dir() and not p.is_symlink() and p.name not in self._owners():
                shutil.rmtree(p, ignore_errors=True)
                removed.append(p.name)
        return removed

    def _owners(self) -> set[str]:
        with self._lock:
            return {e.owner for store in (self.motions, self.policies) for e in store.values() if e.owner}

    def _add_motion(self, path: Path, name: str, category: str, source: str, fps=None, owner=None, desc=None):
        from gmt_play.motion.io import load_motion

        try:
            m = load_motion(path, fps=fps or self.csv_fps, name=name)
        except (ValueError, OSError) as err:
            self.skipped.append(Skipped("motion", str(path), str(err)))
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
                    name: str | None = None, check: Callable | None = None) -> PolicyEntry:  # fmt: skip
        from gmt_play.policy.load import load_policy

        if source != "uploaded":  # an upload's folder holds only what was checked: no sidecar guessing
            sidecar = next((str(path.with_suffix(e)) for e in CONFIG_EXTS if path.with_suffix(e).exists()), None)
            config = config or sidecar
        loaded = load_policy(path, config=config, check=check)
        if source == "uploaded":
            reason = unrunnable_reason(loaded.kind)
            if reason is not None:
                raise ValueError(f"{path.name}: {reason}")
        card = path.with_suffix(".md")
        desc = card.read_text().strip().splitlines()[0].lstrip("# ") if source != "uploaded" and card.exists() else ""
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

    def atlas_dir(self, entry: PolicyEntry) -> Path | None:
        """`<policies>/<name>.atlas/` of a policy listed from the policies folder, when it is a folder
        inside that folder (a symlink out of it does not count); None otherwise, uploads included."""
        if entry.owner is not None or entry.source != "shipped":
            return None
        folder = self.policies_dir / f"{entry.name}{ATLAS_SUFFIX}"
        try:
            real = folder.resolve(strict=True)
            inside = real.is_relative_to(self.policies_dir.resolve(strict=True))
        except (OSError, RuntimeError):
            return None
        return folder if inside and real.is_dir() else None

    def default_policy(self) -> PolicyEntry | None:
        """The shipped policy named `default_policy` when there is one, else the first shipped one."""
        shipped = [p for p in self.policies.values() if p.source == "shipped"]
        named = [p for p in shipped if p.name == self.default_policy_name]
        return (named or shipped or [None])[0]

    # -- quota -----------------------------------------------------------------------------------

    def usage(self, owner: str) -> dict:
        """What a session's uploads hold now, beside its quota."""
        with self._lock:
            mine = [m for m in self.motions.values() if m.owner == owner]
            count = len(mine) + sum(1 for p in self.policies.values() if p.owner == owner)
            return {"uploads": count, "frames": sum(m.frames for m in mine),
                    "max_uploads": self.max_uploads, "max_frames": self.max_upload_frames}  # fmt: skip

    @contextmanager
    def _upload_slot(self, owner: str) -> Iterator[None]:
        """Hold one of the owner's upload slots while an upload is checked (two at once cannot both
        take the last one); it becomes the stored upload's, or is given back when the upload fails."""
        with self._lock:
            held = self.usage(owner)["uploads"] + self._pending.get(owner, 0)
            if held >= self.max_uploads:
                raise UploadError(
                    f"upload quota: a session may hold {self.max_uploads} uploads (max_uploads_per_session) and "
                    f"this one holds {held}; delete one of them, or close the session", 429
                )  # fmt: skip
            self._pending[owner] = self._pending.get(owner, 0) + 1
        try:
            yield
        finally:
            with self._lock:
                left = self._pending.get(owner, 1) - 1
                if left > 0:
                    self._pending[owner] = left
                else:
                    self._pending.pop(owner, None)

    def _check_frames(self, owner: str, frames: int, filename: str) -> None:
        held = self.usage(owner)["frames"]
        if held + frames > self.max_upload_frames:
            raise UploadError(
                f"upload quota: a session's uploaded motions may hold {self.max_upload_frames} frames in all "
                f"(max_upload_frames_per_session); {filename!r} has {frames} and the session's uploads already "
                f"hold {held}; delete one of them, or close the session", 429
            )  # fmt: skip

    # -- uploads ---------------------------------------------------------------------------------

    def _owner_dir(self, owner: str) -> Path:
        if not SESSION_ID.fullmatch(owner):
            raise UploadError("uploads need a session")
        d = (self.upload_dir / owner).resolve()
        d.mkdir(parents=True, exist_ok=True)
        return d

    @staticmethod
    def _check_file(filename: str, data: bytes, allowed: set[str], limit: int) -> str:
        """The file's extension, when its type, size and content length are acceptable."""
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
        return ext

    def _store(self, owner: str, filename: str, data: bytes, allowed: set[str], limit: int, sub: str = "") -> Path:
        ext = self._check_file(filename, data, allowed, limit)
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
        with self._upload_slot(owner):
            path = self._store(owner, filename, data, MOTION_EXTS, limit)
            name = _slug(Path(filename).stem)
            limits = upload_limits(limit)
            quality = None
            try:
                if path.suffix in HUMAN_EXTS:
                    motion = self._retarget_upload(path, fps, report, limits)
                    quality = retarget_summary(motion)
                    stored = path.with_suffix(".npz")
                    from gmt_play.motion.io import save_motion

                    report("saving", 0.97)
                    save_motion(motion.copy(name=name), stored)
                    path.unlink()
                    path = stored
                else:
                    from gmt_play.motion.io import load_motion

                    motion = load_motion(path, fps=fps, limits=limits)
            except (ValueError, OSError, TypeError) as err:
                path.unlink(missing_ok=True)
                path.with_suffix(".npz").unlink(missing_ok=True)
                raise UploadError(user_message(err, path, filename)) from None
            with self._lock:
                try:
                    self._check_frames(owner, motion.num_frames, filename)
                except UploadError:
                    path.unlink(missing_ok=True)
                    raise
                e = MotionEntry(
                    id=_id("m", f"{owner}:{path}"), name=name, category="uploaded", source="uploaded",
                    path=str(path), fps=float(motion.fps), frames=motion.num_frames,
                    duration=float(motion.duration), joint_set=motion.joint_set, description=motion.description,
                    owner=owner, quality=quality,
                )  # fmt: skip
                self.motions[e.id] = e
                self._cache[e.id] = motion.copy(name=name)
        return e

    @staticmethod
    def _retarget_upload(path: Path, fps: float | None, report: Callable[[str, float], None], limits=None) -> Motion:
        from gmt_play.retarget.formats import detect_human_format, load_human
        from gmt_play.retarget.retarget import retarget

        # Only the frame rate can come from the page; it applies where the file does not store one.
        options: dict = {"fps": fps} if fps and detect_human_format(path) == "humanml3d" else {}
        if limits is not None:
            options["limits"] = limits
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
                      config_name: str | None = None, config_data: bytes | None = None,
                      extras: Sequence[tuple[str, bytes]] = ()) -> PolicyEntry:  # fmt: skip
        """Store a policy, its config and the files the config names (spec, robot MJCF and its
        assets: `extras`, as (name, bytes)) in a folder of their own, under their sanitised names."""
        with self._upload_slot(owner):
            ext = self._check_file(filename, data, POLICY_EXTS, limit)
            if config_data is not None:
                self._check_file(config_name or "config.toml", config_data, CONFIG_EXTS, limit)
            names = self._check_extras(extras, limit)
            folder = self._owner_dir(owner) / "policies" / uuid.uuid4().hex[:12]
            folder.mkdir(parents=True)
            try:
                return self._store_policy(owner, folder, filename, ext, data, config_name, config_data, extras,
                                          names)  # fmt: skip
            except UploadError:
                shutil.rmtree(folder, ignore_errors=True)
                raise
            except (ValueError, OSError, KeyError) as err:
                shutil.rmtree(folder, ignore_errors=True)
                # Messages name the stored config and policy: say the user's names instead.
                text = str(err.args[0]) if isinstance(err, KeyError) and err.args else str(err)
                text = text.replace(str(folder / STORED_CONFIG), Path(config_name or "config").name)
                stored = folder / f"{_slug(Path(filename).stem)}{ext}"
                raise UploadError(user_message(ValueError(text), stored, filename)) from None

    def _check_extras(self, extras: Sequence[tuple[str, bytes]], limit: int) -> list[str]:
        """Stored names of the extra files (their sanitised names); two files may not share one."""
        if len(extras) > MAX_EXTRA_FILES:
            raise UploadError(f"at most {MAX_EXTRA_FILES} files may come with a policy config, got {len(extras)}")
        names = []
        for name, content in extras:
            self._check_file(name, content, EXTRA_EXTS, limit)
            stored = _slug(Path(name).name)
            if stored in names:
                raise UploadError(f"{name!r}: two uploaded files would share the name {stored!r}")
            names.append(stored)
        return names

    def _store_policy(self, owner: str, folder: Path, filename: str, ext: str, data: bytes,
                      config_name: str | None, config_data: bytes | None,
                      extras: Sequence[tuple[str, bytes]], names: list[str]) -> PolicyEntry:  # fmt: skip
        files: dict[str, Path] = {}
        for (name, content), stored in zip(extras, names, strict=True):
            (folder / stored).write_bytes(content)
            files[Path(name).name] = files[stored] = folder / stored
        config = None
        if config_data is not None:
            source = Path(config_name or "config.toml").name
            d = confine_config(parse_config_upload(source, config_data), source, files)
            if d.get("robot_xml"):
                check_mjcf(Path(d["robot_xml"]), files)
            config = str(folder / STORED_CONFIG)
            Path(config).write_text(json.dumps(d))
        path = folder / f"{_slug(Path(filename).stem)}{ext}"
        path.write_bytes(data)
        gate = config_gate(Path(config_name or filename).name, {str(p) for p in files.values()})
        with self._lock:
            return self._add_policy(path, "uploaded", owner=owner, config=config, name=_slug(Path(filename).stem),
                                    check=gate)  # fmt: skip

    def forget_owner(self, owner: str) -> None:
        """Drop a closed session's uploads from the lists, the loaded clips and the disk."""
        with self._lock:
            for store in (self.motions, self.policies):
                for k in [k for k, v in store.items() if v.owner == owner]:
                    del store[k]
                    self._cache.pop(k, None)
            self._pending.pop(owner, None)
            if SESSION_ID.fullmatch(owner):
                shutil.rmtree(self.upload_dir / owner, ignore_errors=True)
