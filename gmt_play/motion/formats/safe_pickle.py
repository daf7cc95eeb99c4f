"""A restricted, size-bounded unpickler for motion pickles (GMT / GMR `.pkl`), safe for uploads.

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

Admitted is not enough: `list(range(10**9))` or `bytes(10**10)` are 20-byte pickles that take all
memory, and an object array whose state lists fewer elements than its shape crashes numpy. So
every call, instantiation and BUILD goes through a guard that works out what it would allocate
*before* it runs and charges it to two budgets from `Limits`:
  - items (`Limits.pickle_items()`): one per opcode run, plus every element of a container a
    call builds (`list(x)` costs len(x)) or an object array holds;
  - bytes (`Limits.array_bytes()`): array data from the declared shape x itemsize, `bytes(n)`,
    numpy scalars.
A numpy array's state must match its declared shape exactly. APPEND/SETITEM/ADDITEMS only fill
lists, dicts and sets (never a numpy array indexed by a `range`, say); BUILD only fills numpy
arrays and plain dtypes. The pure-Python unpickler (`pickle._Unpickler`) is used on purpose: its
opcodes can be overridden one by one and its memo is a dict, where the C unpickler sizes its memo
from the file (`LONG_BINPUT 2**28` alone allocates 4 GB). Motion pickles are a few opcodes
around large byte strings, so it is as fast in practice.
"""

from __future__ import annotations

import builtins
import collections
import io
import math
import pickle
import struct
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from gmt_play.motion.errors import MotionFormatError
from gmt_play.motion.validate import DEFAULT_LIMITS, Limits, check_file_size

try:  # numpy >= 2
    from numpy._core import multiarray as _multiarray
    from numpy._core import numeric as _numeric
except ImportError:  # pragma: no cover - numpy 1.x
    from numpy.core import multiarray as _multiarray
    from numpy.core import numeric as _numeric

# numpy's stubs leave out its private pickle helper, which protocol-5 array pickles name.
_frombuffer: Any = _numeric._frombuffer  # pyright: ignore[reportAttributeAccessIssue]

if TYPE_CHECKING:

    class _PyUnpickler(pickle._Unpickler):
        """The pure-Python unpickler's state and opcode handlers, which typeshed's stub leaves out."""

        dispatch: ClassVar[dict[int, Callable[[Any], None]]]
        stack: list[Any]
        metastack: list[list[Any]]
        append: Callable[[Any], None]
        read: Callable[[int], bytes]
        readinto: Callable[[bytearray], int]

        def load_append(self) -> None: ...
        def load_appends(self) -> None: ...
        def load_setitem(self) -> None: ...
        def load_setitems(self) -> None: ...
        def load_additems(self) -> None: ...

else:
    _PyUnpickler = pickle._Unpickler

_BUILTINS = (
    "dict", "list", "tuple", "set", "frozenset", "int", "float", "complex", "bool",
    "str", "bytes", "bytearray", "slice", "range",
)  # fmt: skip
FIELD = "pickle"  # the field every size refusal names
_SIZED = (str, bytes, bytearray, list, tuple, dict, set, frozenset, range)
_TEXT = (str, bytes, bytearray)
_NUMBER = (int, float, complex, bool, np.number, np.bool_)


class _NdarrayMarker:
    """Stands in for numpy.ndarray: only `_reconstruct` may turn it into the real type."""

    __slots__ = ()  # no __dict__: a BUILD opcode cannot hang state on the shared marker

    def __call__(self, *args, **kwargs):
        raise pickle.UnpicklingError("numpy.ndarray may only be used through numpy's _reconstruct")


_NDARRAY = _NdarrayMarker()


def _latin1_encode(obj, encoding="utf-8", errors="strict"):
    """Protocol 2 writes bytes as `_codecs.encode(text, "latin1")`; no other codec is needed."""
    if encoding not in ("latin1", "latin-1") or not isinstance(obj, str):
        raise pickle.UnpicklingError(f"_codecs.encode with {encoding!r} refused (only latin1 text)")
    return obj.encode("latin-1", errors)


