"""Runs in the trusted test process: the student's modules, classes and objects as proxies.

The import hook (:class:`Finder`, :func:`install`, active only under the grader) gives the
test process proxy modules for the student's files; their functions, classes and instances
forward attribute reads, writes and calls to the worker (:mod:`.client`). A proxy keeps the
plain attributes of its object as the worker last sent them (refreshed whenever the worker
may have run code), so reading ``robot.p`` after a step costs no request. A test may
subclass a student class and override methods with the reference's: the worker's instance
calls back for those (:meth:`ProxyMeta.__call__`).
"""
import dataclasses
import importlib.abc
import importlib.machinery
import os
import sys
import time
import types

import numpy as np

from . import imports, limits
from .client import _STATE, STATS, Client, active, client, config, shutdown
from .protocol import STUDENT_MODULES, Batch, Key, Op, ProtocolError, StudentError, Tag, \
    WorkerError, _BIT_GENERATORS, _encode_state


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
            found = current.request(Op.RESOLVE, m=base._am_path[0], q=base._am_path[1])
            if not isinstance(found, ProxyMeta):
                raise WorkerError(f"{base._am_path[1]} is no longer a class")
            type.__setattr__(base, "_am_owner", current)
            type.__setattr__(base, "_am_hid", remote_base(found).__dict__["_am_hid"])
        return base.__dict__["_am_hid"]
    owner = object.__getattribute__(proxy, "_am_owner")
    path = getattr(proxy, "_am_path", None) if isinstance(proxy, RemoteFunction) else None
    if (owner is not _STATE["client"] or owner.dead) and path:
        current = client()
        found = current.request(Op.RESOLVE, m=path[0], q=path[1])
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
    return {Key.ARGS: owner.encode(list(args)), Key.KWARGS: owner.encode(dict(kwargs))}


def run_batch(obj, ops, ref_type):
    """Run ``ops`` (``("set", name, value)``, ``("call", method, args, kwargs)``,
    ``("get", name)``; any value may hold ``ref_type(k)``: the result of op k) on the
    student's object ``obj`` in ONE request; returns the list of results (None for a set).

    If op k raises, the exception a direct call would have raised is raised, with
    ``batch_index = k`` and ``batch_results`` (the results before it); in a steps op also
    ``batch_step`` and ``batch_part`` (its step and program entry). The worker runs the
    ops (callbacks to overridden methods included); it says nothing the tests take on
    trust: every result is data the tests check, as with direct calls."""
    c = client()
    h = _module_handle(obj, c) if isinstance(obj, ProxyModule) else handle_of(obj)
    encoded, failure = [], None
    try:
        for index, op in enumerate(ops):
            c.batch_ref = (ref_type, index)
            try:
                encoded.append(_encode_op(c, op))
            except Exception as exc:            # as a direct call would raise it, at op k
                failure = (index, exc)
                break
    finally:
        c.batch_ref = None
    STATS["batch.ops"] = STATS.get("batch.ops", 0) + len(encoded)
    results = c.request(Op.BATCH, h=h, ops=encoded, target=obj) if encoded else []
    if not isinstance(results, list) or len(results) != len(encoded):
        c.kill("a malformed answer to a batch")
        raise WorkerError(c.dead)
    if failure is not None:
        index, exc = failure
        exc.batch_index, exc.batch_results = index, results
        raise exc
    return results


def _encode_op(c, op, in_steps=False):
    kind = op[0] if isinstance(op, (tuple, list)) and op else None
    if kind == Batch.STEPS and not in_steps and len(op) == 3 and type(op[1]) is int and \
            op[1] >= 0 and isinstance(op[2], list):
        return [kind, op[1], [_encode_op(c, entry, True) for entry in op[2]]]
    if kind not in Batch.KINDS or kind == Batch.STEPS or not isinstance(op[1], str) or \
            len(op) != {Batch.SET: 3, Batch.GET: 2, Batch.CALL: 4}[kind]:
        raise ValueError(f"not an operation of a batch: {op!r:.100}")
    if kind == Batch.SET:
        return [kind, op[1], c.encode(op[2])]
    if kind == Batch.GET:
        return [kind, op[1]]
    return [kind, op[1], c.encode(list(op[2])), c.encode(dict(op[3] or {}))]


