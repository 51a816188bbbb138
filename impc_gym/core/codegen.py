"""Compile CasADi functions to C with the machine's C compiler and call them through ctypes.

Why: calling a CasADi ``Function`` from Python costs more in argument conversion than the arithmetic
of one controller step. :func:`compiled` generates C once with CasADi's code generator, compiles it
with ``cc -O1 -shared`` into a cache directory, and calls the symbol through ctypes on preallocated
NumPy buffers. Without a compiler (or with ``IMPC_GYM_JIT=0``) the same graph is evaluated by
CasADi's virtual machine behind the same interface: identical numbers, slower.

The cache (``$IMPC_GYM_CACHE`` or ``~/.cache/impc_gym``):

* **Keyed by what determines the code**, not by the code: the caller names the function and gives
  the values it is built from (plant parameters, the settings' structure), and the key adds the
  engine's fingerprint (:func:`engine_fingerprint`: CasADi's version, the compiler flags and the
  source of the modules that formulate compiled functions). A cached library is loaded without
  building the symbolic function, generating C or hashing it.
* **Compiled once** however many processes start together: the first takes a lock on the library
  (``fcntl.flock``), the others wait for it and load what it wrote. A library is compiled in a
  build folder of its process and renamed into place with its checksum beside it, so a killed
  compile leaves no partial ``.so``; a library whose checksum does not match is rebuilt.
* **Says what it does**: each compile prints one line to stderr before it starts, and
  :func:`on_compile` lets a progress display count compiles as steps of their own.

Optimisation level: ``-O1``, because the generated functions are long straight-line code on which
higher levels cost far more compile time and memory for little speed (``docs/controllers.md``;
``IMPC_GYM_CFLAGS`` overrides it). :func:`interpreted` makes the functions built inside it use the
virtual machine whatever the environment says.
"""

from __future__ import annotations

import contextlib
import contextvars
import ctypes
import dataclasses
import fcntl
import hashlib
import json
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from functools import cache
from pathlib import Path

import casadi as ca
import numpy as np

DEFAULT_CFLAGS = "-O1"
"""Compiler flags of the generated C (``$IMPC_GYM_CFLAGS`` overrides them; part of the cache key).
``-fopenmp`` is added for the batch entry points (:class:`BatchFunction`); it changes no arithmetic."""

FINGERPRINTED_SOURCES = ("core/codegen.py", "core/plant.py", "controllers")
"""Package files and folders whose source formulates compiled functions: a change in any of them
changes every library's key, so an edited checkout never loads a library of older code."""

# OpenMP threads of a batch call sleep between calls rather than spin (unless the user says otherwise):
# spinning threads take a core from the interpreter's work between calls, and on a loaded machine
# from the other processes, so that a batch on two threads could run slower than on one.
# Read by libgomp when the first library that uses it loads.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

_LIBRARIES: dict[str, ctypes.CDLL] = {}
_LOADED: dict[tuple[str, str], NumericFunction] = {}
_INTERPRETED = contextvars.ContextVar("impc_gym_interpreted", default=False)
_COMPILE_LISTENERS: list[Callable[[CompileEvent], None]] = []
_FAILED_COMPILERS: set[str] = set()


def cache_dir() -> Path:
    """Where the compiled libraries live: ``$IMPC_GYM_CACHE`` or ``~/.cache/impc_gym``."""
    return Path(os.environ.get("IMPC_GYM_CACHE", Path.home() / ".cache" / "impc_gym"))


@contextlib.contextmanager
def interpreted():
    """Within it, :func:`compiled` evaluates by CasADi's virtual machine (identical numbers, no compile)."""
    token = _INTERPRETED.set(True)
    try:
        yield
    finally:
        _INTERPRETED.reset(token)


def evaluation_mode() -> str:
    """``"c"`` where :func:`compiled` compiles, ``"vm"`` where it evaluates by CasADi's virtual machine
    (no compiler, ``IMPC_GYM_JIT=0``, inside :func:`interpreted`, or a compiler that failed in this
    process): part of the key of every cache of compiled functions, so that each mode gets its own."""
    return "vm" if _compiler() is None else "c"


