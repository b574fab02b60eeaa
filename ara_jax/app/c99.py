"""C99 from a traced JAX function: the controller's own arithmetic, written out statement by
statement (docs/firmware.md).

:func:`jaxpr_to_c` walks a closed jaxpr whose values are scalars or small arrays of static shape
(the controllers are written on scalars: ``scalar_call``) and writes one C declaration per
element of each value, in the jaxpr's order. Nothing is transcribed by hand: a kind, a sign
function or an anti-windup strategy exports as the JAX code computes it, and a primitive the
writer does not know is refused with its name (:class:`Unsupported`). Constants (the gains, the
centres and widths) become literals that round-trip exactly (9 significant digits in float, 17
in double). From libm only ``expf``, ``tanhf`` and ``sqrtf`` (``exp``, ``tanh``, ``sqrt`` in
double; ``sin`` and ``cos`` too, where a double-precision model needs them: in float the model's
sine and cosine are the project's own polynomials, ``model/trig.py``, exported as they are).
"""

from __future__ import annotations

import math
import re
from typing import Any, NamedTuple

import numpy as np
from jax.extend import core as jcore

__all__ = ["Unsupported", "jaxpr_to_c", "CTypes"]


class Unsupported(Exception):
    """A primitive (or a value) the C writer has no translation for."""


class CTypes:
    """The C spelling of one precision: ``float`` (f suffix, ``expf``) or ``double``."""

    def __init__(self, double: bool = False):
        self.double = double
        self.real = "double" if double else "float"
        self.fn = (lambda name: name) if double else (lambda name: name + "f")

    def round(self, x):
        """``x`` in this precision (a NumPy scalar: its arithmetic is IEEE's, as C's)."""
        return np.float64(x) if self.double else np.float32(x)

    def literal(self, x) -> str:
        x = float(x)
        if math.isnan(x):
            return "(0.0 / 0.0)" if self.double else "(0.0f / 0.0f)"
        if math.isinf(x):
            big = "1e308 * 10.0" if self.double else "1e38f * 10.0f"
            return f"({'-' if x < 0 else ''}{big})"
        if self.double:
            return repr(x) if ("." in repr(x) or "e" in repr(x)) else repr(x) + ".0"
        s = f"{np.float32(x):.9g}"
        if "." not in s and "e" not in s:
            s += ".0"
        return s + "f"


_BINARY = {"add": "+", "sub": "-", "mul": "*", "div": "/"}
_COMPARE = {"gt": ">", "lt": "<", "ge": ">=", "le": "<=", "eq": "==", "ne": "!="}
_MATH = {"exp": "exp", "tanh": "tanh", "sqrt": "sqrt", "sin": "sin", "cos": "cos",
         "log": "log", "log1p": "log1p"}  # fmt: skip
_NESTED = ("pjit", "jit", "closed_call", "core_call", "remat", "checkpoint", "custom_jvp_call",
           "custom_vjp_call", "custom_vjp_call_jaxpr")  # fmt: skip


class _Writer:
    def __init__(self, ct: CTypes, prefix: str = "v"):
        self.ct, self.prefix = ct, prefix
        self.lines: list[str] = []
        self.count = 0
        self.known: dict = {}

    def value(self, expr: str):
        """The value of a literal expression (None where it is not one)."""
        return self.known.get(expr)

    def literal(self, x, kind: str = "real") -> str:
        """A literal of ``x`` (rounded to the precision), remembered as known."""
        if kind == "bool":
            e = "1" if x else "0"
            self.known[e] = bool(x)
            return e
        if kind == "int":
            e = str(int(x))
            self.known[e] = int(x)
            return e
        x = self.ct.round(x)
        e = self.ct.literal(x)
        self.known[e] = x
        return e

    def fresh(self, expr: str, kind: str) -> str:
        name = f"{self.prefix}{self.count}"
        self.count += 1
        ctype = {"real": self.ct.real, "bool": "int", "int": "int"}[kind]
        self.lines.append(f"const {ctype} {name} = {expr};")
        return name