def _am_batch(obj, ops, ref_type):
    return run_batch(obj, ops, ref_type)


class RemoteObject:
    """An object of the student's code, held by the worker."""
    __slots__ = ("_am_owner", "_am_hid", "__weakref__", "__dict__")
    __am_batch__ = staticmethod(_am_batch)      # tests/sequence.py: one request a sequence

    def __getattr__(self, name):
        if name.startswith("_am_") or (name.startswith("__") and name.endswith("__")
                                       and name not in ("__all__", "__version__")):
            raise AttributeError(name)
        cls = type(self)
        if name in getattr(cls, "_am_methods", ()):
            return RemoteMethod(self, name)
        state = _state(self)
        if state is not None and name in state[Key.RAW]:
            value = state[Key.RAW][name]
            if type(value) is np.random.Generator:     # lent: its state goes back before
                c = client()                           # the worker runs again
                c.lent[(handle_of(self), name)] = value
                return value
            return _fresh(value)
        known = getattr(cls, "_am_names", None)
        if state is not None and known is not None and name not in known:
            raise AttributeError(f"{cls.__qualname__!r} object has no attribute {name!r}")
        return _call(self, Op.GETATTR, name=name)

    def __setattr__(self, name, value):
        if name.startswith("_am_"):
            object.__setattr__(self, name, value)
            return
        c = client()
        state = _state(self)
        if state is not None and state[Key.PLAIN_SET] and name not in state[Key.DESCRIPTORS]:
            encoded = c.encode(value)
            c.pending.append([handle_of(self), name, encoded])
            state[Key.RAW][name] = c.decode(encoded)
            return
        _call(self, Op.SETATTR, name=name, a=c.encode([value]))

    def __delattr__(self, name):
        _call(self, Op.DELATTR, name=name)

    def __repr__(self):
        try:
            text = _call(self, Op.DUNDER, name="__repr__")
            return text if isinstance(text, str) else "<student object>"
        except Exception:
            return f"<student object {type(self).__qualname__}>"

    def __str__(self):
        return self.__repr__()

    def __len__(self):
        value = _call(self, Op.DUNDER, name="__len__")
        if type(value) is not int:
            raise TypeError("__len__ of the student's object is not an int")
        return value

    def __getitem__(self, key):
        return _call(self, Op.DUNDER, name="__getitem__", a=client().encode([key]))

    def __setitem__(self, key, value):
        _call(self, Op.DUNDER, name="__setitem__", a=client().encode([key, value]))

    def __contains__(self, key):
        return bool(_call(self, Op.DUNDER, name="__contains__", a=client().encode([key])))

    def __iter__(self):
        items = _call(self, Op.DUNDER, name="__iter__")
        return iter(items if isinstance(items, list) else [])

    def __bool__(self):
        return _call(self, Op.DUNDER, name="__bool__") is True

    def __float__(self):
        value = _call(self, Op.DUNDER, name="__float__")
        return float(value) if type(value) in (int, float) else float("nan")

    def __int__(self):
        value = _call(self, Op.DUNDER, name="__int__")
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
    return isinstance(state, dict) and state.get(Key.OK) is True and \
        isinstance(state.get(Key.RAW), dict) and isinstance(state.get(Key.DESCRIPTORS), list) and \
        isinstance(state.get(Key.GONE, []), list)


