"""The daemon's fault counters as summary.json reports them."""

from __future__ import annotations

from fcbridge.link.framing import MavCodec

__all__ = ["fault_counters"]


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