def _elements(shape) -> int:
    return int(np.prod(shape, dtype=int)) if shape else 1


def _kind(aval) -> str:
    dt = np.dtype(aval.dtype)
    if dt == np.bool_:
        return "bool"
    if np.issubdtype(dt, np.integer):
        if dt.itemsize > 4:
            raise Unsupported(f"values of dtype {dt}")
        return "int"
    if np.issubdtype(dt, np.floating):
        return "real"
    raise Unsupported(f"values of dtype {dt}")


def _const(w: _Writer, value):
    a = np.asarray(value)
    if a.dtype == np.bool_:
        return [(w.literal(x, "bool"), "bool") for x in a.reshape(-1)]
    if np.issubdtype(a.dtype, np.integer):
        if a.dtype.itemsize > 4 and np.any(np.abs(a) >= 2**31):
            raise Unsupported(f"an integer constant beyond int: {a}")
        return [(w.literal(x, "int"), "int") for x in a.reshape(-1)]
    if not np.issubdtype(a.dtype, np.floating):
        raise Unsupported(f"a constant of dtype {a.dtype}")
    return [(w.literal(x), "real") for x in a.reshape(-1)]


def jaxpr_to_c(closed, inputs: list[list[str]], ct: CTypes, prefix: str = "v"):
    """C statements computing ``closed``'s outputs from ``inputs`` (a list of C expressions per
    element of each input, C order). Returns ``(lines, outputs, ops)``: the statements, a list
    of C expressions per element of each output, and the operation counts of the statements
    (:func:`_count`)."""
    w = _Writer(ct, prefix)
    consts = [_const(w, c) for c in closed.consts]
    outs = _eval(w, closed.jaxpr, consts, [[(e, "real") for e in x] for x in inputs])
    outs = [[e for e, _ in o] for o in outs]
    lines = _live(w.lines, [e for o in outs for e in o], prefix)
    return lines, outs, _count(lines, ct)


def _live(lines: list[str], used: list[str], prefix: str) -> list[str]:
    """The statements the outputs need (a value the jaxpr computed and dropped, e.g. the half
    of a select not taken, is not written: -Wunused-variable)."""
    name = re.compile(rf"\b{prefix}\d+\b")
    live = set(name.findall(" ".join(used)))
    keep = []
    for line in reversed(lines):
        lhs, rhs = line.split(" = ", 1)
        if lhs.split()[-1] in live:
            keep.append(line)
            live.update(name.findall(rhs))
    return keep[::-1]


def _count(lines: list[str], ct: CTypes) -> dict:
    """Operations a step, from the statements written: multiplies, adds and subtractions,
    divisions, libm calls, selects (``?:``: the comparisons, signs, clips and min/max)."""
    text = " ".join(line.split(" = ", 1)[1] for line in lines)
    calls = sum(text.count(ct.fn(f) + "(") for f in _MATH.values())
    return {
        "mul": text.count(" * "),
        "add": text.count(" + ") + text.count(" - "),
        "div": text.count(" / "),
        "math": calls,
        "select": text.count(" ? "),
        "statements": len(lines),
    }


def _eval(w: _Writer, jaxpr, consts, args):
    env: dict = {}

    def read(v):
        if isinstance(v, jcore.Literal):
            return _const(w, v.val)
        return env[v]

    for v, c in zip(jaxpr.constvars, consts):
        env[v] = c
    for v, a in zip(jaxpr.invars, args):
        if len(a) != _elements(v.aval.shape):
            raise Unsupported(f"an input of shape {v.aval.shape} given {len(a)} elements")
        env[v] = [(e, _kind(v.aval)) for e, _ in a]
    for eqn in jaxpr.eqns:
        ins = [read(v) for v in eqn.invars]
        outs = _eqn(w, eqn, ins)
        for v, o in zip(eqn.outvars, outs):
            env[v] = o
    return [read(v) for v in jaxpr.outvars]


def _broadcast(x, n):
    return x * n if len(x) == 1 and n > 1 else x