def _install(proxy, c, state):
    """Keep a state the worker sent (a change since the last one, merged into it)."""
    if not isinstance(proxy, RemoteObject) or not _valid(state):
        return None
    if state.get(Key.FULL) is False:
        previous = proxy.__dict__.get("_am_snap")
        if previous is None or previous[0] is not c or previous[2] is None:
            state = c.request(Op.STATE, h=handle_of(proxy), full=True)   # no base: all of it
            if not _valid(state):
                return None
        else:
            raw = dict(previous[2][Key.RAW])
            raw.update(state[Key.RAW])
            for name in state.get(Key.GONE, []):
                raw.pop(name, None)
            state[Key.RAW] = raw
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
    state = _install(proxy, c, _call(proxy, Op.STATE))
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


class ProxyClient(Client):
    """The client whose handles become proxies (classes, modules, functions, objects)."""

    def encode_other(self, x, depth):
        if self.batch_ref is not None and type(x) is self.batch_ref[0]:
            k = getattr(x, "index", None)
            if getattr(x, "part", None) is not None:
                raise ValueError(f"{x!r}: the results of a steps op are read, not passed on")
            if type(k) is not int or not 0 <= k < self.batch_ref[1]:
                raise ValueError(f"a reference to op {k!r} in op {self.batch_ref[1]} of a "
                                 "batch (only earlier ops' results)")
            return {Tag.REF: k}
        if type(x) is np.random.Generator and type(x.bit_generator) in _BIT_GENERATORS.values():
            return {Tag.GENERATOR: _encode_state(x.bit_generator.state)}
        if isinstance(x, RemoteObject) or isinstance(x, RemoteFunction) or \
                isinstance(x, ProxyMeta):
            return {Tag.HANDLE: handle_of(x)}
        if isinstance(x, Record):
            return {Tag.RECORD: list(type(x)._am_path),
                    Key.FIELDS: [[f.name, self.encode(getattr(x, f.name), depth + 1)]
                          for f in dataclasses.fields(x)]}
        return super().encode_other(x, depth)

    def decode_other(self, v, depth):
        if Tag.RECORD in v:
            path, fields = v[Tag.RECORD], v.get(Key.FIELDS)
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
        if Tag.TEST_OBJECT in v:
            return super().decode_other(v, depth)
        h, kind = v.get(Tag.HANDLE), v.get(Key.KIND)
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
            path = (str(v.get(Key.MODULE, "")), str(v.get(Key.QUALNAME, "")))
            proxy = RemoteFunction(self, h, str(v.get(Key.NAME_OF, "?"))[:100],
                                   path if path[0].startswith("aerial_mobility.") else None)
            self.cache[h] = proxy
            return proxy
        if kind == "object":
            cls = self.decode_other(v.get(Key.CLASS), depth + 1) if isinstance(v.get(Key.CLASS), dict) \
                else None
            if not isinstance(cls, ProxyMeta):
                raise ProtocolError("an object without a class")
            if v.get(Key.CALLABLE):
                cls = callable_class(cls)
            proxy = object.__new__(cls)
            _bind(proxy, self, h)
            self.cache[h] = proxy
            return proxy
        raise ProtocolError("a handle of unknown kind")

    def install_state(self, proxy, state):
        return _install(proxy, self, state)


class CallableRemoteObject(RemoteObject):
    __slots__ = ()

    def __call__(self, *args, **kwargs):
        c = client()
        return _call(self, Op.CALL, **_args(c, args, kwargs))


class RemoteFunction:
    """A function of the student's code (or a bound method), held by the worker."""

    def __init__(self, owner, h, name, path=None):
        self._am_owner, self._am_hid, self.__name__, self._am_path = owner, h, name, path

    def __call__(self, *args, **kwargs):
        c = client()
        return _call(self, Op.CALL, **_args(c, args, kwargs))

    def __repr__(self):
        return f"<student function {self.__name__}>"


class RemoteMethod:
    """``proxy.name`` for a method of the student's class: one request per call."""
    __slots__ = ("obj", "name")

    def __init__(self, obj, name):
        self.obj, self.name = obj, name

    def __call__(self, *args, **kwargs):
        c = client()
        return _call(self.obj, Op.CALL_METHOD, name=self.name, target=self.obj,
                     **_args(c, args, kwargs))

    def __repr__(self):
        return f"<student method {type(self.obj).__qualname__}.{self.name}>"


