"""The mission's φ_i and f_i as trees of numpy closures, for the physics' hot path.

The mission layer parses and validates every expression once (``gcs_bearing.mission``,
simpleeval, never ``eval``). Walking simpleeval's tree costs ~7 µs per node per call, and
the physics calls φ and f at every step (500 Hz), so here the same, already validated,
``ast`` is turned once into nested Python closures over numpy ufuncs: no ``eval``, no
``compile``, the same operators and functions the mission allows (anything else raises
and we fall back to the mission's evaluator). ``tests/test_vehicle_dynamics.py`` checks the
two agree.
"""

from __future__ import annotations

import ast
import operator
from collections.abc import Callable
from typing import Any

import numpy as np

from gcs_bearing.mission import _CONSTANTS, _FUNCTIONS, VectorExpression

__all__ = ["fast_vector"]

Env = dict[str, Any]
Node = Callable[[Env], Any]

_BINOPS: dict[type, Any] = {
    ast.Add: np.add, ast.Sub: np.subtract, ast.Mult: np.multiply,
    ast.Div: np.true_divide, ast.Pow: np.power, ast.Mod: np.mod,
}
_UNARY: dict[type, Any] = {ast.USub: np.negative, ast.UAdd: np.positive}


class _Unsupported(ValueError):
    pass


_PY_BINOPS: dict[type, Any] = {
    ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul,
    ast.Div: operator.truediv, ast.Pow: operator.pow, ast.Mod: operator.mod,
}
#: Per-agent variables: everything else (t, constants) is a scalar.
_ARRAY_NAMES = frozenset({"i", "px", "py", "pz"})


def _scalar_op(py: Any, np_op: Any) -> Any:
    """Python float arithmetic (fast) with numpy's semantics where Python would raise."""

    def op(a: Any, b: Any) -> Any:
        try:
            r = py(a, b)
            if isinstance(r, complex):
                raise ValueError
            return r
        except (ArithmeticError, ValueError, TypeError):
            return float(np_op(np.float64(a), np.float64(b)))

    return op


def _build(node: ast.AST) -> tuple[Node, bool]:
    """A closure evaluating ``node`` and whether its value is a scalar (no per-agent variable)."""
    if isinstance(node, ast.Expression):
        return _build(node.body)
    if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) and not isinstance(node.value, bool):
        value = float(node.value)
        return (lambda env: value), True
    if isinstance(node, ast.Name):
        name = node.id
        if name in _CONSTANTS:
            value = _CONSTANTS[name]
            return (lambda env: value), True
        return (lambda env: env[name]), name not in _ARRAY_NAMES
    if isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
        (left, ls), (right, rs) = _build(node.left), _build(node.right)
        if ls and rs:
            op = _scalar_op(_PY_BINOPS[type(node.op)], _BINOPS[type(node.op)])
            return (lambda env: op(left(env), right(env))), True
        npop = _BINOPS[type(node.op)]
        return (lambda env: npop(left(env), right(env))), False
    if isinstance(node, ast.UnaryOp) and type(node.op) in _UNARY:
        op1 = _UNARY[type(node.op)]
        operand, scalar = _build(node.operand)
        if scalar:
            sign = -1.0 if isinstance(node.op, ast.USub) else 1.0
            return (lambda env: sign * operand(env)), True
        return (lambda env: op1(operand(env))), False
    if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in _FUNCTIONS
            and not node.keywords):
        fn = _FUNCTIONS[node.func.id]
        built = [_build(a) for a in node.args]
        args = [b[0] for b in built]
        scalar = all(b[1] for b in built)
        if len(args) == 1:
            a0 = args[0]
            if scalar:
                return (lambda env: float(fn(a0(env)))), True
            return (lambda env: fn(a0(env))), False
        if scalar:
            return (lambda env: float(fn(*(a(env) for a in args)))), True
        return (lambda env: fn(*(a(env) for a in args))), False
    raise _Unsupported(type(node).__name__)


def fast_vector(vec: VectorExpression | None) -> Callable[[float, np.ndarray, np.ndarray], np.ndarray] | None:
    """``(t, ids (n,), p (n, d)) -> (n, d)`` equal to ``vec(t, ids, p)``, faster; None stays None."""
    if vec is None:
        return None
    try:
        parts = [_build(ast.parse(c.text.strip(), mode="eval"))[0] for c in vec.components]
    except (_Unsupported, SyntaxError):
        return vec
    names = ("px", "py", "pz")

    def evaluate(t: float, ids: np.ndarray, p: np.ndarray) -> np.ndarray:
        p = np.asarray(p, dtype=float)
        n, d = p.shape
        env: Env = {"t": float(t), "i": np.asarray(ids, dtype=float)}
        zeros = np.zeros(n)
        for k, name in enumerate(names):
            env[name] = p[:, k] if k < d else zeros
        out = np.empty((n, len(parts)))
        with np.errstate(all="ignore"):
            for k, part in enumerate(parts):
                out[:, k] = part(env)
        return out

    return evaluate

