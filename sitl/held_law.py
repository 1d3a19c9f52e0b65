"""A control law run on every ``update_every``-th world step, holding its commands between:
the update-and-hold bookkeeping the tanker and UAV autopilots share.

The commands exist in two forms. As a list in :attr:`HeldLaw.control_names` order
(:meth:`HeldLaw.update_values` / :meth:`HeldLaw.held_values`) they go straight to the
aircraft through a positional writer (``Aircraft.control_writer``: the world's per-step
path, :class:`sitl.world.ValuesAutopilot`); as a mapping by name (:meth:`HeldLaw.update`,
:meth:`HeldLaw.update_flight`, :meth:`HeldLaw.held_commands`) they are what
``Aircraft.set_controls`` takes. The mapping is built from the list once per law update,
so a held step returns the very mapping of the update it holds.
"""

from __future__ import annotations

from sitl.state import AircraftState, FlightState

__all__ = ["HeldLaw"]


class HeldLaw:
    """Base of a law with ``_evaluate(t, flight) -> list[float]`` (one command per name).

    Subclasses call :meth:`_init_held` in their constructor.
    """

    control_names: tuple[str, ...]

    def _init_held(self, control_names: tuple[str, ...], update_every: int) -> None:
        if isinstance(update_every, bool) or not (
            isinstance(update_every, int) and update_every >= 1
        ):
            raise ValueError(f"update_every must be an int >= 1; got {update_every!r}")
        self.control_names = tuple(control_names)
        self._every = update_every
        self._calls = 0
        self._last_values: list[float] | None = None
        self._last_map: tuple[list[float], dict[str, float]] | None = None

    def _evaluate(self, t: float, flight: FlightState) -> list[float]:
        raise NotImplementedError

    def update_values(self, t: float, flight: FlightState) -> list[float]:
        """The commands for the step starting at ``t`` (s), in :attr:`control_names` order:
        a new evaluation on every ``update_every``-th call, else the last one (the same
        list object)."""
        self._calls += 1
        last = self._last_values
        if last is not None and (self._calls - 1) % self._every:
            return last
        self._last_values = last = self._evaluate(t, flight)
        return last

    def held_values(self, t: float) -> list[float] | None:
        """The commands this call holds (between law updates), or None when the law is due.

        A non-None return counts as a call of :meth:`update_values` at ``t`` (which would
        have returned the same list without looking at the state), so the world may skip
        the state read and the control write on those steps.
        """
        last = self._last_values
        if last is not None and self._calls % self._every:
            self._calls += 1
            return last
        return None

    def _as_map(self, values: list[float]) -> dict[str, float]:
        m = self._last_map
        if m is None or m[0] is not values:
            m = self._last_map = (values, dict(zip(self.control_names, values, strict=True)))
        return m[1]

    def update(self, t: float, state: AircraftState) -> dict[str, float]:
        """The commands by name for the step starting at ``t`` (s) and ``state``."""
        return self.update_flight(t, state.flight_state())

    def update_flight(self, t: float, flight: FlightState) -> dict[str, float]:
        """:meth:`update` on the flight variables alone (``Aircraft.flight_state()``)."""
        return self._as_map(self.update_values(t, flight))

    def held_commands(self, t: float) -> dict[str, float] | None:
        """:meth:`held_values` by name (:class:`sitl.world.HoldingAutopilot`)."""
        values = self.held_values(t)
        return None if values is None else self._as_map(values)
