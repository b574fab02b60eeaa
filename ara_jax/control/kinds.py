"""Controller kinds: one registry, and the fields and builders the kinds share.

A controller kind is one module (``robust.py``, ``adaptive_rbf.py``, ``baselines.py``,
``pid.py``): its controller, its parameter module (a subclass of
:class:`AbstractControllerParams` whose fields are declared with :func:`~ara_jax._declare.param`
and :func:`~ara_jax._declare.choice`), registered by :func:`register` under its
``controller.kind`` name. The configuration derives the ``[controller]`` table of each kind
(validation, defaults, units, docs, notices, the gains file, the tunable keys) from that
declaration; ``build`` turns the parameters into the controller, inside a traced program too.
"""

from __future__ import annotations

import abc
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp

from .._declare import NONNEG, POS, KindRegistry, choice, param, subtable
from ..model.params import PlantParams, build_plant
from ..model.plants import AbstractPlant
from .antiwindup import ANTI_WINDUP_KINDS, make_anti_windup
from .base import AbstractController
from .sign import SIGN_KINDS, make_sign

__all__ = [
    "AbstractControllerParams",
    "CONTROLLER_KINDS",
    "DEFAULT_KIND",
    "register",
    "sign_field",
    "sign_width_field",
    "model_scale_field",
    "model_field",
    "anti_windup_field",
    "anti_windup_gain_field",
    "gain_field",
    "controller_model",
    "controller_sign",
    "controller_anti_windup",
]


class AbstractControllerParams(eqx.Module):
    """The ``[controller]`` table of one kind, a field a key (``kind`` is the class's).

    ``build(plant, dtype)`` makes the controller, every array in ``dtype``; ``plant`` is the
    true arm (a kind with a calculated model takes it without its payload, section 7.2, unless
    its ``model`` table is given). ``problems`` checks the resolved table across its fields."""

    kind: ClassVar[str]
    #: What the controller's estimates of M, C, G are (estimates.png): "adapted" (learned
    #: online), "model" (its fixed calculated model), or None (it has none to show).
    estimates: ClassVar[str | None] = None
    #: Whether the torque depends on the time itself, not only on the measurements and the
    #: reference (an open-loop drive): such a kind has no sampled controller to export as C.
    reads_clock: ClassVar[bool] = False

    @abc.abstractmethod
    def build(self, plant: AbstractPlant, dtype) -> AbstractController:
        """The controller these parameters describe."""

    @classmethod
    def problems(cls, table: dict, cfg: dict) -> list[str]:
        """What is wrong with a resolved table (field name -> value) beyond each field's own
        bounds, given the resolved config so far (``cfg``, flat keys): one line per problem,
        naming the key."""
        return []


#: The controller kinds by ``controller.kind`` name, in registration order: the one list; the
#: embedded defaults' kind (the paper's section 7.2) is its default.
CONTROLLER_KINDS = KindRegistry("controller", "kind", "adaptive_rbf")
DEFAULT_KIND = CONTROLLER_KINDS.default
register = CONTROLLER_KINDS.register


# --------------------------------------------------------------------------- shared fields
def sign_field():
    return choice(
        SIGN_KINDS, "exact", doc="the sign function of the switching term (exact, sat, tanh)"
    )


def sign_width_field():
    return param(
        "float", unit="rad/s", default=0.05, doc="a smooth sign's width (sat, tanh)", **POS
    )


def model_scale_field():
    return param(
        "float", unit="1", default=0.9, doc="the calculated model is this times the plant", **POS
    )


def model_field():
    return subtable(PlantParams, "the controller's calculated plant (default: the true plant "
                    "without its payload, times model_scale)")  # fmt: skip


def anti_windup_field():
    return choice(
        ANTI_WINDUP_KINDS,
        "none",
        doc="what the integral does while the actuator limits the torque",
    )


def anti_windup_gain_field():
    return param(
        "float",
        unit="1/s",
        default=1.0,
        doc="back_calculation: the integrand plus (gain/Ki)(tau_lim - tau_cmd)",
        tunable="log",
        tune_doc="log back-calculation gain",
        **POS,
    )


def gain_field(unit: str, doc: str, default, positive: bool = False, tunable: bool = True):
    """A per-joint gain (2,): written to tuned.json, tuned through its logarithm."""
    return param(
        "vec",
        2,
        unit=unit,
        doc=doc,
        default=default,
        gain=True,
        tunable="log" if tunable else None,
        tune_doc="log {name}, per joint",
        **(POS if positive else NONNEG),
    )


# --------------------------------------------------------------------------- shared builders
def controller_model(params, plant: AbstractPlant, dtype) -> AbstractPlant:
    """The calculated model of a kind with ``model_scale`` (and a ``model`` table)."""
    scale = jnp.asarray(params.model_scale, dtype)
    if params.model is not None:
        return build_plant(params.model, dtype).scaled(scale)
    # The payload is unknown to the controller (section 7.2): its model omits it.
    return plant.without_payload().scaled(scale)


def controller_sign(params, dtype):
    return make_sign(params.sign, jnp.asarray(params.sign_width, dtype))


def controller_anti_windup(params, dtype):
    g = params.anti_windup_gain
    return make_anti_windup(params.anti_windup, None if g is None else jnp.asarray(g, dtype))