class _Eqn(NamedTuple):
    """One equation as a primitive's rule sees it: the writer ``w``, the equation ``eqn``, its
    inputs ``ins`` (per input, an ``(expression, kind)`` per element), its parameters ``p``,
    its primitive's ``name``, its first output's abstract value ``out_aval`` and element count
    ``n_out``, and the writer's C types ``ct``."""

    w: Any
    eqn: Any
    ins: list
    p: dict
    name: str
    out_aval: Any
    n_out: int
    ct: Any


def _eqn(w: _Writer, eqn, ins):
    """The C expressions of one equation's outputs (a list per output), by its primitive's rule
    (:data:`_RULES`)."""
    name = eqn.primitive.name
    out_aval = eqn.outvars[0].aval if eqn.outvars else None
    n_out = _elements(out_aval.shape) if out_aval is not None else 0
    rule = _RULES.get(name)
    if rule is None:
        raise Unsupported(f"the JAX primitive {name!r}")
    return rule(_Eqn(w, eqn, ins, eqn.params, name, out_aval, n_out, w.ct))


def _nested(c: _Eqn):
    """A nested program (a jit, a custom derivative's primal): its equations, inlined."""
    w, ins, p, name = c.w, c.ins, c.p, c.name
    sub = p.get("jaxpr") or p.get("call_jaxpr") or p.get("fun_jaxpr")
    if sub is None:
        raise Unsupported(f"the primitive {name!r} (no inner jaxpr)")
    if hasattr(sub, "jaxpr"):  # a ClosedJaxpr
        consts = [_const(w, k) for k in sub.consts]
        sub = sub.jaxpr
    else:
        consts = []
    n_in = len(sub.invars)
    return _eval(w, sub, consts, ins[:n_in] if name != "custom_vjp_call" else ins)


def _binary(c: _Eqn):
    """``+ - * /`` elementwise, a scalar broadcast; exact on two constants, ``x * 1`` and
    ``x / 1`` are ``x``."""
    w, ins, name, out_aval, n_out = c.w, c.ins, c.name, c.out_aval, c.n_out
    if _kind(out_aval) == "int":
        if name == "div":
            raise Unsupported("integer division")
        a, b = (_broadcast(x, n_out) for x in ins)
        op = _BINARY[name]
        return [[(w.fresh(f"{x} {op} {y}", "int"), "int") for (x, _), (y, _) in zip(a, b)]]
    a, b = (_broadcast(x, n_out) for x in ins)
    op = _BINARY[name]
    out = []
    for (x, _), (y, _) in zip(a, b):
        vx, vy = w.value(x), w.value(y)
        if vx is not None and vy is not None:  # IEEE arithmetic in the precision: exact
            with np.errstate(all="ignore"):
                r = (np.add, np.subtract, np.multiply, np.divide)[
                    ("add", "sub", "mul", "div").index(name)
                ](vx, vy)
            out.append((w.literal(r), "real"))
        elif vy is not None and vy == 1 and name in ("mul", "div"):  # x * 1 = x / 1 = x
            out.append((x, "real"))
        else:
            out.append((w.fresh(f"{x} {op} {y}", "real"), "real"))
    return [out]


def _neg(c: _Eqn):
    """``-x``; exact on a constant."""
    w, ins = c.w, c.ins
    return [[(w.literal(-w.value(x)) if w.value(x) is not None else w.fresh(f"-{x}", "real"),
              "real") for x, _ in ins[0]]]  # fmt: skip


def _math(c: _Eqn):
    """A libm function of each element (``exp`` and ``cos`` of an exact 0 are 1, the rest 0)."""
    w, ins, name, ct = c.w, c.ins, c.name, c.ct
    fn = ct.fn(_MATH[name])
    out = []
    for x, _ in ins[0]:
        if w.value(x) is not None and w.value(x) == 0:  # exact: exp 1, cos 1, the rest 0
            out.append((w.literal(1.0 if name in ("exp", "cos") else 0.0), "real"))
        else:
            out.append((w.fresh(f"{fn}({x})", "real"), "real"))
    return [out]


