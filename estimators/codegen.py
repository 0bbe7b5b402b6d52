"""Fast evaluation of CasADi functions: generated C, compiled once, called through ctypes.

Calling a :class:`casadi.Function` from Python costs tens of microseconds (argument conversion
and dispatch), more than a whole filter step should. :func:`compiled` generates the function's
C code with CasADi's code generator, compiles it with the system C compiler into a shared
library cached on disk (keyed by a hash of the source, so every process reuses it), and calls it
through ctypes on preallocated NumPy buffers: about 1-2 microseconds a call. Where no compiler
works (or ``LVT_NO_CODEGEN=1``) it falls back to calling the CasADi function: same numbers,
slower.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi
import numpy as np

_LIBS: dict[str, ctypes.CDLL | None] = {}
_PTR = ctypes.POINTER(ctypes.c_double)


def cache_dir() -> Path:
    """Folder of the compiled libraries (``$LVT_CACHE_DIR`` or the user cache folder)."""
    root = os.environ.get("LVT_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"),
        "lateral-velocity-toolkit",
    )
    return Path(root) / "casadi"


def _compile(fn: casadi.Function) -> ctypes.CDLL | None:
    if os.environ.get("LVT_NO_CODEGEN") == "1":
        return None
    compiler = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if compiler is None:
        return None
    with tempfile.TemporaryDirectory() as tmp:
        gen = casadi.CodeGenerator(f"{fn.name()}.c", {"with_header": False})
        gen.add(fn)
        gen.generate(tmp + os.sep)
        source = Path(tmp, f"{fn.name()}.c").read_bytes()
        digest = hashlib.sha256(source + compiler.encode()).hexdigest()[:20]
        target = cache_dir() / f"{fn.name()}_{digest}.so"
        if not target.exists():
            target.parent.mkdir(parents=True, exist_ok=True)
            partial = target.with_suffix(f".{os.getpid()}.tmp")
            try:
                subprocess.run(
                    [compiler, "-O2", "-shared", "-fPIC", "-o", str(partial),
                     str(Path(tmp, f"{fn.name()}.c"))],
                    check=True, capture_output=True, timeout=120,
                )
            except (OSError, subprocess.SubprocessError):
                return None
            os.replace(partial, target)  # atomic: concurrent workers never see half a file
    try:
        return ctypes.CDLL(str(target))
    except OSError:
        return None


class FastFunction:
    """A CasADi function callable on NumPy arrays with little overhead.

    Sparse inputs and outputs are densified. Calls return the output buffers themselves (shaped
    like the CasADi outputs, column-major), overwritten by the next call: copy what you keep.
    """

    def __init__(self, fn: casadi.Function, lib: ctypes.CDLL | None) -> None:
        fn = densified(fn)
        self.fn = fn
        shapes_in = [fn.size_in(i) for i in range(fn.n_in())]
        shapes_out = [fn.size_out(i) for i in range(fn.n_out())]
        self._in = [np.zeros(s, order="F") for s in shapes_in]
        self._out = [np.zeros(s, order="F") for s in shapes_out]
        self._lib = lib
        self.backend = "casadi" if self._lib is None else "c"
        if self._lib is not None:
            c_fn = getattr(self._lib, fn.name())
            c_fn.restype = ctypes.c_int
            c_fn.argtypes = [ctypes.c_void_p] * 4 + [ctypes.c_int]
            self._args = (_PTR * max(fn.sz_arg(), 1))(*[a.ctypes.data_as(_PTR) for a in self._in])
            self._res = (_PTR * max(fn.sz_res(), 1))(*[a.ctypes.data_as(_PTR) for a in self._out])
            self._iw = (ctypes.c_longlong * max(fn.sz_iw(), 1))()
            self._w = (ctypes.c_double * max(fn.sz_w(), 1))()
            self._c_fn = c_fn

    def __call__(self, *inputs: object) -> list[np.ndarray]:
        if self._lib is None:
            result = self.fn(*inputs)
            result = result if isinstance(result, tuple) else (result,)
            for buf, value in zip(self._out, result, strict=True):
                buf[...] = np.asarray(value).reshape(buf.shape, order="F")
            return self._out
        for buf, value in zip(self._in, inputs, strict=True):
            buf[...] = value if np.ndim(value) == buf.ndim else np.reshape(value, buf.shape)
        if self._c_fn(self._args, self._res, self._iw, self._w, 0) != 0:
            raise FloatingPointError(f"{self.fn.name()}: generated code reported an error")
        return self._out

    @property
    def inputs(self) -> list[np.ndarray]:
        """The input buffers, read by :meth:`call`."""
        return self._in

    @property
    def outputs(self) -> list[np.ndarray]:
        """The output buffers, written by :meth:`call`."""
        return self._out

    def call(self) -> None:
        """Evaluate on the current input buffers into the output buffers (fastest path)."""
        if self._lib is None:
            result = self.fn(*self._in)
            result = result if isinstance(result, tuple) else (result,)
            for buf, value in zip(self._out, result, strict=True):
                buf[...] = np.asarray(value).reshape(buf.shape, order="F")
        elif self._c_fn(self._args, self._res, self._iw, self._w, 0) != 0:
            raise FloatingPointError(f"{self.fn.name()}: generated code reported an error")

    def __reduce__(self):
        # Buffers travel with it: an estimator may keep its state in them.
        return (_restore, (self.fn, [b.copy() for b in self._in], [b.copy() for b in self._out]))


def _restore(fn: casadi.Function, ins: list[np.ndarray], outs: list[np.ndarray]) -> FastFunction:
    fast = compiled(fn)
    for buf, value in zip(fast.inputs + fast.outputs, ins + outs, strict=True):
        buf[...] = value
    return fast


def densified(fn: casadi.Function) -> casadi.Function:
    """``fn`` with dense inputs and outputs (structural zeros stored), so buffers are plain."""
    if all(fn.sparsity_in(i).is_dense() for i in range(fn.n_in())) and all(
        fn.sparsity_out(i).is_dense() for i in range(fn.n_out())
    ):
        return fn
    ins = [casadi.SX.sym(fn.name_in(i), *fn.size_in(i)) for i in range(fn.n_in())]
    outs = fn.call(ins)
    return casadi.Function(fn.name(), ins, [casadi.densify(o) for o in outs],
                           fn.name_in(), fn.name_out())


def compiled(fn: casadi.Function) -> FastFunction:
    """A :class:`FastFunction` of ``fn`` with its own buffers.

    The library is compiled (or found on disk) once per process; each caller gets its own
    buffers because ctypes releases the GIL during the call, so threads must not share them.
    """
    fn = densified(fn)
    key = fn.serialize()
    if key not in _LIBS:
        _LIBS[key] = _compile(fn)
    return FastFunction(fn, _LIBS[key])
