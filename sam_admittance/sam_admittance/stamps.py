"""Stamps of sam-admittance's platform references on simulation time: which force each one answers.

sam-admittance answers every force (``wbc/platform_force``, stamped with the simulator state
it was computed on) with exactly one reference on ``platform/reference``:

- an integrated step carries the force's own stamp (sam-wbc's latency replay matches it);
- a held reference (winches off or not following) carries the force's stamp + 1 ns, a stamp no
  force has (states are whole steps apart), so sam-wbc takes it as it is and still knows which
  force it answers;
- before the first force, the start reference (at rest at the start position) carries
  :data:`START_NS`, below every answer's stamp after the first force (stamped 0 or later) in the
  order sam-wbc checks.

On simulation time sam-wbc steps on a state only once the answer to its previous force is in
(the graph is in lockstep, so this costs no cycle), which makes the reference each step acts on
the same in every run.
"""

from __future__ import annotations

#: stamp [ns] of the start reference, published before the first force
START_NS = 2


def held_ns(last_force_ns: int) -> int:
    """The stamp [ns] of a held reference answering the force stamped ``last_force_ns`` (< 0: none yet)."""
    return START_NS if last_force_ns < 0 else last_force_ns + 1


def answers(stamp_ns: int, force_ns: int) -> bool:
    """Whether a reference stamped ``stamp_ns`` answers the force stamped ``force_ns`` or a later one."""
    return stamp_ns != START_NS and stamp_ns >= force_ns
