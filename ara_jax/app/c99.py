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


def _eqn(w: _Writer, eqn, ins):
    name = eqn.primitive.name
    p = eqn.params
    out_aval = eqn.outvars[0].aval if eqn.outvars else None
    n_out = _elements(out_aval.shape) if out_aval is not None else 0
    ct = w.ct

    if name in _NESTED:
        sub = p.get("jaxpr") or p.get("call_jaxpr") or p.get("fun_jaxpr")
        if sub is None:
            raise Unsupported(f"the primitive {name!r} (no inner jaxpr)")
        if hasattr(sub, "jaxpr"):  # a ClosedJaxpr
            consts = [_const(w, c) for c in sub.consts]
            sub = sub.jaxpr
        else:
            consts = []
        n_in = len(sub.invars)
        return _eval(w, sub, consts, ins[:n_in] if name != "custom_vjp_call" else ins)
    if name in _BINARY and _kind(out_aval) == "int":
        if name == "div":
            raise Unsupported("integer division")
        a, b = (_broadcast(x, n_out) for x in ins)
        op = _BINARY[name]
        return [[(w.fresh(f"{x} {op} {y}", "int"), "int") for (x, _), (y, _) in zip(a, b)]]
    if name in _BINARY:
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
    if name == "neg":
        return [[(w.literal(-w.value(x)) if w.value(x) is not None else w.fresh(f"-{x}", "real"),
                  "real") for x, _ in ins[0]]]  # fmt: skip
    if name in _MATH:
        fn = ct.fn(_MATH[name])
        out = []
        for x, _ in ins[0]:
            if w.value(x) is not None and w.value(x) == 0:  # exact: exp 1, cos 1, the rest 0
                out.append((w.literal(1.0 if name in ("exp", "cos") else 0.0), "real"))
            else:
                out.append((w.fresh(f"{fn}({x})", "real"), "real"))
        return [out]
    if name == "logistic":  # 1 / (1 + exp(-x)), as XLA's CPU backend expands it
        one, fn = ct.literal(1.0), ct.fn("exp")
        return [[(w.fresh(f"{one} / ({one} + {fn}(-{x}))", "real"), "real") for x, _ in ins[0]]]
    if name == "dot_general":  # a learned basis's matrix products: sums in index order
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
    if name in ("stack", "concatenate"):
        join = np.stack if name == "stack" else np.concatenate
        axis = p["axis"] if name == "stack" else p["dimension"]
        parts, off = [], 0
        for x, v in zip(ins, eqn.invars):  # each input's elements, numbered after the last's
            parts.append(np.arange(len(x)).reshape(v.aval.shape) + off)
            off += len(x)
        allv = [e for x in ins for e in x]
        return [[allv[i] for i in join(parts, axis=axis).reshape(-1)]]
    if name == "integer_pow":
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
    if name == "sign":
        one, zero = ct.literal(1.0), ct.literal(0.0)
        return [
            [(w.fresh(f"({x} > {zero}) ? {one} : (({x} < {zero}) ? -{one} : {x})", "real"), "real")
             for x, _ in ins[0]]
        ]  # fmt: skip
    if name == "abs":
        zero = ct.literal(0.0)
        return [[(w.fresh(f"({x} < {zero}) ? -{x} : {x}", "real"), "real") for x, _ in ins[0]]]
    if name in ("max", "min"):
        a, b = (_broadcast(x, n_out) for x in ins)
        op = ">" if name == "max" else "<"
        return [[(w.fresh(f"({x} {op} {y}) ? {x} : {y}", "real"), "real")
                 for (x, _), (y, _) in zip(a, b)]]  # fmt: skip
    if name == "clamp":
        lo, x, hi = (_broadcast(v, n_out) for v in ins)
        out = []
        for (l_, _), (v, _), (h, _) in zip(lo, x, hi):
            m = w.fresh(f"({v} < {l_}) ? {l_} : {v}", "real")
            out.append((w.fresh(f"({m} > {h}) ? {h} : {m}", "real"), "real"))
        return [out]
    if name in _COMPARE:
        a, b = (_broadcast(x, n_out) for x in ins)
        op = _COMPARE[name]
        return [[(w.fresh(f"{x} {op} {y}", "bool"), "bool") for (x, _), (y, _) in zip(a, b)]]
    if name in ("and", "or"):
        a, b = (_broadcast(x, n_out) for x in ins)
        k = _kind(out_aval)
        op = {"bool": {"and": "&&", "or": "||"}, "int": {"and": "&", "or": "|"}}[k][name]
        return [[(w.fresh(f"{x} {op} {y}", k), k) for (x, _), (y, _) in zip(a, b)]]
    if name == "not":
        k = _kind(out_aval)
        op = "!" if k == "bool" else "~"
        return [[(w.fresh(f"{op}{x}", k), k) for x, _ in ins[0]]]
    if name == "round":
        if int(p.get("rounding_method", 1)) != 1:
            raise Unsupported("round away from zero (only to nearest even)")
        # to nearest, ties to even, in the default rounding mode: exact for |x| < 2^22 (2^51 in
        # double), as IEEE adds and subtracts 1.5 2^23 (no libm call)
        magic = w.literal(1.5 * 2.0 ** (52 if ct.double else 23))
        return [[(w.fresh(f"({x} + {magic}) - {magic}", "real"), "real") for x, _ in ins[0]]]
    if name == "select_n":
        pred, *cases = ins
        n = n_out
        pred = _broadcast(pred, n)
        cases = [_broadcast(c, n) for c in cases]
        if len(cases) != 2:
            raise Unsupported("select_n with more than two cases")
        return [[(w.fresh(f"{pv} ? {c1} : {c0}", k1), k1)
                 for (pv, _), (c0, _), (c1, k1) in zip(pred, *cases)]]  # fmt: skip
    if name == "convert_element_type":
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
    if name in ("squeeze", "reshape", "expand_dims", "copy", "copy_p"):
        return [ins[0]]
    if name == "broadcast_in_dim":
        shape = tuple(p["shape"])
        src = np.arange(len(ins[0])).reshape(eqn.invars[0].aval.shape)
        new_axes = tuple(i for i in range(len(shape)) if i not in p["broadcast_dimensions"])
        full = np.broadcast_to(np.expand_dims(src, new_axes), shape)
        return [[ins[0][i] for i in full.reshape(-1)]]
    if name == "slice":
        shape = eqn.invars[0].aval.shape
        idx = np.arange(len(ins[0])).reshape(shape)
        strides = p.get("strides") or (1,) * len(shape)
        bounds = zip(p["start_indices"], p["limit_indices"], strides)
        sl = tuple(slice(a, b, k) for a, b, k in bounds)
        return [[ins[0][i] for i in idx[sl].reshape(-1)]]
    if name == "transpose":
        shape = eqn.invars[0].aval.shape
        idx = np.arange(len(ins[0])).reshape(shape).transpose(p["permutation"])
        return [[ins[0][i] for i in idx.reshape(-1)]]
    if name == "reduce_sum":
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
    raise Unsupported(f"the JAX primitive {name!r}")
