"""The controller kinds: ``controller.kind`` -> (config class, factory).

Each controller module registers its kind here, next to its definition:
``CONTROLLERS.register(kind, Config, factory)``. The registry wraps every
factory so that ``controller.estimator = "observer"`` puts the built controller
behind a Luenberger observer (:class:`spa_mj.controllers.observer.Observed`,
docs/equations.md §10); nothing else has to know about the estimator.
"""

from __future__ import annotations

import functools

from spa_mj.infra.registry import Registry

__all__ = ["CONTROLLERS", "ControllerRegistry", "with_estimator"]


def with_estimator(factory):
    """``factory`` followed by the estimator its scenario's ``controller.estimator`` asks for.

    With ``"state"`` (the default, and for a config without the key) the
    factory's controller is returned as built; with ``"observer"`` it is
    wrapped by :func:`spa_mj.controllers.observer.make_observed` (a Luenberger observer on
    the nominal model feeding the controller its estimate of ``x``).
    The original factory is ``__wrapped__``.
    """

    @functools.wraps(factory)
    def build(sc, reference):
        inner = factory(sc, reference)
        if getattr(sc.controller, "estimator", "state") != "observer":
            return inner
        from spa_mj.controllers.observer import make_observed

        return make_observed(sc, inner)

    return build


class ControllerRegistry(Registry):
    """The controller kinds: a :class:`~spa_mj.infra.registry.Registry` whose factories
    honour ``controller.estimator`` (:func:`with_estimator`).

    Every path that builds a controller from a scenario (assembly, the
    scenario's trial build at validation, linearize) goes through
    ``get(kind).factory``, so the observer is built and checked on all of them.
    """

    def register(self, kind, config_cls, factory) -> None:
        """As :meth:`Registry.register`; the stored factory is ``with_estimator(factory)``."""
        super().register(kind, config_cls, with_estimator(factory) if callable(factory) else factory)


#: ``controller.kind`` -> (config class, factory ``(sc, reference) -> Controller``).
CONTROLLERS = ControllerRegistry("controller.kind")
