"""Stage 1: the sound GEVP design, the paper's EVPs, and the result both return."""
