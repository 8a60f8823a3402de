"""Runs on both sides (the trusted test process and the untrusted worker): the wire protocol.

A message is a 4-byte length, then one JSON object (at most :data:`MAX_MESSAGE` bytes) with
an integer ``id``. A request carries ``op``; its answer carries the same id and ``r`` (the
result) or ``e`` (an exception, :func:`describe_error`). Values are JSON numbers, strings,
lists; tuples, dicts, numpy scalars and arrays (float64, int64, bool, complex128 only; raw
bytes in base64) and generators are tagged objects (:class:`Tag`); anything else travels as
a handle that only the side holding it can resolve. Nothing here runs code when it is read
(no pickle), and an array decoded is a fresh ndarray of one of those types, so it cannot lie
in comparisons. Every name on the wire is a constant below (:class:`Op`, :class:`Tag`,
:class:`Key`); this file imports only the standard library and numpy.
"""
import base64
import json
import os
import re
import socket
import struct

import numpy as np

STUDENT_MODULES = ("aerial_mobility.quadrotor_2d", "aerial_mobility.quadrotor",
                   "aerial_mobility.trajectories")


class Op:
    """Requests. From the test process: the first block; from the worker: ``CALLBACK``."""
    IMPORT = "import"          # name: a student module -> its handle
    RESOLVE = "resolve"        # m, q: a class or function found again by module and qualname
    STATE = "state"            # h (full): the plain attributes of an object
    GETATTR = "getattr"        # h, name
    SETATTR = "setattr"        # h, name, a=[value]
    DELATTR = "delattr"        # h, name
    CALL = "call"              # h, a, k
    CALL_METHOD = "callm"      # h, name, a, k
    DUNDER = "dunder"          # h, name (one of the worker's DUNDERS), a
    NEW = "new"                # h, ov, ca, tok, a, k: an instance whose overrides call back
    BATCH = "batch"            # h, ops: a sequence of set / call / get on one object
    SPY = "spy"                # names: count the calls of these library functions from now on
    SPY_READ = "spyread"       # the count
    CALLBACK = "cb"            # worker -> test process: tok (an override) or ref (a test object)


class Batch:
    """The kinds of a batch's operations (``[kind, name, ...]`` on the wire)."""
    SET = "set"                # [set, name, value]: setattr(obj, name, value) -> None
    CALL = "call"              # [call, method, args, kwargs]: getattr(obj, method)(...)
    GET = "get"                # [get, name]: getattr(obj, name)
    STEPS = "steps"            # [steps, n, program]: n steps of a program of set / call /
    #                            get whose values are columns (value k at step k); the
    #                            result: per program entry, its n results (None for a set)
    KINDS = (SET, CALL, GET, STEPS)


class Tag:
    """The keys that mark a tagged value (a dict on the wire)."""
    ARRAY = "__a"              # {__a: dtype, s: shape, d: base64 data}
    TUPLE = "__t"
    DICT = "__d"               # [[key, value], ...]
    SCALAR = "__s"             # {__s: kind, v: value}
    BIGINT = "__bi"            # an int of a generator's state, as a string
    GENERATOR = "__g"          # a numpy Generator's bit generator state
    HANDLE = "__h"             # an object of the worker (with k: its kind)
    TEST_OBJECT = "__o"        # an object of the test process (a token)
    RECORD = "__r"             # a dataclass of the student's modules, field by field
    REF = "__ref"              # in a batch: the result of an earlier op
    ROWS = "__rows"            # a list of arrays of one dtype and shape: {__rows: array}


