""".npy headers and .npz members read without trusting the sizes they declare.

An .npy array says what it holds in a short text header (shape, dtype); `np.load` believes it and
allocates `prod(shape) * itemsize` bytes first. In an .npz (a zip of .npy members) the zip also
states each member's uncompressed size, and a member of zeros deflates about 1000:1, so a 5 MB
upload can ask for gigabytes. Here every header is parsed from the first bytes of the member
(nothing else is inflated) and checked against `Limits` before a byte of data is read:

  - object dtypes (pickles) are refused: motion arrays are numbers and strings;
  - elements x itemsize must fit `Limits.array_bytes()`, and so must the total of all members read;
  - axis 0 of a time-indexed member (root_pos, joint_pos, body_pos_w, ...) is at most
    `Limits.frames()`;
  - the zip's uncompressed size must equal header + data: anything else is a forged or broken file;
  - members must be stored or deflated (what numpy writes), unencrypted, and not compress more than
    `MAX_COMPRESSION_RATIO` to 1 once large (real motion data compresses 1-3x);
  - the zip directory itself is bounded (member count, directory size) before `zipfile` parses it.

`read_npy_header` reads format 1.0, 2.0 and 3.0 headers (3.0 is 2.0 with a UTF-8 header).
"""

from __future__ import annotations

import ast
import math
import struct
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.lib.format as npy_format

from gmt_play.motion.errors import MotionFormatError
from gmt_play.motion.validate import DEFAULT_LIMITS, Limits, check_array_bytes, check_frames

NPY_MAGIC = b"\x93NUMPY"
# numpy's own reader refuses longer headers by default (max_header_size): a longer one is no
# array numpy wrote, and parsing it is wasted work.
MAX_HEADER_BYTES = 10_000
_PREAMBLE = {1: 10, 2: 12, 3: 12}  # bytes before the header text: magic, version, length (2 or 4)
HEAD_BYTES = _PREAMBLE[2] + MAX_HEADER_BYTES  # enough of a file or member to hold any header

# Arrays whose axis 0 is time, in the layouts we read (native, mjlab, joint arrays).
TIME_MEMBERS = frozenset(
    {"root_pos", "root_quat_wxyz", "joint_pos", "joint_vel", "body_pos", "body_pos_w", "body_quat_w",
     "body_lin_vel_w", "body_ang_vel_w", "positions", "joints"}
)  # fmt: skip

# A motion npz has about a dozen members and a directory of a few KB.
MAX_MEMBERS = 1000
MAX_DIRECTORY_BYTES = 1 << 20
# Deflate cannot beat ~1032:1; motion data compresses 1-3x. Past 100:1 a large member is constant
# filler (a compression bomb), not a clip. Small members (names, a short still clip) may compress
# that well, so the ratio is checked only from RATIO_CHECK_FROM_BYTES up.
MAX_COMPRESSION_RATIO = 100
RATIO_CHECK_FROM_BYTES = 16 << 20
_COMPRESSION = {zipfile.ZIP_STORED: "stored", zipfile.ZIP_DEFLATED: "deflated"}
# What a damaged zip can raise while its directory or a member is read (CRC, inflate, short reads,
# an unsupported feature).
ZIP_ERRORS = (
    zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, KeyError, TypeError, IndexError,
    struct.error, NotImplementedError, RuntimeError,
)  # fmt: skip


@dataclass(frozen=True)
class NpyHeader:
    shape: tuple[int, ...]
    dtype: np.dtype
    fortran_order: bool
    data_offset: int  # where the array's bytes (or the pickle) start
    version: tuple[int, int] = (1, 0)

    @property
    def count(self) -> int:
        """Number of elements (Python ints: a forged shape cannot overflow)."""
        return math.prod(self.shape)

    @property
    def nbytes(self) -> int:
        return self.count * self.dtype.itemsize

    def describe(self) -> str:
        return f"shape {self.shape} {self.dtype}"


def _bad_header(path: str | Path, field: str | None, problem: str) -> MotionFormatError:
    return MotionFormatError(path, field, f"unreadable .npy header ({problem})")


