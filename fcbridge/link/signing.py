"""MAVLink 2 signing: the key and the message ids that must come signed (what ``MavCodec`` is given).

Also importable from ``fcbridge.link.framing``.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

from fcbridge.link.constants import MSG_ID_SETUP_SIGNING, mavlink
from fcbridge.text_input import MAX_PASSPHRASE_BYTES, InputTooLargeError, read_text_bounded

__all__ = ["SigningConfig", "SIGNING_EPOCH_UNIX_S"]

SIGNING_EPOCH_UNIX_S = 1420070400.0  # 2015-01-01, MAVLink 2 signing timestamps count 10 µs from it


@dataclass(frozen=True, slots=True)
class SigningConfig:
    """MAVLink 2 signing: a 32-byte key; unsigned frames of ``reject_unsigned_ids`` are refused.

    Defaults follow docs/design.md §6: SET_ATTITUDE_TARGET, COMMAND_LONG, COMMAND_INT, PARAM_SET and
    SETUP_SIGNING must be signed; HEARTBEAT and telemetry may come unsigned. A frame with a bad
    signature is treated as unsigned.
    """

    secret_key: bytes
    link_id: int = 0
    reject_unsigned_ids: frozenset[int] = frozenset(
        {
            mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET,
            mavlink.MAVLINK_MSG_ID_COMMAND_LONG,
            mavlink.MAVLINK_MSG_ID_COMMAND_INT,
            mavlink.MAVLINK_MSG_ID_PARAM_SET,
            MSG_ID_SETUP_SIGNING,
        }
    )

    def __post_init__(self) -> None:
        if not isinstance(self.secret_key, (bytes, bytearray)) or len(self.secret_key) != 32:
            raise ValueError("signing secret_key must be 32 bytes")
        if not 0 <= self.link_id <= 255:
            raise ValueError(f"signing link_id must be in [0, 255], got {self.link_id}")

    @staticmethod
    def from_passphrase(passphrase: str, link_id: int = 0) -> SigningConfig:
        """MAVProxy's key for a passphrase: sha256(passphrase)."""
        return SigningConfig(hashlib.sha256(passphrase.encode("utf-8")).digest(), link_id)

    @staticmethod
    def from_passphrase_file(path: str, link_id: int = 0) -> SigningConfig:
        """The key for the passphrase stored in a file (one line; surrounding whitespace ignored).

        Raises ValueError with the reason (missing, unreadable, empty) so the CLI can exit cleanly.
        """
        try:
            text = read_text_bounded(path, MAX_PASSPHRASE_BYTES).strip()
        except (OSError, UnicodeDecodeError, InputTooLargeError) as exc:
            raise ValueError(f"cannot read signing passphrase file {path}: {exc}") from exc
        if not text:
            raise ValueError(f"signing passphrase file {path} is empty")
        return SigningConfig.from_passphrase(text, link_id)