class Key:
    """The fields of messages and of tagged values."""
    ID = "id"
    OP = "op"
    RESULT = "r"
    ERROR = "e"
    HELLO = "hello"            # the worker's first message: {uid, notes}
    UID, NOTES = "uid", "notes"
    HANDLE = "h"
    NAME = "name"
    ARGS = "a"
    KWARGS = "k"
    SETS = "sets"              # attribute writes queued by the test process
    RELEASED = "rel"           # handles the test process no longer holds
    NUMPY = "np"               # numpy's error settings for this request
    STATE = "st"               # the state of the object called, after the call
    STATE_OF = "sto"           # "result": that state is the result's (a new instance)
    RESULT_STATE = "result"    # the value of STATE_OF
    PURE = "pure"              # no student code ran (a numpy generator's method)
    MODULE, QUALNAME = "m", "q"
    FULL = "full"
    NAMES = "names"
    OVERRIDES, CLASS_ATTRIBUTES, TOKEN = "ov", "ca", "tok"
    NEW_HANDLE = "hid"
    REF = "ref"                # a callback: the token of a test object
    GET = "get"                # a callback: read the attribute (no call)
    OPS = "ops"                # a batch's operations
    INDEX = "i"                # a batch's failing op
    STEP, PART = "ik", "ij"    # in a steps op: the failing step, its program entry
    RESULTS = "rs"             # a batch's results before it
    # an error
    TYPE, MESSAGE, PLAIN, ATTRIBUTE, WHERE = "type", "msg", "plain", "attr", "where"
    # a state
    OK, RAW, PLAIN_SET, DESCRIPTORS, GONE = "ok", "raw", "ps", "dd", "gone"
    # a tagged value
    SHAPE, DATA, VALUE, FIELDS = "s", "d", "v", "f"
    KIND, CLASS, CALLABLE = "k", "c", "call"
    # a class
    NAME_OF, METHODS, ALL_NAMES, HAS_GETATTR = "n", "fn", "all", "ga"


MAX_MESSAGE = 64 << 20            # bytes in one message
MAX_DEPTH = 32                    # nesting of lists / tuples / dicts in one value
MAX_STEPS = 1 << 20               # steps of one steps operation
DTYPES = {"f": "<f8", "i": "<i8", "u": "<i8", "b": "|b1", "c": "<c16"}
HEADER = struct.Struct("!I")
STUB = re.compile(r"^Problem [AB]-\d")
#: Exceptions the test process re-raises as themselves (by exact type in the worker).
PLAIN_ERRORS = {e.__name__: e for e in (
    ValueError, TypeError, AttributeError, ArithmeticError, ZeroDivisionError,
    FloatingPointError, OverflowError, LookupError, KeyError, IndexError, RuntimeError,
    RecursionError, NotImplementedError, AssertionError, MemoryError, np.linalg.LinAlgError)}


class ProtocolError(Exception):
    """A message that breaks the protocol (too large, malformed, out of turn)."""


class WorkerError(Exception):
    """The student's process failed as a process: it ended, hung, or broke the protocol."""


class StudentError(Exception):
    """An exception in the student's code that is not one of :data:`PLAIN_ERRORS`."""


# ================================================================ framing
class Channel:
    """Length-prefixed JSON messages over a stream socket."""

    def __init__(self, sock):
        self.sock = sock
        self.reader = sock.makefile("rb")

    def send(self, message):
        data = json.dumps(message, separators=(",", ":")).encode("utf-8")
        if len(data) > MAX_MESSAGE:
            raise ProtocolError(f"a message of {len(data)} bytes (at most {MAX_MESSAGE})")
        self.sock.sendall(HEADER.pack(len(data)) + data)

    def recv(self, timeout=None):
        self.sock.settimeout(timeout)
        try:
            head = self.reader.read(HEADER.size)
            if len(head) < HEADER.size:
                raise EOFError("the other process closed the channel")
            (size,) = HEADER.unpack(head)
            if size > MAX_MESSAGE:
                raise ProtocolError(f"a message of {size} bytes (at most {MAX_MESSAGE})")
            data = self.reader.read(size)
        except (socket.timeout, TimeoutError):
            raise TimeoutError(f"no answer within {timeout:g} s") from None
        if len(data) < size:
            raise EOFError("the other process closed the channel")
        try:
            message = json.loads(data)
        except (ValueError, RecursionError):
            raise ProtocolError("a message that is not JSON") from None
        if not isinstance(message, dict) or not isinstance(message.get(Key.ID), int):
            raise ProtocolError("a message without an id")
        return message


# ================================================================ values
def encode_array(a):
    kind = a.dtype.kind
    if kind not in DTYPES:
        raise TypeError(f"an array of dtype {a.dtype} cannot be passed (numbers and "
                        "booleans only)")
    dtype = DTYPES[kind]
    if a.dtype.str != dtype or not a.flags.c_contiguous:
        a = np.ascontiguousarray(a, dtype=dtype)
    return {Tag.ARRAY: dtype, Key.SHAPE: list(a.shape), Key.DATA: base64.b64encode(a.data).decode("ascii")}