def cflags() -> list[str]:
    """The compiler flags of the generated C."""
    return shlex.split(os.environ.get("IMPC_GYM_CFLAGS", DEFAULT_CFLAGS))


def _compiler() -> str | None:
    if _INTERPRETED.get() or os.environ.get("IMPC_GYM_JIT", "1") == "0":
        return None
    found = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    return None if found is None or found in _FAILED_COMPILERS else found


@cache
def _source_fingerprint() -> str:
    package = Path(__file__).resolve().parents[1]
    digest = hashlib.sha256()
    for entry in FINGERPRINTED_SOURCES:
        path = package / entry
        for file in sorted(path.rglob("*.py")) if path.is_dir() else [path]:
            digest.update(file.relative_to(package).as_posix().encode() + b"\0" + file.read_bytes())
    return digest.hexdigest()


def engine_fingerprint() -> str:
    """What every compiled library depends on beside its own key: CasADi's version, the compiler
    flags and the source of the modules that formulate compiled functions (read once per process)."""
    return hashlib.sha256(f"{ca.__version__}|{' '.join(cflags())}|{_source_fingerprint()}".encode()).hexdigest()[:16]


@dataclasses.dataclass(frozen=True)
class CompileEvent:
    """What :func:`on_compile` listeners hear: a compile of ``name`` starting (``seconds`` is None)
    or finished (``seconds`` its wall time, ``ok`` whether it produced a library)."""

    name: str
    description: str
    seconds: float | None = None
    ok: bool = True


@contextlib.contextmanager
def on_compile(listener: Callable[[CompileEvent], None]) -> Iterator[None]:
    """Within it, ``listener`` hears every compile of this process start and finish (a progress bar
    counts them as steps)."""
    _COMPILE_LISTENERS.append(listener)
    try:
        yield
    finally:
        _COMPILE_LISTENERS.remove(listener)


def _announce(event: CompileEvent) -> None:
    for listener in list(_COMPILE_LISTENERS):
        listener(event)


