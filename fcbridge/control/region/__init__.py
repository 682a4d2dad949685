"""The saturation-aware region certificate: its checks, envelope, design, ISS gain, JSON form and per-tick flags."""
