"""The stage-2 backends."""
