"""The daemon's fault counters as summary.json reports them."""

from __future__ import annotations

from collections.abc import Mapping

from fcbridge.link.framing import MavCodec

__all__ = ["fault_counters", "frames_dropped"]


def fault_counters(
    codec: MavCodec, transport_dropped: int, counts: dict[str, int], solver_faults: dict[str, int]
) -> dict[str, int]:
    """The codec's drops split into rejected unsigned, malformed and dropped (invalid or non-finite values,
    plus what the transport refused), then ``counts`` (the core's) and the stage-2 solver's."""
    dropped = dict(codec.counters().dropped)
    out = {
        "rejected_unsigned": int(dropped.get("bad_signature", 0)),
        "malformed": int(
            sum(v for k, v in dropped.items() if k not in ("bad_signature", "invalid_value", "non_finite"))
        ),
        "dropped": int(dropped.get("invalid_value", 0) + dropped.get("non_finite", 0) + transport_dropped),
    }
    out.update(counts)
    out.update(solver_faults)
    return out


def frames_dropped(faults: Mapping[str, int]) -> int:
    """The frames a ``fault_counters`` dict says were dropped, each once: the codec's drops (malformed, unsigned,
    invalid or non-finite values) and what the transport refused."""
    return int(faults["malformed"]) + int(faults["rejected_unsigned"]) + int(faults["dropped"])
