"""The stage-2 problems as typed objects, one module per objective."""
