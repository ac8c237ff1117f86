"""The RBF network settings shared by the network controllers (``spa``, ``full_rbf``).

``[controller.rbf]`` belongs to these kinds only. The layer itself is
:class:`spa_mj.model.rbf.RBFLayer`; this module turns the validated keys into one,
including the ``"auto"`` input-scaling preset (docs/equations.md §5).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spa_mj.infra.errors import ScenarioError
from spa_mj.model.rbf import MAX_NODES, N_INPUTS, PAPER_CENTERS, PAPER_WIDTH, RBFLayer, auto_input_scale
from spa_mj.infra.schema import Choice, Either, ListOf, Real, Section, key, subsection
from spa_mj.model.surface import ErrorSurface
from spa_mj.controllers.base import ControllerConfig, eps_key

__all__ = ["RBFConfig", "NetworkConfig", "input_scale", "make_layer"]

_WIDTH = Real(1e-6, 1e6)


@dataclass(frozen=True)
class RBFConfig(Section):
    """``[controller.rbf]``: centres ``a_j``, widths ``b_j``, input scaling ``σ``."""

    section = "controller.rbf"

    centers: tuple[float, ...] = key(
        PAPER_CENTERS,
        ListOf(Real(-1e6, 1e6), max_len=MAX_NODES),
        unit="1 (scaled input)",
        doc="a_j: node j is centred at a_j [1, ..., 1] in the scaled input space; m = number of entries",
    )
    width: float | tuple[float, ...] = key(
        PAPER_WIDTH,
        Either(
            ((int, float), _WIDTH),
            ((list, tuple), ListOf(_WIDTH, max_len=MAX_NODES)),
            expected="a number > 0 or a list of numbers > 0",
        ),
        unit="1 (scaled input)",
        doc="b_j: one width for every node, or one per node (as many as centers)",
    )
    input_scale: str | tuple[float, ...] = key(
        "literal",
        Either(
            (str, Choice("literal", "auto")),
            ((list, tuple), ListOf(Real(1e-9, 1e9), n=N_INPUTS)),
            expected=f"'literal', 'auto' or a list of {N_INPUTS} numbers > 0",
        ),
        unit="units of α_i",
        doc='σ: "literal" (all ones, the paper as printed), "auto" (σ_i = max(1, |α_i(0)|/b)) or 7 numbers',
    )

    def _check(self) -> None:
        if isinstance(self.width, tuple) and len(self.width) != len(self.centers):
            raise ScenarioError(
                f"controller.rbf.width has {len(self.width)} entries but controller.rbf.centers "
                f"has {len(self.centers)}"
            )

    @property
    def max_width(self) -> float:
        """The largest width ``b_j``."""
        return max(self.width) if isinstance(self.width, tuple) else float(self.width)


@dataclass(frozen=True)
class NetworkConfig(ControllerConfig):
    """Keys of the adaptive RBF controllers: ``eps``, ``gamma``, ``eta`` and ``[controller.rbf]``."""

    eps: float = eps_key("ε > 0; enters through the network input α = [x, s, s/ε, v] (and, for spa with "
                         "eps_law = \"law\", through -s/(ε f̂4) in the law)")
    gamma: float = key(10.0, Real(1e-9, 1e9), unit="1", doc="γ: adaptation gain")
    eta: float = key(10.0, Real(1e-9, 1e9), unit="1/s", doc="η: leakage of the adaptive law")
    rbf: RBFConfig = subsection(RBFConfig, "the network: [controller.rbf]")


def input_scale(sc, surface: ErrorSurface) -> np.ndarray:
    """The input scaling σ of ``controller.rbf.input_scale`` (docs/equations.md §5).

    Parameters
    ----------
    sc : Scenario
        Its controller is a :class:`NetworkConfig`; ``sim.x0`` gives ``α(0)``.
    surface : ErrorSurface

    Returns
    -------
    ndarray, shape (7,)
    """
    cfg = sc.controller
    rbf = cfg.rbf
    if rbf.input_scale == "literal":
        return np.ones(N_INPUTS)
    if rbf.input_scale == "auto":
        x0 = np.asarray(sc.sim.x0, dtype=float)
        _, s0, v0, _ = surface.evaluate(0.0, x0)
        alpha0 = ErrorSurface.alpha(x0, s0, v0, cfg.eps)
        return auto_input_scale(alpha0, rbf.max_width)
    return np.asarray(rbf.input_scale, dtype=float)


def make_layer(sc, surface: ErrorSurface) -> RBFLayer:
    """The Gaussian layer of ``[controller.rbf]``."""
    rbf = sc.controller.rbf
    return RBFLayer(rbf.centers, rbf.width, input_scale(sc, surface))
