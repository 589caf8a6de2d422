"""Formulas in a mission file: the bound R(t)/Q(t) and the simulator's φ_i and f_i.

``protocol.bound`` is a formula of the time ``t`` (s). ``simulation.nonlinearity`` (φ_i)
and ``simulation.fault`` (f_i) are d formulas each, of ``t`` and the agent: its id ``i``
and its position ``px, py, pz`` (m, z up). The language is arithmetic and nothing else:
numbers, those names, ``pi`` and ``e``, ``+ - * / ** %``, unary ``-`` and ``+``, and the
functions of :data:`FUNCTIONS` (numpy's, so that arrays broadcast), all in floating
point (``9**9**9`` is ``inf``, not a huge integer).

A formula is parsed once and then:

- **validated with simpleeval**: one trial evaluation by a simpleeval evaluator that knows
  only these names, functions and operators visits every node and refuses anything else,
  with a reason naming the culprit (``unknown name 'q'; allowed: t, pi, e``); a call it
  cannot make (a function given the wrong number of arguments) is refused as "cannot be
  evaluated";
- **built once into nested closures** over the same numpy functions, which is what every
  later call runs: one call evaluates every agent (and every run of a batch) at once, and
  nothing evaluates text at run time (no ``eval``, no ``compile``).

simpleeval, with the tables of this module (:data:`OPERATORS`, :data:`FUNCTIONS`,
:data:`CONSTANTS`), is the reference semantics. The closures call the same numpy functions
in the same order on the same operands, so their values are simpleeval's bit for bit (a
test compares the two on many formulas); they only do it without walking the tree on
every call, which the offline simulator (one call of φ_i and f_i per step) would pay for.
The variables are taken as floats: ``t`` (s) a float or an array, the others arrays.
"""

from __future__ import annotations

import ast
import math
from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import Any

import numpy as np
from simpleeval import SimpleEval

__all__ = [
    "AGENT_NAMES",
    "CONSTANTS",
    "FUNCTIONS",
    "OPERATORS",
    "TIME_NAMES",
    "Expression",
    "VectorExpression",
]

#: The variables of a bound R(t)/Q(t): the time, s.
TIME_NAMES: tuple[str, ...] = ("t",)
#: The variables of φ_i and f_i: the time (s), the agent's id and its position (m, z up).
AGENT_NAMES: tuple[str, ...] = ("t", "i", "px", "py", "pz")
_POSITION = ("px", "py", "pz")

#: Functions a formula may call: numpy's, so that arrays broadcast.
FUNCTIONS: Mapping[str, Callable[..., Any]] = MappingProxyType(
    {
        "sin": np.sin,
        "cos": np.cos,
        "tan": np.tan,
        "asin": np.arcsin,
        "acos": np.arccos,
        "atan": np.arctan,
        "atan2": np.arctan2,
        "sinh": np.sinh,
        "cosh": np.cosh,
        "tanh": np.tanh,
        "exp": np.exp,
        "log": np.log,
        "sqrt": np.sqrt,
        "abs": np.abs,
        "min": np.minimum,
        "max": np.maximum,
        "sign": np.sign,
    }
)
#: Named constants.
CONSTANTS: Mapping[str, float] = MappingProxyType({"pi": math.pi, "e": math.e})

#: Arithmetic only: no bit operations, comparisons or membership tests.
_BINARY: dict[type[ast.operator], np.ufunc] = {
    ast.Add: np.add,
    ast.Sub: np.subtract,
    ast.Mult: np.multiply,
    ast.Div: np.true_divide,
    ast.Pow: np.power,
    ast.Mod: np.mod,
}
_UNARY: dict[type[ast.unaryop], np.ufunc] = {ast.USub: np.negative, ast.UAdd: np.positive}


def _in_floats(ufunc: np.ufunc) -> Callable[[Any, Any], Any]:
    # Both operands in floating point, so that 9**9**9 overflows to inf instead of
    # building a huge integer (and arrays broadcast).
    def apply(a: Any, b: Any) -> Any:
        return ufunc(np.asarray(a, dtype=float), np.asarray(b, dtype=float))

    return apply


#: The operators as simpleeval applies them (ast operator type -> function).
OPERATORS: Mapping[type, Callable[..., Any]] = MappingProxyType(
    {
        **{op: _in_floats(fn) for op, fn in _BINARY.items()},
        **_UNARY,
    }
)

