"""Fast evaluation of CasADi functions: generated C, compiled once, called through ctypes.

Calling a :class:`casadi.Function` from Python costs tens of microseconds (argument conversion
and dispatch), more than a whole filter step should. :func:`compiled` generates the function's
C code with CasADi's code generator, compiles it with the system C compiler into a shared
library cached on disk (keyed by a hash of the source, so every process reuses it), and calls it
through ctypes on preallocated NumPy buffers: about 1-2 microseconds a call. Where no compiler
works (or ``LVT_NO_CODEGEN=1``) it falls back to calling the CasADi function: same numbers,
slower.

:func:`compiled_scan` does the same for a whole stream: a step function
``(carry, row, consts) -> (carry_next, row_out)`` is compiled together with a small C loop that
calls it once per row, so a record of any length costs one call from Python. The library cache
is safe under concurrent processes (each writes a private temporary file and renames it into
place atomically) and against a damaged entry (a library that does not load, or lacks its
symbol, is rebuilt; if that fails too, the CasADi fallback is used: never fatal).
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
#: id(function) -> (function, its dense form, its serialisation), see :func:`compiled`.
_KNOWN: dict[int, tuple[casadi.Function, casadi.Function, str]] = {}


def cache_dir() -> Path:
    """Folder of the compiled libraries (``$LVT_CACHE_DIR`` or the user cache folder)."""
    root = os.environ.get("LVT_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"),
        "lateral-velocity-toolkit",
    )
    return Path(root) / "casadi"


#: Compiler flags: no floating-point contraction (FMA), so that the compiled code gives the
#: numbers of CasADi's own evaluation (the fallback) to rounding on every architecture.
CFLAGS = ("-O2", "-shared", "-fPIC", "-ffp-contract=off")


def _compiler() -> str | None:
    if os.environ.get("LVT_NO_CODEGEN") == "1":
        return None
    return os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")


def _build(source: str, name: str, compiler: str, symbol: str) -> ctypes.CDLL | None:
    """The library of C ``source`` from the cache, compiled first if absent or damaged."""
    digest = hashlib.sha256((source + compiler + " ".join(CFLAGS)).encode()).hexdigest()[:20]
    target = cache_dir() / f"{name}_{digest}.so"
    for attempt in range(2):
        if not target.exists():
            if not _compile_to(source, name, compiler, target):
                return None
        lib = _load(target, symbol)
        if lib is not None:
            return lib
        if attempt == 0:
            # A damaged entry (truncated, foreign or half-written by a killed process):
            # remove it and build it again. Another process may be doing the same; the
            # atomic rename makes either copy good.
            try:
                target.unlink()
            except OSError:
                pass
    return None


def _load(target: Path, symbol: str) -> ctypes.CDLL | None:
    try:
        lib = ctypes.CDLL(str(target))
        getattr(lib, symbol)
    except (OSError, AttributeError):
        return None
    return lib


def _compile_to(source: str, name: str, compiler: str, target: Path) -> bool:
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp, f"{name}.c")
        src.write_text(source)
        # A private file in the cache folder (same file system, so the rename is atomic):
        # concurrent processes and threads never see or write each other's half files.
        fd, partial = tempfile.mkstemp(prefix=f".{name}_", suffix=".tmp", dir=target.parent)
        os.close(fd)
        try:
            subprocess.run([compiler, *CFLAGS, "-o", partial, str(src)],
                           check=True, capture_output=True, timeout=300)
            os.replace(partial, target)
        except (OSError, subprocess.SubprocessError):
            return False
        finally:
            if os.path.exists(partial):
                os.unlink(partial)
    return True


def _source(fn: casadi.Function) -> str:
    """C source of ``fn`` from CasADi's code generator."""
    with tempfile.TemporaryDirectory() as tmp:
        gen = casadi.CodeGenerator(f"{fn.name()}.c", {"with_header": False})
        gen.add(fn)
        gen.generate(tmp + os.sep)
        return Path(tmp, f"{fn.name()}.c").read_text()


