"""A restricted unpickler for motion pickles (GMT / GMR `.pkl`), safe for uploads.

A plain `pickle.load` runs whatever callable the file names (`os.system`, `eval`, ...). Here
`find_class` admits only what a dict of numpy arrays needs; any other global raises
`MotionFormatError` naming the file and the global *before* anything is called.

Admitted globals:
  - builtins containers/numbers: dict, list, tuple, set, frozenset, int, float, complex, bool,
    str, bytes, bytearray, slice, range, and collections.OrderedDict (protocols < 4 and some
    writers build these by calling the type);
  - `_codecs.encode`, latin-1 only (protocol 2 stores bytes as latin-1 text);
  - numpy: `_reconstruct` and `scalar` from `numpy.core.multiarray` / `numpy._core.multiarray`,
    `_frombuffer` from `numpy.core.numeric` / `numpy._core.numeric` (protocol 5), `numpy.dtype`
    and `numpy.ndarray`.
`numpy.ndarray` is handed out only as a marker that our `_reconstruct` wrapper accepts as its
subtype; calling it directly (which would allocate an array of any requested size) is refused.
"""

from __future__ import annotations

import builtins
import collections
import io
import math
import pickle
from pathlib import Path
from typing import Any

import numpy as np

from gmt_play.motion.errors import MotionFormatError
from gmt_play.motion.validate import DEFAULT_LIMITS, Limits, check_file_size

try:  # numpy >= 2
    from numpy._core import multiarray as _multiarray
    from numpy._core import numeric as _numeric
except ImportError:  # pragma: no cover - numpy 1.x
    from numpy.core import multiarray as _multiarray
    from numpy.core import numeric as _numeric

_BUILTINS = (
    "dict", "list", "tuple", "set", "frozenset", "int", "float", "complex", "bool",
    "str", "bytes", "bytearray", "slice", "range",
)  # fmt: skip


class _NdarrayMarker:
    """Stands in for numpy.ndarray: only `_reconstruct` may turn it into the real type."""

    __slots__ = ()  # no __dict__: a BUILD opcode cannot hang state on the shared marker

    def __call__(self, *args, **kwargs):
        raise pickle.UnpicklingError("numpy.ndarray may only be used through numpy's _reconstruct")


_NDARRAY = _NdarrayMarker()


def _make_reconstruct(max_bytes: int):
    def _reconstruct(subtype, shape, dtype):
        # numpy always calls this with an empty (0,) shell that __setstate__ then fills from
        # the file's bytes; refusing bigger shells stops an allocation bomb from a tiny file.
        if subtype is not _NDARRAY and subtype is not np.ndarray:
            raise pickle.UnpicklingError(f"_reconstruct of {subtype!r} refused (only numpy.ndarray)")
        n = math.prod(int(s) for s in shape) if np.iterable(shape) else int(shape)  # Python ints: no overflow
        if n * max(np.dtype(dtype).itemsize, 1) > max_bytes:
            raise pickle.UnpicklingError(f"array shell of shape {shape} is larger than the file limit")
        return _multiarray._reconstruct(np.ndarray, shape, dtype)

    return _reconstruct


def _latin1_encode(obj, encoding="utf-8", errors="strict"):
    """Protocol 2 writes bytes as `_codecs.encode(text, "latin1")`; no other codec is needed."""
    if encoding not in ("latin1", "latin-1") or not isinstance(obj, str):
        raise pickle.UnpicklingError(f"_codecs.encode with {encoding!r} refused (only latin1 text)")
    return obj.encode("latin-1", errors)


def _allowed(max_bytes: int) -> dict[tuple[str, str], Any]:
    table: dict[tuple[str, str], Any] = {}
    for n in _BUILTINS:  # "__builtin__": Python 2 pickles (an overriding find_class sees raw names)
        table[("builtins", n)] = table[("__builtin__", n)] = getattr(builtins, n)
    table[("collections", "OrderedDict")] = collections.OrderedDict
    table[("_codecs", "encode")] = _latin1_encode
    recon = _make_reconstruct(max_bytes)
    for mod in ("numpy.core.multiarray", "numpy._core.multiarray"):
        table[(mod, "_reconstruct")] = recon
        table[(mod, "scalar")] = _multiarray.scalar
    for mod in ("numpy.core.numeric", "numpy._core.numeric"):
        table[(mod, "_frombuffer")] = _numeric._frombuffer
    table[("numpy", "dtype")] = np.dtype
    table[("numpy", "ndarray")] = _NDARRAY
    return table


class SafeUnpickler(pickle.Unpickler):
    """Unpickler whose `find_class` admits only the globals listed in the module docstring."""

    def __init__(self, file, path: str | Path = "<pickle>", max_bytes: int | None = None):
        super().__init__(file)
        self._path = str(path)
        self._table = _allowed(max_bytes if max_bytes is not None else DEFAULT_LIMITS.file_bytes())

    def find_class(self, module: str, name: str):
        obj = self._table.get((module, name))
        if obj is None:
            raise MotionFormatError(
                self._path,
                None,
                f"pickle refers to global '{module}.{name}', which is not allowed in a motion file (refused; nothing was run)",
            )
        return obj

    def persistent_load(self, pid):
        raise MotionFormatError(
            self._path, None, "pickle uses persistent ids, which a motion file never needs (refused)"
        )


def safe_load(path: str | Path, limits: Limits = DEFAULT_LIMITS) -> Any:
    """Unpickle `path` with `SafeUnpickler`; every failure is a MotionFormatError."""
    check_file_size(path, limits)
    data = Path(path).read_bytes()
    return safe_loads(data, path, limits)


def safe_loads(data: bytes, path: str | Path = "<pickle>", limits: Limits = DEFAULT_LIMITS) -> Any:
    if not data:
        raise MotionFormatError(path, None, "empty file (0 bytes)")
    if len(data) > limits.file_bytes():
        raise MotionFormatError(path, None, f"pickle is {len(data)} bytes, over the {limits.file_bytes()}-byte limit")
    try:
        return SafeUnpickler(io.BytesIO(data), path, limits.file_bytes()).load()
    except MotionFormatError:
        raise
    except Exception as err:  # noqa: BLE001 - arbitrary bytes can raise anything; all mean "not a valid pickle"
        kind = "truncated" if isinstance(err, EOFError) or "truncated" in str(err) else "corrupt"
        raise MotionFormatError(path, None, f"{kind} pickle ({type(err).__name__}: {err})") from None
