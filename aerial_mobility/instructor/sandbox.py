"""The student's code in a process of its own: the worker, its protocol and the proxies.

The grade runs two processes. The *test process* (pytest: the tests, the reference, the
assertions, the results) never imports the student's files. It imports proxy modules for
``aerial_mobility.quadrotor_2d``, ``.quadrotor`` and ``.trajectories`` (an import hook,
:func:`install`, active only under the grader): their functions, classes and instances
forward every attribute read and write and every call to the *worker*, a fresh Python
(never a fork of the test process) that imports the student's files and nothing of the
instructor's. As root the worker runs in a directory of its own (``chroot``: the student's
package, a private ``/tmp``, the Python installation mounted read-only), without network
(a new network namespace), with resource limits, as a uid of its own for this grade.

The protocol: a 4-byte length, then one JSON message (at most :data:`MAX_MESSAGE` bytes).
Values are JSON numbers, strings, lists; tuples, dicts, numpy scalars and arrays (float64,
int64, bool, complex128 only; raw bytes in base64) are tagged objects; anything else the
worker holds travels as a handle (an integer) that the test process can only ask about
again. Nothing the worker sends can run code when it is read (no pickle), and an array
from the worker is a fresh ndarray of one of those types, so it cannot lie in comparisons.
An exception in the student's code comes back as its type name and message: the test
process raises a builtin exception of that name only for a short list of plain types
(``ValueError``, ``AttributeError``, ...; ``NotImplementedError`` keeps the stubs' "not
implemented yet"), ``validation.InvalidValue`` for the release's own, and
:class:`StudentError` for anything else (``SystemExit``, pytest's ``Skipped``, ...): a
failure of that call, never a verdict.

A test may subclass a student class and override methods with the reference's
(``type(S.__name__, (S,), {"dynamics": R.dynamics})``): the worker's instance then calls
back into the test process for those methods, which run there on the proxy (the
reference code never leaves the test process). Callbacks are honoured only for objects
made in the current test (:func:`new_scope`).

This file is loaded by the worker from its path (not as part of the package, whose
``__init__`` would import the instructor's solution): it imports only the standard
library and numpy at module level.
"""
import base64
import ctypes
import dataclasses
import importlib
import importlib.abc
import importlib.machinery
import json
import os
import re
import signal
import socket
import struct
import subprocess
import sys
import time
import types
import weakref

import numpy as np

#: The environment variable holding the path of the grade's sandbox configuration.
CONFIG_ENV = "AM_SANDBOX"
STUDENT_MODULES = ("aerial_mobility.quadrotor_2d", "aerial_mobility.quadrotor",
                   "aerial_mobility.trajectories")
MAX_MESSAGE = 64 << 20            # bytes in one message
MAX_DEPTH = 32                    # nesting of lists / tuples / dicts in one value
DTYPES = {"f": "<f8", "i": "<i8", "u": "<i8", "b": "|b1", "c": "<c16"}
HEADER = struct.Struct("!I")
STUB = re.compile(r"^Problem [AB]-\d")
DEFAULT_REPLY_LIMIT = 600.0       # seconds the test process waits for one reply
MAX_RESTARTS = 20                 # workers started by one test process
PRELOAD = ("numpy", "numpy.linalg", "numpy.random", "scipy", "scipy.linalg",
           "scipy.spatial.transform", "math", "cmath", "functools", "itertools",
           "collections", "dataclasses", "typing", "enum", "warnings", "copy", "numbers")
#: Preloaded too where the Python installation cannot be mounted into the jail.
EXTRA_PRELOAD = ("control", "scipy.integrate", "scipy.optimize", "scipy.signal")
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
        if not isinstance(message, dict) or not isinstance(message.get("id"), int):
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
    return {"__a": dtype, "s": list(a.shape), "d": base64.b64encode(a.data).decode("ascii")}


def decode_array(v):
    dtype, shape, data = v.get("__a"), v.get("s"), v.get("d")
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
        return {"__d": [[str(k), _encode_state(v)] for k, v in state.items()]}
    if isinstance(state, (int, np.integer)):
        return {"__bi": str(int(state))}
    if isinstance(state, str):
        return state
    raise TypeError("a bit generator state of unknown kind")


def _decode_state(v, depth=0):
    if depth > 6:
        raise ProtocolError("a malformed generator state")
    if isinstance(v, str):
        return v
    if isinstance(v, dict) and "__bi" in v and isinstance(v["__bi"], str) and \
            len(v["__bi"]) < 80 and v["__bi"].lstrip("-").isdigit():
        return int(v["__bi"])
    if isinstance(v, dict) and isinstance(v.get("__d"), list):
        return {str(k): _decode_state(x, depth + 1) for k, x in v["__d"]}
    raise ProtocolError("a malformed generator state")