def parse_npy_header(raw: bytes, path: str | Path, field: str | None = "npy header") -> NpyHeader:
    """The header at the start of `raw` (any .npy format version), parsed as a literal: no code
    runs and nothing is allocated for the data. MotionFormatError when it is not a .npy header."""
    if not raw.startswith(NPY_MAGIC):
        raise MotionFormatError(path, field, "not a .npy array (expected the \\x93NUMPY magic bytes)")
    if len(raw) < 8:
        raise _bad_header(path, field, "file ends inside the magic")
    major, minor = raw[6], raw[7]
    start = _PREAMBLE.get(major)
    if start is None:
        raise _bad_header(path, field, f"format version {major}.{minor}; numpy writes 1.0, 2.0 and 3.0")
    if len(raw) < start:
        raise _bad_header(path, field, "file ends inside the header length")
    (length,) = struct.unpack("<H" if major == 1 else "<I", raw[8:start])
    if length > MAX_HEADER_BYTES:
        raise _bad_header(path, field, f"{length} bytes long; numpy's headers are at most {MAX_HEADER_BYTES}")
    if len(raw) < start + length:
        raise _bad_header(path, field, f"file ends inside the {length}-byte header (truncated?)")
    try:
        text = raw[start : start + length].decode("utf-8" if major >= 3 else "latin-1")
        d = ast.literal_eval(text)
    except Exception as err:  # noqa: BLE001 - a corrupt header can raise anything; all mean "bad header"
        raise _bad_header(path, field, f"{type(err).__name__}: {err}") from None
    if not isinstance(d, dict) or set(d) != {"descr", "fortran_order", "shape"}:
        keys = sorted(map(str, d)) if isinstance(d, dict) else type(d).__name__
        raise _bad_header(path, field, f"expected keys descr, fortran_order, shape; got {keys}")
    shape, fortran = d["shape"], d["fortran_order"]
    if not isinstance(shape, tuple) or not all(
        isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape
    ):
        raise _bad_header(path, field, f"shape {shape!r} is not a tuple of whole numbers >= 0")
    if not isinstance(fortran, bool):
        raise _bad_header(path, field, f"fortran_order {fortran!r} is not True or False")
    try:
        dtype = npy_format.descr_to_dtype(d["descr"])
    except Exception as err:  # noqa: BLE001 - any malformed descr
        raise _bad_header(path, field, f"descr {d['descr']!r}: {type(err).__name__}: {err}") from None
    return NpyHeader(shape, dtype, fortran, start + length, (major, minor))


def read_npy_header(path: str | Path, data: bytes | None = None, field: str | None = "npy header") -> NpyHeader:
    """The header of the .npy file `path` (or of `data`, its bytes); reads only the first bytes."""
    if data is None:
        with open(path, "rb") as f:
            data = f.read(HEAD_BYTES)
    return parse_npy_header(data, path, field)


def check_npy_header(
    path: str | Path,
    field: str | None,
    header: NpyHeader,
    limits: Limits = DEFAULT_LIMITS,
    *,
    time_axis: bool = False,
    stored_bytes: int | None = None,
) -> None:
    """Refuse what reading this array would make absurd, before any of it is read.

    `time_axis`: axis 0 counts frames. `stored_bytes`: the size of the whole .npy (file size, or a
    zip member's uncompressed size), which must be exactly header + data.
    """
    if header.dtype.hasobject:
        raise MotionFormatError(
            path, field, f"object array ({header.describe()}: a pickle); expected plain numbers or strings"
        )
    if time_axis and header.shape:
        check_frames(path, field, header.shape[0], limits)
    # itemsize 0 still costs one step per element when it is iterated
    check_array_bytes(path, field, header.count * max(header.dtype.itemsize, 1), header.describe(), limits)
    if stored_bytes is not None and stored_bytes != header.data_offset + header.nbytes:
        raise MotionFormatError(
            path,
            field,
            f"holds {stored_bytes} bytes, but its header declares {header.describe()} = "
            f"{header.data_offset + header.nbytes} bytes with the header (truncated or forged size)",
        )


def _check_directory(path: Path) -> None:
    """Bound the zip directory from its end record before `zipfile` builds an object per entry."""
    with open(path, "rb") as f:
        size = f.seek(0, 2)
        tail_len = min(size, 22 + 65535)  # the end record, after a comment of up to 64 KB
        f.seek(size - tail_len)
        tail = f.read(tail_len)
    at = tail.rfind(b"PK\x05\x06")
    if at < 0 or len(tail) - at < 22:
        return  # no end record: zipfile reports the file as corrupt
    entries, directory = struct.unpack("<HI", tail[at + 10 : at + 16])
    if entries > MAX_MEMBERS:
        raise MotionFormatError(
            path, None, f"zip lists {entries} members; a motion npz has a few (limit {MAX_MEMBERS})"
        )
    if directory > MAX_DIRECTORY_BYTES:
        raise MotionFormatError(
            path, None, f"zip directory is {directory} bytes; a motion npz needs a few KB (limit {MAX_DIRECTORY_BYTES})"
        )