#: Nodes refused with a reason of their own (the others: simpleeval's "not available").
_NOT_ARITHMETIC = (ast.Compare, ast.BoolOp, ast.IfExp)
_NOT_ALLOWED = (
    ast.Subscript,
    ast.Lambda,
    ast.ListComp,
    ast.DictComp,
    ast.SetComp,
    ast.GeneratorExp,
    ast.NamedExpr,
)


class _Refused(ValueError):
    """A formula refused for a reason that names the culprit (reported as it is)."""


class _Validator(SimpleEval):  # type: ignore[misc]
    """simpleeval knowing only a formula's names, :data:`FUNCTIONS` and :data:`OPERATORS`.

    :meth:`check` evaluates the formula once with trial values (``t = 0.5``, every other
    variable an array of two agents), which visits every node (there is no branching in
    the language). Refusals that name the culprit are raised at once; a failure that does
    not (a call with the wrong number of arguments, a node simpleeval does not evaluate)
    is kept while the walk goes on, so that a named refusal elsewhere wins over it.
    """

    def __init__(self, allowed: tuple[str, ...]) -> None:
        trial: dict[str, Any] = {name: np.array([1.0, 2.0]) for name in allowed}
        if "t" in trial:
            trial["t"] = 0.5
        super().__init__(
            operators=dict(OPERATORS), functions=dict(FUNCTIONS), names={**CONSTANTS, **trial}
        )
        self.allowed = allowed
        self.nodes = {
            ast.Name: self._eval_name,
            ast.Constant: self._eval_constant,
            ast.UnaryOp: self._eval_unaryop,
            ast.BinOp: self._eval_binop,
            ast.Call: self._eval_call,
        }
        self.failure: Exception | None = None

    def check(self, tree: ast.Expression) -> None:
        """Refuse ``tree`` (raises) unless it is a formula of the allowed names."""
        with np.errstate(all="ignore"):
            value = self._eval(tree.body)
            if self.failure is not None:
                raise self.failure
            np.asarray(value, dtype=float)  # what every call returns

    def _fails(self, exc: Exception) -> Any:
        if self.failure is None:
            self.failure = exc
        return np.ones(2)  # stands in for the value, so that the walk goes on

    def _eval(self, node: ast.AST) -> Any:
        if type(node) in self.nodes:
            return super()._eval(node)
        if isinstance(node, ast.Attribute):
            raise _Refused(f"attribute access {ast.unparse(node)!r} is not allowed")
        if isinstance(node, _NOT_ARITHMETIC):
            raise _Refused(f"{type(node).__name__} is not allowed: expressions are arithmetic")
        if isinstance(node, _NOT_ALLOWED):
            raise _Refused(f"{type(node).__name__} is not allowed in an expression")
        try:
            return super()._eval(node)  # simpleeval's own refusal ("... is not available")
        except Exception as exc:
            return self._fails(exc)

    def _eval_name(self, node: ast.Name) -> Any:
        if node.id in self.names:
            return self.names[node.id]
        if node.id in self.functions:
            raise _Refused(f"function {node.id!r} is not called (write {node.id}(...))")
        raise _Refused(
            f"unknown name {node.id!r}; allowed: "
            f"{', '.join(list(self.allowed) + sorted(CONSTANTS))}"
        )

    @staticmethod
    def _eval_constant(node: ast.Constant) -> Any:
        value = node.value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise _Refused(f"only numbers may appear as constants, not {value!r}")
        return value

    def _eval_unaryop(self, node: ast.UnaryOp) -> Any:
        if type(node.op) not in self.operators:
            raise _Refused(f"operator {type(node.op).__name__} is not allowed")
        return super()._eval_unaryop(node)

    def _eval_binop(self, node: ast.BinOp) -> Any:
        if type(node.op) not in self.operators:
            raise _Refused(f"operator {type(node.op).__name__} is not allowed")
        return super()._eval_binop(node)

    def _eval_call(self, node: ast.Call) -> Any:
        func = node.func
        if not isinstance(func, ast.Name) or func.id not in self.functions:
            name = func.id if isinstance(func, ast.Name) else ast.unparse(func)
            raise _Refused(f"unknown function {name!r}; allowed: {', '.join(sorted(FUNCTIONS))}")
        if node.keywords:
            raise _Refused(f"keyword arguments are not allowed ({ast.unparse(node)!r})")
        args = [self._eval(a) for a in node.args]
        try:
            return self.functions[func.id](*args)
        except Exception as exc:
            return self._fails(exc)


