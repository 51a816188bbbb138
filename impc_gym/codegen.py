"""Compile CasADi functions to C with the machine's C compiler and call them through ctypes.

Why: calling a CasADi ``Function`` from Python costs 15-50 microseconds of argument conversion,
more than the arithmetic of one controller step. :func:`compiled` generates C once with CasADi's
code generator, compiles it with ``cc -O2 -shared`` into a cache directory keyed by a hash of the
source, and calls the symbol through ctypes on preallocated NumPy buffers (about 2 microseconds).
Without a compiler (or with ``IMPC_GYM_JIT=0``) the same graph is evaluated by CasADi's virtual
machine behind the same interface: identical numbers, slower.

Cache directory: ``$IMPC_GYM_CACHE`` or ``~/.cache/impc_gym``.

:func:`interpreted` makes the functions built inside it use the virtual machine whatever the
environment says: where a compile takes longer than the work the functions do (a tuning trial that
builds a controller of a new structure for a few flights), the virtual machine is the faster path.
"""

from __future__ import annotations

import contextlib
import contextvars
import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

_LIBRARIES: dict[str, ctypes.CDLL] = {}
_INTERPRETED = contextvars.ContextVar("impc_gym_interpreted", default=False)


def cache_dir() -> Path:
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
    """``"c"`` where :func:`compiled` compiles, ``"vm"`` where it evaluates by CasADi's virtual machine:
    part of the key of every cache of compiled functions, so that each mode gets its own."""
    return "vm" if _compiler() is None else "c"


def _compiler() -> str | None:
    if _INTERPRETED.get() or os.environ.get("IMPC_GYM_JIT", "1") == "0":
        return None
    return shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")


class NumericFunction:
    """A CasADi function with dense column-vector inputs and outputs, callable on NumPy arrays.

    ``f(a, b, ...)`` copies the inputs into preallocated buffers, evaluates, and returns the outputs
    as new flat arrays (column-major for matrix outputs, as CasADi stores them).
    """

    def __init__(self, fn: ca.Function, library: ctypes.CDLL | None):
        self.function = fn
        self.name = fn.name()
        self.compiled = library is not None
        self._inputs = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self._outputs = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        self.output_shapes = [fn.size_out(i) for i in range(fn.n_out())]
        self._input_shapes = [fn.size_in(i) for i in range(fn.n_in())]
        for i in range(fn.n_in()):
            if not fn.sparsity_in(i).is_dense():
                raise ValueError(f"{self.name}: input {i} must be dense")
        if library is None:
            return
        int_type = ctypes.c_longlong if library[f"{self.name}_casadi_int_size"]() == 8 else ctypes.c_int  # noqa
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
        return (Path(tmp) / name).read_bytes()


def _build(fn: ca.Function, source: bytes, opt_level: str, cc: str) -> Path | None:
    key = hashlib.sha256(source + ca.__version__.encode() + opt_level.encode()).hexdigest()[:20]
    directory = cache_dir()
    directory.mkdir(parents=True, exist_ok=True)
    library = directory / f"{fn.name()}_{key}.so"
    if library.exists():
        return library
    unique = f"{os.getpid()}_{id(fn)}"
    c_file = directory / f"{fn.name()}_{key}.{unique}.c"
    partial = directory / f"{fn.name()}_{key}.{unique}.tmp"
    try:
        c_file.write_bytes(source)
        subprocess.run([cc, opt_level, "-fPIC", "-shared", "-o", str(partial), str(c_file), "-lm"],
                       check=True, capture_output=True)
        os.replace(partial, library)  # atomic: a concurrent worker never loads a half-written file
    except (OSError, subprocess.CalledProcessError):
        return None
    finally:
        c_file.unlink(missing_ok=True)
        partial.unlink(missing_ok=True)
    return library


def compiled(fn: ca.Function, opt_level: str = "-O2") -> NumericFunction:
    """``fn`` compiled to C and loaded (or evaluated by the CasADi VM when no compiler is available)."""
    cc = _compiler()
    if cc is None:
        return NumericFunction(fn, None)
    source = _generate_source(fn)
    path = _build(fn, source, opt_level, cc)
    if path is None:
        return NumericFunction(fn, None)
    key = str(path)
    if key not in _LIBRARIES:
        _LIBRARIES[key] = ctypes.CDLL(key)
    return NumericFunction(fn, _LIBRARIES[key])
