"""Load and save motions in any known format; the format is found from the file's content.

Detection looks at the first bytes, not the extension (uploads get renamed):
  0x80                 pickle          -> GMT/GMR pickle (through the restricted unpickler)
  'PK\\x03\\x04'        zip / npz       -> opened with `safe_npz.SafeNpz` (every member's declared
                                           size checked before it is read, never a pickle); the
                                           keys decide: native gmt-play npz, or mjlab/BeyondMimic npz
  anything else, text  G1 CSV
Every reader returns a validated `Motion` (see `validate.py`); every failure is a
`MotionFormatError` naming the file and the field.
"""

from __future__ import annotations

from pathlib import Path

from gmt_play.motion.errors import MotionFormatError
from gmt_play.motion.formats import g1_csv, gmt_pickle, mjlab_npz, native
from gmt_play.motion.formats.safe_npz import ZIP_ERRORS, SafeNpz
from gmt_play.motion.motion import Motion
from gmt_play.motion.validate import DEFAULT_LIMITS, Limits, check_file_size, motion_problems, validate_motion

GMT_PICKLE = "gmt-pickle"
NATIVE_NPZ = "gmt-play-npz"
MJLAB_NPZ = "mjlab-npz"
G1_CSV = "g1-csv"
FORMATS = (NATIVE_NPZ, GMT_PICKLE, G1_CSV, MJLAB_NPZ)
WRITABLE = {NATIVE_NPZ: ".npz", GMT_PICKLE: ".pkl", G1_CSV: ".csv"}
_ALIASES = {
    "npz": NATIVE_NPZ,
    "native": NATIVE_NPZ,
    "pkl": GMT_PICKLE,
    "pickle": GMT_PICKLE,
    "gmt": GMT_PICKLE,
    "csv": G1_CSV,
}
_BY_SUFFIX = {".npz": NATIVE_NPZ, ".pkl": GMT_PICKLE, ".pickle": GMT_PICKLE, ".csv": G1_CSV}
MOTION_EXTENSIONS = (".pkl", ".pickle", ".npz", ".csv")

_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")  # a normal zip, an empty zip
_NPY_MAGIC = b"\x93NUMPY"


def _head(path: Path, limits: Limits) -> bytes:
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    if path.is_dir():
        raise MotionFormatError(path, None, "is a folder, not a motion file (datasets: see gmt_play.motion.dataset)")
    check_file_size(path, limits)
    with open(path, "rb") as f:
        return f.read(4096)


def _open_npz(path: Path, limits: Limits) -> SafeNpz:
    """The npz's directory only: members are read (and checked against `limits`) on access."""
    return SafeNpz(path, limits)


def _npz_format(path: Path, keys) -> str:
    if native.is_native(keys):
        return NATIVE_NPZ
    if mjlab_npz.is_mjlab(keys):
        return MJLAB_NPZ
    raise MotionFormatError(
        path,
        None,
        f"npz with arrays {sorted(keys)} matches no known layout (native: format, root_quat_wxyz, ...; "
        "mjlab: joint_pos, body_pos_w, body_quat_w, ...)",
    )


def _sniff(path: Path, head: bytes) -> str:
    if head[:1] == b"\x80":
        return GMT_PICKLE
    if head[:4] in _ZIP_MAGIC:
        return "zip"
    if head.startswith(_NPY_MAGIC):
        raise MotionFormatError(
            path, None, "a single .npy array, not a motion file (expected .npz, .pkl or .csv content)"
        )
    if b"\x00" in head:
        raise MotionFormatError(path, None, "binary content that is no known motion format (pickle, npz or G1 CSV)")
    return G1_CSV


def detect_format(path: str | Path, limits: Limits = DEFAULT_LIMITS) -> str:
    """One of FORMATS, from the file's content."""
    path = Path(path)
    kind = _sniff(path, _head(path, limits))
    if kind != "zip":
        return kind
    with _open_npz(path, limits) as npz:
        return _npz_format(path, npz.files)


