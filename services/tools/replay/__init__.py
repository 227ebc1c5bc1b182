"""Offline replay: run a recording through the estimator again and check it against what it published.

``clipfix-replay FILE`` reads a recording (``.cfxrec`` or MCAP, through
``common.wire.records.open_record``: the same samples, byte for byte), feeds every
``arm_state`` and ``mp_context`` sample, in recorded order, through a fresh ``TickAssembler``,
runs a fresh ``ContactEstimator`` over the resulting ticks with the very
functions the estimator process uses (``services.estimator.node.step``,
``indicators_of``, ``contact_event_of``) and compares with the ``indicators``
and ``contact_event`` samples the online estimator published in the same
recording:

- for every tick with recorded indicators, every field but ``wall_ns`` must be
  equal -- floats bit for bit (``==`` and the same sign), detector states,
  phase, ids;
- the contact events must be equal and in the same order (detector, state,
  stamp_ns, zeta, zeta_t_s, mp_id, attempt, fixture; not the estimator's own
  event counter or publish time).

Which ticks the core is fed: the ones the online estimator processed, in seq
order. The recorder is a third party on the bus and sees the cell from its own
seat: state, truth and indicators are best-effort (droppable) topics, so under
load each subscriber loses a few samples of its own, and samples from
different publishers may arrive in another order. The core keeps running sums
from its first tick on, so one tick fed that the estimator did not process (or
the other way round) changes every later bit. Hence:

- a tick with recorded indicators was processed online: it is fed. Its input is
  the assembler's tick from the recorded samples. Where the recording cannot
  give the tick the estimator saw -- one of its arm samples is missing from the
  recording, or the tick was read in another MP context because the context
  reached the two processes at different times -- the input is taken from the
  indicators themselves (``f_c_raw_n``, ``f_push_n``, ``phase``, ``mp_id``,
  ``attempt``, ``stamp_ns``: exactly the core's inputs) and counted in
  ``inputs_from_online`` by cause; its outputs are still checked. An input that
  differs in anything else (the same context, other forces) is a real
  difference: the assembler's tick is fed and the mismatch reported.
- a tick without recorded indicators, between ticks that have them, was either
  not processed online (the estimator missed a sample) or processed and its
  indicators lost on the way to the recorder. Both are tried on the next tick
  that has indicators, and the one that reproduces it bit for bit is kept
  (``ticks_unpublished`` counts ticks found processed, ``ticks_skipped`` the
  others). Before the first and after the last recorded indicators nothing
  was processed.
- without any recorded indicators every tick is fed and only the replayed
  events are reported.

So the recorder must run before the estimator's first tick, and should be
connected to the estimator directly (``clipfix-recorder --listen EP`` and
``clipfix-estimator --connect EP``) so that it has the estimator's first
indicators. The estimator's last recorded status (its tick count) tells
whether the replay accounted for every tick it processed.

Decoding the payloads and running assembler + core are timed separately.

    clipfix-replay run.cfxrec [--json]

Modules: ``run`` (``replay()``: the recording read in chunks), ``sources`` (which
estimator input or output a recorded key is), ``merge`` (which ticks the core is
fed, and the comparison), ``result`` (``ReplayResult`` and its JSON), ``cli``
(the command and its report).
"""

from services.tools.replay.cli import build_parser, main, report_text
from services.tools.replay.merge import COMPARED_FIELDS, CONTEXT_ORDER, MAX_MISMATCHES, MISSING_SAMPLE
from services.tools.replay.result import EventSummary, Mismatch, ReplayResult, Throughput
from services.tools.replay.run import CHUNK_RECORDS, replay

__all__ = [
    "CHUNK_RECORDS",
    "COMPARED_FIELDS",
    "CONTEXT_ORDER",
    "MAX_MISMATCHES",
    "MISSING_SAMPLE",
    "EventSummary",
    "Mismatch",
    "ReplayResult",
    "Throughput",
    "build_parser",
    "main",
    "replay",
    "report_text",
]
