"""The chain filter's counters: one schema for the core, the chain state message and the diagnostics.

Each field of :class:`ChainCounters` is one count, cumulative since the filter's last reset. The
chain filter (``chain_filter.ChainFilter.counters``) adds to it where the event happens; every
``StepResult`` carries the values as of its frame (it is a ``ChainCounters``); the chain state
message (``ros.conversions``: entry ``name`` = the field's name) and the diagnostics of the filter
and merger nodes (key = the field's name) list every field of :data:`COUNTER_NAMES`, and readers
take a missing one as 0. So a new counter is one line here plus its increment.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields


def _count(doc: str):
    return field(default=0, metadata={"doc": doc})


@dataclass(kw_only=True)
class ChainCounters:
    """Counts since the chain filter's last reset (``doc`` in each field's metadata says what)."""

    repairs: int = _count("covariance factorisations repaired (ukf.CholeskyRepair)")
    reinits: int = _count("re-initialisations: a body back after reinit_after_s unseen, or a divergence restart")
    divergences: int = _count("restarts after divergence_frames diverging frames in a row (also in reinits)")
    dropped: int = _count("frames whose stamp was not after the previous frame's")
    ignored: int = _count("frames before the body's spine_base was first usable (nothing to anchor the chain)")
    rejected_updates: int = _count("updates discarded for a non-finite result (the prior kept)")
    gated_total: int = _count("joints left out of an update by the innovation gate")
    swaps_total: int = _count("frames whose left/right limb joints were exchanged back")
    downweighted_total: int = _count("joints down-weighted for breaking their calibrated link lengths")
    clipped_total: int = _count("DOF values clipped into their anatomical range")
    iterated_updates: int = _count("updates iterated because one linearisation did not hold (ukf.iterate_update)")
    reanchors: int = _count(
        "limbs re-anchored: a knee held at its hyperextension bound while the joints show it bent, or a leg or "
        "arm the filter lost while its joints agree with its lengths"
    )
    length_recalibrations: int = _count("link lengths replaced by the median of the first seconds' tracked lengths")

    def counts(self) -> dict[str, int]:
        """``{name: count}`` in schema order (cheaper than ``dataclasses.asdict``, which deep-copies)."""
        return {name: getattr(self, name) for name in COUNTER_NAMES}


#: The counters' names, in schema order (message entries, diagnostics keys, StepResult fields).
COUNTER_NAMES: tuple[str, ...] = tuple(f.name for f in fields(ChainCounters))
#: What each counter counts (``{name: sentence}``), for documentation and tests.
COUNTER_DOCS: dict[str, str] = {f.name: f.metadata["doc"] for f in fields(ChainCounters)}