def _logistic(c: _Eqn):
    """1 / (1 + exp(-x)), as XLA's CPU backend expands it"""
    w, ins, ct = c.w, c.ins, c.ct
    one, fn = ct.literal(1.0), ct.fn("exp")
    return [[(w.fresh(f"{one} / ({one} + {fn}(-{x}))", "real"), "real") for x, _ in ins[0]]]


def _dot_general(c: _Eqn):
    """A learned basis's matrix products: sums in index order"""
    w, eqn, ins, p = c.w, c.eqn, c.ins, c.p
    (lc, rc), (lb, rb) = p["dimension_numbers"]
    if lb or rb:
        raise Unsupported("dot_general with batch dimensions")
    a_shape, b_shape = eqn.invars[0].aval.shape, eqn.invars[1].aval.shape
    ia = np.moveaxis(np.arange(len(ins[0])).reshape(a_shape), lc, range(-len(lc), 0))
    ib = np.moveaxis(np.arange(len(ins[1])).reshape(b_shape), rc, range(len(rc)))
    k = int(np.prod([a_shape[d] for d in lc], dtype=int))
    ia, ib = ia.reshape(-1, k), ib.reshape(k, -1)
    out = []
    for i in range(ia.shape[0]):
        for j in range(ib.shape[1]):
            acc = None
            for t in range(k):
                x, y = ins[0][ia[i, t]][0], ins[1][ib[t, j]][0]
                if w.value(x) == 0 or w.value(y) == 0:
                    continue  # an exact zero term (a zero weight): nothing to add
                prod = w.fresh(f"{x} * {y}", "real")
                acc = prod if acc is None else w.fresh(f"{acc} + {prod}", "real")
            out.append((acc if acc is not None else w.literal(0.0), "real"))
    return [out]


def _join(c: _Eqn):
    """``stack`` and ``concatenate``: the inputs' elements, renumbered."""
    eqn, ins, p, name = c.eqn, c.ins, c.p, c.name
    join = np.stack if name == "stack" else np.concatenate
    axis = p["axis"] if name == "stack" else p["dimension"]
    parts, off = [], 0
    for x, v in zip(ins, eqn.invars):  # each input's elements, numbered after the last's
        parts.append(np.arange(len(x)).reshape(v.aval.shape) + off)
        off += len(x)
    allv = [e for x in ins for e in x]
    return [[allv[i] for i in join(parts, axis=axis).reshape(-1)]]


def _integer_pow(c: _Eqn):
    """``x ** y`` as XLA computes it: repeated products, left to right."""
    w, ins, p, ct = c.w, c.ins, c.p, c.ct
    y = int(p["y"])
    out = []
    for x, _ in ins[0]:
        if y == 0:
            out.append((ct.literal(1.0), "real"))
            continue
        acc = x
        for _ in range(abs(y) - 1):  # as XLA: repeated products, left to right
            acc = w.fresh(f"{acc} * {x}", "real")
        if y < 0:
            acc = w.fresh(f"{ct.literal(1.0)} / {acc}", "real")
        out.append((acc, "real"))
    return [out]


def _sign(c: _Eqn):
    """``sign(x)``, NaN kept."""
    w, ins, ct = c.w, c.ins, c.ct
    one, zero = ct.literal(1.0), ct.literal(0.0)
    return [
        [(w.fresh(f"({x} > {zero}) ? {one} : (({x} < {zero}) ? -{one} : {x})", "real"), "real")
         for x, _ in ins[0]]
    ]  # fmt: skip


def _abs(c: _Eqn):
    """``|x|``."""
    w, ins, ct = c.w, c.ins, c.ct
    zero = ct.literal(0.0)
    return [[(w.fresh(f"({x} < {zero}) ? -{x} : {x}", "real"), "real") for x, _ in ins[0]]]