def decode_generator(v):
    """A numpy Generator with this state (numpy's own bit generators only)."""
    state = _decode_state(v.get("__g"))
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
            return [self.encode(v, depth + 1) for v in x]
        if t is tuple:
            return {"__t": [self.encode(v, depth + 1) for v in x]}
        if t is dict:
            return {"__d": [[self.encode(k, depth + 1), self.encode(v, depth + 1)]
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
            return {"__s": kind, "v": [value.real, value.imag] if kind == "c" else value}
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
        if "__a" in v:
            return decode_array(v)
        if "__t" in v and isinstance(v["__t"], list):
            return tuple(self.decode(x, depth + 1) for x in v["__t"])
        if "__d" in v and isinstance(v["__d"], list):
            out = {}
            for pair in v["__d"]:
                if not isinstance(pair, list) or len(pair) != 2:
                    raise ProtocolError("a malformed dict")
                key = self.decode(pair[0], depth + 1)
                if not isinstance(key, (str, int, float, bool, type(None), tuple)):
                    raise ProtocolError("a dict key of unknown kind")
                out[key] = self.decode(pair[1], depth + 1)
            return out
        if "__g" in v:
            return decode_generator(v)
        if "__s" in v:
            kind, value = v["__s"], v.get("v")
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
    info = {"type": name[:100], "msg": message, "plain": type(exc) in (plain_types or ())}
    attr = getattr(exc, "name", None) if info["plain"] else None
    if isinstance(attr, str):
        info["attr"] = attr[:200]
    where, tb = None, exc.__traceback__
    while tb is not None:
        filename = tb.tb_frame.f_code.co_filename
        if "/aerial_mobility/" in filename:
            where = f"{os.path.basename(filename)}:{tb.tb_lineno}"
        tb = tb.tb_next
    if where:
        info["where"] = where
    return info


# ================================================================ the worker
class Worker(Codec):
    """The worker's side: a table of the student's objects, served on request."""

    def __init__(self, channel, invalid_value):
        self.channel = channel
        self.objects, self.handles, self.persistent = {}, {}, set()
        self.next_handle = 1
        self.next_id = 1
        self.tokens = {}                      # id(instance) -> the test process's token
        self.subclasses = {}
        self.plain_types = set(PLAIN_ERRORS.values()) | {invalid_value}
        self.invalid_value = invalid_value
        self.counters = {}
        self.classes = {}
        self.layouts, self.layout_names = {}, {}
        self.sent = {}                        # handle -> marks of the state last sent
        validation = sys.modules.get("aerial_mobility.validation")
        self.gain_types = tuple(getattr(validation, n) for n in ("Gain", "Horizon")
                                if hasattr(validation, n))

    # -- values
    def handle(self, obj):
        key = id(obj)
        if key in self.handles:
            return self.handles[key]
        h = self.next_handle
        self.next_handle += 1
        self.objects[h], self.handles[key] = obj, h
        return h

    def describe_class(self, cls):
        known = self.classes.get(id(cls))
        if known is not None and known[0] is cls:
            return known[1]
        h = self.handle(cls)
        self.persistent.add(h)
        methods = sorted({name for klass in cls.__mro__[:-1] for name, value in
                          vars(klass).items() if not name.startswith("__") and callable(value)
                          and not isinstance(value, (type, staticmethod, classmethod))})
        names = sorted({str(n) for klass in cls.__mro__ for n in vars(klass)})
        desc = {"__h": h, "k": "class", "n": str(cls.__name__), "m": str(cls.__module__),
                "q": str(cls.__qualname__), "fn": methods, "all": names,
                "ga": any("__getattr__" in vars(k) for k in cls.__mro__)}
        self.classes[id(cls)] = (cls, desc)
        return desc

    def state(self, obj):
        """The plain instance attributes of ``obj`` in one answer (read without running any
        of its code), and whether a plain write may be applied later without running any."""
        cls = type(obj)
        try:
            attributes = object.__getattribute__(obj, "__dict__")
        except AttributeError:
            attributes = None
        if type(attributes) is not dict or cls.__getattribute__ is not object.__getattribute__:
            return {"ok": False}
        descriptors, gains, plain_set = self.layout(cls)
        current = {name: value for name, value in list(attributes.items())
                   if type(name) is str and name not in descriptors and not name.startswith("__")}
        for name, slot in gains.items():             # the release's validated gains: their
            if slot in attributes:                   # value is a plain attribute
                current[name] = attributes[slot]
        h = self.handles.get(id(obj))
        last = self.sent.get(h, {}) if h is not None else {}
        sent, values = {}, {}
        for name, value in current.items():          # only what changed since the last state
            mark = _mark(value)                      # sent of this object
            if mark is not None and last.get(name) == mark:
                sent[name] = mark
                continue
            try:
                values[name] = Encoded(self.encode(value))
            except Exception:
                continue
            sent[name] = mark
        if h is not None:
            self.sent[h] = sent
        gone = [name for name in last if name not in sent]
        return {"ok": True, "raw": values, "ps": plain_set, "dd": self.layout_names[cls],
                "full": not last, "gone": gone}

    def layout(self, cls):
        """(data descriptor names, {gain name: slot}, plain setattr?) of a class, cached
        (a class changed later by the student's code only misleads the student's grade)."""
        known = self.layouts.get(cls)
        if known is None:
            descriptors = self.data_descriptors(cls)
            gains = {n: self.gain_slot(cls, n) for n in descriptors}
            known = self.layouts[cls] = (frozenset(descriptors),
                                         {n: g for n, g in gains.items() if g is not None},
                                         cls.__setattr__ is object.__setattr__)
            self.layout_names[cls] = sorted(descriptors)
        return known

    def gain_slot(self, cls, name):
        """The instance attribute behind a ``validation.Gain`` (the release's, as loaded
        before the student's code), or None."""
        for klass in cls.__mro__:
            if name in vars(klass):
                descriptor = vars(klass)[name]
                if type(descriptor) in self.gain_types and \
                        type(getattr(descriptor, "slot", None)) is str:
                    return descriptor.slot
                return None
        return None

    def data_descriptors(self, cls):
        return {name for klass in cls.__mro__ for name, value in vars(klass).items()
                if hasattr(type(value), "__set__") or hasattr(type(value), "__delete__")}

    def apply_sets(self, sets):
        """Attribute writes the test process queued (plain values into plain attributes)."""
        for entry in sets or ():
            h, name, value = entry
            obj = self.objects[h]
            value = self.decode(value)
            cls = type(obj)
            if isinstance(value, np.random.Generator):
                current = getattr(obj, name, None)
                if type(current) is np.random.Generator and \
                        type(current.bit_generator) is type(value.bit_generator):
                    current.bit_generator.state = value.bit_generator.state   # same object
                    continue
            descriptors, _, plain_set = self.layout(cls)          # cached per class
            if plain_set and name not in descriptors:
                object.__getattribute__(obj, "__dict__")[name] = value
            else:
                setattr(obj, name, value)

    def encode_other(self, x, depth):
        cls = type(x)
        if cls is np.random.Generator and type(x.bit_generator) in _BIT_GENERATORS.values():
            return {"__g": _encode_state(x.bit_generator.state)}
        if dataclasses.is_dataclass(x) and not isinstance(x, type) \
                and str(cls.__module__).startswith("aerial_mobility."):
            try:
                fields = [[f.name, self.encode(getattr(x, f.name), depth + 1)]
                          for f in dataclasses.fields(x)]
                return {"__r": [str(cls.__module__), str(cls.__qualname__)], "f": fields}
            except (TypeError, ValueError):
                pass                                # a field that is not plain: a handle
        if isinstance(x, type):
            return self.describe_class(x)
        if isinstance(x, types.ModuleType):
            h = self.handle(x)
            self.persistent.add(h)
            return {"__h": h, "k": "module", "n": str(x.__name__)}
        if isinstance(x, TestObject):
            return {"__o": object.__getattribute__(x, "_token")}
        owner = getattr(x, "__self__", None)
        if isinstance(x, types.FunctionType) or (isinstance(x, types.BuiltinFunctionType)
                                                 and (owner is None or
                                                      isinstance(owner, types.ModuleType))):
            h = self.handle(x)
            self.persistent.add(h)
            return {"__h": h, "k": "fn", "n": str(getattr(x, "__name__", "?")),
                    "m": str(getattr(x, "__module__", "")), "q": str(getattr(x, "__qualname__", ""))}
        if isinstance(x, (types.MethodType, types.BuiltinMethodType)):
            return {"__h": self.handle(x), "k": "fn", "n": str(getattr(x, "__name__", "?"))}
        return {"__h": self.handle(x), "k": "object", "c": self.describe_class(cls),
                "call": callable(x)}

    def decode_other(self, v, depth):
        if "__h" in v:
            h = v["__h"]
            if h not in self.objects:
                raise ProtocolError(f"an unknown handle {h}")
            return self.objects[h]
        if "__o" in v:
            return (CallableTestObject if v.get("call") else TestObject)(self, v["__o"])
        if "__r" in v:
            cls = self.resolve(*v["__r"])
            if not dataclasses.is_dataclass(cls):
                raise ProtocolError("a record of a class that is not a dataclass")
            obj = cls.__new__(cls)
            for name, value in v.get("f", []):
                object.__setattr__(obj, str(name), self.decode(value, depth + 1))
            return obj
        raise ProtocolError("a value of unknown kind")

    def resolve(self, module, qualname):
        if module not in STUDENT_MODULES and not module.startswith("aerial_mobility"):
            raise ValueError(f"no student module {module}")
        obj = importlib.import_module(module)
        for part in str(qualname).split("."):
            obj = getattr(obj, part)
        return obj

    def error(self, info):
        cls = PLAIN_ERRORS.get(info.get("type")) if info.get("plain") else None
        if info.get("type") == "InvalidValue" and info.get("plain"):
            return self.invalid_value(info.get("attr", ""), info.get("msg", ""))
        if cls is not None:
            return cls(info.get("msg", ""))
        return RuntimeError(f"{info.get('type')}: {info.get('msg')}")

    # -- the loop
    def request(self, message):
        """Ask the test process (a callback) and serve its requests until it answers."""
        message["id"] = ident = self.next_id
        self.next_id += 1
        self.channel.send(message)
        return self.wait(ident)

    def wait(self, ident):
        while True:
            message = self.channel.recv()
            if "op" in message:
                self.channel.send(self.serve(message))
                continue
            if message["id"] != ident:
                raise ProtocolError("an answer out of turn")
            self.apply_sets(message.get("sets"))
            if "e" in message:
                raise self.error(message["e"])
            return self.decode(message.get("r"))

    def serve(self, message):
        try:
            self.apply_sets(message.get("sets"))
        except ProtocolError:
            raise
        except BaseException as exc:
            return {"id": message["id"], "e": describe_error(exc, self.plain_types)}
        for h in message.get("rel", ()):
            if h in self.objects and h not in self.persistent:
                self.handles.pop(id(self.objects.pop(h)), None)
                self.sent.pop(h, None)
        try:
            settings = message.get("np")
            if settings:
                with np.errstate(**{k: v for k, v in settings.items() if k in
                                    ("divide", "over", "under", "invalid") and v in
                                    ("ignore", "warn", "raise", "print", "log")}):
                    result = self.operate(message)
            else:
                result = self.operate(message)
            reply = {"id": message["id"], "r": self.encode(result)}
            self.annotate(message, result, reply)
            return reply
        except ProtocolError:
            raise
        except BaseException as exc:                  # SystemExit, KeyboardInterrupt too
            return {"id": message["id"], "e": describe_error(exc, self.plain_types)}

    def annotate(self, message, result, reply):
        """Save the test process a request: a call's answer carries the state of the
        object called (or made) afterwards; a call of numpy's (``rng.normal``) with plain
        arguments says that no student code ran ("pure")."""
        op, obj = message["op"], None
        if op == "callm":
            obj = self.objects.get(message.get("h"))
            if str(getattr(type(obj), "__module__", "")).startswith("numpy") and \
                    _plain(message.get("a")) and _plain(message.get("k")):
                reply["pure"] = True
                return
        elif op == "new":
            obj = self.objects.get(result["hid"])
        elif op == "call" and isinstance(self.objects.get(message.get("h")), type) and \
                isinstance(result, self.objects[message["h"]]):
            obj, reply["sto"] = result, "result"
        if obj is not None and not isinstance(obj, (type, types.ModuleType)):
            state = self.state(obj)
            if state["ok"]:
                reply["st"] = self.encode(state)

    def operate(self, m):
        op = m["op"]
        if op == "import":
            if m.get("name") not in STUDENT_MODULES:
                raise ImportError(f"no student module {m.get('name')}")
            return importlib.import_module(m["name"])
        if op == "resolve":
            return self.resolve(m["m"], m["q"])
        if op == "release":
            return None
        if op == "state":
            if m.get("full"):
                self.sent.pop(m.get("h"), None)
            return self.state(self.decode({"__h": m.get("h")}))
        if op == "spy":
            return self.spy(m["names"])
        if op == "spyread":
            return len(getattr(self, "calls", []))
        target = self.decode({"__h": m.get("h")})
        args = self.decode(m.get("a", []))
        kwargs = self.decode(m.get("k", {"__d": []}))
        if not isinstance(args, list) or not isinstance(kwargs, dict) or \
                not all(isinstance(k, str) for k in kwargs):
            raise ProtocolError("malformed arguments")
        if op == "getattr":
            return getattr(target, m["name"])
        if op == "setattr":
            setattr(target, m["name"], args[0])
            return None
        if op == "delattr":
            delattr(target, m["name"])
            return None
        if op == "call":
            return target(*args, **kwargs)
        if op == "callm":
            return getattr(target, m["name"])(*args, **kwargs)
        if op == "dunder":
            name = m["name"]
            if name not in DUNDERS:
                raise ProtocolError(f"no operation {name}")
            return DUNDERS[name](target, *args)
        if op == "new":
            return self.new(target, m["ov"], self.decode(m.get("ca", {"__d": []})),
                            m["tok"], args, kwargs)
        raise ProtocolError(f"no operation {op!r}")

    def new(self, base, overrides, attributes, token, args, kwargs):
        """An instance of ``base`` whose ``overrides`` call back into the test process."""
        if not isinstance(base, type):
            raise TypeError("not a class")
        key = (id(base), tuple(overrides), tuple(sorted(attributes)))
        if key not in self.subclasses:
            body = {name: self.stub(str(name)) for name in overrides}
            body.update(attributes)
            body.update(__module__=base.__module__, __qualname__=base.__qualname__)
            self.subclasses[key] = (base, type(base.__name__, (base,), body))
        cls = self.subclasses[key][1]
        obj = cls.__new__(cls) if cls.__new__ is object.__new__ else \
            cls.__new__(cls, *args, **kwargs)
        self.handle(obj)
        self.tokens[id(obj)] = token
        if isinstance(obj, cls):
            obj.__init__(*args, **kwargs)
        return {"hid": self.handles[id(obj)]}

    def stub(self, name):
        worker = self

        def overridden(self, *args, **kwargs):
            token = worker.tokens.get(id(self))
            if token is None:
                raise RuntimeError(f"{name}: not an object the test made")
            message = {"op": "cb", "tok": token, "name": name,
                       "a": worker.encode(list(args)), "k": worker.encode(dict(kwargs))}
            state = worker.state(self)
            if state["ok"]:
                message["st"] = worker.encode(state)
            return worker.request(message)
        overridden.__name__ = name
        return overridden

    def spy(self, names):
        """Count the top-level calls of these library functions from now on."""
        calls, depth = [], [0]
        for dotted in names:
            module_name, _, attr = str(dotted).rpartition(".")
            module = importlib.import_module(module_name)
            real = self.counters.setdefault(dotted, getattr(module, attr))

            def counted(*args, _real=real, **kwargs):
                if depth[0] == 0:
                    calls.append(1)
                depth[0] += 1
                try:
                    return _real(*args, **kwargs)
                finally:
                    depth[0] -= 1
            setattr(module, attr, counted)
        self.calls = calls
        return None


class TestObject:
    """In the worker: an object the test passed (e.g. a reference trajectory's yaw ramp);
    its public attributes and calls are asked of the test process."""

    def __init__(self, worker, token):
        object.__setattr__(self, "_worker", worker)
        object.__setattr__(self, "_token", token)

    def __getattr__(self, name):
        if name.startswith("_"):
            raise AttributeError(name)
        return object.__getattribute__(self, "_worker").request(
            {"op": "cb", "ref": object.__getattribute__(self, "_token"), "name": name,
             "get": True})


class CallableTestObject(TestObject):
    def __call__(self, *args, **kwargs):
        worker = object.__getattribute__(self, "_worker")
        return worker.request({"op": "cb", "ref": object.__getattribute__(self, "_token"),
                               "name": "__call__", "a": worker.encode(list(args)),
                               "k": worker.encode(dict(kwargs))})


def _mark(value):
    """A cheap fingerprint of a plain value (None: always send it)."""
    t = type(value)
    if t is float:
        return ("f", value.hex())
    if t is int or t is bool or t is str or value is None:
        return (t.__name__, value)
    if t is np.ndarray and value.dtype.kind in DTYPES and value.size <= 4096:
        return ("a", value.dtype.str, value.shape, value.tobytes())
    if t is np.random.Generator:
        return ("g", repr(value.bit_generator.state))
    if isinstance(value, np.generic) and value.dtype.kind in DTYPES:
        return ("s", value.dtype.str, value.tobytes())
    return None


def _plain(encoded):
    """Does this encoded value hold only numbers, strings and arrays (no handle)?"""
    if isinstance(encoded, list):
        return all(_plain(v) for v in encoded)
    if isinstance(encoded, dict):
        if "__h" in encoded or "__o" in encoded or "__r" in encoded:
            return False
        return all(_plain(v) for v in encoded.values())
    return True


def _iter(obj):
    return list(iter(obj))[:100000]


DUNDERS = {"__len__": len, "__getitem__": lambda o, k: o[k],
           "__setitem__": lambda o, k, v: o.__setitem__(k, v),
           "__contains__": lambda o, k: k in o, "__bool__": bool, "__repr__": repr,
           "__str__": str, "__iter__": _iter, "__float__": float, "__int__": int,
           "__index__": lambda o: o.__index__()}


# ---------------------------------------------------------------- isolation (Linux, root)
CLONE_NEWNS, CLONE_NEWNET, CLONE_NEWIPC = 0x00020000, 0x40000000, 0x08000000
MS_RDONLY, MS_NOSUID, MS_NODEV, MS_REMOUNT, MS_BIND, MS_REC, MS_PRIVATE = (
    1, 2, 4, 32, 4096, 16384, 1 << 18)


def _libc():
    return ctypes.CDLL(None, use_errno=True)


def _check(result, what):
    if result != 0:
        errno = ctypes.get_errno()
        raise OSError(errno, f"{what}: {os.strerror(errno)}")


def python_roots():
    """The directories the worker's Python needs (its installation and site-packages)."""
    roots = {os.path.realpath(p) for p in (sys.prefix, sys.base_prefix, sys.exec_prefix)}
    for path in sys.path:
        real = os.path.realpath(path)
        if path and os.path.isdir(real) and ("site-packages" in real or "dist-packages" in real):
            roots.add(real)
    out = []
    for root in sorted(roots):
        if not any(root.startswith(other + os.sep) for other in out):
            out.append(root)
    return out


def isolate(config):
    """As root: no network, the jail as ``/``, the limits, then the grade's own uid."""
    libc = _libc()
    notes = []
    jail, uid, gid = config["jail"], config["uid"], config["gid"]
    if libc.unshare(CLONE_NEWNET | CLONE_NEWIPC) != 0:
        notes.append("no network namespace (unshare: %s): the student's code had the "
                     "network" % os.strerror(ctypes.get_errno()))
    mounted = False
    if libc.unshare(CLONE_NEWNS) == 0:
        _check(libc.mount(None, b"/", None, MS_REC | MS_PRIVATE, None), "mount private")
        for root in python_roots():
            target = os.path.join(jail, root.lstrip("/"))
            os.makedirs(target, mode=0o755, exist_ok=True)
            _check(libc.mount(root.encode(), target.encode(), None, MS_BIND | MS_REC, None),
                   f"bind {root}")
            _check(libc.mount(None, target.encode(), None,
                              MS_BIND | MS_REMOUNT | MS_RDONLY | MS_NOSUID | MS_NODEV, None),
                   f"read-only {root}")
        for name in ("usr", "bin", "lib", "lib64", "sbin", "etc/ld.so.cache"):
            source, target = "/" + name, os.path.join(jail, name)
            if os.path.islink(source) and not name.startswith("etc"):
                if not os.path.lexists(target):
                    os.symlink(os.readlink(source), target)
                continue
            if not os.path.exists(source):
                continue
            if os.path.isdir(source):
                os.makedirs(target, mode=0o755, exist_ok=True)
            else:
                os.makedirs(os.path.dirname(target), mode=0o755, exist_ok=True)
                if not os.path.lexists(target):
                    open(target, "a").close()
            _check(libc.mount(source.encode(), target.encode(), None, MS_BIND | MS_REC, None),
                   f"bind {source}")
            _check(libc.mount(None, target.encode(), None,
                              MS_BIND | MS_REMOUNT | MS_RDONLY | MS_NOSUID | MS_NODEV, None),
                   f"read-only {source}")
        mounted = True
    else:
        notes.append("no mount namespace: only the preloaded libraries can be imported")
        for name in EXTRA_PRELOAD:
            try:
                importlib.import_module(name)
            except ImportError:
                pass
    os.chroot(jail)
    os.chdir("/")
    import resource
    for name, value in config["limits"].items():
        limit = getattr(resource, name)
        resource.setrlimit(limit, (value, value))
    os.setgroups([])
    os.setresgid(gid, gid, gid)
    os.setresuid(uid, uid, uid)
    if os.getuid() != uid or os.geteuid() != uid:
        raise OSError("the user switch did not hold")
    try:
        os.setuid(0)
    except PermissionError:
        pass
    else:
        raise OSError("the worker could become root again")
    os.chdir("/tmp")
    return notes, mounted


def worker_main(config_text, fd):
    """The worker: set up, isolate, import the student's package, serve the test process."""
    config = json.loads(config_text)
    try:                                       # the worker dies with its test process
        _libc().prctl(1, signal.SIGKILL, 0, 0, 0)          # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    sock = socket.socket(fileno=fd)
    channel = Channel(sock)
    notes = []
    for name in PRELOAD:
        importlib.import_module(name)
    package_dir = os.path.join(config["jail"], "pkg", "aerial_mobility")
    package = types.ModuleType("aerial_mobility")
    package.__path__ = [package_dir]
    package.__file__ = os.path.join(package_dir, "__init__.py")
    package.__package__ = "aerial_mobility"
    sys.modules["aerial_mobility"] = package
    for name in config["preload"]:             # the release's own modules (not the student's)
        importlib.import_module(f"aerial_mobility.{name}")
    invalid_value = sys.modules["aerial_mobility.validation"].InvalidValue
    if config["isolated"]:
        more, mounted = isolate(config)
        notes += more
        package_dir = "/pkg/aerial_mobility"
        package.__path__ = [package_dir]
        package.__file__ = package_dir + "/__init__.py"
        sys.path[:] = ["/pkg"] + ([p for p in sys.path if p and os.path.isdir(p)]
                                  if mounted else [])
    else:
        os.chdir(config["home"])
        sys.path[:] = [os.path.join(config["jail"], "pkg")] + [p for p in sys.path if p]
    try:                                       # again: a change of uid clears it
        _libc().prctl(1, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):
        pass
    os.environ.clear()
    os.environ.update(HOME=os.getcwd(), TMPDIR=os.getcwd(), LC_ALL="C.UTF-8",
                      OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MPLBACKEND="Agg")
    import tempfile
    tempfile.tempdir = os.getcwd()
    importlib.invalidate_caches()
    sys.dont_write_bytecode = True
    worker = Worker(channel, invalid_value)
    channel.send({"id": 0, "hello": {"uid": os.getuid(), "notes": notes}})
    try:
        with open(os.path.join(package_dir, "__init__.py")) as init:
            code = compile(init.read(), package.__file__, "exec")
        exec(code, package.__dict__)            # imports the student's modules
    except BaseException:
        pass                                    # each import then reports its own error
    while True:
        try:
            message = channel.recv()
        except EOFError:
            os._exit(0)
        if "op" not in message:
            os._exit(3)
        channel.send(worker.serve(message))


BOOT = ("import importlib.util, sys\n"
        "spec = importlib.util.spec_from_file_location('am_sandbox_worker', sys.argv[1])\n"
        "module = importlib.util.module_from_spec(spec)\n"
        "spec.loader.exec_module(module)\n"
        "module.worker_main(sys.argv[2], int(sys.argv[3]))\n")


# ================================================================ the test process
_STATE = {"client": None, "config": None, "generation": 0, "restarts": 0, "scope": 0,
          "tokens": {}, "refs": {}, "notes": []}


def active():
    """Is this process a test process under the grader (student code behind proxies)?"""
    return os.environ.get(CONFIG_ENV) is not None


def config():
    if _STATE["config"] is None:
        with open(os.environ[CONFIG_ENV]) as f:
            _STATE["config"] = json.load(f)
    return _STATE["config"]


def notes():
    """What the workers said about their isolation (e.g. no network namespace)."""
    return list(_STATE["notes"])


class Client(Codec):
    """The test process's side of one worker."""

    def __init__(self):
        cfg = config()
        self.generation = _STATE["generation"] = _STATE["generation"] + 1
        self.reply_limit = float(cfg.get("reply_limit", DEFAULT_REPLY_LIMIT))
        ours, theirs = socket.socketpair()
        env = {"PATH": "/usr/bin:/bin", "LC_ALL": "C.UTF-8", "OMP_NUM_THREADS": "1",
               "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
        worker_config = {k: cfg[k] for k in ("jail", "uid", "gid", "limits", "isolated",
                                              "preload", "home")}
        with open(cfg["log"], "ab") as log:
            self.proc = subprocess.Popen(
                [sys.executable, "-I", "-c", BOOT, cfg["sandbox_py"], json.dumps(worker_config),
                 str(theirs.fileno())], pass_fds=(theirs.fileno(),), close_fds=True,
                stdin=subprocess.DEVNULL, stdout=log, stderr=log, env=env, cwd=cfg["home"],
                start_new_session=True)
        theirs.close()
        self.channel = Channel(ours)
        self.next_id = 1
        self.cache = weakref.WeakValueDictionary()
        self.strong = {}
        self.released = []
        self.pending = []                     # attribute writes not sent yet
        self.lent = {}                        # (handle, name) -> a Generator read from a state
        self.epoch = 0                        # bumped whenever the worker may have run code
        self.allow_refs = True
        self.dead = None
        try:
            hello = self.channel.recv(timeout=self.reply_limit)
        except BaseException as exc:
            self.kill(f"the student's process did not start ({exc})")
            raise WorkerError(self.dead) from None
        info = hello.get("hello") if isinstance(hello, dict) else None
        if not isinstance(info, dict):
            self.kill("the student's process did not start")
            raise WorkerError(self.dead)
        for note in info.get("notes", []):
            if isinstance(note, str) and note not in _STATE["notes"]:
                _STATE["notes"].append(note[:300])

    def kill(self, why):
        self.dead = why
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        self.proc.wait()
        self.channel.sock.close()

    # -- values
    def encode_other(self, x, depth):
        if type(x) is np.random.Generator and type(x.bit_generator) in _BIT_GENERATORS.values():
            return {"__g": _encode_state(x.bit_generator.state)}
        if isinstance(x, RemoteObject) or isinstance(x, RemoteFunction) or \
                isinstance(x, ProxyMeta):
            return {"__h": handle_of(x)}
        if isinstance(x, Record):
            return {"__r": list(type(x)._am_path),
                    "f": [[f.name, self.encode(getattr(x, f.name), depth + 1)]
                          for f in dataclasses.fields(x)]}
        if self.allow_refs and not isinstance(x, (type, types.ModuleType)):
            token = f"o{_STATE['scope']}:{len(_STATE['refs'])}"
            _STATE["refs"][token] = x
            return {"__o": token, "call": callable(x)}
        raise TypeError(f"a {type(x).__name__} cannot be passed to the student's code")

    def decode_other(self, v, depth):
        if "__r" in v:
            path, fields = v["__r"], v.get("f")
            if not (isinstance(path, list) and len(path) == 2 and all(isinstance(p, str)
                                                                      for p in path)
                    and isinstance(fields, list)):
                raise ProtocolError("a malformed record")
            names = []
            for pair in fields:
                if not (isinstance(pair, list) and len(pair) == 2 and isinstance(pair[0], str)
                        and pair[0].isidentifier() and not pair[0].startswith("_")):
                    raise ProtocolError("a malformed record field")
                names.append(pair[0])
            cls = record_class(tuple(path), tuple(names))
            return cls(**{name: self.decode(value, depth + 1) for name, value in fields})
        if "__o" in v:
            if v["__o"] not in _STATE["refs"]:
                raise ProtocolError("an unknown object of the test")
            return _STATE["refs"][v["__o"]]
        h, kind = v.get("__h"), v.get("k")
        if type(h) is not int:
            raise ProtocolError("a value of unknown kind")
        known = self.cache.get(h) or self.strong.get(h)
        if known is not None:
            return known
        if kind == "class":
            proxy = proxy_class(v, self)
            self.strong[h] = proxy
            return proxy
        if kind == "module":
            proxy = RemoteObject.__new__(RemoteObject)
            _bind(proxy, self, h)
            self.strong[h] = proxy
            return proxy
        if kind == "fn":
            path = (str(v.get("m", "")), str(v.get("q", "")))
            proxy = RemoteFunction(self, h, str(v.get("n", "?"))[:100],
                                   path if path[0].startswith("aerial_mobility.") else None)
            self.cache[h] = proxy
            return proxy
        if kind == "object":
            cls = self.decode_other(v.get("c"), depth + 1) if isinstance(v.get("c"), dict) \
                else None
            if not isinstance(cls, ProxyMeta):
                raise ProtocolError("an object without a class")
            if v.get("call"):
                cls = callable_class(cls)
            proxy = object.__new__(cls)
            _bind(proxy, self, h)
            self.cache[h] = proxy
            return proxy
        raise ProtocolError("a handle of unknown kind")

    def raise_error(self, info):
        if not isinstance(info, dict):
            raise ProtocolError("a malformed error")
        name, message = str(info.get("type", "?"))[:100], str(info.get("msg", ""))[:2000]
        where = info.get("where")
        suffix = f" [{where}]" if isinstance(where, str) and where else ""
        if info.get("plain") is True:
            if name == "NotImplementedError" and STUB.match(message):
                raise NotImplementedError(message)
            if name == "InvalidValue":
                from aerial_mobility.validation import InvalidValue
                raise InvalidValue(str(info.get("attr", ""))[:200], message)
            if name in PLAIN_ERRORS:
                raise PLAIN_ERRORS[name](message + suffix)
        raise StudentError(f"{name}: {message}{suffix}")

    # -- the loop
    def request(self, op, target=None, **fields):
        if self.dead:
            raise WorkerError(self.dead)
        message = {"op": op, "id": self.next_id, **fields}
        self.next_id += 1
        key = f"{op}:{fields.get('name')}" if op == "getattr" else op
        STATS[key] = STATS.get(key, 0) + 1
        if self.released:
            message["rel"], self.released = self.released, []
        self.flush(message)
        settings = np.geterr()
        if settings != _DEFAULT_ERR:
            message["np"] = settings
        try:
            self.channel.send(message)
            ok, value = self.wait(message["id"], op, target)
        except (ProtocolError, EOFError, TimeoutError, OSError) as exc:
            self.kill(f"the student's process failed: {exc}")
            raise WorkerError(self.dead) from None
        except BaseException as exc:     # a time limit in the middle: out of step, so ended
            self.kill(f"the student's process was stopped ({type(exc).__name__})")
            raise
        if not ok:
            raise value
        return value

    def flush(self, message):
        """Queued attribute writes (and the state of lent generators) go with ``message``."""
        for (h, name), generator in self.lent.items():
            self.pending.append([h, name, {"__g": _encode_state(generator.bit_generator.state)}])
        self.lent.clear()
        if self.pending:
            message["sets"], self.pending = self.pending, []

    def wait(self, ident, op, target=None):
        """``(True, value)`` or ``(False, exception to raise)`` for the answer to ``ident``,
        serving the worker's callbacks meanwhile."""
        while True:
            message = self.channel.recv(timeout=self.reply_limit)
            if "op" in message:
                STATS["callback"] = STATS.get("callback", 0) + 1
                self.epoch += 1
                if "st" in message:
                    _install(_STATE["tokens"].get(message.get("tok")), self,
                             self.decode(message["st"]))
                reply = self.callback(message)
                self.flush(reply)
                self.channel.send(reply)
                continue
            if message["id"] != ident:
                raise ProtocolError("an answer out of turn")
            if op != "state" and not message.get("pure"):
                self.epoch += 1
            if "st" in message and "e" not in message:
                state = self.decode(message["st"])
                if message.get("sto") == "result":
                    value = self.decode(message.get("r"))
                    _install(value, self, state)
                    return True, value
                _install(target, self, state)
            if "e" in message:
                try:
                    self.raise_error(message["e"])
                except ProtocolError:
                    raise
                except Exception as exc:
                    return False, exc
            return True, self.decode(message.get("r"))

    def callback(self, message):
        """The worker asks for an overridden method of an object made in this test."""
        ident = message["id"]
        if message.get("op") != "cb":
            raise ProtocolError("a request the worker may not make")
        name = message.get("name")
        if "ref" in message:                          # an object the test passed
            target = _STATE["refs"].get(message.get("ref"))
            if target is None or not isinstance(name, str) or (
                    name.startswith("_") and name != "__call__"):
                return _refused(ident)
        else:                                         # an overridden method
            target = _STATE["tokens"].get(message.get("tok"))
            if target is None or name not in getattr(target, "_am_ov", ()):
                return _refused(ident)
        args, kwargs = self.decode(message.get("a", [])), self.decode(message.get("k"))
        if kwargs is None:
            kwargs = {}
        if not isinstance(args, list) or not isinstance(kwargs, dict) or \
                not all(isinstance(k, str) for k in kwargs):
            raise ProtocolError("malformed callback arguments")
        try:
            if "ref" in message:
                if name == "__call__":
                    result = target(*args, **kwargs)
                else:
                    result = getattr(target, name)
                    self.allow_refs = callable(result)      # a method: callable in turn
            else:
                result = getattr(type(target), name)(target, *args, **kwargs)
                self.allow_refs = False
            try:
                return {"id": ident, "r": self.encode(result)}
            finally:
                self.allow_refs = True
        except Exception as exc:
            return {"id": ident, "e": {"type": type(exc).__name__, "msg": str(exc)[:2000],
                                       "plain": type(exc) in PLAIN_ERRORS.values()}}


def _refused(ident):
    return {"id": ident, "e": {"type": "RuntimeError", "plain": True,
                               "msg": "callback refused (not an object of this test)"}}


STATS = {}          # requests by kind (sent by this test process)
_DEFAULT_ERR = {"divide": "warn", "over": "warn", "under": "ignore", "invalid": "warn"}


def client():
    """The current worker (started, or restarted after a failure, on demand)."""
    current = _STATE["client"]
    if current is None or current.dead:
        if _STATE["restarts"] >= MAX_RESTARTS:
            raise WorkerError(f"the student's process failed {MAX_RESTARTS} times: "
                              "no more attempts")
        _STATE["restarts"] += 1
        _STATE["client"] = current = Client()
    return current


def shutdown():
    current = _STATE["client"]
    if current is not None and not current.dead:
        current.kill("shut down")
    _STATE["client"] = None


def new_scope():
    """A new test: callbacks for objects of the previous tests are refused from now on."""
    _STATE["scope"] += 1
    _STATE["tokens"].clear()
    _STATE["refs"].clear()


# ---------------------------------------------------------------- proxies
def _bind(proxy, owner, h, path=None):
    object.__setattr__(proxy, "_am_owner", owner)
    object.__setattr__(proxy, "_am_hid", h)


def handle_of(proxy):
    """The proxy's handle in the current worker (classes and functions found again by
    name after a restart; other objects are lost with their worker)."""
    if isinstance(proxy, ProxyMeta):
        base = remote_base(proxy)
        owner = base.__dict__.get("_am_owner")
        current = client()
        if owner is not current:
            found = current.request("resolve", m=base._am_path[0], q=base._am_path[1])
            if not isinstance(found, ProxyMeta):
                raise WorkerError(f"{base._am_path[1]} is no longer a class")
            type.__setattr__(base, "_am_owner", current)
            type.__setattr__(base, "_am_hid", remote_base(found).__dict__["_am_hid"])
        return base.__dict__["_am_hid"]
    owner = object.__getattribute__(proxy, "_am_owner")
    path = getattr(proxy, "_am_path", None) if isinstance(proxy, RemoteFunction) else None
    if (owner is not _STATE["client"] or owner.dead) and path:
        current = client()
        found = current.request("resolve", m=path[0], q=path[1])
        if not isinstance(found, RemoteFunction):
            raise WorkerError(f"{path[1]} is no longer a function")
        proxy._am_owner, proxy._am_hid = current, found._am_hid
        return proxy._am_hid
    if owner is not _STATE["client"] or owner.dead:
        raise WorkerError("this object of the student's code was lost when its process "
                          "was restarted (after a time limit or a crash)")
    return object.__getattribute__(proxy, "_am_hid")


def _call(proxy, op, **fields):
    h = handle_of(proxy)
    return client().request(op, h=h, **fields)


def _args(owner, args, kwargs):
    return {"a": owner.encode(list(args)), "k": owner.encode(dict(kwargs))}


class RemoteObject:
    """An object of the student's code, held by the worker."""
    __slots__ = ("_am_owner", "_am_hid", "__weakref__", "__dict__")

    def __getattr__(self, name):
        if name.startswith("_am_") or (name.startswith("__") and name.endswith("__")
                                       and name not in ("__all__", "__version__")):
            raise AttributeError(name)
        cls = type(self)
        if name in getattr(cls, "_am_methods", ()):
            return RemoteMethod(self, name)
        state = _state(self)
        if state is not None and name in state["raw"]:
            value = state["raw"][name]
            if type(value) is np.random.Generator:     # lent: its state goes back before
                c = client()                           # the worker runs again
                c.lent[(handle_of(self), name)] = value
                return value
            return _fresh(value)
        known = getattr(cls, "_am_names", None)
        if state is not None and known is not None and name not in known:
            raise AttributeError(f"{cls.__qualname__!r} object has no attribute {name!r}")
        return _call(self, "getattr", name=name)

    def __setattr__(self, name, value):
        if name.startswith("_am_"):
            object.__setattr__(self, name, value)
            return
        c = client()
        state = _state(self)
        if state is not None and state["ps"] and name not in state["dd"]:
            encoded = c.encode(value)
            c.pending.append([handle_of(self), name, encoded])
            state["raw"][name] = c.decode(encoded)
            return
        _call(self, "setattr", name=name, a=c.encode([value]))

    def __delattr__(self, name):
        _call(self, "delattr", name=name)

    def __repr__(self):
        try:
            text = _call(self, "dunder", name="__repr__")
            return text if isinstance(text, str) else "<student object>"
        except Exception:
            return f"<student object {type(self).__qualname__}>"

    def __str__(self):
        return self.__repr__()

    def __len__(self):
        value = _call(self, "dunder", name="__len__")
        if type(value) is not int:
            raise TypeError("__len__ of the student's object is not an int")
        return value

    def __getitem__(self, key):
        return _call(self, "dunder", name="__getitem__", a=client().encode([key]))

    def __setitem__(self, key, value):
        _call(self, "dunder", name="__setitem__", a=client().encode([key, value]))

    def __contains__(self, key):
        return bool(_call(self, "dunder", name="__contains__", a=client().encode([key])))

    def __iter__(self):
        items = _call(self, "dunder", name="__iter__")
        return iter(items if isinstance(items, list) else [])

    def __bool__(self):
        return _call(self, "dunder", name="__bool__") is True

    def __float__(self):
        value = _call(self, "dunder", name="__float__")
        return float(value) if type(value) in (int, float) else float("nan")

    def __int__(self):
        value = _call(self, "dunder", name="__int__")
        if type(value) is not int:
            raise TypeError("__int__ of the student's object is not an int")
        return value

    def __del__(self):
        try:
            owner = object.__getattribute__(self, "_am_owner")
            if owner is _STATE["client"] and not owner.dead:
                owner.released.append(object.__getattribute__(self, "_am_hid"))
        except Exception:
            pass


def _valid(state):
    return isinstance(state, dict) and state.get("ok") is True and \
        isinstance(state.get("raw"), dict) and isinstance(state.get("dd"), list) and \
        isinstance(state.get("gone", []), list)


def _install(proxy, c, state):
    """Keep a state the worker sent (a change since the last one, merged into it)."""
    if not isinstance(proxy, RemoteObject) or not _valid(state):
        return None
    if state.get("full") is False:
        previous = proxy.__dict__.get("_am_snap")
        if previous is None or previous[0] is not c or previous[2] is None:
            state = c.request("state", h=handle_of(proxy), full=True)   # no base: all of it
            if not _valid(state):
                return None
        else:
            raw = dict(previous[2]["raw"])
            raw.update(state["raw"])
            for name in state.get("gone", []):
                raw.pop(name, None)
            state["raw"] = raw
    proxy.__dict__["_am_snap"] = (c, c.epoch, state)
    return state


def _state(proxy):
    """The proxy's plain attributes as the worker last had them (fetched again whenever
    the worker may have run code since), or None."""
    c = client()
    snap = proxy.__dict__.get("_am_snap")
    if snap is not None and snap[0] is c and snap[1] == c.epoch:
        return snap[2]
    if type(proxy).__dict__.get("_am_nostate"):
        return None
    state = _install(proxy, c, _call(proxy, "state"))
    if state is None:
        type.__setattr__(type(proxy), "_am_nostate", True)
        proxy.__dict__["_am_snap"] = (c, c.epoch, None)
    return state


def _fresh(value):
    """A copy of a value from a snapshot (arrays are never shared between two reads)."""
    if isinstance(value, np.ndarray):
        return value.copy()
    if type(value) is list:
        return [_fresh(v) for v in value]
    if type(value) is tuple:
        return tuple(_fresh(v) for v in value)
    if type(value) is dict:
        return {k: _fresh(v) for k, v in value.items()}
    return value


class CallableRemoteObject(RemoteObject):
    __slots__ = ()

    def __call__(self, *args, **kwargs):
        c = client()
        return _call(self, "call", **_args(c, args, kwargs))


class RemoteFunction:
    """A function of the student's code (or a bound method), held by the worker."""

    def __init__(self, owner, h, name, path=None):
        self._am_owner, self._am_hid, self.__name__, self._am_path = owner, h, name, path

    def __call__(self, *args, **kwargs):
        c = client()
        return _call(self, "call", **_args(c, args, kwargs))

    def __repr__(self):
        return f"<student function {self.__name__}>"


class RemoteMethod:
    """``proxy.name`` for a method of the student's class: one request per call."""
    __slots__ = ("obj", "name")

    def __init__(self, obj, name):
        self.obj, self.name = obj, name

    def __call__(self, *args, **kwargs):
        c = client()
        return _call(self.obj, "callm", name=self.name, target=self.obj,
                     **_args(c, args, kwargs))

    def __repr__(self):
        return f"<student method {type(self.obj).__qualname__}.{self.name}>"


class ProxyMeta(type):
    """The class of a proxy class: class attributes, calls and subclasses go to the worker."""

    def __getattr__(cls, name):
        if name.startswith("_am_") or (name.startswith("__") and name.endswith("__")):
            raise AttributeError(name)
        base = remote_base(cls)
        return client().request("getattr", h=handle_of(base), name=name)

    def __call__(cls, *args, **kwargs):
        base = remote_base(cls)
        c = client()
        h = handle_of(base)
        overrides, attributes = {}, {}
        for klass in cls.__mro__:
            if klass is base:
                break
            for name, value in vars(klass).items():
                if name.startswith("__") and name.endswith("__") or name.startswith("_am_"):
                    continue
                if name in overrides or name in attributes:
                    continue
                if isinstance(value, types.FunctionType):
                    overrides[name] = value
                elif isinstance(value, (staticmethod, classmethod, property)):
                    raise TypeError(f"{cls.__qualname__}.{name}: only plain methods can "
                                    "override the student's")
                else:
                    attributes[name] = value
        if not overrides and not attributes and cls is base:
            return c.request("call", h=h, **_args(c, args, kwargs))
        token = f"{_STATE['scope']}:{id(cls)}:{len(_STATE['tokens'])}:{time.monotonic_ns()}"
        proxy = object.__new__(cls)
        object.__setattr__(proxy, "_am_ov", frozenset(overrides))
        _STATE["tokens"][token] = proxy
        answer = c.request("new", h=h, ov=sorted(overrides), ca=c.encode(attributes),
                           tok=token, target=proxy, **_args(c, args, kwargs))
        if not isinstance(answer, dict) or type(answer.get("hid")) is not int:
            raise ProtocolError("a malformed answer to new")
        _bind(proxy, c, answer["hid"])
        c.cache[answer["hid"]] = proxy
        return proxy

    def __instancecheck__(cls, instance):
        if isinstance(instance, Record) and "_am_path" in cls.__dict__:
            return type(instance)._am_path == cls._am_path
        return type.__instancecheck__(cls, instance)

    def __repr__(cls):
        return f"<student class {cls.__module__}.{cls.__qualname__}>"


def remote_base(cls):
    for klass in cls.__mro__:
        if "_am_path" in klass.__dict__:
            return klass
    raise TypeError(f"{cls} is not a class of the student's code")


_CLASSES = {}


def proxy_class(desc, owner):
    """The proxy class for a class of the worker (one per name: the same after a restart)."""
    try:
        path = (str(desc["m"]), str(desc["q"]))
        name, methods = str(desc["n"]), frozenset(str(m) for m in desc.get("fn", []))
        names = None if desc.get("ga") is not False or not isinstance(desc.get("all"), list) \
            else frozenset(str(m) for m in desc["all"])
    except (KeyError, TypeError):
        raise ProtocolError("a malformed class") from None
    key = path
    cls = _CLASSES.get(key)
    if cls is None:
        cls = ProxyMeta(name if name.isidentifier() else "StudentClass", (RemoteObject,),
                        {"__module__": path[0], "__qualname__": path[1], "_am_path": path,
                         "__slots__": ()})
        _CLASSES[key] = cls
    type.__setattr__(cls, "_am_methods", methods)
    type.__setattr__(cls, "_am_names", names)
    type.__setattr__(cls, "_am_owner", owner)
    type.__setattr__(cls, "_am_hid", desc["__h"])
    return cls


_CALLABLE = {}


def callable_class(cls):
    if cls not in _CALLABLE:
        _CALLABLE[cls] = ProxyMeta(cls.__name__, (CallableRemoteObject, cls),
                                   {"__module__": cls.__module__,
                                    "__qualname__": cls.__qualname__, "__slots__": ()})
    return _CALLABLE[cls]


class Record:
    """A dataclass value of the student's modules (e.g. a ``Reference``), copied field by
    field: its fields are plain values owned by the test process."""


_RECORDS = {}


def record_class(path, names):
    key = (path, names)
    if key not in _RECORDS:
        name = path[1].rpartition(".")[2]
        cls = dataclasses.make_dataclass(
            name if name.isidentifier() else "Record",
            [(n, object, dataclasses.field(default=None)) for n in names], bases=(Record,),
            eq=False)
        cls._am_path = path
        cls.__module__, cls.__qualname__ = path
        _RECORDS[key] = cls
    return _RECORDS[key]


class ProxyModule(types.ModuleType):
    """A student module: every attribute comes from the worker."""

    def __getattr__(self, name):
        if name.startswith("__") and name.endswith("__") and name not in ("__all__",):
            raise AttributeError(name)
        c = client()
        h = self.__dict__.get("_am_hid")
        if self.__dict__.get("_am_owner") is not c:
            module = c.request("import", name=self.__name__)
            h = object.__getattribute__(module, "_am_hid")
            self.__dict__.update(_am_owner=c, _am_hid=h)
        return c.request("getattr", h=h, name=name)


class _Loader(importlib.abc.Loader):
    def create_module(self, spec):
        return ProxyModule(spec.name)

    def exec_module(self, module):
        c = client()
        remote = c.request("import", name=module.__name__)
        module.__dict__.update(_am_owner=c, _am_hid=object.__getattribute__(remote, "_am_hid"))
        module.__file__ = os.path.join(config()["project"], *module.__name__.split(".")) + ".py"


class Finder:
    """The import hook: the student's modules are proxies (and nothing else changes)."""

    @classmethod
    def find_spec(cls, fullname, path=None, target=None):
        if fullname in STUDENT_MODULES:
            return importlib.machinery.ModuleSpec(fullname, _Loader(), origin="student worker")
        return None


def install():
    """Under the grader: put the import hook first (again, if it is there already)."""
    if not active():
        return False
    while Finder in sys.meta_path:
        sys.meta_path.remove(Finder)
    sys.meta_path.insert(0, Finder)
    import atexit
    atexit.register(shutdown)
    return True


def count_calls(names):
    """Count the worker's top-level calls of library functions (``names``: 'control.lqr',
    ...) from now on; returns a function that reads the count. The student's own process
    counts: a property of the student's code it could misreport, never a verdict."""
    client().request("spy", names=[str(n) for n in names])

    def read():
        value = client().request("spyread")
        return value if type(value) is int else 0
    return read


# ================================================================ the grader's side (root)
UID_RANGE = (1_200_000, 1_900_000)
UID_LOCKS = "/tmp/.am_grade_uids"


def processes_of(uid):
    """The pids whose real, effective or saved uid is ``uid`` (from /proc)."""
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/status") as f:
                for line in f:
                    if line.startswith("Uid:"):
                        if str(uid) in line.split()[1:4]:
                            found.append(int(entry))
                        break
        except OSError:
            pass
    return found


def _lock_dir():
    try:
        os.mkdir(UID_LOCKS, 0o700)
    except FileExistsError:
        pass
    info = os.lstat(UID_LOCKS)
    import stat
    if not stat.S_ISDIR(info.st_mode) or info.st_uid != 0 or info.st_mode & 0o077:
        raise OSError(f"{UID_LOCKS} is not a private directory of root")
    return UID_LOCKS


def allocate_uid(rng=None):
    """A uid for one grade: no account, no process, and a lock file only this grade made."""
    import pwd
    import random
    rng = rng or random.SystemRandom()
    locks = _lock_dir()
    for _ in range(1000):
        uid = rng.randrange(*UID_RANGE)
        try:
            pwd.getpwuid(uid)
            continue
        except KeyError:
            pass
        path = os.path.join(locks, str(uid))
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        except FileExistsError:
            try:
                with open(path) as f:
                    owner = int(f.read().strip() or 0)
                if owner and not os.path.exists(f"/proc/{owner}"):
                    os.unlink(path)                 # a crashed grade's lock
            except (OSError, ValueError):
                pass
            continue
        with os.fdopen(fd, "w") as f:
            f.write(str(os.getpid()))
        if processes_of(uid):
            os.unlink(path)
            continue
        return uid
    raise OSError("no free uid for the grade")


def release_uid(uid):
    try:
        os.unlink(os.path.join(UID_LOCKS, str(uid)))
    except FileNotFoundError:
        pass


def kill_uid(uid, limit=10.0):
    """SIGKILL every process of ``uid`` until none is left (setsid, double fork, stopped:
    all of them); returns how many were found."""
    if uid == 0 or uid == os.getuid():
        raise ValueError("refusing to kill the grader's own uid")
    deadline, seen = time.monotonic() + limit, set()
    while True:
        pids = processes_of(uid)
        if not pids:
            return len(seen)
        seen.update(pids)
        pid = os.fork()
        if pid == 0:                                 # kill(-1) as that uid: all of them
            try:
                os.setgroups([])
                os.setresgid(65534, 65534, 65534)
                os.setresuid(uid, uid, uid)
                os.kill(-1, signal.SIGKILL)
            finally:
                os._exit(0)
        os.waitpid(pid, 0)
        for p in pids:
            try:
                os.kill(p, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        if time.monotonic() > deadline:
            raise OSError(f"processes of uid {uid} survive: {sorted(pids)[:5]}")
        time.sleep(0.02)


def remove_files_of(uid, places=("/tmp", "/var/tmp", "/dev/shm")):
    """Remove what ``uid`` left in the shared temporary places; returns the paths removed."""
    import shutil
    import stat
    removed = []

    def walk(directory, depth):
        try:
            entries = list(os.scandir(directory))
        except OSError:
            return
        for entry in entries:
            try:
                info = entry.stat(follow_symlinks=False)
            except OSError:
                continue
            if info.st_uid == uid:
                if stat.S_ISDIR(info.st_mode):
                    shutil.rmtree(entry.path, ignore_errors=True)
                else:
                    try:
                        os.unlink(entry.path)
                    except OSError:
                        continue
                removed.append(entry.path)
            elif stat.S_ISDIR(info.st_mode) and info.st_mode & 0o002 and depth < 3:
                walk(entry.path, depth + 1)            # world-writable: may hold its files
    for place in places:
        if os.path.isdir(place):
            walk(place, 0)
    return removed
