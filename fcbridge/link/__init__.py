"""MAVLink I/O: the bytes-in/bytes-out codec and wire translations, UDP transports, tlogs, parameters."""

__all__: list[str] = []
