"""The compiled model's own Python source, run on another array library.

Every numba function of the model keeps its Python source (``Dispatcher.py_func``). :func:`retrace`
rebinds that source's globals: ``math`` to the library's functions, ``select`` (the model's branches on
the state, :func:`pour_env.params.select`) to its element-wise choice, ``sincos`` to its sine and cosine,
and every compiled function it calls to that function retraced the same way. The result computes the
same equations, term for term, on CasADi symbols (:mod:`pour_env.symbolic`) or torch tensors, so the
generated Euler-Lagrange terms (``_generated.py``) and the hand-written ones around them (eqs. (1)-(5),
the implicit solve, law (8), the PID (9)) have one definition for every backend.

Two rules keep the source traceable: a branch on the state goes through ``select`` (a Python ``if`` may
only test arguments that stay Python values, such as ``pouring`` or ``control``), and
``_solve_rank1``'s shortcut for ``beta == 0`` is replaced by its branch-free twin
``_solve_rank1_select`` (the same numbers).
"""

from __future__ import annotations

import itertools
import math
import sys
import types
from collections.abc import Callable

from numba.core.dispatcher import Dispatcher

from pour_env.model import _solve_rank1_select


def retrace(func: Callable, namespace: dict) -> Callable:
    """``func``'s Python source with its globals rebound by ``namespace`` (name -> object); compiled functions
    it calls, directly or not, and compiled functions in ``namespace`` are retraced with the same namespace."""
    return _retrace(func.py_func if isinstance(func, Dispatcher) else func, namespace, {})


def _retrace(py, namespace: dict, done: dict):
    if py in done:
        return done[py]
    scope = _scope(py.__globals__)
    out = types.FunctionType(py.__code__, scope, py.__name__, py.__defaults__, py.__closure__)
    done[py] = out
    for name in py.__code__.co_names:
        value = namespace[name] if name in namespace else scope.get(name)
        if isinstance(value, Dispatcher):
            scope[name] = _retrace(value.py_func, namespace, done)
        elif name in namespace:
            scope[name] = value
    return out


def _scope(module_globals: dict) -> dict:
    """A copy of a module's globals, as the dict of a new module registered under a name of its own: tracers that
    resolve a function's globals by importing its ``__name__`` (``torch.compile``) find the rebound names, not the
    compiled originals."""
    name = f"{__name__}.retraced{next(_COUNT)}_{module_globals['__name__'].replace('.', '_')}"
    module = types.ModuleType(name)
    module.__dict__.update(module_globals)
    module.__name__ = name
    sys.modules[name] = module
    return module.__dict__


_COUNT = itertools.count()


def namespace(lib, select: Callable) -> dict:
    """The rebinding for an array library ``lib`` that has sin, cos, tan, tanh, atan, sqrt, copysign and floor
    (casadi, torch) and its element-wise ``select(condition, if_true, if_false)``."""
    mathlib = types.SimpleNamespace(
        pi=math.pi, **{f: getattr(lib, f) for f in ("sin", "cos", "tan", "tanh", "atan", "sqrt", "copysign", "floor")}
    )
    return {
        "math": mathlib,
        "select": select,
        "sincos": lambda x: (lib.sin(x), lib.cos(x)),
        "_solve_rank1": _solve_rank1_select,
    }
