"""Runs in the untrusted worker: the student's objects, served to the test process.

The worker is a fresh ``python -I`` (never a fork of the test process) that loads this
package from its folder under a private name (:data:`.client.BOOT`; the package's
``__init__``, which is the test process's side, is not run), preloads numpy, scipy and the
release's own modules, isolates itself (:mod:`.jail`), then imports the student's files
and answers requests (:class:`.protocol.Op`) until its channel closes. Everything here may
be subverted by the student's code, which runs in this process: what it sends is data, and
the test process decides.
"""
import dataclasses
import importlib
import os
import socket
import sys
import types

import numpy as np

from . import jail
from .config import WorkerConfig
from .protocol import (DTYPES, PLAIN_ERRORS, STUDENT_MODULES, Batch, Channel, Codec, Encoded,
                       Key, Op, ProtocolError, Tag, _BIT_GENERATORS, _encode_state,
                       describe_error)
from .steps import StepFailure, StepRunner

PRELOAD = ("numpy", "numpy.linalg", "numpy.random", "scipy", "scipy.linalg",
           "scipy.spatial.transform", "math", "cmath", "functools", "itertools",
           "collections", "dataclasses", "typing", "enum", "warnings", "copy", "numbers")


class Worker(StepRunner, Codec):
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
        self.batches = []                     # the results so far of the batches running
        validation = sys.modules.get("aerial_mobility.validation")
        self.gain_types = (validation.Gain, validation.Horizon)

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
        desc = {Tag.HANDLE: h, Key.KIND: "class", Key.NAME_OF: str(cls.__name__), Key.MODULE: str(cls.__module__),
                Key.QUALNAME: str(cls.__qualname__), Key.METHODS: methods, Key.ALL_NAMES: names,
                Key.HAS_GETATTR: any("__getattr__" in vars(k) for k in cls.__mro__)}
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
            return {Key.OK: False}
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
        return {Key.OK: True, Key.RAW: values, Key.PLAIN_SET: plain_set, Key.DESCRIPTORS: self.layout_names[cls],
                Key.FULL: not last, Key.GONE: gone}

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
            self.set_attribute(self.objects[h], name, self.decode(value))

    def set_attribute(self, obj, name, value):
        """``obj.name = value`` as the test process's proxy would have it done: a plain
        attribute of a plain class is written directly (a generator's state copied into
        the one the object holds); anything else through ``setattr``."""
        descriptors, _, plain_set = self.layout(type(obj))        # cached per class
        if not (plain_set and name not in descriptors) or isinstance(obj, types.ModuleType):
            setattr(obj, name, value)
            return
        if isinstance(value, np.random.Generator):
            current = object.__getattribute__(obj, "__dict__").get(name)
            if type(current) is np.random.Generator and \
                    type(current.bit_generator) is type(value.bit_generator):
                current.bit_generator.state = value.bit_generator.state       # same object
                return
        object.__getattribute__(obj, "__dict__")[name] = value

    def batch(self, target, ops):
        """Run ``ops`` (:class:`.protocol.Batch`) on ``target`` in order; each result is
        encoded at once (a later op's reference to it gets a fresh copy, as the test process
        would have passed it). An exception at op k: :class:`BatchFailure`."""
        if not isinstance(ops, list):
            raise ProtocolError("a batch without operations")
        results = []
        self.batches.append(results)
        try:
            for index, op in enumerate(ops):
                try:
                    if isinstance(op, list) and op and op[0] == Batch.STEPS:
                        results.append(Encoded(self.encode(self.run_steps(target, op))))
                    else:
                        results.append(Encoded(self.encode(self.run_op(target, op))))
                except ProtocolError:
                    raise
                except StepFailure as failure:
                    raise BatchFailure(failure.exc, index, results, failure.step,
                                       failure.part) from None
                except BaseException as exc:             # SystemExit, KeyboardInterrupt too
                    raise BatchFailure(exc, index, results) from None
        finally:
            self.batches.pop()
        return results

    def run_op(self, target, op):
        if not isinstance(op, list) or len(op) < 2 or op[0] not in Batch.KINDS or \
                not isinstance(op[1], str):
            raise ProtocolError("a malformed batch operation")
        kind, name = op[0], op[1]
        if kind == Batch.SET and len(op) == 3:
            self.set_attribute(target, name, self.decode(op[2]))
            return None
        if kind == Batch.GET and len(op) == 2:
            return getattr(target, name)
        if kind == Batch.CALL and len(op) == 4:
            args, kwargs = self.decode(op[2]), self.decode(op[3])
            if not isinstance(args, list) or not isinstance(kwargs, dict) or \
                    not all(isinstance(k, str) for k in kwargs):
                raise ProtocolError("malformed arguments")
            return getattr(target, name)(*args, **kwargs)
        raise ProtocolError("a malformed batch operation")

    def encode_other(self, x, depth):
        cls = type(x)
        if cls is np.random.Generator and type(x.bit_generator) in _BIT_GENERATORS.values():
            return {Tag.GENERATOR: _encode_state(x.bit_generator.state)}
        if dataclasses.is_dataclass(x) and not isinstance(x, type) \
                and str(cls.__module__).startswith("aerial_mobility."):
            try:
                fields = [[f.name, self.encode(getattr(x, f.name), depth + 1)]
                          for f in dataclasses.fields(x)]
                return {Tag.RECORD: [str(cls.__module__), str(cls.__qualname__)], Key.FIELDS: fields}
            except (TypeError, ValueError):
                pass                                # a field that is not plain: a handle
        if isinstance(x, type):
            return self.describe_class(x)
        if isinstance(x, types.ModuleType):
            h = self.handle(x)
            self.persistent.add(h)
            return {Tag.HANDLE: h, Key.KIND: "module", Key.NAME_OF: str(x.__name__)}
        if isinstance(x, TestObject):
            return {Tag.TEST_OBJECT: object.__getattribute__(x, "_token")}
        owner = getattr(x, "__self__", None)
        if isinstance(x, types.FunctionType) or (isinstance(x, types.BuiltinFunctionType)
                                                 and (owner is None or
                                                      isinstance(owner, types.ModuleType))):
            h = self.handle(x)
            self.persistent.add(h)
            return {Tag.HANDLE: h, Key.KIND: "fn", Key.NAME_OF: str(getattr(x, "__name__", "?")),
                    Key.MODULE: str(getattr(x, "__module__", "")), Key.QUALNAME: str(getattr(x, "__qualname__", ""))}
        if isinstance(x, (types.MethodType, types.BuiltinMethodType)):
            return {Tag.HANDLE: self.handle(x), Key.KIND: "fn", Key.NAME_OF: str(getattr(x, "__name__", "?"))}
        return {Tag.HANDLE: self.handle(x), Key.KIND: "object", Key.CLASS: self.describe_class(cls),
                Key.CALLABLE: callable(x)}

    def decode_other(self, v, depth):
        if Tag.REF in v:                            # in a batch: an earlier op's result
            k, results = v[Tag.REF], self.batches[-1] if self.batches else []
            if type(k) is not int or not 0 <= k < len(results):
                raise ProtocolError("a reference to no earlier result")
            return self.decode(results[k].value)
        if Tag.HANDLE in v:
            h = v[Tag.HANDLE]
            if h not in self.objects:
                raise ProtocolError(f"an unknown handle {h}")
            return self.objects[h]
        if Tag.TEST_OBJECT in v:
            return (CallableTestObject if v.get(Key.CALLABLE) else TestObject)(self, v[Tag.TEST_OBJECT])
        if Tag.RECORD in v:
            cls = self.resolve(*v[Tag.RECORD])
            if not dataclasses.is_dataclass(cls):
                raise ProtocolError("a record of a class that is not a dataclass")
            obj = cls.__new__(cls)
            for name, value in v.get(Key.FIELDS, []):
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
        cls = PLAIN_ERRORS.get(info.get(Key.TYPE)) if info.get(Key.PLAIN) else None
        if info.get(Key.TYPE) == "InvalidValue" and info.get(Key.PLAIN):
            return self.invalid_value(info.get(Key.ATTRIBUTE, ""), info.get(Key.MESSAGE, ""))
        if cls is not None:
            return cls(info.get(Key.MESSAGE, ""))
        return RuntimeError(f"{info.get('type')}: {info.get('msg')}")

    # -- the loop
    def request(self, message):
        """Ask the test process (a callback) and serve its requests until it answers."""
        message[Key.ID] = ident = self.next_id
        self.next_id += 1
        self.channel.send(message)
        return self.wait(ident)

    def wait(self, ident):
        while True:
            message = self.channel.recv()
            if Key.OP in message:
                self.channel.send(self.serve(message))
                continue
            if message[Key.ID] != ident:
                raise ProtocolError("an answer out of turn")
            self.apply_sets(message.get(Key.SETS))
            if Key.ERROR in message:
                raise self.error(message[Key.ERROR])
            return self.decode(message.get(Key.RESULT))

    def serve(self, message):
        try:
            self.apply_sets(message.get(Key.SETS))
        except ProtocolError:
            raise
        except BaseException as exc:
            return {Key.ID: message[Key.ID], Key.ERROR: describe_error(exc, self.plain_types)}
        for h in message.get(Key.RELEASED, ()):
            if h in self.objects and h not in self.persistent:
                self.handles.pop(id(self.objects.pop(h)), None)
                self.sent.pop(h, None)
        try:
            settings = message.get(Key.NUMPY)
            if settings:
                with np.errstate(**{k: v for k, v in settings.items() if k in
                                    ("divide", "over", "under", "invalid") and v in
                                    ("ignore", "warn", "raise", "print", "log")}):
                    result = self.operate(message)
            else:
                result = self.operate(message)
            reply = {Key.ID: message[Key.ID], Key.RESULT: self.encode(result)}
            self.annotate(message, result, reply)
            return reply
        except ProtocolError:
            raise
        except BatchFailure as failure:               # op k raised: the results before it
            reply = {Key.ID: message[Key.ID], Key.INDEX: failure.index,
                     Key.RESULTS: [r.value for r in failure.results],
                     Key.ERROR: describe_error(failure.exc, self.plain_types)}
            if failure.step is not None:
                reply[Key.STEP], reply[Key.PART] = failure.step, failure.part
            return reply
        except BaseException as exc:                  # SystemExit, KeyboardInterrupt too
            return {Key.ID: message[Key.ID], Key.ERROR: describe_error(exc, self.plain_types)}

    def annotate(self, message, result, reply):
        """Save the test process a request: a call's answer carries the state of the
        object called (or made) afterwards; a call of numpy's (``rng.normal``) with plain
        arguments says that no student code ran ("pure")."""
        op, obj = message[Key.OP], None
        if op == Op.CALL_METHOD:
            obj = self.objects.get(message.get(Key.HANDLE))
            if str(getattr(type(obj), "__module__", "")).startswith("numpy") and \
                    _plain(message.get(Key.ARGS)) and _plain(message.get(Key.KWARGS)):
                reply[Key.PURE] = True
                return
        elif op == Op.NEW:
            obj = self.objects.get(result[Key.NEW_HANDLE])
        elif op == Op.BATCH:
            obj = self.objects.get(message.get(Key.HANDLE))
        elif op == Op.CALL and isinstance(self.objects.get(message.get(Key.HANDLE)), type) and \
                isinstance(result, self.objects[message[Key.HANDLE]]):
            obj, reply[Key.STATE_OF] = result, Key.RESULT_STATE
        if obj is not None and not isinstance(obj, (type, types.ModuleType)):
            state = self.state(obj)
            if state[Key.OK]:
                reply[Key.STATE] = self.encode(state)

    def operate(self, m):
        op = m[Key.OP]
        if op == Op.IMPORT:
            if m.get(Key.NAME) not in STUDENT_MODULES:
                raise ImportError(f"no student module {m.get('name')}")
            return importlib.import_module(m[Key.NAME])
        if op == Op.RESOLVE:
            return self.resolve(m[Key.MODULE], m[Key.QUALNAME])
        if op == Op.STATE:
            if m.get(Key.FULL):
                self.sent.pop(m.get(Key.HANDLE), None)
            return self.state(self.decode({Tag.HANDLE: m.get(Key.HANDLE)}))
        if op == Op.SPY:
            return self.spy(m[Key.NAMES])
        if op == Op.SPY_READ:
            return len(getattr(self, "calls", []))
        target = self.decode({Tag.HANDLE: m.get(Key.HANDLE)})
        args = self.decode(m.get(Key.ARGS, []))
        kwargs = self.decode(m.get(Key.KWARGS, {Tag.DICT: []}))
        if not isinstance(args, list) or not isinstance(kwargs, dict) or \
                not all(isinstance(k, str) for k in kwargs):
            raise ProtocolError("malformed arguments")
        if op == Op.GETATTR:
            return getattr(target, m[Key.NAME])
        if op == Op.SETATTR:
            setattr(target, m[Key.NAME], args[0])
            return None
        if op == Op.DELATTR:
            delattr(target, m[Key.NAME])
            return None
        if op == Op.CALL:
            return target(*args, **kwargs)
        if op == Op.CALL_METHOD:
            return getattr(target, m[Key.NAME])(*args, **kwargs)
        if op == Op.DUNDER:
            name = m[Key.NAME]
            if name not in DUNDERS:
                raise ProtocolError(f"no operation {name}")
            return DUNDERS[name](target, *args)
        if op == Op.BATCH:
            return self.batch(target, m.get(Key.OPS))
        if op == Op.NEW:
            return self.new(target, m[Key.OVERRIDES], self.decode(m.get(Key.CLASS_ATTRIBUTES, {Tag.DICT: []})),
                            m[Key.TOKEN], args, kwargs)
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
        return {Key.NEW_HANDLE: self.handles[id(obj)]}

    def stub(self, name):
        worker = self

        def overridden(self, *args, **kwargs):
            token = worker.tokens.get(id(self))
            if token is None:
                raise RuntimeError(f"{name}: not an object the test made")
            message = {Key.OP: Op.CALLBACK, Key.TOKEN: token, Key.NAME: name,
                       Key.ARGS: worker.encode(list(args)), Key.KWARGS: worker.encode(dict(kwargs))}
            state = worker.state(self)
            if state[Key.OK]:
                message[Key.STATE] = worker.encode(state)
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