def _max_min(c: _Eqn):
    """``max`` and ``min`` elementwise."""
    w, ins, name, n_out = c.w, c.ins, c.name, c.n_out
    a, b = (_broadcast(x, n_out) for x in ins)
    op = ">" if name == "max" else "<"
    return [[(w.fresh(f"({x} {op} {y}) ? {x} : {y}", "real"), "real")
             for (x, _), (y, _) in zip(a, b)]]  # fmt: skip


def _clamp(c: _Eqn):
    """``clamp(lo, x, hi)``."""
    w, ins, n_out = c.w, c.ins, c.n_out
    lo, x, hi = (_broadcast(v, n_out) for v in ins)
    out = []
    for (l_, _), (v, _), (h, _) in zip(lo, x, hi):
        m = w.fresh(f"({v} < {l_}) ? {l_} : {v}", "real")
        out.append((w.fresh(f"({m} > {h}) ? {h} : {m}", "real"), "real"))
    return [out]


def _compare(c: _Eqn):
    """A comparison, to a C ``bool``."""
    w, ins, name, n_out = c.w, c.ins, c.name, c.n_out
    a, b = (_broadcast(x, n_out) for x in ins)
    op = _COMPARE[name]
    return [[(w.fresh(f"{x} {op} {y}", "bool"), "bool") for (x, _), (y, _) in zip(a, b)]]


def _and_or(c: _Eqn):
    """``and`` and ``or``: logical on ``bool``, bitwise on integers."""
    w, ins, name, out_aval, n_out = c.w, c.ins, c.name, c.out_aval, c.n_out
    a, b = (_broadcast(x, n_out) for x in ins)
    k = _kind(out_aval)
    op = {"bool": {"and": "&&", "or": "||"}, "int": {"and": "&", "or": "|"}}[k][name]
    return [[(w.fresh(f"{x} {op} {y}", k), k) for (x, _), (y, _) in zip(a, b)]]


def _not(c: _Eqn):
    """``not``: logical on ``bool``, bitwise on integers."""
    w, ins, out_aval = c.w, c.ins, c.out_aval
    k = _kind(out_aval)
    op = "!" if k == "bool" else "~"
    return [[(w.fresh(f"{op}{x}", k), k) for x, _ in ins[0]]]


def _round(c: _Eqn):
    """Round to nearest, ties to even, without libm."""
    w, ins, p, ct = c.w, c.ins, c.p, c.ct
    if int(p.get("rounding_method", 1)) != 1:
        raise Unsupported("round away from zero (only to nearest even)")
    # to nearest, ties to even, in the default rounding mode: exact for |x| < 2^22 (2^51 in
    # double), as IEEE adds and subtracts 1.5 2^23 (no libm call)
    magic = w.literal(1.5 * 2.0 ** (52 if ct.double else 23))
    return [[(w.fresh(f"({x} + {magic}) - {magic}", "real"), "real") for x, _ in ins[0]]]


def _select_n(c: _Eqn):
    """``select_n(pred, a, b)``: a C conditional."""
    w, ins, n_out = c.w, c.ins, c.n_out
    pred, *cases = ins
    n = n_out
    pred = _broadcast(pred, n)
    cases = [_broadcast(c, n) for c in cases]
    if len(cases) != 2:
        raise Unsupported("select_n with more than two cases")
    return [[(w.fresh(f"{pv} ? {c1} : {c0}", k1), k1)
             for (pv, _), (c0, _), (c1, k1) in zip(pred, *cases)]]  # fmt: skip


def _convert(c: _Eqn):
    """A dtype conversion: to ``bool`` (``!= 0``), to ``int`` (truncation), to the real type."""
    w, ins, p, out_aval, ct = c.w, c.ins, c.p, c.out_aval, c.ct
    new = np.dtype(p["new_dtype"])
    if new == np.bool_:
        zero = ct.literal(0.0)
        return [[(w.fresh(f"{x} != {zero}", "bool"), "bool") for x, _ in ins[0]]]
    k = _kind(out_aval)
    if k == "int":  # truncation toward zero, as XLA's (the values here are whole numbers)
        return [[(x if kx == "int" else w.fresh(f"(int){x}", "int"), "int")
                 for x, kx in ins[0]]]  # fmt: skip
    return [[(x if kx == "real" else w.fresh(f"({ct.real}){x}", "real"), "real")
             for x, kx in ins[0]]]  # fmt: skip