class SafeNpz:
    """A read-only .npz whose members are checked against `limits` before they are read.

    Offers what readers use of numpy's NpzFile: `files`, `key in npz`, `npz[key]`, `close()` and
    use as a context manager. Every failure is a MotionFormatError naming the file and the member.
    """

    def __init__(self, path: str | Path, limits: Limits = DEFAULT_LIMITS, time_members: frozenset[str] = TIME_MEMBERS):
        self.path = Path(path)
        self.limits = limits
        self.time_members = time_members
        self._spent = 0
        try:
            _check_directory(self.path)
            self._zip = zipfile.ZipFile(self.path)
        except MotionFormatError:
            raise
        except ZIP_ERRORS as err:
            raise MotionFormatError(path, None, f"truncated or corrupt npz/zip ({type(err).__name__}: {err})") from None
        # numpy names members without their .npy suffix
        self._members = {
            (info.filename[:-4] if info.filename.endswith(".npy") else info.filename): info
            for info in self._zip.infolist()
        }
        self.files = list(self._members)

    def __enter__(self) -> SafeNpz:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._zip.close()

    def __contains__(self, key: object) -> bool:
        return key in self._members

    def __iter__(self):
        return iter(self.files)

    def _info(self, key: str) -> zipfile.ZipInfo:
        try:
            return self._members[key]
        except KeyError:
            raise KeyError(f"{key} is not a file in the archive") from None

    def _check_member(self, key: str, info: zipfile.ZipInfo) -> None:
        """What the zip directory says about a member, checked before any of it is inflated."""
        if info.flag_bits & 0x1:
            raise MotionFormatError(self.path, key, "member is encrypted; numpy never writes encrypted npz files")
        if info.compress_type not in _COMPRESSION:
            raise MotionFormatError(
                self.path,
                key,
                f"member uses zip compression method {info.compress_type}; numpy writes stored or deflated",
            )
        if info.compress_type == zipfile.ZIP_STORED and info.compress_size != info.file_size:
            raise MotionFormatError(
                self.path, key, f"stored member claims {info.file_size} bytes but holds {info.compress_size}"
            )

    def _check_ratio(self, key: str, info: zipfile.ZipInfo) -> None:
        ratio = info.file_size / max(info.compress_size, 1)
        if info.file_size >= RATIO_CHECK_FROM_BYTES and ratio > MAX_COMPRESSION_RATIO:
            raise MotionFormatError(
                self.path,
                key,
                f"{info.compress_size} compressed bytes claim to inflate to {info.file_size} ({ratio:.0f}:1; "
                f"motion data compresses 1-3x, limit {MAX_COMPRESSION_RATIO}:1): a compression bomb?",
            )

    def header(self, key: str) -> NpyHeader:
        """The member's header, checked against the limits; inflates only the header's bytes."""
        info = self._info(key)
        self._check_member(key, info)
        try:
            with self._zip.open(info) as fp:
                head = fp.read(HEAD_BYTES)
        except ZIP_ERRORS as err:
            raise MotionFormatError(
                self.path, key, f"truncated or corrupt npz member ({type(err).__name__}: {err})"
            ) from None
        header = parse_npy_header(head, self.path, key)
        check_npy_header(
            self.path, key, header, self.limits, time_axis=key in self.time_members, stored_bytes=info.file_size
        )
        self._check_ratio(key, info)  # after the header: its frame count or size says more, when it is absurd
        return header

    def __getitem__(self, key: str) -> np.ndarray:
        info = self._info(key)
        header = self.header(key)
        self._spent += header.nbytes
        check_array_bytes(self.path, key, self._spent, f"reading {key} after the members before it", self.limits)
        try:
            with self._zip.open(info) as fp:
                arr = npy_format.read_array(fp, allow_pickle=False, max_header_size=MAX_HEADER_BYTES)
        except ZIP_ERRORS as err:
            raise MotionFormatError(
                self.path, key, f"truncated or corrupt npz member ({type(err).__name__}: {err})"
            ) from None
        if arr.shape != header.shape or arr.dtype != header.dtype:  # numpy read the same header; belt and braces
            raise MotionFormatError(self.path, key, f"read {arr.shape} {arr.dtype}, header said {header.describe()}")
        return arr