def _length(arg: Any) -> int:
    """How many elements iterating `arg` yields, without iterating it."""
    if isinstance(arg, np.ndarray):
        return arg.size
    if isinstance(arg, range):  # len() overflows past sys.maxsize: count with Python ints
        return max(0, (arg.stop - arg.start + arg.step - (1 if arg.step > 0 else -1)) // arg.step)
    return len(arg)


def _shape_count(shape: Any) -> int | None:
    """Element count of a declared shape (Python ints: a forged shape cannot overflow), None if it is no shape."""
    if isinstance(shape, (int, np.integer)) and not isinstance(shape, bool):
        shape = (shape,)
    if not isinstance(shape, tuple) or not all(
        isinstance(n, (int, np.integer)) and not isinstance(n, bool) and n >= 0 for n in shape
    ):
        return None
    return math.prod(int(n) for n in shape)


class SafeUnpickler(_PyUnpickler):
    """Unpickler whose `find_class` admits only the globals listed in the module docstring and whose
    every allocation is charged to the budgets from `limits` before it happens."""

    def __init__(self, file, path: str | Path = "<pickle>", limits: Limits = DEFAULT_LIMITS, data_bytes: int = -1):
        super().__init__(file)
        self._path = str(path)
        self._max_items = limits.pickle_items()
        self._max_bytes = limits.array_bytes()
        self._data_bytes = data_bytes  # size of the whole pickle, when known: no byte string is longer
        self._items = 0
        self._bytes = 0
        self._table = self._allowed()
        self._rules = self._call_rules()

    # -- budgets ----------------------------------------------------------------------------

    def _refuse(self, problem: str) -> MotionFormatError:
        return MotionFormatError(self._path, FIELD, f"{problem} (refused; nothing was run)")

    def _charge(self, what: str, items: int = 0, nbytes: int = 0) -> None:
        self._items += items
        self._bytes += nbytes
        if self._items > self._max_items:
            raise self._refuse(
                f"{what} takes the pickle to {self._items} items, over its budget of {self._max_items} "
                "(a motion pickle holds numpy arrays; pass Limits(max_pickle_items=...) to raise it)"
            )
        if self._bytes > self._max_bytes:
            raise self._refuse(
                f"{what} takes the pickle to {self._bytes} bytes of data, over the {self._max_bytes}-byte array "
                "budget (pass Limits(max_array_bytes=...) to raise it)"
            )

    # -- what may be named, and what each call may build ------------------------------------

    def _allowed(self) -> dict[tuple[str, str], Any]:
        table: dict[tuple[str, str], Any] = {}
        for n in _BUILTINS:  # "__builtin__": Python 2 pickles (an overriding find_class sees raw names)
            table[("builtins", n)] = table[("__builtin__", n)] = getattr(builtins, n)
        table[("collections", "OrderedDict")] = collections.OrderedDict
        table[("_codecs", "encode")] = _latin1_encode
        for mod in ("numpy.core.multiarray", "numpy._core.multiarray"):
            table[(mod, "_reconstruct")] = self._reconstruct
            table[(mod, "scalar")] = _multiarray.scalar
        for mod in ("numpy.core.numeric", "numpy._core.numeric"):
            table[(mod, "_frombuffer")] = _frombuffer
        table[("numpy", "dtype")] = np.dtype
        table[("numpy", "ndarray")] = _NDARRAY
        return table

    def _call_rules(self) -> dict[Any, Callable[[str, tuple, dict], None]]:
        """callable -> check(name, args, kwargs) that charges what the call builds or refuses it."""
        rules: dict[Any, Callable[[str, tuple, dict], None]] = {}
        for t in (list, tuple, set, frozenset, dict, collections.OrderedDict):
            rules[t] = self._check_container
        rules[bytes] = rules[bytearray] = self._check_bytes
        rules[str] = self._check_str
        for t in (int, float, complex):
            rules[t] = self._check_number
        for t in (bool, slice, range):  # allocate nothing whatever their arguments
            rules[t] = self._check_nothing
        rules[_latin1_encode] = self._check_encode
        rules[self._reconstruct] = self._check_nothing  # checks its own shape
        rules[_multiarray.scalar] = self._check_scalar
        rules[_frombuffer] = self._check_frombuffer
        rules[np.dtype] = self._check_nothing  # a dtype holds no data; arrays of it are checked
        return rules

    def _check_nothing(self, name: str, args: tuple, kwargs: dict) -> None:
        pass

    def _check_container(self, name: str, args: tuple, kwargs: dict) -> None:
        if len(args) > 1 or kwargs:
            raise self._refuse(f"{name} called with {len(args)} arguments and keywords {sorted(kwargs)}")
        if args:
            if not isinstance(args[0], (*_SIZED, np.ndarray)):
                raise self._refuse(f"{name} of a {type(args[0]).__name__} (only of sized containers)")
            self._charge(f"{name} of {_length(args[0])} items", items=_length(args[0]))

    def _check_bytes(self, name: str, args: tuple, kwargs: dict) -> None:
        if not args or kwargs:
            return
        src = args[0]
        if isinstance(src, (int, np.integer)) and not isinstance(src, bool):
            self._charge(f"{name}({int(src)})", nbytes=max(int(src), 0))  # n zero bytes
        elif isinstance(src, str):
            self._charge(f"{name} of {len(src)} characters", nbytes=4 * len(src))
        elif isinstance(src, (bytes, bytearray)):
            self._charge(f"{name} of {len(src)} bytes", nbytes=len(src))
        elif isinstance(src, _SIZED):
            self._charge(f"{name} of {_length(src)} items", items=_length(src), nbytes=_length(src))
        else:
            raise self._refuse(f"{name} of a {type(src).__name__} (only of numbers, text or sized containers)")

    def _check_str(self, name: str, args: tuple, kwargs: dict) -> None:
        # str(x) of anything else is its repr, which can be any size (a list of a million refs).
        if not args:
            return
        src = args[0]
        if isinstance(src, str) or isinstance(src, _NUMBER):
            return
        if isinstance(src, (bytes, bytearray)) and (len(args) > 1 or kwargs):  # decoding
            self._charge(f"{name} of {len(src)} bytes", nbytes=4 * len(src))
            return
        raise self._refuse(f"{name} of a {type(src).__name__} (only of text, bytes with an encoding, or numbers)")

    def _check_number(self, name: str, args: tuple, kwargs: dict) -> None:
        if not all(isinstance(a, (*_NUMBER, *_TEXT)) for a in (*args, *kwargs.values())):
            raise self._refuse(f"{name} of {[type(a).__name__ for a in args]} (only of numbers or text)")

    def _check_encode(self, name: str, args: tuple, kwargs: dict) -> None:
        if args and isinstance(args[0], str):
            self._charge(f"{name} of {len(args[0])} characters", nbytes=len(args[0]))

    def _check_scalar(self, name: str, args: tuple, kwargs: dict) -> None:
        if not args or not isinstance(args[0], np.dtype):
            raise self._refuse(f"{name} without a numpy dtype")
        self._charge(f"numpy scalar of {args[0]}", nbytes=args[0].itemsize)

    def _check_frombuffer(self, name: str, args: tuple, kwargs: dict) -> None:
        # A view of bytes the file holds: nothing new is allocated, but never object pointers.
        if len(args) < 2 or not isinstance(args[1], np.dtype) or args[1].hasobject:
            raise self._refuse(f"{name} without a plain numpy dtype")

    def _reconstruct(self, subtype, shape, dtype):
        # numpy always calls this with an empty (0,) shell that __setstate__ then fills from
        # the file's bytes; refusing bigger shells stops an allocation bomb from a tiny file.
        if subtype is not _NDARRAY and subtype is not np.ndarray:
            raise pickle.UnpicklingError(f"_reconstruct of {subtype!r} refused (only numpy.ndarray)")
        n = _shape_count(shape)
        if n is None:
            raise self._refuse(f"array shell of shape {shape!r} (not a shape)")
        size = n * max(np.dtype(dtype).itemsize, 1)
        if size > self._max_bytes:
            raise self._refuse(f"array shell of shape {shape} ({size} bytes) is larger than the file limit allows")
        self._charge(f"array shell of shape {shape}", items=n, nbytes=size)
        return _multiarray._reconstruct(np.ndarray, shape, dtype)

    def _call(self, func: Any, args: tuple, kwargs: dict | None = None) -> Any:
        """Call `func` only if it is admitted and what it would build fits the budgets."""
        kwargs = kwargs or {}
        try:
            check = self._rules.get(func)
        except TypeError:  # unhashable: an array or list on the stack, never an admitted callable
            check = None
        if check is None:
            if func is _NDARRAY:
                raise self._refuse("numpy.ndarray may only be used through numpy's _reconstruct")
            raise self._refuse(f"calls a {type(func).__name__}, which is no admitted callable")
        if not isinstance(args, tuple) or not isinstance(kwargs, dict):
            raise self._refuse("call arguments are not a tuple (and a dict)")
        check(getattr(func, "__name__", type(func).__name__), args, kwargs)
        return func(*args, **kwargs)

    # -- the opcodes that call, build or fill ------------------------------------------------

    def load_reduce(self):
        args = self.stack.pop()
        self.stack[-1] = self._call(self.stack[-1], args)

    def load_newobj(self):
        args = self.stack.pop()
        cls = self.stack.pop()
        self._check_newobj(cls, args, {})
        self.append(cls.__new__(cls, *args))

    def load_newobj_ex(self):
        kwargs = self.stack.pop()
        args = self.stack.pop()
        cls = self.stack.pop()
        self._check_newobj(cls, args, kwargs)
        self.append(cls.__new__(cls, *args, **kwargs))

    def _check_newobj(self, cls: Any, args: Any, kwargs: Any) -> None:
        # cls.__new__ allocates like a call (bytes.__new__(bytes, 10**10)); same rules.
        if not isinstance(cls, type) or self._rules.get(cls) is None:
            raise self._refuse(f"NEWOBJ of a {getattr(cls, '__name__', type(cls).__name__)}, which is no admitted type")
        if not isinstance(args, tuple) or not isinstance(kwargs, dict):
            raise self._refuse("NEWOBJ arguments are not a tuple (and a dict)")
        self._rules[cls](cls.__name__, args, kwargs)

    def _instantiate(self, klass, args):  # INST and OBJ (protocols 0 and 1)
        self.append(self._call(klass, tuple(args)))

    def load_build(self):
        state = self.stack.pop()
        inst = self.stack[-1]
        if type(inst) is np.ndarray:
            self._check_array_state(inst, state)
            inst.__setstate__(state)
        elif isinstance(inst, np.dtype):
            # (version, byteorder, subarray, names, fields, ...): motion files hold plain dtypes
            if not isinstance(state, tuple) or len(state) > 9 or any(s is not None for s in state[2:5]):
                raise self._refuse("numpy dtype state with fields or subarrays (motion arrays are plain numbers)")
            # numpy's stubs leave out dtype.__setstate__, which unpickling a dtype calls.
            inst.__setstate__(state)  # pyright: ignore[reportAttributeAccessIssue]
        else:
            raise self._refuse(f"BUILD of a {type(inst).__name__} (only numpy arrays and dtypes take state)")

    def _check_array_state(self, arr: np.ndarray, state: Any) -> None:
        """ndarray.__setstate__((version,) shape, dtype, fortran, data): numpy trusts the shape; we check
        it against the data and the budget first (an object array listing fewer elements crashes numpy)."""
        if not isinstance(state, tuple) or len(state) not in (4, 5):
            raise self._refuse("numpy array state is not numpy's 4- or 5-tuple")
        shape, dtype, _, data = state[-4:]
        n = _shape_count(shape)
        if n is None or not isinstance(dtype, np.dtype):
            raise self._refuse(f"numpy array state with shape {shape!r} and dtype {dtype!r}")
        nbytes = n * max(dtype.itemsize, 1)
        self._charge(f"numpy array of shape {shape} {dtype}", nbytes=nbytes)
        if dtype.hasobject:
            if dtype != np.dtype(object):
                raise self._refuse(f"numpy array of {dtype} (object fields in a structured dtype)")
            if not isinstance(data, list) or len(data) != n:
                got = len(data) if isinstance(data, list) else type(data).__name__
                raise self._refuse(f"object array of shape {shape} holds {got} elements, expected {n}")
            self._charge(f"object array of shape {shape}", items=n)
        elif not isinstance(data, (bytes, bytearray, str)) or len(data) != n * dtype.itemsize:
            got = len(data) if isinstance(data, (bytes, bytearray, str)) else type(data).__name__
            raise self._refuse(f"numpy array of shape {shape} {dtype} holds {got} bytes, expected {n * dtype.itemsize}")

    def load_append(self):
        self._fillable(list, "APPEND")
        super().load_append()

    def load_appends(self):
        self._fillable(list, "APPENDS", marked=True)
        super().load_appends()

    def load_setitem(self):
        self._fillable(dict, "SETITEM", depth=3)
        super().load_setitem()

    def load_setitems(self):
        self._fillable(dict, "SETITEMS", marked=True)
        super().load_setitems()

    def load_additems(self):
        self._fillable(set, "ADDITEMS", marked=True)
        super().load_additems()

    def _fillable(self, kind: type, opcode: str, depth: int = 2, marked: bool = False) -> None:
        """The container an opcode fills must be a `kind`: a list, dict or set, never a numpy array
        (`arr[range(10**9)] = 0` allocates an index array) or a type."""
        if marked:  # the target is the top of the stack below the MARK
            below = self.metastack[-1] if self.metastack else []
            target = below[-1] if below else None
        else:  # the target is below the `depth - 1` operands
            target = self.stack[-depth] if len(self.stack) >= depth else None
        if not isinstance(target, kind):
            raise self._refuse(f"{opcode} into a {type(target).__name__} (only into a {kind.__name__})")

    def load_bytearray8(self):
        # pickle preallocates the declared length before reading it: bound it by the data first.
        (n,) = struct.unpack("<Q", self.read(8))
        if self._data_bytes >= 0 and n > self._data_bytes:
            raise self._refuse(f"BYTEARRAY8 of {n} bytes in a {self._data_bytes}-byte pickle")
        self._charge(f"bytearray of {n} bytes", nbytes=n)
        b = bytearray(n)
        self.readinto(b)
        self.append(b)

    # -- names -------------------------------------------------------------------------------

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


def _counted(load: Callable[[Any], None]) -> Callable[[Any], None]:
    """Every opcode makes at most one object (containers from calls are charged by their rules)."""

    def step(self: SafeUnpickler) -> None:
        self._items += 1
        if self._items > self._max_items:
            self._charge("one more opcode")
        load(self)

    return step


_OVERRIDDEN = {
    pickle.REDUCE: SafeUnpickler.load_reduce,
    pickle.NEWOBJ: SafeUnpickler.load_newobj,
    pickle.NEWOBJ_EX: SafeUnpickler.load_newobj_ex,
    pickle.BUILD: SafeUnpickler.load_build,
    pickle.APPEND: SafeUnpickler.load_append,
    pickle.APPENDS: SafeUnpickler.load_appends,
    pickle.SETITEM: SafeUnpickler.load_setitem,
    pickle.SETITEMS: SafeUnpickler.load_setitems,
    pickle.ADDITEMS: SafeUnpickler.load_additems,
    pickle.BYTEARRAY8: SafeUnpickler.load_bytearray8,
}
SafeUnpickler.dispatch = {
    op: _counted(_OVERRIDDEN.get(bytes([op]), load)) for op, load in pickle._Unpickler.dispatch.items()
}


class _ExactReader(io.BytesIO):
    """A short read means the pickle is truncated: say so, as the C unpickler does, instead of
    handing back fewer bytes than an opcode declared."""

    def read(self, n: int | None = -1) -> bytes:
        data = super().read(n)
        if n is not None and n > 0 and len(data) < n:
            raise EOFError("pickle data was truncated")
        return data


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
        return SafeUnpickler(_ExactReader(data), path, limits, len(data)).load()
    except MotionFormatError:
        raise
    except Exception as err:  # noqa: BLE001 - arbitrary bytes can raise anything; all mean "not a valid pickle"
        kind = "truncated" if isinstance(err, EOFError) or "truncated" in str(err) else "corrupt"
        raise MotionFormatError(path, None, f"{kind} pickle ({type(err).__name__}: {err})") from None
