"""Calling a C function at its address from compiled code (numba's public extension API).

The fused tick calls solvers' C APIs from inside its kernels (:mod:`.daqp_native`,
:mod:`.osqp_native`): :mod:`ctypes` finds the function in the solver's extension module, and
the kernel calls it at its **address, an argument**. A kernel that reads a ctypes pointer from a
global cannot be cached on disk (it would compile again in every process, seconds each), and a
ctypes function passed as an argument costs ~2.5 µs per call to type.

:func:`c_function` makes the intrinsic for one C signature, written as a string of type codes
— ``"i:ppi"`` is ``int f(void *, void *, int)``:

====  ====================================================  ==================
code  C type                                                the kernel passes
====  ====================================================  ==================
p     any pointer (``void *``, ``double *``, ``struct *``)  an integer address
i     ``int`` (32 bits)                                     an integer
l     ``long long``, ``size_t`` (64 bits)                   an integer
d     ``double``                                            a float
v     ``void`` (result only)
====  ====================================================  ==================

A pointer result comes back as an integer address. The C function must match the signature
exactly: nothing checks it at run time.
"""

from __future__ import annotations

import ctypes
from typing import Any

from llvmlite import ir
from numba import types
from numba.extending import intrinsic

__all__ = ["MEMMOVE", "c_function", "memmove"]

_LLVM = {
    "p": ir.IntType(8).as_pointer(),
    "i": ir.IntType(32),
    "l": ir.IntType(64),
    "d": ir.DoubleType(),
    "v": ir.VoidType(),
}
_NUMBA: dict[str, Any] = {
    "p": types.intp,
    "i": types.int32,
    "l": types.int64,
    "d": types.float64,
    "v": types.void,
}


def c_function(signature: str) -> Any:
    """The intrinsic ``call(address, *args)`` that calls the C function of ``signature``.

    Args:
        signature: ``"<result>:<arguments>"`` in the codes of the module docstring, e.g.
            ``"v:ppp"`` for ``void f(void *, void *, void *)``.

    Returns:
        A numba intrinsic taking the function's address then its arguments (integers for
        ``p``, ``i``, ``l``; a float for ``d``), callable from ``@njit`` code only.
    """
    result, _, arguments = signature.partition(":")
    if result not in _LLVM or any(code not in _LLVM or code == "v" for code in arguments):
        raise ValueError(f"signature {signature!r}: codes are p, i, l, d (and v for the result)")

    def call(typingctx: Any, address: Any, *args: Any) -> Any:
        if not isinstance(address, types.Integer) or len(args) != len(arguments):
            return None
        for code, arg in zip(arguments, args, strict=True):
            wanted = types.Float if code == "d" else types.Integer
            if not isinstance(arg, wanted):
                return None

        def codegen(context: Any, builder: Any, sig: Any, llargs: Any) -> Any:
            function_type = ir.FunctionType(_LLVM[result], [_LLVM[c] for c in arguments])
            where = context.cast(builder, llargs[0], sig.args[0], types.intp)
            function = builder.inttoptr(where, function_type.as_pointer())
            # (the arguments after the address arrive as one tuple: numba packs *args)
            packed = [builder.extract_value(llargs[1], i) for i in range(len(args))]
            values = []
            for code, value, numba_type in zip(arguments, packed, args, strict=True):
                if code == "p":
                    value = context.cast(builder, value, numba_type, types.intp)
                    values.append(builder.inttoptr(value, _LLVM["p"]))
                else:
                    values.append(context.cast(builder, value, numba_type, _NUMBA[code]))
            answer = builder.call(function, values)
            if result == "v":
                return context.get_dummy_value()
            if result == "p":
                return builder.ptrtoint(answer, ir.IntType(64))
            return answer

        return _NUMBA[result](address, types.StarArgTuple.from_types(args)), codegen

    call.__name__ = call.__qualname__ = f"c_{signature.replace(':', '_')}"
    return intrinsic(call)


#: ``void *memmove(void *dst, const void *src, size_t n)``, from compiled code:
#: ``memmove(MEMMOVE, dst, src, n)`` copies C memory into (or out of) an array.
memmove = c_function("p:ppl")
#: The C library's ``memmove`` (ctypes').
MEMMOVE: int = ctypes.cast(ctypes.memmove, ctypes.c_void_p).value or 0