class NumericFunction:
    """A CasADi function with dense column-vector inputs and outputs, callable on NumPy arrays.

    Built from a compiled library alone (its sizes read from the library's own exports), or from a
    CasADi function evaluated by the virtual machine. ``f(a, b, ...)`` copies the inputs into
    preallocated buffers, evaluates, and returns the outputs as new flat arrays (column-major for
    matrix outputs, as CasADi stores them).

    Args:
        name: the function's name (its symbol in the library).
        library: the loaded library, or ``None`` to evaluate ``function`` by the virtual machine.
        function: the CasADi function (required without a library).
    """

    def __init__(self, name: str, library: ctypes.CDLL | None = None, function: ca.Function | None = None):
        self.name = name
        self.function = function
        self.compiled = library is not None
        if library is None:
            if function is None:
                raise ValueError(f"{name}: a NumericFunction needs a library or a CasADi function")
            in_shapes = [function.size_in(i) for i in range(function.n_in())]
            out_shapes = [function.size_out(i) for i in range(function.n_out())]
            dense = [function.sparsity_in(i).is_dense() for i in range(function.n_in())]
            self._inputs = [np.zeros(function.nnz_in(i)) for i in range(function.n_in())]
            self._outputs = [np.zeros(function.nnz_out(i)) for i in range(function.n_out())]
        else:
            in_shapes, out_shapes, dense, in_nnz, out_nnz = _library_shapes(library, name)
            self._inputs = [np.zeros(n) for n in in_nnz]
            self._outputs = [np.zeros(n) for n in out_nnz]
        self.output_shapes = out_shapes
        self._input_shapes = in_shapes
        for i, is_dense in enumerate(dense):
            if not is_dense:
                raise ValueError(f"{name}: input {i} must be dense")
        self._library = library
        if library is not None:
            self._bind(library)

    def _bind(self, library: ctypes.CDLL) -> None:
        int_type = ctypes.c_longlong if library[f"{self.name}_casadi_int_size"]() == 8 else ctypes.c_int
        sizes = [int_type() for _ in range(4)]
        getattr(library, f"{self.name}_work")(*[ctypes.byref(s) for s in sizes])
        n_arg, n_res, n_iw, n_w = (s.value for s in sizes)
        dptr = ctypes.POINTER(ctypes.c_double)
        self._arg = (dptr * max(n_arg, 1))(*[b.ctypes.data_as(dptr) for b in self._inputs])
        self._res = (dptr * max(n_res, 1))(*[b.ctypes.data_as(dptr) for b in self._outputs])
        self._iw = (int_type * max(n_iw, 1))()
        self._w = np.zeros(max(n_w, 1))
        self._w_ptr = self._w.ctypes.data_as(dptr)
        self._eval = getattr(library, self.name)
        self._eval.restype = ctypes.c_int
        self._eval.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, dptr, ctypes.c_int]

    def fresh(self) -> NumericFunction:
        """A twin with buffers of its own (the same library or CasADi function): instances that
        evaluate interleaved must not share input buffers."""
        twin = object.__new__(NumericFunction)
        twin.name, twin.function, twin.compiled, twin._library = self.name, self.function, self.compiled, self._library
        twin.output_shapes, twin._input_shapes = self.output_shapes, self._input_shapes
        twin._inputs = [np.zeros_like(b) for b in self._inputs]
        twin._outputs = [np.zeros_like(b) for b in self._outputs]
        if self.compiled:
            twin._bind(self._library)
        return twin

    @property
    def inputs(self) -> list[np.ndarray]:
        """The input buffers: write into them, then :meth:`evaluate` (saves a copy per call)."""
        return self._inputs

    def evaluate(self) -> list[np.ndarray]:
        """Evaluate on the current input buffers; returns the output buffers (overwritten next call)."""
        if not self.compiled:
            # CasADi's VM wants each input in its own shape (a matrix input is column-major, as stored)
            outs = self.function(*[b.reshape(shape, order="F") for b, shape in zip(self._inputs, self._input_shapes)])
            outs = outs if isinstance(outs, tuple) else (outs,)
            for buffer, value in zip(self._outputs, outs):
                buffer[:] = np.asarray(value, float).ravel(order="F")
            return self._outputs
        status = self._eval(self._arg, self._res, self._iw, self._w_ptr, 0)
        if status != 0:
            raise RuntimeError(f"{self.name} returned status {status}")
        return self._outputs

    def __call__(self, *args) -> list[np.ndarray]:
        if len(args) != len(self._inputs):
            raise TypeError(f"{self.name} takes {len(self._inputs)} inputs, got {len(args)}")
        for buffer, value in zip(self._inputs, args):
            buffer[:] = value if np.ndim(value) < 2 else np.ravel(value)
        return [b.copy() for b in self.evaluate()]