def decode_array(v):
    dtype, shape, data = v.get(Tag.ARRAY), v.get(Key.SHAPE), v.get(Key.DATA)
    if dtype not in DTYPES.values() or not isinstance(shape, list) or len(shape) > 32 \
            or not all(type(n) is int and n >= 0 for n in shape) or not isinstance(data, str):
        raise ProtocolError("a malformed array")
    raw = base64.b64decode(data.encode("ascii"), validate=True)
    count = 1
    for n in shape:
        count *= n
    if count * np.dtype(dtype).itemsize != len(raw):
        raise ProtocolError("an array whose data does not match its shape")
    return np.frombuffer(raw, dtype=dtype).reshape(shape).astype(dtype[1:], copy=True)


def _rows(items):
    """A list of at least two arrays of one plain dtype and one shape (not 0-d), as one
    stacked array (one tag on the wire, not one per array); None for any other list."""
    if len(items) < 2:
        return None
    first = items[0]
    if type(first) is not np.ndarray or not first.ndim or first.dtype.kind not in DTYPES:
        return None
    dtype, shape = first.dtype, first.shape
    for a in items:
        if type(a) is not np.ndarray or a.dtype != dtype or a.shape != shape:
            return None
    return np.stack(items)


def _scalar(x):
    """A plain Python number for a numpy scalar or a subclass of a builtin number."""
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        value = int(x)
    elif isinstance(x, (float, np.floating)):
        value = float(x)
    else:
        value = complex(x)
    if type(value) not in (int, float, complex):
        raise TypeError("a number that does not convert to a plain number")
    return value


_BIT_GENERATORS = {c.__name__: c for c in (np.random.PCG64, np.random.PCG64DXSM,
                                            np.random.SFC64)}     # states of plain ints


def _encode_state(state):
    """A bit generator's state (a dict of names, ints and small int arrays) as JSON."""
    if isinstance(state, dict):
        return {Tag.DICT: [[str(k), _encode_state(v)] for k, v in state.items()]}
    if isinstance(state, (int, np.integer)):
        return {Tag.BIGINT: str(int(state))}
    if isinstance(state, str):
        return state
    raise TypeError("a bit generator state of unknown kind")


def _decode_state(v, depth=0):
    if depth > 6:
        raise ProtocolError("a malformed generator state")
    if isinstance(v, str):
        return v
    if isinstance(v, dict) and Tag.BIGINT in v and isinstance(v[Tag.BIGINT], str) and \
            len(v[Tag.BIGINT]) < 80 and v[Tag.BIGINT].lstrip("-").isdigit():
        return int(v[Tag.BIGINT])
    if isinstance(v, dict) and isinstance(v.get(Tag.DICT), list):
        return {str(k): _decode_state(x, depth + 1) for k, x in v[Tag.DICT]}
    raise ProtocolError("a malformed generator state")


def decode_generator(v):
    """A numpy Generator with this state (numpy's own bit generators only)."""
    state = _decode_state(v.get(Tag.GENERATOR))
    if not isinstance(state, dict) or state.get("bit_generator") not in _BIT_GENERATORS:
        raise ProtocolError("a generator of unknown kind")
    bits = _BIT_GENERATORS[state["bit_generator"]]()
    try:
        bits.state = state
    except (TypeError, ValueError, KeyError) as exc:
        raise ProtocolError(f"a malformed generator state ({exc})") from None
    return np.random.Generator(bits)


class Encoded:
    """A value encoded already (sent as it is)."""
    __slots__ = ("value",)

    def __init__(self, value):
        self.value = value