def _same(c: _Eqn):
    """Shape-only primitives: the same elements."""
    ins = c.ins
    return [ins[0]]


def _broadcast_in_dim(c: _Eqn):
    """``broadcast_in_dim``: the elements repeated along the new axes."""
    eqn, ins, p = c.eqn, c.ins, c.p
    shape = tuple(p["shape"])
    src = np.arange(len(ins[0])).reshape(eqn.invars[0].aval.shape)
    new_axes = tuple(i for i in range(len(shape)) if i not in p["broadcast_dimensions"])
    full = np.broadcast_to(np.expand_dims(src, new_axes), shape)
    return [[ins[0][i] for i in full.reshape(-1)]]


def _slice(c: _Eqn):
    """``slice``: the elements in the window."""
    eqn, ins, p = c.eqn, c.ins, c.p
    shape = eqn.invars[0].aval.shape
    idx = np.arange(len(ins[0])).reshape(shape)
    strides = p.get("strides") or (1,) * len(shape)
    bounds = zip(p["start_indices"], p["limit_indices"], strides)
    sl = tuple(slice(a, b, k) for a, b, k in bounds)
    return [[ins[0][i] for i in idx[sl].reshape(-1)]]


def _transpose(c: _Eqn):
    """``transpose``: the elements permuted."""
    eqn, ins, p = c.eqn, c.ins, c.p
    shape = eqn.invars[0].aval.shape
    idx = np.arange(len(ins[0])).reshape(shape).transpose(p["permutation"])
    return [[ins[0][i] for i in idx.reshape(-1)]]


def _reduce_sum(c: _Eqn):
    """``reduce_sum``: sums in index order."""
    w, eqn, ins, p = c.w, c.eqn, c.ins, c.p
    shape = eqn.invars[0].aval.shape
    idx = np.arange(len(ins[0])).reshape(shape)
    axes = tuple(p["axes"])
    moved = np.moveaxis(idx, axes, tuple(range(-len(axes), 0)))
    moved = moved.reshape(*moved.shape[: moved.ndim - len(axes)], -1)
    out = []
    for row in moved.reshape(-1, moved.shape[-1]):
        acc = ins[0][row[0]][0]
        for i in row[1:]:
            acc = w.fresh(f"{acc} + {ins[0][i][0]}", "real")
        out.append((acc, "real"))
    return [out]


#: Each JAX primitive the writer translates, and its rule.
_RULES = {
    **dict.fromkeys(_NESTED, _nested),
    **dict.fromkeys(_BINARY, _binary),
    **dict.fromkeys(("neg",), _neg),
    **dict.fromkeys(_MATH, _math),
    **dict.fromkeys(("logistic",), _logistic),
    **dict.fromkeys(("dot_general",), _dot_general),
    **dict.fromkeys(("stack", "concatenate"), _join),
    **dict.fromkeys(("integer_pow",), _integer_pow),
    **dict.fromkeys(("sign",), _sign),
    **dict.fromkeys(("abs",), _abs),
    **dict.fromkeys(("max", "min"), _max_min),
    **dict.fromkeys(("clamp",), _clamp),
    **dict.fromkeys(_COMPARE, _compare),
    **dict.fromkeys(("and", "or"), _and_or),
    **dict.fromkeys(("not",), _not),
    **dict.fromkeys(("round",), _round),
    **dict.fromkeys(("select_n",), _select_n),
    **dict.fromkeys(("convert_element_type",), _convert),
    **dict.fromkeys(("squeeze", "reshape", "expand_dims", "copy", "copy_p"), _same),
    **dict.fromkeys(("broadcast_in_dim",), _broadcast_in_dim),
    **dict.fromkeys(("slice",), _slice),
    **dict.fromkeys(("transpose",), _transpose),
    **dict.fromkeys(("reduce_sum",), _reduce_sum),
}
