"""The expert reacts to a scenario event's actor only once a camera of the car could see it.

:class:`EventSight` keeps the ids of the staged event actors (:attr:`WorldSnapshot.events`)
that have had a clear line of sight (:func:`nmr_env.line_of_sight.visible`); the others are
left out of the snapshot the expert plans on, so what it does has a cause in the images. Seen
once, an actor stays known (a driver remembers the car that went behind a truck).
"""

from __future__ import annotations

from dataclasses import replace

from nmr_env.line_of_sight import visible
from nmr_env.snapshot import WorldSnapshot


class EventSight:
    """Which event actors the ego's cameras have seen."""

    def __init__(self) -> None:
        self.seen: set[int] = set()

    def reset(self) -> None:
        """Start a new route."""
        self.seen = set()

    def filter(self, snap: WorldSnapshot) -> WorldSnapshot:
        """``snap`` without the event actors no camera has seen yet."""
        staged = {e.actor_id for e in snap.events}
        if not staged - self.seen:
            return snap
        hidden = set()
        for a in snap.actors:
            if a.actor_id in staged and a.actor_id not in self.seen:
                if visible(snap, a):
                    self.seen.add(a.actor_id)
                else:
                    hidden.add(a.actor_id)
        if not hidden:
            return snap
        return replace(snap, actors=tuple(a for a in snap.actors if a.actor_id not in hidden))