class Codec:
    """Plain values both ways; each side says how to encode and decode the rest."""

    def encode(self, x, depth=0):
        if depth > MAX_DEPTH:
            raise ValueError("a value nested too deeply")
        t = type(x)
        if t is float or t is int or t is bool or t is str or x is None:
            return x
        if t is np.ndarray:
            return encode_array(x)
        if t is Encoded:
            return x.value
        if t is list:
            rows = _rows(x)
            if rows is not None:
                return {Tag.ROWS: encode_array(rows)}
            return [self.encode(v, depth + 1) for v in x]
        if t is tuple:
            return {Tag.TUPLE: [self.encode(v, depth + 1) for v in x]}
        if t is dict:
            return {Tag.DICT: [[self.encode(k, depth + 1), self.encode(v, depth + 1)]
                            for k, v in x.items()]}
        if isinstance(x, np.ndarray):
            return encode_array(np.array(x, copy=True, subok=False))
        if isinstance(x, (np.generic, bool, int, float, complex)) and not isinstance(x, str):
            if isinstance(x, np.generic) and x.dtype.kind not in DTYPES:
                raise TypeError(f"a numpy scalar of dtype {x.dtype} cannot be passed")
            value = _scalar(x)
            kind = "b" if type(value) is bool else "i" if type(value) is int else \
                "f" if type(value) is float else "c"
            if not isinstance(x, np.generic) and kind != "c":
                return value
            return {Tag.SCALAR: kind, Key.VALUE: [value.real, value.imag] if kind == "c" else value}
        if isinstance(x, str):
            return str.__str__(x)
        return self.encode_other(x, depth)

    def decode(self, v, depth=0):
        if depth > MAX_DEPTH:
            raise ProtocolError("a value nested too deeply")
        t = type(v)
        if v is None or t in (bool, int, float, str):
            return v
        if t is list:
            return [self.decode(x, depth + 1) for x in v]
        if t is not dict:
            raise ProtocolError("a value of unknown kind")
        if Tag.ARRAY in v:
            return decode_array(v)
        if Tag.ROWS in v and isinstance(v[Tag.ROWS], dict):
            rows = decode_array(v[Tag.ROWS])
            if rows.ndim < 2:
                raise ProtocolError("malformed rows")
            return [row.copy() for row in rows]
        if Tag.TUPLE in v and isinstance(v[Tag.TUPLE], list):
            return tuple(self.decode(x, depth + 1) for x in v[Tag.TUPLE])
        if Tag.DICT in v and isinstance(v[Tag.DICT], list):
            out = {}
            for pair in v[Tag.DICT]:
                if not isinstance(pair, list) or len(pair) != 2:
                    raise ProtocolError("a malformed dict")
                key = self.decode(pair[0], depth + 1)
                if not isinstance(key, (str, int, float, bool, type(None), tuple)):
                    raise ProtocolError("a dict key of unknown kind")
                out[key] = self.decode(pair[1], depth + 1)
            return out
        if Tag.GENERATOR in v:
            return decode_generator(v)
        if Tag.SCALAR in v:
            kind, value = v[Tag.SCALAR], v.get(Key.VALUE)
            if kind == "b" and type(value) is bool:
                return np.bool_(value)
            if kind == "i" and type(value) is int and -2**63 <= value < 2**63:
                return np.int64(value)
            if kind == "f" and type(value) in (int, float):
                return np.float64(value)
            if kind == "c" and isinstance(value, list) and len(value) == 2 \
                    and all(type(x) in (int, float) for x in value):
                return np.complex128(complex(*value))
            raise ProtocolError("a malformed scalar")
        return self.decode_other(v, depth)

    def encode_other(self, x, depth):
        raise TypeError(f"a {type(x).__name__} cannot be passed to or from the student's code")

    def decode_other(self, v, depth):
        raise ProtocolError("a value of unknown kind")


def describe_error(exc, plain_types=None):
    """``{type, msg, plain, attr, where}`` for an exception (in the worker)."""
    try:
        message = str(exc)[:2000]
    except BaseException:
        message = "(an exception whose message cannot be read)"
    if not isinstance(message, str) or type(message) is not str:
        message = "(an exception whose message is not text)"
    name = type(exc).__name__ if isinstance(type(exc).__name__, str) else "?"
    info = {Key.TYPE: name[:100], Key.MESSAGE: message, Key.PLAIN: type(exc) in (plain_types or ())}
    attr = getattr(exc, "name", None) if info[Key.PLAIN] else None
    if isinstance(attr, str):
        info[Key.ATTRIBUTE] = attr[:200]
    where, tb = None, exc.__traceback__
    while tb is not None:
        filename = tb.tb_frame.f_code.co_filename
        if "/aerial_mobility/" in filename:
            where = f"{os.path.basename(filename)}:{tb.tb_lineno}"
        tb = tb.tb_next
    if where:
        info[Key.WHERE] = where
    return info

