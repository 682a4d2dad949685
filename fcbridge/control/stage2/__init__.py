"""Stage 2: the online gain compensation ΔK, its problems, verifier, policy and backends."""