class BatchFunction:
    """A compiled function evaluated on many lanes per call (:func:`_batch_source`): one row of each
    input and output block per lane, each lane bit-identical to a single call.

    Without a library (CasADi's virtual machine) the lanes are evaluated one by one.

    Args:
        single: the function, as :func:`compiled` returns it.
        lanes: the most lanes of one call (the rows of the blocks).
        threads: OpenMP threads of one call (1: the calling thread only, no thread is started).
    """

    def __init__(self, single: NumericFunction, lanes: int, threads: int = 1):
        self.single = single
        self.name = single.name
        self.lanes = int(lanes)
        self.threads = max(1, int(threads))
        self.inputs = [np.zeros((self.lanes, b.size)) for b in single.inputs]
        """Input blocks: write lane ``l``'s inputs into row ``l``, then :meth:`evaluate`."""
        self.outputs = [np.zeros((self.lanes, b.size)) for b in single._outputs]
        """Output blocks, row ``l`` lane ``l``'s outputs (overwritten by the next call)."""
        self._batch = None
        if single.compiled:
            library = single._library
            self._batch = getattr(library, f"{self.name}_batch")
            int_type = ctypes.c_longlong if library[f"{self.name}_casadi_int_size"]() == 8 else ctypes.c_int
            dptr = ctypes.POINTER(ctypes.c_double)
            self._batch.restype = ctypes.c_int
            self._batch.argtypes = [int_type, ctypes.c_void_p, ctypes.c_void_p, dptr, ctypes.c_void_p, ctypes.c_int]
            self._in_ptrs = (dptr * max(len(self.inputs), 1))(*[b.ctypes.data_as(dptr) for b in self.inputs])
            self._out_ptrs = (dptr * max(len(self.outputs), 1))(*[b.ctypes.data_as(dptr) for b in self.outputs])
            # Per lane the work the library reports (at least one entry each, as the batch entry point strides).
            self._work = np.zeros(self.lanes * single._w.size)
            self._work_ptr = self._work.ctypes.data_as(dptr)
            self._iwork = (int_type * (self.lanes * len(single._iw)))()

    def evaluate(self, lanes: int) -> list[np.ndarray]:
        """Evaluate the first ``lanes`` rows; returns the output blocks."""
        if not 0 <= lanes <= self.lanes:
            raise ValueError(f"{self.name}: {lanes} lanes, the blocks hold {self.lanes}")
        if self._batch is None:
            for lane in range(lanes):
                for buffer, block in zip(self.single.inputs, self.inputs):
                    buffer[:] = block[lane]
                for block, value in zip(self.outputs, self.single.evaluate()):
                    block[lane] = value
            return self.outputs
        if self._batch(lanes, self._in_ptrs, self._out_ptrs, self._work_ptr, self._iwork, self.threads) != 0:
            raise RuntimeError(f"{self.name}: a lane returned a nonzero status")
        return self.outputs


def _library_shapes(library: ctypes.CDLL, name: str):
    """Input and output shapes, densities and nonzero counts from a generated library's exports."""
    wide = library[f"{name}_casadi_int_size"]() == 8
    int_type = ctypes.c_longlong if wide else ctypes.c_int
    counts = []
    for suffix in ("n_in", "n_out"):
        getter = getattr(library, f"{name}_{suffix}")
        getter.restype = int_type
        counts.append(int(getter()))
    patterns = []
    for suffix, count in (("sparsity_in", counts[0]), ("sparsity_out", counts[1])):
        getter = getattr(library, f"{name}_{suffix}")
        getter.restype, getter.argtypes = ctypes.POINTER(int_type), [int_type]
        for i in range(count):
            pointer = getter(i)
            n_row, n_col = int(pointer[0]), int(pointer[1])
            # CasADi's compressed column storage: {rows, cols, 1} marks a dense pattern (a column
            # pointer list starts at 0), else {rows, cols, colind[cols + 1]..., row...}.
            nonzeros = n_row * n_col if int(pointer[2]) == 1 else int(pointer[2 + n_col])
            patterns.append((suffix, (n_row, n_col), nonzeros))
    ins = [p for p in patterns if p[0] == "sparsity_in"]
    outs = [p for p in patterns if p[0] == "sparsity_out"]
    return ([p[1] for p in ins], [p[1] for p in outs], [p[2] == p[1][0] * p[1][1] for p in ins],
            [p[2] for p in ins], [p[2] for p in outs])


def _batch_source(fn: ca.Function) -> str:
    """C of ``NAME_batch(lanes, inputs, outputs, work, iwork, threads)``: ``fn`` evaluated on ``lanes``
    rows of row-major input and output blocks (lane ``l``'s input ``i`` at ``inputs[i] + l * nnz_in(i)``),
    each lane with its own work arrays, the lanes spread over ``threads`` OpenMP threads. The lanes
    run the very code a single call runs, so each lane's numbers are the single call's."""
    name = fn.name()
    set_args = "".join(f"    arg[{i}] = inputs[{i}] + lane * {fn.nnz_in(i)};\n" for i in range(fn.n_in()))
    set_res = "".join(f"    res[{i}] = outputs[{i}] + lane * {fn.nnz_out(i)};\n" for i in range(fn.n_out()))
    # The work sizes the generated code reports (``NAME_work``), which the caller's arrays hold per lane.
    return f"""
CASADI_SYMBOL_EXPORT int {name}_batch(casadi_int lanes, const casadi_real** inputs, casadi_real** outputs,
                                      casadi_real* work, casadi_int* iwork, int threads) {{
  casadi_int sz_arg, sz_res, sz_iw, sz_w, lane;
  int failed = 0;
  {name}_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  if (sz_arg < 1) sz_arg = 1;
  if (sz_res < 1) sz_res = 1;
  if (sz_iw < 1) sz_iw = 1;
  if (sz_w < 1) sz_w = 1;
  #pragma omp parallel for num_threads(threads) schedule(static) reduction(|:failed)
  for (lane = 0; lane < lanes; ++lane) {{
    const casadi_real* arg[sz_arg];
    casadi_real* res[sz_res];
{set_args}{set_res}    failed |= {name}(arg, res, iwork + lane * sz_iw, work + lane * sz_w, 0) != 0;
  }}
  return failed;
}}
"""


