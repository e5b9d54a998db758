"""The scenario event kinds (:mod:`nmr_env.events`): the vocabulary, without the simulator."""

from __future__ import annotations

#: The scenario kinds, in the order the issue names them.
EVENT_KINDS = ("walker", "lead_brake", "blocked_lane", "give_way", "cut_in", "red_runner")
#: The kinds that happen mid-block (the others at a junction).
MIDBLOCK_KINDS = ("walker", "lead_brake", "blocked_lane", "cut_in")