def _compile(fn: casadi.Function) -> ctypes.CDLL | None:
    compiler = _compiler()
    if compiler is None:
        return None
    return _build(_source(fn), fn.name(), compiler, fn.name())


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
    known = _KNOWN.get(id(fn))
    if known is None or known[0] is not fn:
        # Serialising a function to key its library costs milliseconds: once per object.
        dense = densified(fn)
        if len(_KNOWN) > 256:  # unpickled copies are new objects: do not grow for ever
            _KNOWN.clear()
        known = _KNOWN[id(fn)] = (fn, dense, dense.serialize())
    _, dense, key = known
    if key not in _LIBS:
        _LIBS[key] = _compile(dense)
    return FastFunction(dense, _LIBS[key])


#: The loop appended to a step function's generated C by :func:`compiled_scan`. The carry is
#: double-buffered: the generated code may read its inputs after writing its outputs.
_SCAN_C = """
#include <string.h>
CASADI_SYMBOL_EXPORT int {name}_scan(const casadi_real* carry0, const casadi_real* rows,
    const casadi_real* consts, long long n, casadi_real* carry, casadi_real* outs,
    casadi_int* iw, casadi_real* w, casadi_real* spare) {{
  const casadi_real* arg[{sz_arg}];
  casadi_real* res[{sz_res}];
  casadi_real *cur = carry, *next = spare, *swap;
  long long k;
  memcpy(cur, carry0, {n_carry} * sizeof(casadi_real));
  for (k = 0; k < n; ++k) {{
    arg[0] = cur; arg[1] = rows + k * {n_row}; arg[2] = consts;
    res[0] = next; res[1] = outs + k * {n_out};
    if ({name}(arg, res, iw, w, 0)) return 1;
    swap = cur; cur = next; next = swap;
  }}
  if (cur != carry) memcpy(carry, cur, {n_carry} * sizeof(casadi_real));
  return 0;
}}
/* One row: p = (carry, row, consts, carry_next, row_out); carry_next must not be carry. */
CASADI_SYMBOL_EXPORT int {name}_once(casadi_real** p, casadi_int* iw, casadi_real* w) {{
  const casadi_real* arg[{sz_arg}];
  casadi_real* res[{sz_res}];
  arg[0] = p[0]; arg[1] = p[1]; arg[2] = p[2];
  res[0] = p[3]; res[1] = p[4];
  return {name}(arg, res, iw, w, 0);
}}
"""
_SCANS: dict[str, ctypes.CDLL | None] = {}