def _read_npz(path: Path, fps: float | None, name: str | None, validate: bool, limits: Limits) -> Motion:
    with _open_npz(path, limits) as npz:
        fmt = _npz_format(path, npz.files)
        try:
            if fmt == NATIVE_NPZ:
                motion = native.read_native(path, npz)
                if name is not None:
                    motion = motion.copy(name=name)
                return validate_motion(motion, path, limits) if validate else motion
            return mjlab_npz.read_mjlab_npz(path, npz, fps=fps, name=name, validate=validate, limits=limits)
        except MotionFormatError:
            raise
        except ZIP_ERRORS as err:
            raise MotionFormatError(
                path, None, f"truncated or corrupt npz member ({type(err).__name__}: {err})"
            ) from None


def load_motion(
    path: str | Path,
    fps: float | None = None,
    name: str | None = None,
    *,
    validate: bool = True,
    limits: Limits = DEFAULT_LIMITS,
) -> Motion:
    """Read any known motion file.

    `fps` is the frame rate for files that store none (G1 CSV; it beats a sidecar). Files that
    store their own rate keep it: use `resample` to change it. `name` overrides the clip name.
    """
    path = Path(path)
    kind = _sniff(path, _head(path, limits))
    if kind == GMT_PICKLE:
        return gmt_pickle.read_gmt_pickle(path, name=name, validate=validate, limits=limits)
    if kind == "zip":
        return _read_npz(path, fps, name, validate, limits)
    return g1_csv.read_g1_csv(path, fps=fps, name=name, validate=validate, limits=limits)


def check_file(path: str | Path, fps: float | None = None, limits: Limits = DEFAULT_LIMITS) -> list[MotionFormatError]:
    """Every problem with a file (empty list: it loads cleanly). For `gmt-play motion validate`."""
    path = Path(path)
    problems: list[MotionFormatError] = []
    try:
        motion = load_motion(path, fps=fps, validate=False, limits=limits)
    except MotionFormatError as err:
        if not (err.field == "fps" and fps is None and detect_format(path, limits) == G1_CSV):
            return [err]
        # A CSV without a known fps: report that, then check the rows with a stand-in rate.
        problems.append(err)
        try:
            motion = load_motion(path, fps=1.0, validate=False, limits=limits)
        except MotionFormatError as err2:
            return problems + [err2]
    except FileNotFoundError as err:
        return [MotionFormatError(path, None, str(err).split(": ", 1)[-1])]
    return problems + motion_problems(motion, path, limits)


def _resolve_format(path: Path, fmt: str | None) -> str:
    if fmt is not None:
        resolved = _ALIASES.get(fmt, fmt)
        if resolved == MJLAB_NPZ:
            raise ValueError(
                "writing mjlab npz is not supported (it needs full-body forward kinematics); use .npz (native)"
            )
        if resolved not in WRITABLE:
            raise ValueError(f"unknown output format {fmt!r}; choose one of {sorted(WRITABLE) + sorted(_ALIASES)}")
        return resolved
    try:
        return _BY_SUFFIX[path.suffix.lower()]
    except KeyError:
        raise ValueError(
            f"{path}: cannot tell the output format from {path.suffix!r}; use .npz, .pkl or .csv (or fmt=...)"
        ) from None


def save_motion(motion: Motion, path: str | Path, fmt: str | None = None) -> Path:
    """Write `motion`; the format is `fmt` or follows the extension (.npz native, .pkl GMT, .csv G1)."""
    path = Path(path)
    fmt = _resolve_format(path, fmt)
    if fmt == NATIVE_NPZ:
        return native.write_native(motion, path)
    if fmt == GMT_PICKLE:
        return gmt_pickle.write_gmt_pickle(motion, path)
    return g1_csv.write_g1_csv(motion, path)
