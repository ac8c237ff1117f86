"""A registry of kinds: ``kind -> (config class, factory)``.

``spa_mj.controllers.CONTROLLERS`` and ``spa_mj.model.signals.DISTURBANCES`` are
instances. The scenario loader reads a section's ``kind``, looks it up here
to learn which config class (and so which keys) applies, and assembly calls
the factory. Adding a kind is one :meth:`Registry.register` call next to its
definition; nothing else dispatches on kind names.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

from spa_mj.infra.errors import ScenarioError

__all__ = ["Entry", "Registry", "UnknownKind"]


class UnknownKind(ScenarioError, LookupError):
    """A kind that is not registered; the message names the allowed kinds."""


class Entry(NamedTuple):
    """One registered kind: unpack as ``config_cls, factory = registry.get(kind)``."""

    config: type
    factory: Callable


class Registry:
    """Kinds of one scenario section, in registration order.

    Parameters
    ----------
    key : str
        The dotted key that selects the kind (``"controller.kind"``), for messages.
    """

    def __init__(self, key: str):
        self.key = key
        self._entries: dict[str, Entry] = {}

    def register(self, kind: str, config_cls: type, factory: Callable) -> None:
        """Add ``kind``.

        Parameters
        ----------
        kind : str
            The value of the section's ``kind`` key.
        config_cls : type
            Frozen dataclass of the kind's keys; ``config_cls().kind`` must be ``kind``.
        factory : callable
            Builds the run object from a validated scenario (the signature is
            the section's: see :mod:`spa_mj.run.assemble`).

        Raises
        ------
        ValueError
            ``kind`` is already registered, or the config class disagrees.
        """
        if not isinstance(kind, str) or not kind:
            raise ValueError(f"{self.key}: a kind must be a non-empty string, got {kind!r}")
        if kind in self._entries:
            raise ValueError(f"{self.key} = {kind!r} is already registered")
        default = getattr(config_cls(), "kind", None)
        if default != kind:
            raise ValueError(f"{config_cls.__name__}().kind is {default!r}, not {kind!r}")
        if not callable(factory):
            raise ValueError(f"{self.key} = {kind!r}: factory {factory!r} is not callable")
        self._entries[kind] = Entry(config_cls, factory)

    def unregister(self, kind: str) -> None:
        """Remove ``kind`` (raises :class:`UnknownKind` when it is not registered)."""
        self.get(kind)
        del self._entries[kind]

    def get(self, kind: str) -> Entry:
        """The ``(config class, factory)`` of ``kind``.

        Raises
        ------
        UnknownKind
            ``"<key> must be one of 'a', 'b', got 'x'"``.
        """
        try:
            return self._entries[kind]
        except (KeyError, TypeError):
            allowed = ", ".join(repr(k) for k in self._entries)
            raise UnknownKind(f"{self.key} must be one of {allowed}, got {kind!r}") from None

    def config(self, kind: str, **values):
        """A config of ``kind`` built from ``values`` (the other keys take their defaults)."""
        return self.get(kind).config(**values)

    def kinds(self) -> tuple[str, ...]:
        """The registered kinds, in registration order."""
        return tuple(self._entries)

    def __contains__(self, kind) -> bool:
        return kind in self._entries

    def __repr__(self) -> str:
        return f"Registry({self.key!r}, kinds={self.kinds()!r})"