# --------------------------------------------------------------------------- closures

#: A formula built for evaluation: the variables by name -> the value.
_Closure = Callable[[dict[str, Any]], Any]


def _build(node: ast.AST) -> tuple[_Closure, bool]:
    """A validated formula node -> (closure of the variables, whether it is constant).

    Every operation is the numpy function simpleeval applies for it, on the same operands:
    the variables are floats (every call converts them), so a sub-formula that reads one
    is a float; a constant one is folded here, once, by simpleeval's own operators, so it
    keeps simpleeval's value to the bit, integer or float (``-0`` is the integer 0, not
    the float -0.0, as ``atan2(t, -0)`` shows). Like simpleeval's operators, the closures
    of ``+ - * / ** %`` take a constant operand in floating point.
    """
    if isinstance(node, ast.Constant):
        value = node.value  # an int or a float: the validator refused the rest
        return (lambda env: value), True
    if isinstance(node, ast.Name):
        if node.id in CONSTANTS:
            constant = CONSTANTS[node.id]
            return (lambda env: constant), True
        name = node.id
        return (lambda env: env[name]), False
    out: _Closure
    if isinstance(node, ast.UnaryOp):
        unary = _UNARY[type(node.op)]
        arg, const = _build(node.operand)

        def unary_op(env: dict[str, Any]) -> Any:
            return unary(arg(env))

        out = unary_op
    elif isinstance(node, ast.BinOp):
        (left, left_const), (right, right_const) = _build(node.left), _build(node.right)
        const = left_const and right_const
        if const:
            reference = OPERATORS[type(node.op)]

            def reference_op(env: dict[str, Any]) -> Any:
                return reference(left(env), right(env))

            out = reference_op
        else:
            binary = _BINARY[type(node.op)]
            if left_const:
                a = np.asarray(_fold(left), dtype=float)[()]

                def constant_left(env: dict[str, Any]) -> Any:
                    return binary(a, right(env))

                out = constant_left
            elif right_const:
                b = np.asarray(_fold(right), dtype=float)[()]

                def constant_right(env: dict[str, Any]) -> Any:
                    return binary(left(env), b)

                out = constant_right
            else:

                def binary_op(env: dict[str, Any]) -> Any:
                    return binary(left(env), right(env))

                out = binary_op
    elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
        fn = FUNCTIONS[node.func.id]
        parts = [_build(a) for a in node.args]
        args = [a for a, _ in parts]
        const = all(c for _, c in parts)
        if len(args) == 1:
            (a0,) = args

            def call1(env: dict[str, Any]) -> Any:
                return fn(a0(env))

            out = call1
        elif len(args) == 2:
            a0, a1 = args

            def call2(env: dict[str, Any]) -> Any:
                return fn(a0(env), a1(env))

            out = call2
        else:

            def call_n(env: dict[str, Any]) -> Any:
                return fn(*(a(env) for a in args))

            out = call_n
    else:  # pragma: no cover - the validator admits nothing else
        raise TypeError(f"cannot build formula node {type(node).__name__}")
    if const:
        value = _fold(out)
        return (lambda env: value), True
    return out, False


def _fold(closure: _Closure) -> Any:
    with np.errstate(all="ignore"):
        return closure({})


def _as_float(value: Any) -> Any:
    return value if type(value) is float else np.asarray(value, dtype=float)