class ProxyMeta(type):
    """The class of a proxy class: class attributes, calls and subclasses go to the worker."""

    def __getattr__(cls, name):
        if name.startswith("_am_") or (name.startswith("__") and name.endswith("__")):
            raise AttributeError(name)
        base = remote_base(cls)
        return client().request(Op.GETATTR, h=handle_of(base), name=name)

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
            return c.request(Op.CALL, h=h, **_args(c, args, kwargs))
        token = f"{_STATE['scope']}:{id(cls)}:{len(_STATE['tokens'])}:{time.monotonic_ns()}"
        proxy = object.__new__(cls)
        object.__setattr__(proxy, "_am_ov", frozenset(overrides))
        _STATE["tokens"][token] = proxy
        answer = c.request(Op.NEW, h=h, ov=sorted(overrides), ca=c.encode(attributes),
                           tok=token, target=proxy, **_args(c, args, kwargs))
        if not isinstance(answer, dict) or type(answer.get(Key.NEW_HANDLE)) is not int:
            raise ProtocolError("a malformed answer to new")
        _bind(proxy, c, answer[Key.NEW_HANDLE])
        c.cache[answer[Key.NEW_HANDLE]] = proxy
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
        path = (str(desc[Key.MODULE]), str(desc[Key.QUALNAME]))
        name, methods = str(desc[Key.NAME_OF]), frozenset(str(m) for m in desc.get(Key.METHODS, []))
        names = None if desc.get(Key.HAS_GETATTR) is not False or not isinstance(desc.get(Key.ALL_NAMES), list) \
            else frozenset(str(m) for m in desc[Key.ALL_NAMES])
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
    type.__setattr__(cls, "_am_hid", desc[Tag.HANDLE])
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


def cpu_clock():
    """The grade's CPU clock in this process (:class:`.limits.CpuClock`): the time limits
    count CPU seconds, the test process's and the student's processes'."""
    if "clock" not in _STATE:
        def worker_pid():
            current = _STATE["client"]
            proc = getattr(current, "proc", None)        # (None: a worker in a thread)
            return None if proc is None or current.dead else proc.pid
        _STATE["clock"] = limits.CpuClock(config().bounds if active() else {}, worker_pid)
    return _STATE["clock"]


def _module_handle(module, c):
    """The handle of a proxy module in the current worker (imported again after a restart;
    on first use, in a bounded time: :func:`.imports.load`)."""
    if module.__dict__.get("_am_owner") is not c:
        remote = imports.load(c, module.__name__, cpu_clock())
        module.__dict__.update(_am_owner=c, _am_hid=object.__getattribute__(remote, "_am_hid"))
    return module.__dict__["_am_hid"]


class ProxyModule(types.ModuleType):
    """A student module: every attribute comes from the worker. The module is imported in
    the worker on the first use of one of its names, not by the import statement; a name
    that cannot be had is an :class:`.imports.Unusable` that fails where it is used."""
    __am_batch__ = staticmethod(_am_batch)

    def __getattr__(self, name):
        if name.startswith("__") and name.endswith("__") and name not in ("__all__",):
            raise AttributeError(name)
        c = client()
        try:
            return c.request(Op.GETATTR, h=_module_handle(self, c), name=name)
        except (StudentError, AttributeError) as exc:
            if name.startswith("_"):
                raise AttributeError(name) from None
            return imports.Unusable(self.__name__, name, type(exc), str(exc))


class _Loader(importlib.abc.Loader):
    def create_module(self, spec):
        return ProxyModule(spec.name)

    def exec_module(self, module):               # nothing asked of the worker yet
        module.__file__ = os.path.join(config().project, *module.__name__.split(".")) + ".py"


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


_STATE["factory"] = ProxyClient