def _generate_source(fn: ca.Function) -> bytes:
    with tempfile.TemporaryDirectory() as tmp:
        name = f"{fn.name()}.c"
        gen = ca.CodeGenerator(name, {"with_header": False, "casadi_int": "long long int"})
        gen.add(fn)
        cwd = os.getcwd()
        try:
            os.chdir(tmp)
            gen.generate()
        finally:
            os.chdir(cwd)
        return (Path(tmp) / name).read_bytes() + _batch_source(fn).encode()


def library_key(name: str, key: object) -> str:
    """The cache key of the library of ``name`` built from ``key`` (any value whose ``repr`` names
    everything the function depends on: dataclasses of numbers and strings)."""
    return hashlib.sha256(f"{name}|{key!r}|{engine_fingerprint()}".encode()).hexdigest()[:20]


def _checksum(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _valid(library: Path) -> bool:
    """The library exists and matches the checksum written beside it when it was compiled."""
    sidecar = library.with_suffix(".sha256")
    try:
        return sidecar.read_text().strip() == _checksum(library)
    except OSError:
        return False


def _remove_dead_builds(directory: Path) -> None:
    """Build folders of processes that no longer run (killed mid-compile)."""
    for build in directory.glob(".build-*"):
        try:
            pid = int(build.name.split("-")[1])
            os.kill(pid, 0)
        except ProcessLookupError:
            shutil.rmtree(build, ignore_errors=True)
        except (ValueError, IndexError, PermissionError, OSError):
            continue


def _compile(fn: ca.Function, library: Path, cc: str, description: str) -> bool:
    """Generate and compile ``fn`` into ``library`` (with its checksum); ``False`` when the compiler fails."""
    directory = library.parent
    _remove_dead_builds(directory)
    build = Path(tempfile.mkdtemp(prefix=f".build-{os.getpid()}-", dir=directory))
    try:
        source = build / f"{fn.name()}.c"
        source.write_bytes(_generate_source(fn))
        partial = build / library.name
        size_mb = source.stat().st_size / 1e6
        print(f"impc_gym: compiling {description} ({size_mb:.1f} MB of C), once for this structure "
              f"(cached in {directory}); about {max(1, round(8 * size_mb))} s", file=sys.stderr, flush=True)
        subprocess.run([cc, *cflags(), "-fopenmp", "-fPIC", "-shared", "-o", str(partial), str(source), "-lm"],
                       check=True, capture_output=True)
        sidecar = build / library.with_suffix(".sha256").name
        sidecar.write_text(_checksum(partial))
        # The checksum first, then the library: a library in place always has its checksum.
        os.replace(sidecar, library.with_suffix(".sha256"))
        os.replace(partial, library)
        return True
    except (OSError, subprocess.CalledProcessError):
        return False
    finally:
        shutil.rmtree(build, ignore_errors=True)


@contextlib.contextmanager
def _locked(library: Path, name: str, label: str) -> Iterator[None]:
    """Exclusive hold on ``library`` among processes sharing the cache (released at exit or death);
    a wait for another process's compile is said on stderr and heard by :func:`on_compile`'s listeners."""
    lock_path = library.with_suffix(".lock")
    with open(lock_path, "a") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            print(f"impc_gym: waiting for another process compiling {label}", file=sys.stderr, flush=True)
            waiting = CompileEvent(name, f"{label} (another process)")
            _announce(waiting)
            start = time.perf_counter()
            fcntl.flock(handle, fcntl.LOCK_EX)
            _announce(dataclasses.replace(waiting, seconds=time.perf_counter() - start))
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def _load(path: Path) -> ctypes.CDLL:
    key = str(path)
    if key not in _LIBRARIES:
        _LIBRARIES[key] = ctypes.CDLL(key)
    return _LIBRARIES[key]


def _function_of(build: ca.Function | Callable[[], ca.Function]) -> ca.Function:
    """The CasADi function ``build`` is, or builds."""
    return build if isinstance(build, ca.Function) else build()


def compiled(build: ca.Function | Callable[[], ca.Function], key: object = None, name: str | None = None,
             description: str | None = None) -> NumericFunction:
    """``build``'s function compiled to C and loaded (or evaluated by the CasADi VM without a compiler).

    Args:
        build: the CasADi function, or a callable that builds it: with ``key`` and ``name`` given, a
            cached library is loaded without calling it.
        key: what the function is built from (its ``repr`` enters the cache key; see
            :func:`library_key`). ``None``: the key is the generated source itself (which needs
            ``build`` called and its C generated every time).
        name: the function's name; required with ``key``.
        description: what the function is, for the line printed when it compiles.

    A function compiled once in this process is loaded once: each call returns a
    :meth:`NumericFunction.fresh` twin with buffers of its own.
    """
    if key is not None and name is None:
        raise ValueError("compiled: a key needs the function's name")
    cc = _compiler()
    if cc is None:
        fn = _function_of(build)
        return NumericFunction(fn.name(), None, fn)
    fn = None
    if key is None:
        fn = _function_of(build)
        name = fn.name()
        digest = hashlib.sha256(_generate_source(fn) + engine_fingerprint().encode()).hexdigest()[:20]
    else:
        digest = library_key(name, key)
    if (name, digest) in _LOADED:
        return _LOADED[(name, digest)].fresh()
    directory = cache_dir()
    directory.mkdir(parents=True, exist_ok=True)
    library = directory / f"{name}_{digest}.so"
    if not _valid(library):
        label = description or name
        with _locked(library, name, label):
            if not _valid(library):
                if fn is None:
                    fn = _function_of(build)
                _announce(CompileEvent(name, label))
                start = time.perf_counter()
                ok = _compile(fn, library, cc, label)
                _announce(CompileEvent(name, label, time.perf_counter() - start, ok))
                if not ok:
                    _FAILED_COMPILERS.add(cc)
                    print(f"impc_gym: the C compiler {cc} failed on {label}; this process evaluates by "
                          "CasADi's virtual machine instead (identical numbers, slower)", file=sys.stderr, flush=True)
                    return NumericFunction(name, None, fn)
    loaded = NumericFunction(name, _load(library), fn)
    _LOADED[(name, digest)] = loaded
    return loaded.fresh()


def cached_data(name: str, key: object, compute: Callable[[], dict]) -> dict:
    """``compute()``'s JSON-ready result, kept in the cache beside the libraries under the same
    kind of key (:func:`library_key`): for numbers a process would otherwise derive by flying its
    compiled functions (the attitude loop's identified response), which depend on exactly what
    those functions do. A missing or unreadable file is computed again and rewritten atomically;
    JSON is read as data, nothing in it runs.

    Args:
        name: what the data is (part of the file name).
        key: what it is computed from (its ``repr`` enters the key).
        compute: computes it when it is not cached.
    """
    directory = cache_dir()
    path = directory / f"{name}_{library_key(name, key)}.json"
    try:
        value = json.loads(path.read_text())
        if isinstance(value, dict):
            return value
    except (OSError, ValueError):
        pass
    value = compute()
    directory.mkdir(parents=True, exist_ok=True)
    partial = path.with_suffix(f".{os.getpid()}.tmp")
    try:
        partial.write_text(json.dumps(value))
        os.replace(partial, path)
    except OSError:
        partial.unlink(missing_ok=True)  # an unwritable cache costs a recomputation, not the result
    return value