class Expression:
    """One scalar formula, parsed and validated once, evaluated vectorised.

    ``names`` are the variables it may use (:data:`TIME_NAMES` for a bound R(t)/Q(t),
    :data:`AGENT_NAMES` for a component of φ_i or f_i); ``variables`` are those it does
    use. ``text`` is the formula as written (a number is written as its float).
    """

    __slots__ = ("_fn", "names", "text", "variables")

    def __init__(
        self, text: str, names: tuple[str, ...], variables: frozenset[str], fn: _Closure
    ) -> None:
        self.text = text
        self.names = names
        self.variables = variables
        self._fn = fn

    def __repr__(self) -> str:
        return f"Expression({self.text!r})"

    def __eq__(self, other: object) -> bool:
        return (
            isinstance(other, Expression) and other.text == self.text and other.names == self.names
        )

    def __hash__(self) -> int:
        return hash((self.text, self.names))

    @classmethod
    def parse(cls, text: str | float, names: tuple[str, ...] = TIME_NAMES) -> Expression:
        """Parse, validate and build ``text`` (a formula or a number); raises ValueError.

        ValueError, also for a value of the wrong type: that is what pydantic reports as
        a refusal of the field.
        """
        if isinstance(text, bool):
            raise ValueError("expected an expression or a number, got a boolean")
        if isinstance(text, (int, float)):
            if not math.isfinite(float(text)):
                raise ValueError(f"{text} is not a finite number")
            text = repr(float(text))
        if not isinstance(text, str) or not text.strip():
            raise ValueError("expected a non-empty expression string")
        if len(text) > 1000:
            raise ValueError("expression longer than 1000 characters")
        try:
            tree = ast.parse(text.strip(), mode="eval")
        except SyntaxError as exc:
            raise ValueError(f"expression {text!r} does not parse: {exc.msg}") from None
        try:
            _Validator(names).check(tree)
            fn, _ = _build(tree.body)
        except _Refused as exc:
            raise ValueError(str(exc)) from None
        except Exception as exc:
            raise ValueError(f"expression {text!r} cannot be evaluated: {exc}") from None
        used = {node.id for node in ast.walk(tree) if isinstance(node, ast.Name)}
        return cls(text, names, frozenset(used.intersection(names)), fn)

    def __call__(self, t: float | np.ndarray, **agent: np.ndarray) -> np.ndarray:
        """Evaluate at time ``t`` (s) and, for agent formulas, ``i, px, py, pz``.

        Returns an array broadcast to the shape of the inputs (shape ``()`` for one float
        ``t`` alone, what a bound is asked every tick).
        """
        env = {"t": _as_float(t)}
        for name, value in agent.items():
            env[name] = _as_float(value)
        with np.errstate(all="ignore"):
            value = self._fn(env)
        if not agent and type(t) is float:
            return np.asarray(value, dtype=float)
        shape = np.broadcast_shapes(np.shape(t), *(np.shape(v) for v in agent.values()))
        return np.broadcast_to(np.asarray(value, dtype=float), shape)


class VectorExpression:
    """A d-vector of agent formulas, e.g. φ_i(p) or f_i(t) (one :class:`Expression` each)."""

    __slots__ = ("_parts", "_reads", "components", "uses_position")

    def __init__(self, components: tuple[Expression, ...]) -> None:
        self.components = tuple(components)
        self._parts = tuple(c._fn for c in self.components)
        self._reads = frozenset().union(*(c.variables for c in self.components))
        #: Whether any component reads px, py or pz (φ_i does, f_i usually not).
        self.uses_position = not self._reads.isdisjoint(_POSITION)

    @property
    def dimension(self) -> int:
        """d, the number of components."""
        return len(self.components)

    def __call__(self, t: float | np.ndarray, ids: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Evaluate for agents ``ids (n,)`` at positions ``p (..., n, d)`` (m, z up).

        ``t`` (s) is a float or broadcasts against ``(..., n)``. Returns ``(..., n, dimension)``.
        Positions beyond ``d`` (``pz`` in 2D) are zero.
        """
        p = np.asarray(p, dtype=float)
        ids = np.asarray(ids, dtype=float)
        d = p.shape[-1]
        env: dict[str, Any] = {"t": _as_float(t), "i": ids}
        for k, name in enumerate(_POSITION):
            if k < d:
                env[name] = p[..., k]
            elif name in self._reads:
                env[name] = np.zeros(p.shape[:-1])
        if type(t) is float and ids.shape == p.shape[-2:-1]:
            shape = p.shape[:-1]
        else:
            shape = np.broadcast_shapes(np.shape(t), ids.shape, p.shape[:-1])
        out = np.empty((*shape, len(self._parts)))
        with np.errstate(all="ignore"):
            for k, part in enumerate(self._parts):
                out[..., k] = part(env)
        return out