class BatchFailure(Exception):
    """Op ``index`` of a batch raised ``exc``; ``results``: the encoded results before it
    (``step``, ``part``: where in a steps op)."""

    def __init__(self, exc, index, results, step=None, part=None):
        super().__init__(index)
        self.exc, self.index, self.results, self.step, self.part = exc, index, results, step, part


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
            {Key.OP: Op.CALLBACK, Key.REF: object.__getattribute__(self, "_token"), Key.NAME: name,
             Key.GET: True})


class CallableTestObject(TestObject):
    def __call__(self, *args, **kwargs):
        worker = object.__getattribute__(self, "_worker")
        return worker.request({Key.OP: Op.CALLBACK, Key.REF: object.__getattribute__(self, "_token"),
                               Key.NAME: "__call__", Key.ARGS: worker.encode(list(args)),
                               Key.KWARGS: worker.encode(dict(kwargs))})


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
        if Tag.HANDLE in encoded or Tag.TEST_OBJECT in encoded or Tag.RECORD in encoded:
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


def main(config_text, fd, parent):
    """The worker: set up, isolate, import the student's package, serve the test process
    (``parent``: its pid, the worker ends if it is gone; 0: started through the class's fork
    server, whose monitor for this launch is the parent, and ends it when the test process
    is gone)."""
    if parent == 0:
        parent = os.getppid()                  # checked again below, after the prctl
    config = WorkerConfig.from_json(config_text)
    if config.isolated:
        jail.enter_groups(config)              # before anything: the grade's bounds
    jail.die_with_parent(parent)               # the worker dies with its test process
    sock = socket.socket(fileno=fd)
    channel = Channel(sock)
    notes = []
    for name in PRELOAD:
        importlib.import_module(name)
    package_dir = os.path.join(config.jail, "pkg", "aerial_mobility")
    package = types.ModuleType("aerial_mobility")
    package.__path__ = [package_dir]
    package.__file__ = os.path.join(package_dir, "__init__.py")
    package.__package__ = "aerial_mobility"
    sys.modules["aerial_mobility"] = package
    for name in config.preload:             # the release's own modules (not the student's)
        importlib.import_module(f"aerial_mobility.{name}")
    invalid_value = sys.modules["aerial_mobility.validation"].InvalidValue
    if config.isolated:
        inner = jail.own_pid_namespace(fd)
        if inner is None:
            notes.append("no PID namespace: the student's processes end only when the "
                         "grade ends (killed by their uid)")
        else:
            parent = inner
        more, mounted = jail.isolate(config)
        notes += more
        package_dir = "/pkg/aerial_mobility"
        package.__path__ = [package_dir]
        package.__file__ = package_dir + "/__init__.py"
        sys.path[:] = ["/pkg"] + ([p for p in sys.path if p and os.path.isdir(p)]
                                  if mounted else [])
    else:
        os.chdir(config.home)
        sys.path[:] = [os.path.join(config.jail, "pkg")] + [p for p in sys.path if p]
    jail.die_with_parent(parent)               # again: a change of uid clears it
    os.environ.clear()
    os.environ.update(HOME=os.getcwd(), TMPDIR=os.getcwd(), LC_ALL="C.UTF-8",
                      OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MPLBACKEND="Agg")
    import tempfile
    tempfile.tempdir = os.getcwd()
    importlib.invalidate_caches()
    sys.dont_write_bytecode = True
    worker = Worker(channel, invalid_value)
    channel.send({Key.ID: 0, Key.HELLO: {Key.UID: os.getuid(), Key.NOTES: notes}})
    try:
        with open(os.path.join(package_dir, "__init__.py")) as init:
            code = compile(init.read(), package.__file__, "exec")
        exec(code, package.__dict__)            # imports the student's modules
    except BaseException:
        pass                                    # each import then reports its own error
    try:
        serve_forever(worker, channel)
    except ProtocolError:
        os._exit(3)
    os._exit(0)


def serve_forever(worker, channel):
    """Answer the test process's requests until it closes the channel."""
    while True:
        try:
            message = channel.recv()
        except (EOFError, ConnectionError):
            return
        if Key.OP not in message:
            raise ProtocolError("a message that is not a request")
        channel.send(worker.serve(message))