class ScanFunction:
    """A step ``(carry, row, consts) -> (carry_next, row_out)`` looped over the rows of a table.

    Built by :func:`compiled_scan`; :meth:`__call__` runs the loop in C (or, without a
    compiler, calls the CasADi function row by row: same numbers, slower).
    """

    def __init__(self, fn: casadi.Function, lib: ctypes.CDLL | None) -> None:
        self.fn = fn
        self.n_carry, self.n_row, self.n_const = (fn.numel_in(i) for i in range(3))
        self.n_out = fn.numel_out(1)
        self.backend = "casadi" if lib is None else "c"
        self._lib = lib
        if lib is not None:
            c_fn = getattr(lib, f"{fn.name()}_scan")
            c_fn.restype = ctypes.c_int
            c_fn.argtypes = [ctypes.c_void_p] * 3 + [ctypes.c_longlong] + [ctypes.c_void_p] * 5
            self._c_fn = c_fn

    def __call__(self, carry0: np.ndarray, rows: np.ndarray,
                 consts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Run the step over ``rows``.

        Parameters
        ----------
        carry0 : ndarray, shape (n_carry,)
            Carried state before the first row.
        rows : ndarray, shape (n, n_row)
            One row per step.
        consts : ndarray, shape (n_const,)
            Inputs that stay the same on every row.

        Returns
        -------
        carry : ndarray, shape (n_carry,)
            The carry after the last row.
        outs : ndarray, shape (n, n_out)
            Each row's second output.
        """
        carry0 = np.ascontiguousarray(carry0, dtype=float).reshape(self.n_carry)
        rows = np.ascontiguousarray(rows, dtype=float).reshape(-1, self.n_row)
        consts = np.ascontiguousarray(consts, dtype=float).reshape(self.n_const)
        n = rows.shape[0]
        outs = np.empty((n, self.n_out))
        if self._lib is None:
            carry = casadi.DM(carry0)
            for k in range(n):
                carry, out = self.fn(carry, rows[k], consts)
                outs[k] = np.asarray(out).ravel()
            return np.asarray(carry).ravel(), outs
        carry = np.empty(self.n_carry)
        spare = np.empty(self.n_carry)
        iw = np.zeros(max(self.fn.sz_iw(), 1), dtype=np.int64)
        w = np.zeros(max(self.fn.sz_w(), 1))
        ptr = [a.ctypes.data for a in (carry0, rows, consts)]
        ptr_out = [a.ctypes.data for a in (carry, outs, iw, w, spare)]
        if self._c_fn(*ptr, n, *ptr_out) != 0:
            raise FloatingPointError(f"{self.fn.name()}: generated code reported an error")
        return carry, outs


class ScanWorkspace:
    """One caller's buffers for short calls of a :class:`ScanFunction` (a streamed sample).

    A call of :class:`ScanFunction` allocates its buffers and looks up their addresses, which
    costs more than the step itself for one row; a workspace does both once, and calls the
    step through the library's one-row entry point (``<name>_once``) with its arguments
    prepared. The carry is double-buffered: :attr:`carry` is the current one. Not shared
    between threads (ctypes releases the GIL during the call).

    Attributes
    ----------
    rows : ndarray, shape (max_rows, n_row)
        The rows of the next call (the first ``n`` of them).
    consts : ndarray, shape (n_const,)
        The constants.
    outs : ndarray, shape (max_rows, n_out)
        Each row's output after a call.
    consts_of : ndarray or None
        The array :attr:`consts` was last copied from (the caller's check).
    """

    def __init__(self, scan: ScanFunction, max_rows: int = 64) -> None:
        self.scan = scan
        self.max_rows = max_rows
        self._carries = (np.zeros(scan.n_carry), np.zeros(scan.n_carry))
        self._cur = 0
        self.rows = np.zeros((max_rows, scan.n_row))
        self.consts = np.zeros(scan.n_const)
        self.outs = np.zeros((max_rows, scan.n_out))
        self.consts_of: np.ndarray | None = None
        self._once = None
        if scan._lib is not None:
            once = getattr(scan._lib, f"{scan.fn.name()}_once")
            once.restype = ctypes.c_int
            once.argtypes = [ctypes.c_void_p] * 3
            self._iw = np.zeros(max(scan.fn.sz_iw(), 1), dtype=np.int64)
            self._w = np.zeros(max(scan.fn.sz_w(), 1))
            iw, w = ctypes.c_void_p(self._iw.ctypes.data), ctypes.c_void_p(self._w.ctypes.data)
            n_row, n_out = scan.n_row * 8, scan.n_out * 8  # bytes per row
            # Per row k and per parity: (carry in, row k, consts, carry out, output row k).
            self._args = [[], []]
            for k in range(max_rows):
                for parity in (0, 1):
                    ptrs = (ctypes.c_void_p * 5)(
                        self._carries[parity].ctypes.data, self.rows.ctypes.data + k * n_row,
                        self.consts.ctypes.data, self._carries[1 - parity].ctypes.data,
                        self.outs.ctypes.data + k * n_out)
                    self._args[parity].append((ptrs, iw, w))
            self._once = once

    @property
    def carry(self) -> np.ndarray:
        """The current carry (read by the next call, replaced by the carry after it)."""
        return self._carries[self._cur]

    def load(self, carry: np.ndarray) -> np.ndarray:
        """Copy ``carry`` into the current carry buffer; returns that buffer."""
        buf = self._carries[self._cur]
        buf[:] = carry
        return buf

    def __call__(self, n: int) -> np.ndarray:
        """Run the step over the first ``n`` rows; returns the carry after them."""
        scan = self.scan
        if self._once is None:
            carry = casadi.DM(self._carries[self._cur])
            for k in range(n):
                carry, out = scan.fn(carry, self.rows[k], self.consts)
                self.outs[k] = np.asarray(out).ravel()
            self._cur = 1 - self._cur
            self._carries[self._cur][:] = np.asarray(carry).ravel()
            return self._carries[self._cur]
        once = self._once
        for k in range(n):
            if once(*self._args[self._cur][k]) != 0:
                raise FloatingPointError(f"{scan.fn.name()}: generated code reported an error")
            self._cur = 1 - self._cur
        return self._carries[self._cur]


def compiled_scan(fn: casadi.Function) -> ScanFunction:
    """A :class:`ScanFunction` looping the step ``fn`` in generated C.

    ``fn`` takes ``(carry, row, consts)`` (dense column vectors) and returns
    ``(carry_next, row_out)``; the library (the step and its loop) is cached like
    :func:`compiled`'s.
    """
    fn = densified(fn)
    if fn.n_in() != 3 or fn.n_out() != 2 or fn.numel_out(0) != fn.numel_in(0):
        raise ValueError(f"compiled_scan: {fn.name()} must map (carry, row, consts) to "
                         f"(carry_next, row_out) with carry_next the size of carry")
    compiler = _compiler()
    key = fn.serialize() + (compiler or "")
    if key not in _SCANS:
        lib = None
        if compiler is not None:
            source = _source(fn) + _SCAN_C.format(
                name=fn.name(), sz_arg=max(fn.sz_arg(), 3), sz_res=max(fn.sz_res(), 2),
                n_carry=fn.numel_in(0), n_row=fn.numel_in(1), n_out=fn.numel_out(1))
            lib = _build(source, f"{fn.name()}_scan", compiler, f"{fn.name()}_scan")
        _SCANS[key] = lib
    return ScanFunction(fn, _SCANS[key])


class Layout:
    """Named fields of a flat vector: name -> slice, in declaration order.

    Parameters
    ----------
    fields : mapping of str to int
        Field name -> number of entries.
    """

    def __init__(self, fields: dict[str, int]) -> None:
        self.slices: dict[str, slice] = {}
        offset = 0
        for name, size in fields.items():
            self.slices[name] = slice(offset, offset + size)
            offset += size
        self.size = offset

    def __getitem__(self, name: str) -> slice:
        return self.slices[name]

    def index(self, name: str) -> int:
        """Offset of a one-entry field."""
        return self.slices[name].start

    def split(self, v: casadi.SX) -> dict[str, casadi.SX]:
        """The fields of the symbolic vector ``v``."""
        return {k: v[s] for k, s in self.slices.items()}

    def join(self, parts: dict[str, casadi.SX]) -> casadi.SX:
        """One column vector from all fields (every field must be given, with its size)."""
        missing = set(self.slices) - set(parts)
        if missing:
            raise KeyError(f"Layout.join: fields {sorted(missing)} not given")
        cols = []
        for name, s in self.slices.items():
            part = casadi.vec(casadi.SX(parts[name]))
            if part.numel() != s.stop - s.start:
                raise ValueError(f"Layout.join: field {name} has {part.numel()} entries, "
                                 f"expected {s.stop - s.start}")
            cols.append(part)
        return casadi.vertcat(*cols)

    def values(self, parts: dict[str, object]) -> np.ndarray:
        """One flat float vector from numeric values of every field (matrices column-major)."""
        missing = set(self.slices) - set(parts)
        if missing:
            raise KeyError(f"Layout.values: fields {sorted(missing)} not given")
        out = np.empty(self.size)
        for name, s in self.slices.items():
            part = np.asarray(parts[name], dtype=float).ravel(order="F")
            if part.size != s.stop - s.start:
                raise ValueError(f"Layout.values: field {name} has {part.size} entries, "
                                 f"expected {s.stop - s.start}")
            out[s] = part
        return out

    def symbol(self, name: str) -> casadi.SX:
        """A symbolic vector of this layout's size."""
        return casadi.SX.sym(name, self.size)
